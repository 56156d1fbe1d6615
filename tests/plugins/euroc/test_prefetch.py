"""The euroc reader's frame prefetch (``prefetch_frames``): the same records in the same order as
decoding in place, bad images handled the same way, a bounded queue, and no thread left behind."""

from __future__ import annotations

import shutil
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from fusionkit.core.types import CameraFrame
from fusionkit.errors import InputError
from fusionkit.plugins.euroc.config import EurocConfig
from fusionkit.plugins.euroc.reader import EurocReader


def _prefetch_threads() -> list[threading.Thread]:
    return [t for t in threading.enumerate() if t.name.startswith("euroc_prefetch")]


@pytest.fixture
def cam_copy(shared_data, tmp_path: Path) -> Path:  # type: ignore[no-untyped-def]
    """The real V1_01 micro folder's cam0 (20 frames, its sensor.yaml), copied so that files can break."""
    src = shared_data("euroc_v101_micro") / "mav0" / "cam0"
    dst = tmp_path / "rec" / "mav0" / "cam0"
    shutil.copytree(src, dst)
    return dst.parent.parent


def test_default_is_four_frames_ahead() -> None:
    assert EurocConfig().prefetch_frames == 4


@pytest.mark.parametrize("ahead", [1, 3, 64])
def test_same_records_in_the_same_order(cam_copy: Path, ahead: int) -> None:
    plain = list(EurocReader(str(cam_copy), EurocConfig(prefetch_frames=0)).iter_stream("cam0"))
    r = EurocReader(str(cam_copy), EurocConfig(prefetch_frames=ahead))
    fetched = list(r.iter_stream("cam0"))
    assert len(plain) == len(fetched) == 20
    for a, b in zip(plain, fetched, strict=True):
        assert isinstance(b, CameraFrame)
        assert (a.t_ns, a.camera_id, a.frame_id) == (b.t_ns, b.camera_id, b.frame_id)
        assert a.image.dtype == b.image.dtype and np.array_equal(a.image, b.image)
    assert _prefetch_threads() == []  # exhausted: the worker is gone


def test_bad_images_are_skipped_or_an_error_as_without_prefetch(cam_copy: Path) -> None:
    imgs = sorted((cam_copy / "mav0" / "cam0" / "data").iterdir())
    imgs[4].unlink()
    imgs[7].write_bytes(b"not a png")
    for ahead in (0, 4):
        r = EurocReader(str(cam_copy), EurocConfig(prefetch_frames=ahead))
        ts = [f.t_ns for f in r.iter_stream("cam0")]
        assert ts == [int(p.stem) for k, p in enumerate(imgs) if k not in (4, 7)]
        assert r.skipped["cam0"] == {"missing_image": 2}
        with pytest.raises(InputError, match=rf"cam0/data\.csv:6: image {imgs[4].name} is missing$"):
            list(EurocReader(str(cam_copy), EurocConfig(prefetch_frames=ahead, on_bad_record="error"))
                 .iter_stream("cam0"))
    assert _prefetch_threads() == []


def test_queue_is_bounded_and_threads_stop_on_close(cam_copy: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    decoded: list[str] = []
    real = cv2.imread

    def counted(path: str, flag: int = cv2.IMREAD_COLOR) -> object:
        decoded.append(path)
        return real(path, flag)

    monkeypatch.setattr(cv2, "imread", counted)
    r = EurocReader(str(cam_copy), EurocConfig(prefetch_frames=3))
    it = r.iter_stream("cam0")
    next(it)
    time.sleep(0.3)
    assert 1 <= len(decoded) <= 4  # the frame taken and at most 3 ahead
    assert len(_prefetch_threads()) == 1
    it.close()  # the consumer stops early (guard.filter closes the stream's generator)
    r.close()
    assert _prefetch_threads() == []
    # a stream left open is stopped by the reader's close
    r = EurocReader(str(cam_copy), EurocConfig(prefetch_frames=2))
    it2 = r.iter_stream("cam0")
    next(it2)
    r.close()
    assert _prefetch_threads() == []
    assert len(decoded) <= 20 + 3


def test_decoder_exception_surfaces_at_its_frame(cam_copy: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    real = cv2.imread
    names = sorted(p.name for p in (cam_copy / "mav0" / "cam0" / "data").iterdir())

    def broken(path: str, flag: int = cv2.IMREAD_COLOR) -> object:
        if path.endswith(names[5]):
            raise MemoryError("decoder failed")
        return real(path, flag)

    monkeypatch.setattr(cv2, "imread", broken)
    got = []
    with pytest.raises(MemoryError, match="decoder failed"):
        for f in EurocReader(str(cam_copy), EurocConfig(prefetch_frames=4)).iter_stream("cam0"):
            got.append(f.t_ns)
    assert len(got) == 5
    assert _prefetch_threads() == []
