"""Tests of the contributed wheel-odometry plugin, using only fusionkit's public testing API."""

from __future__ import annotations

import math

import numpy as np
import pytest
from fusionkit_wheelodom.node import WheelOdometry, WheelOdometryConfig

from fusionkit.core.node import NodeContext
from fusionkit.core.types import PoseEstimate, TwistEstimate
from fusionkit.testing import check_node_contract


def _drive(twists: list[TwistEstimate], **params: float) -> list[PoseEstimate]:
    out: list[PoseEstimate] = []
    ctx = NodeContext("wheel", lambda port, rec: out.append(rec))  # type: ignore[arg-type]
    node = WheelOdometry("wheel", WheelOdometryConfig(**params), ctx)
    for tw in twists:
        node.process("twist", tw)
    node.close()
    return out


def _twists(v: float, w: float, seconds: float, rate_hz: float = 50.0) -> list[TwistEstimate]:
    n = int(seconds * rate_hz) + 1
    return [TwistEstimate(round(k * 1e9 / rate_hz), np.array([v, 0.0, 0.0]), np.array([0.0, 0.0, w]))
            for k in range(n)]


def test_contract() -> None:
    check_node_contract(WheelOdometry)


def test_straight_line() -> None:
    poses = _drive(_twists(0.5, 0.0, 4.0))
    np.testing.assert_allclose(poses[-1].p_m, [2.0, 0.0, 0.0], atol=1e-9)


def test_full_circle_closes() -> None:
    # one lap of a circle of radius v/w returns to the start (midpoint integration is exact here)
    w = 2 * math.pi / 10.0
    poses = _drive(_twists(1.0, w, 10.0))
    np.testing.assert_allclose(poses[-1].p_m[:2], [0.0, 0.0], atol=1e-6)
    mid = poses[len(poses) // 2]
    assert mid.p_m[1] == pytest.approx(2 * 1.0 / w, rel=1e-4)


def test_covariance_grows_and_gaps_are_counted() -> None:
    tw = _twists(1.0, 0.0, 2.0)
    late = TwistEstimate(tw[-1].t_ns + 2_000_000_000, np.array([1.0, 0, 0]), np.zeros(3))
    out: list[PoseEstimate] = []
    ctx = NodeContext("wheel", lambda port, rec: out.append(rec))  # type: ignore[arg-type]
    node = WheelOdometry("wheel", WheelOdometryConfig(), ctx)
    for r in [*tw, late]:
        node.process("twist", r)
    assert out[-1].covariance is not None and out[1].covariance is not None
    assert out[-1].covariance[0, 0] > out[1].covariance[0, 0]
    assert ctx.counters["gaps"] == 1


def test_listed_as_third_party(fk_registry) -> None:  # type: ignore[no-untyped-def]
    info = fk_registry.nodes["wheel_odometry"]
    assert not info.builtin
    assert info.distribution == "fusionkit-wheelodom"
