"""The contract every registered node plugin satisfies (run over all of them by tests/test_contract.py).

A plugin author can run the same checks on their own classes::

    from fusionkit.testing import check_node_contract
    def test_contract():
        check_node_contract(MyNode)
"""

from __future__ import annotations

import logging
import sys
from collections.abc import Mapping
from types import ModuleType
from typing import Any

from pydantic import BaseModel

from fusionkit.core.node import NODE_KINDS, NodeContext
from fusionkit.core.types import STREAM_TYPES, Record
from fusionkit.testing.streams import synthetic_records

__all__ = ["check_node_contract", "module_state"]


def module_state(module: ModuleType) -> dict[str, Any]:
    """A fingerprint of a module's globals: identity of every value, size of mutable containers."""
    state: dict[str, Any] = {}
    for key, value in vars(module).items():
        if key.startswith("__"):
            continue
        size = len(value) if isinstance(value, dict | list | set) else None
        state[key] = (id(value), size)
    return state


def check_node_contract(cls: Any, *, n_records: int = 20,
                        record_types: Mapping[str, type[Record]] | None = None) -> list[tuple[str, Record]]:
    """Check ``cls`` against :class:`fusionkit.core.node.Node`; return what it emitted.

    Checks: the declared attributes exist; ``Config()`` validates with its defaults, is frozen and
    rejects unknown keys; every field has a description; the node can be created, fed synthetic
    records on every input port of a built-in type, and closed; its module's globals are unchanged
    afterwards and the root logger gained no handler.
    """
    types = dict(record_types or STREAM_TYPES)
    for attr in ("plugin_name", "kind", "Config", "inputs", "outputs", "process", "close"):
        assert hasattr(cls, attr), f"{cls.__name__} lacks {attr!r}"
    assert cls.kind in NODE_KINDS, f"{cls.__name__}.kind is {cls.kind!r}, expected one of {NODE_KINDS}"
    config_cls = cls.Config
    assert issubclass(config_cls, BaseModel)
    assert config_cls.model_config.get("extra") == "forbid", f"{cls.__name__}.Config must forbid unknown keys"
    assert config_cls.model_config.get("frozen"), f"{cls.__name__}.Config must be frozen"
    for fname, finfo in config_cls.model_fields.items():
        assert finfo.description, f"{cls.__name__}.Config.{fname} has no description (units belong there)"
    config = config_cls()
    for port, tname in {**cls.inputs, **cls.outputs}.items():
        assert tname in types, f"{cls.__name__} port {port!r}: unknown stream type {tname!r}"

    mods = [m for name, m in sys.modules.items()
            if isinstance(m, ModuleType) and name.startswith(cls.__module__.rsplit(".", 1)[0])]
    before = {m.__name__: module_state(m) for m in mods}
    handlers_before = list(logging.getLogger().handlers)

    emitted: list[tuple[str, Record]] = []
    ctx = NodeContext("contract", lambda port, rec: emitted.append((port, rec)))
    node = cls("contract", config, ctx)
    streams = []
    for port, tname in cls.inputs.items():
        if tname in STREAM_TYPES and not port.endswith("*"):
            streams.append((port, synthetic_records(tname, n_records, rate_hz=20.0)))
    merged = sorted(((rec.t_ns, i, port, rec) for i, (port, recs) in enumerate(streams) for rec in recs),
                    key=lambda x: (x[0], x[1]))
    for _, _, port, rec in merged:
        node.process(port, rec)
    node.close()
    for port, rec in emitted:
        assert port in cls.outputs or any(p.endswith("*") and port.startswith(p[:-1]) for p in cls.outputs), (
            f"{cls.__name__} emitted on undeclared port {port!r}")
        want = types[cls.outputs[port]] if port in cls.outputs else Record
        assert isinstance(rec, want), f"{cls.__name__} emitted {type(rec).__name__} on {port!r}"
    after = {m.__name__: module_state(m) for m in mods}
    for name, st in before.items():
        assert after.get(name) == st, f"{cls.__name__} changed global state of module {name}"
    assert logging.getLogger().handlers == handlers_before, f"{cls.__name__} added a root log handler"
    return emitted
