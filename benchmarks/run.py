"""Run the benchmarks: every ``benchmarks/bench_*.py`` (or those named on the command line).

Each benchmark module defines ``main() -> None`` and prints its figures; this runner only finds and
calls them, one after another, each in a fresh interpreter.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent


def main(argv: list[str]) -> int:
    names = argv or sorted(p.stem.removeprefix("bench_") for p in HERE.glob("bench_*.py"))
    rc = 0
    for name in names:
        path = HERE / f"bench_{name}.py"
        if not path.exists():
            print(f"no benchmark {name!r} ({path.name} not found)", file=sys.stderr)
            rc = 2
            continue
        print(f"== {name}", flush=True)
        rc |= subprocess.call([sys.executable, str(path)])
    return rc


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
