"""The profiler: nested task paths, nothing recorded when off, per-thread stacks and cycles."""

from __future__ import annotations

import threading
from pathlib import Path

from fusionkit.core.profiling import Profiler
from fusionkit.eval.profile import summarize_profile


def test_nested_paths_and_off_is_free() -> None:
    off = Profiler(enabled=False)
    with off.task("n", "a"), off.task("n", "b"):
        pass
    assert off.records == []
    p = Profiler(enabled=True)
    with p.task("n", "track"):
        with p.task("n", "orb_extract"):
            pass
        with p.task("n", "pose_opt"):
            pass
    assert [r.path for r in p.records] == ["track/orb_extract", "track/pose_opt", "track"]
    assert all(r.node == "n" for r in p.records)


def test_threads_keep_their_own_stacks_and_cycles(tmp_path: Path) -> None:
    p = Profiler(enabled=True)
    go = threading.Event()

    def mapping() -> None:
        for _ in range(3):
            with p.task("tracker", "local_ba"):
                go.wait(1.0)
                with p.task("tracker", "triangulate"):
                    pass

    th = threading.Thread(target=mapping, name="local_mapping")
    th.start()
    for _ in range(3):
        p.add_cycle("tracker", 0.0, 0.001)
        with p.task("tracker", "track"):  # interleaves with the worker's open task
            go.set()
            with p.task("tracker", "orb_extract"):
                pass
    th.join()
    main_paths = {r.path for r in p.records if r.node == "tracker"}
    worker_paths = {r.path for r in p.records if r.node == "tracker@local_mapping"}
    assert main_paths == {"cycle", "track", "track/orb_extract"}
    assert worker_paths == {"cycle", "local_ba", "local_ba/triangulate"}
    assert sum(r.path == "cycle" for r in p.records if r.node == "tracker@local_mapping") == 3
    rows = ["node,path,start_s,duration_s"] + [f"{r.node},{r.path},{r.start_s:.9f},{r.duration_s:.9f}"
                                               for r in p.records]
    (tmp_path / "profile.csv").write_text("\n".join(rows) + "\n")
    profiles = {pr.node: pr for pr in summarize_profile(tmp_path / "profile.csv")}
    assert set(profiles) == {"tracker", "tracker@local_mapping"}
    assert [t.path for t in profiles["tracker@local_mapping"].tasks] == ["local_ba", "local_ba/triangulate"]
