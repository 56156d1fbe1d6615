"""The scale experiment on real EuRoC V1_01 (see euroc_experiment.py): what the filter achieves today.

The issue's target is the scale within 1 % in 10 s (not met: 20.6-29.7 s after the start of motion over seeds
0-3); this asserts the figures measured (seed 0: -0.5 % at 40 s, within 1 % from 27.8 s after motion starts;
accel bias 0.073 m/s^2 and gyro bias 0.00024 rad/s from OpenVINS'), with margin, so that a regression shows.
"""

from __future__ import annotations

import importlib.util
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np

_spec = importlib.util.spec_from_file_location("euroc_experiment", Path(__file__).with_name("euroc_experiment.py"))
assert _spec is not None and _spec.loader is not None
experiment = importlib.util.module_from_spec(_spec)
sys.modules.setdefault("euroc_experiment", experiment)
_spec.loader.exec_module(experiment)


def test_scale_and_biases_on_real_euroc(shared_data: Callable[[str], Path]) -> None:
    root = shared_data("euroc_v101_micro")
    r = experiment.run(root, seconds=40.0)
    err = abs(r.scale[-1] / experiment.SCALE - 1.0)
    assert err < 0.015, f"scale {r.scale[-1]:.4f} vs {experiment.SCALE}"
    assert r.t_converged_s - r.t_motion_s < 35.0  # s: within 1 % from then on
    assert np.linalg.norm(r.bg_est - r.bg_truth) < 1e-3  # rad/s, OpenVINS truth
    assert np.linalg.norm(r.ba_est - r.ba_truth) < 0.1  # m/s^2
    assert r.counters["visual_maps"] == 1
