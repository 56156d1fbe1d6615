"""The ``fusionkit`` command: parse, call, and turn a FusionkitError into one line and exit code 2.

Each command lives in a module with ``register(subparsers)``; :data:`COMMAND_MODULES` lists them.
Heavy imports happen inside the command functions, so ``fusionkit --help`` stays fast.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
from collections.abc import Sequence

from fusionkit import __version__
from fusionkit.errors import FusionkitError

__all__ = ["COMMAND_MODULES", "build_parser", "main"]

#: Modules that add subcommands (each defines ``register(subparsers)``).
COMMAND_MODULES: tuple[str, ...] = (
    "fusionkit.commands.pipeline",
    "fusionkit.commands.io",
    "fusionkit.commands.eval",
    "fusionkit.commands.maps",
    "fusionkit.commands.sim",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="fusionkit", description="Metric 6-DoF pose for helmets and HUDs.")
    parser.add_argument("--version", action="version", version=f"fusionkit {__version__}")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv: debug)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for modname in COMMAND_MODULES:
        importlib.import_module(modname).register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    level = logging.WARNING - 10 * min(args.verbose, 2)
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
    try:
        rc = args.func(args)
    except FusionkitError as exc:
        print(f"fusionkit: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("fusionkit: interrupted", file=sys.stderr)
        return 130
    return int(rc or 0)


if __name__ == "__main__":
    raise SystemExit(main())
