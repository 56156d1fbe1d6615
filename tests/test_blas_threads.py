"""``fusionkit run --blas-threads``: the numerical libraries' thread pools are capped during a run."""

from __future__ import annotations

import pytest
from threadpoolctl import threadpool_info, threadpool_limits

from fusionkit.cli import main
from fusionkit.commands.pipeline import _thread_limits


def test_pools_are_capped_inside_and_restored_after() -> None:
    # the suite runs with one BLAS thread (tests/conftest.py): open the pools to 2 so that the cap shows
    with threadpool_limits(limits=2):
        with _thread_limits(0):  # 0: the libraries' own settings, untouched
            before = [p["num_threads"] for p in threadpool_info()]
        assert before and all(n == 2 for n in before), before
        with _thread_limits(1):
            assert [p["num_threads"] for p in threadpool_info()] == [1] * len(before)
        assert [p["num_threads"] for p in threadpool_info()] == before


def test_negative_count_is_a_one_line_error(tmp_path, capsys: pytest.CaptureFixture[str]) -> None:  # type: ignore[no-untyped-def]
    cfg = "configs/synthetic_walk_dr.yaml"
    code = main(["run", cfg, "--input", "synthetic:walk?seconds=1", "--output", str(tmp_path / "r"),
                 "--blas-threads", "-1", "-q"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "--blas-threads" in err[0]


def test_sweep_takes_the_same_option(tmp_path, capsys: pytest.CaptureFixture[str]) -> None:  # type: ignore[no-untyped-def]
    code = main(["sweep", "configs/synthetic_walk_dr.yaml", "--input", "synthetic:walk?seconds=1", "--stream", "imu",
                 "--keep", "1", "--output", str(tmp_path / "s"), "--blas-threads", "-1"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "--blas-threads" in err[0]
