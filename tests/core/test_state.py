"""Named state blocks: sizes, layout slices, ⊞/⊟ invariants, checked values."""

from __future__ import annotations

import numpy as np
import pytest

from fusionkit.core.frames import exp_so3
from fusionkit.core.state import Block, State, StateLayout, imu_state_layout, log_so3_fast


def test_layout_sizes_and_slices() -> None:
    lay = imu_state_layout(n_visual_maps=2)
    assert lay.names() == ["p", "v", "R", "ba", "bg", "scale", "vmap0", "vmap1"]
    assert lay.size == 3 * 5 + 1 + 6 * 2
    assert lay.slice("R") == slice(6, 9)
    assert lay.slice("scale") == slice(15, 16)
    assert lay.slice("vmap1") == slice(22, 28)
    assert list(lay.indices(["scale", "R"])) == [15, 6, 7, 8]
    ext = lay.extended([Block("wheel_radius", "vector", 1)])
    assert ext.slice("wheel_radius") == slice(28, 29)


def test_duplicate_and_unknown_blocks() -> None:
    with pytest.raises(ValueError, match="appears twice"):
        StateLayout([Block("p"), Block("p")])
    with pytest.raises(KeyError, match="no state block 'q'"):
        imu_state_layout().slice("q")


def test_boxplus_residual_roundtrip() -> None:
    rng = np.random.default_rng(1)
    lay = imu_state_layout()
    x = State(lay)
    x["R"] = exp_so3(rng.normal(size=3))
    x["vmap0"] = (rng.normal(size=3), exp_so3(rng.normal(size=3)))
    x["scale"] = [0.37]
    for _ in range(20):
        dx = rng.normal(scale=0.3, size=lay.size)
        y = x.boxplus(dx)
        np.testing.assert_allclose(y.residual(x), dx, atol=1e-9)
    # the original is untouched
    assert x["scale"][0] == 0.37


def test_rotation_is_perturbed_on_the_right() -> None:
    lay = StateLayout([Block("R", "so3")])
    R0 = exp_so3([0.3, -0.2, 1.0])
    x = State(lay, {"R": R0})
    d = np.array([0.01, 0.02, -0.03])
    np.testing.assert_allclose(x.boxplus(d)["R"], R0 @ exp_so3(d), atol=1e-12)


def test_fast_log_matches_exp_everywhere() -> None:
    rng = np.random.default_rng(2)
    for theta in [0.0, 1e-9, 1e-4, 0.5, 2.0, np.pi - 1e-3, np.pi - 1e-6]:
        axis = rng.normal(size=3)
        w = theta * axis / np.linalg.norm(axis)
        np.testing.assert_allclose(log_so3_fast(exp_so3(w)), w, atol=1e-6)


def test_values_are_checked() -> None:
    x = State(imu_state_layout())
    with pytest.raises(ValueError, match="block 'p': expected 3 values, got 2"):
        x["p"] = [1.0, 2.0]
    with pytest.raises(ValueError, match="block 'R': expected a 3x3 rotation matrix"):
        x["R"] = np.diag([1.0, 1.0, 2.0])
    with pytest.raises(ValueError, match="tangent step has shape"):
        x.boxplus(np.zeros(3))
