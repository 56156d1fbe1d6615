"""One exception tree for every mistake a user can make.

A :class:`FusionkitError` carries a message built from the facts (file, dotted key or record, the bad
value, what was expected).  The CLI prints it as a single line and exits with code 2.  Anything that
is not a ``FusionkitError`` is a bug and keeps its traceback.
"""

from __future__ import annotations

__all__ = [
    "ConfigError",
    "FusionkitError",
    "GraphError",
    "InputError",
    "PluginError",
    "SchedulerError",
]


class FusionkitError(Exception):
    """Base class of every user-facing error: printed as one line, exit code 2."""

    exit_code = 2


class ConfigError(FusionkitError):
    """A pipeline or plugin configuration is invalid (unknown key, wrong type, out of range)."""


class PluginError(FusionkitError):
    """A plugin is unknown, cannot be loaded, or breaks the plugin contract."""


class GraphError(FusionkitError):
    """The fusion graph is inconsistent: missing producer, type mismatch, cycle, unknown frame."""


class InputError(FusionkitError):
    """A recording or file cannot be read as expected (missing file, bad record, wrong columns)."""


class SchedulerError(FusionkitError):
    """Streams cannot be merged as configured (e.g. a source that is not time ordered at all)."""
