"""Loading the gps and pedometer plugins does not import filterpy, scipy.stats or scipy.signal.

They take about a second of CPU to import, and ``make_registry`` loads every plugin at each pipeline
start; they are imported when a GPS gate or a step detector is made.  Checked in a fresh interpreter.
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from scipy.stats import chi2

from fusionkit.core.filters.base import chi2_gate
from fusionkit.plugins.gps.gate import PositionGate
from fusionkit.plugins.pedometer.detector import DetectorParams, StepDetector

HEAVY = ["filterpy", "scipy.stats", "scipy.signal"]

_SCRIPT = """
import json, sys
import fusionkit.core.node, fusionkit.core.config, fusionkit.core.types, fusionkit.hookspecs
before = set(sys.modules)
import {module}
print(json.dumps(sorted(set(sys.modules) - before)))
"""


@pytest.mark.parametrize("module", ["fusionkit.plugins.gps", "fusionkit.plugins.pedometer"])
def test_plugin_import_loads_no_heavy_module(module: str) -> None:
    out = subprocess.run([sys.executable, "-c", _SCRIPT.format(module=module)], check=True,
                         capture_output=True, text=True).stdout
    new = json.loads(out.strip().splitlines()[-1])
    assert module in new  # the check did import the plugin
    heavy = [m for m in new if any(m == h or m.startswith(h + ".") for h in HEAVY)]
    assert heavy == []


@pytest.mark.parametrize("dof", [1, 2, 3, 6])
@pytest.mark.parametrize("p", [0.5, 0.95, 0.99, 0.999, 0.9999])
def test_gate_quantile_equals_scipy_stats(p: float, dof: int) -> None:
    # the gate uses the filters' chi2_gate, which needs scipy.special only
    assert chi2_gate(dof, p) == pytest.approx(float(chi2.ppf(p, dof)), rel=1e-12)


def test_gate_and_detector_still_work_after_lazy_import() -> None:
    gate = PositionGate(0.999, 1.0)
    assert gate.threshold == pytest.approx(float(chi2.ppf(0.999, 3)), rel=1e-12)
    R = np.eye(3)
    assert gate.check(0, np.zeros(3), R) == (True, 0.0)
    ok, d2 = gate.check(1_000_000_000, np.array([0.1, 0.0, 0.0]), R)
    assert ok and 0.0 < d2 < gate.threshold
    ok, d2 = gate.check(2_000_000_000, np.array([100.0, 0.0, 0.0]), R)
    assert not ok and d2 > gate.threshold
    det = StepDetector(DetectorParams())
    t = np.arange(0, 4_000_000_000, 10_000_000, dtype=np.int64)
    accel = np.zeros((len(t), 3))
    accel[:, 2] = 9.81 + 2.0 * np.sin(2 * np.pi * 2.0 * t * 1e-9)  # 2 steps per second
    steps = det.process(t, accel)
    assert 5 <= len(steps) <= 9
