"""Readers refuse hostile files in one DataError line: images over the pixel cap (checked from the
header, before decoding), NaN or singular KITTI calibrations, unreadable and non-regular files
(a FIFO would block, a device never ends); frame indices must be ints."""

from __future__ import annotations

import os
import struct
import threading
import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest

import corruptkit.datasets as ckd
from corruptkit.datasets import DataError, load_frame, open_source
from corruptkit.datasets._io import read_image, read_bin
from corruptkit.datasets.kitti import KittiSource, read_calib, read_labels

CALIB = """P0: 7.0e+02 0 6.0e+02 0 0 7.0e+02 1.7e+02 0 0 0 1 0
P1: 7.0e+02 0 6.0e+02 -3.8e+02 0 7.0e+02 1.7e+02 0 0 0 1 0
P2: 7.0e+02 0 6.0e+02 4.5e+01 0 7.0e+02 1.7e+02 2.1e-01 0 0 1 2.7e-03
P3: 7.0e+02 0 6.0e+02 -3.3e+02 0 7.0e+02 1.7e+02 2.3e+00 0 0 1 3.6e-03
R0_rect: 0.99 0.01 -0.01 -0.01 0.99 -0.003 0.01 0.003 0.99
Tr_velo_to_cam: 0.007 -0.99 -0.009 -0.003 0.01 0.009 -0.99 -0.07 0.99 0.007 0.01 -0.27
"""


def _png(path: Path, h: int, w: int) -> Path:
    cv2.imwrite(str(path), np.zeros((h, w, 3), np.uint8))
    return path


def _png_header_only(path: Path, h: int, w: int) -> Path:
    """A PNG whose IHDR claims (h, w) with one tiny compressed row: a decompression bomb's header."""
    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    ihdr = struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"\x00" * 64)) + chunk(b"IEND", b""))
    return path


def test_the_pixel_cap_is_documented_and_checked_before_decoding(tmp_path, monkeypatch):
    assert ckd.MAX_PIXELS >= 50_000_000  # an 8K frame (33 Mpx) passes
    small = _png(tmp_path / "small.png", 120, 200)
    assert read_image(small).shape == (120, 200, 3)
    monkeypatch.setattr(ckd, "MAX_PIXELS", 120 * 200 - 1)
    with pytest.raises(DataError, match=r"120 x 200 = 24,000 pixels.*MAX_PIXELS") as err:
        read_image(small)
    assert str(err.value).startswith(str(small)) and "\n" not in str(err.value)
    jpg = tmp_path / "small.jpg"
    cv2.imwrite(str(jpg), np.zeros((120, 200, 3), np.uint8))
    with pytest.raises(DataError, match="pixels"):
        read_image(jpg)


def test_a_bomb_header_is_refused_without_decoding(tmp_path, monkeypatch):
    bomb = _png_header_only(tmp_path / "bomb.png", 60_000, 60_000)  # 3.6 Gpx, 10.8 GB decoded
    calls = []
    monkeypatch.setattr(cv2, "imdecode", lambda *a, **k: calls.append(a) or None)
    with pytest.raises(DataError, match="60,000 x 60,000"):
        read_image(bomb)
    assert not calls, "the header is checked before anything is decoded"


def test_the_cap_can_be_set_from_the_environment(tmp_path):
    import subprocess
    import sys

    code = "import corruptkit.datasets as d; print(d.MAX_PIXELS)"
    out = subprocess.run([sys.executable, "-c", code], env={**os.environ, "CORRUPTKIT_MAX_PIXELS": "1234"},
                         capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "1234"
    bad = subprocess.run([sys.executable, "-c", code], env={**os.environ, "CORRUPTKIT_MAX_PIXELS": "lots"},
                         capture_output=True, text=True)
    assert bad.returncode != 0 and "CORRUPTKIT_MAX_PIXELS" in bad.stderr


def test_an_image_of_another_format_is_refused(tmp_path):
    bmp = tmp_path / "frame.png"
    ok, buf = cv2.imencode(".bmp", np.zeros((8, 8, 3), np.uint8))
    bmp.write_bytes(buf.tobytes())
    with pytest.raises(DataError, match="not a valid PNG/JPEG"):
        read_image(bmp)


@pytest.mark.parametrize(
    "edit, needle",
    [
        (lambda t: t.replace("P2: 7.0e+02", "P2: nan"), "P2 has NaN/Inf"),
        (lambda t: t.replace("R0_rect: 0.99", "R0_rect: inf"), "R0_rect has NaN/Inf"),
        (lambda t: t.replace("R0_rect: 0.99 0.01 -0.01 -0.01 0.99 -0.003 0.01 0.003 0.99", "R0_rect: 1 0 0 1 0 0 0 0 1"), "singular"),
        (lambda t: t.replace("Tr_velo_to_cam: 0.007 -0.99 -0.009 -0.003 0.01 0.009 -0.99",
                             "Tr_velo_to_cam: 0 0 0 -0.003 0 0 0"), "singular"),
    ],
)
def test_kitti_calib_nan_or_singular_is_a_data_error(tmp_path, edit, needle):
    p = tmp_path / "calib.txt"
    p.write_text(edit(CALIB))
    with pytest.raises(DataError, match=needle) as err:
        read_calib(p)
    assert str(err.value).startswith(f"{p}: ")


def test_a_good_calib_still_reads(tmp_path):
    p = tmp_path / "calib.txt"
    p.write_text(CALIB)
    assert read_calib(p)["P2"].shape == (3, 4)


def _fifo(path: Path) -> Path:
    os.mkfifo(path)
    return path


@pytest.mark.parametrize("reader", [read_calib, read_labels, read_image, lambda p: read_bin(p, 4)])
def test_a_fifo_is_refused_without_blocking(tmp_path, reader):
    fifo = _fifo(tmp_path / "pipe")
    result: list[BaseException | None] = []

    def run():
        try:
            reader(fifo)
            result.append(None)
        except BaseException as exc:  # noqa: BLE001
            result.append(exc)

    t = threading.Thread(target=run, daemon=True)
    t.start()
    t.join(5)
    if t.is_alive():  # unblock the reader so the test process can end
        with open(fifo, "wb"):
            pass
        t.join(5)
        pytest.fail("the reader blocked on a FIFO")
    assert isinstance(result[0], DataError) and "not a regular file" in str(result[0])


@pytest.mark.parametrize("reader", [read_calib, read_labels, read_image, lambda p: read_bin(p, 4)])
def test_a_device_is_refused(reader):
    with pytest.raises(DataError, match="not a regular file"):
        reader(Path("/dev/zero"))


@pytest.mark.skipif(not Path("/proc/self/mem").exists(), reason="needs /proc/self/mem (a regular file that cannot be read)")
@pytest.mark.parametrize("reader", [read_calib, read_labels, read_image, lambda p: read_bin(p, 4)])
def test_an_unreadable_file_is_a_data_error(reader):
    with pytest.raises(DataError, match="unreadable|cannot be read|empty"):
        reader(Path("/proc/self/mem"))


def test_kitti_source_with_a_fifo_calib_fails_fast(tmp_path):
    d = tmp_path / "000001"
    d.mkdir()
    np.zeros((10, 4), np.float32).tofile(d / "velodyne.bin")
    _fifo(d / "calib.txt")
    src = KittiSource(d)
    with pytest.raises(DataError, match="not a regular file"):
        src[0]


@pytest.mark.parametrize("index", [1.0, 0.5, "0", True, None, [0]])
def test_frame_indices_must_be_ints(tmp_path, index):
    d = tmp_path / "000001"
    d.mkdir()
    np.zeros((10, 4), np.float32).tofile(d / "velodyne.bin")
    src = open_source(f"kitti:{d}")
    assert src[0].points.shape == (10, 4) and src[np.int64(0)].points.shape == (10, 4)
    with pytest.raises(TypeError, match="index must be an int"):
        src[index]
    with pytest.raises(TypeError, match="index must be an int"):
        load_frame(f"kitti:{d}", index)
