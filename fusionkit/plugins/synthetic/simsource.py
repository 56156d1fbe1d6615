"""The streams of a :func:`fusionkit.sim.simulate` recording, for ``synthetic:room`` / ``synthetic:trail``."""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from typing import Any

import yaml

from fusionkit.core.node import StreamInfo
from fusionkit.core.types import Record
from fusionkit.errors import ConfigError, InputError
from fusionkit.plugins.synthetic.config import SyntheticConfig

#: reader stream name -> (Recording stream, is truth, description)
_STREAMS: dict[str, tuple[str, bool, str]] = {
    "imu": ("imu", False, "helmet IMU (noise, bias walk, turn-on bias, scale error, saturation)"),
    "cam0": ("cam0", False, "ray-cast helmet camera, rendered on the fly"),
    "truth": ("truth", True, "exact body (IMU) pose in the z-up world"),
    "ins": ("ins", False, "INS attitude output (53 Hz) with rates and specific force"),
    "mocap": ("mocap", True, "motion-capture marker body in the y-up mocap world, with jitter"),
    "scan": ("scan", False, "2D LIDAR (Hokuyo UTM-30LX like), ray cast in the scene"),
    "gps": ("gps", False, "GPS antenna fixes with metre-level error and outages"),
}


def _value(raw: str) -> Any:
    try:
        return yaml.safe_load(raw) if raw.strip() else None
    except yaml.YAMLError:
        return raw


class SimSource:
    """Simulates once when opened; records are produced as each stream is iterated."""

    def __init__(self, source: str, scenario: str, config: SyntheticConfig, query: Mapping[str, str]) -> None:
        from fusionkit.sim import simulate

        settings: dict[str, Any] = {"seconds": config.seconds, "still_s": config.still_s, "seed": config.seed,
                                    "start_time_ns": 0, **config.sim}
        settings.update({k: _value(v) for k, v in query.items()})
        settings.setdefault("pattern", "trail" if scenario == "trail" else "circle_in")
        try:
            self.rec = simulate(scenario, **settings)
        except ConfigError as exc:
            raise InputError(f"{source}: {exc}") from None
        except TypeError as exc:  # a query key simulate() does not take as an argument
            raise InputError(f"{source}: bad query parameter ({exc})") from None
        self.source = source
        have = set(self.rec.streams())
        self._names = {name: spec for name, spec in _STREAMS.items() if spec[0] in have}

    def streams(self) -> Mapping[str, StreamInfo]:
        from fusionkit.sim.recording import STREAMS

        counts = {"imu": len(self.rec.imu.t_ns), "cam0": len(self.rec.camera_t_ns),
                  "truth": len(self.rec.truth_t_ns), "ins": len(self.rec.ins.t_ns) if self.rec.ins else 0,
                  "mocap": len(self.rec.mocap.t_ns) if self.rec.mocap else 0,
                  "scan": len(self.rec.laser.t_ns) if self.rec.laser else 0,
                  "gps": len(self.rec.gps.t_ns) if self.rec.gps else 0}
        out = {}
        for name, (rs, truth, desc) in self._names.items():
            type_name, frame = STREAMS[rs]
            out[name] = StreamInfo(name, type_name, counts[rs], frame, is_truth=truth, description=desc)
        return out

    def span_ns(self) -> tuple[int, int]:
        t0 = int(self.rec.config.start_time_ns)
        return t0, t0 + round(self.rec.config.seconds * 1e9)

    def frames(self) -> list[tuple[str, str, Any]]:
        """The helmet's extrinsics, and where the (y-up) mocap world sits in the world."""
        out: list[tuple[str, str, Any]] = [("base_link", child, T) for child, T in self.rec.extrinsics.items()]
        if self.rec.mocap is not None:
            out.append(("world", "mocap", self.rec.mocap.T_world_mocap))
        return out

    def iter_stream(self, name: str) -> Iterator[Record]:
        if name not in self._names:
            raise InputError(f"{self.source}: no stream {name!r} (streams: {', '.join(self._names)})")
        return self.rec.records(self._names[name][0])
