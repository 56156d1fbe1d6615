"""A recording that is computed, not read.

* ``synthetic:walk`` (``?seconds=10&seed=3``: query keys override the reader's params): IMU and truth
  of :func:`fusionkit.sim.helmet_walk`.  Streams: ``imu`` (ImuSample), ``truth`` (PoseEstimate, truth).
* ``synthetic:room`` and ``synthetic:trail`` (``?pattern=square_cw&mode=cart&imu.rate_hz=400``: query
  keys are :class:`fusionkit.sim.SimConfig` settings, values read as YAML): the full simulated helmet
  rig of :func:`fusionkit.sim.simulate`, streamed on the fly (camera frames are ray cast as they are
  reached).  Streams: ``imu``, ``cam0``, ``truth`` (truth), ``ins``, ``mocap`` (truth, room),
  ``scan`` and ``gps`` (trail); times start at 0.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from typing import Any, ClassVar
from urllib.parse import parse_qsl

import numpy as np

from fusionkit.core.node import StreamInfo
from fusionkit.core.types import ImuSample, PoseEstimate, Record
from fusionkit.errors import InputError
from fusionkit.plugins.synthetic.config import SyntheticConfig
from fusionkit.plugins.synthetic.simsource import SimSource
from fusionkit.sim.motion import Motion, helmet_walk

SCENARIOS = ("walk", "room", "trail")


class SyntheticReader:
    """Reader protocol implementation for ``synthetic:<scenario>`` sources."""

    reader_name: ClassVar[str] = "synthetic"
    Config: ClassVar[type[SyntheticConfig]] = SyntheticConfig
    priority: ClassVar[int] = 0

    @classmethod
    def probe(cls, source: str) -> bool:
        return source.startswith("synthetic:")

    def __init__(self, source: str, config: SyntheticConfig) -> None:
        scenario, _, query = source.removeprefix("synthetic:").partition("?")
        if scenario not in SCENARIOS:
            raise InputError(f"{source}: unknown synthetic scenario {scenario!r}; expected one of {SCENARIOS}")
        overrides: dict[str, Any] = dict(parse_qsl(query))
        self.sim: SimSource | None = None
        if scenario != "walk":
            self.config = config
            self.sim = SimSource(source, scenario, config, overrides)
            return
        try:
            self.config = SyntheticConfig.model_validate({**config.model_dump(), **overrides})
        except Exception as exc:
            raise InputError(f"{source}: bad query parameter: {str(exc).splitlines()[-1].strip()}") from None
        c = self.config
        self.motion: Motion = helmet_walk(c.seconds, still_s=c.still_s, seed=c.seed)
        self._n_imu = int(np.floor(c.seconds * c.imu_rate_hz)) + 1
        self._n_truth = int(np.floor(c.seconds * c.truth_rate_hz)) + 1

    def streams(self) -> Mapping[str, StreamInfo]:
        if self.sim is not None:
            return self.sim.streams()
        return {
            "imu": StreamInfo("imu", "imu", self._n_imu, "imu", description="helmet IMU"),
            "truth": StreamInfo("truth", "pose", self._n_truth, "base_link", is_truth=True,
                                description="exact body pose in the world"),
        }

    def span_ns(self) -> tuple[int, int]:
        if self.sim is not None:
            return self.sim.span_ns()
        return 0, round(self.config.seconds * 1e9)

    def frames(self) -> list[tuple[str, str, Any]]:
        if self.sim is not None:
            return self.sim.frames()
        return [("base_link", "imu", np.eye(4))]

    def iter_stream(self, name: str) -> Iterator[Record]:
        if self.sim is not None:
            return self.sim.iter_stream(name)
        if name == "imu":
            return self._imu()
        if name == "truth":
            return self._truth()
        raise InputError(f"synthetic: no stream {name!r} (streams: imu, truth)")

    def _imu(self) -> Iterator[Record]:
        c = self.config
        rng = np.random.default_rng(c.seed + 1)
        dt = 1.0 / c.imu_rate_hz
        t_ns = np.round(np.arange(self._n_imu) * dt * 1e9).astype(np.int64)
        chunk = 2000
        for k in range(0, self._n_imu, chunk):
            ts = t_ns[k:k + chunk]
            t = ts / 1e9
            gyro = self.motion.gyro(t) + np.asarray(c.gyro_bias_rad_s)
            acc = self.motion.specific_force(t) + np.asarray(c.accel_bias_m_s2)
            gyro = gyro + rng.normal(0.0, c.gyro_noise_density / np.sqrt(dt), gyro.shape)
            acc = acc + rng.normal(0.0, c.accel_noise_density / np.sqrt(dt), acc.shape)
            for j in range(len(ts)):
                yield ImuSample(int(ts[j]), gyro[j], acc[j], "imu")

    def _truth(self) -> Iterator[Record]:
        c = self.config
        t_ns = np.round(np.arange(self._n_truth) / c.truth_rate_hz * 1e9).astype(np.int64)
        t = t_ns / 1e9
        p = self.motion.position(t)
        q = self.motion.rotation(t).as_quat()
        for j in range(len(t_ns)):
            yield PoseEstimate(int(t_ns[j]), p[j], q[j], "world", "base_link")

    def close(self) -> None:
        pass
