"""``generate --size HxW`` and the readers' ``image_size``: reduced decoding, resizing, rescaled
KITTI projections, and configs without a size keeping their old form."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pyarrow.parquet as pq
import pytest
from _frames import REAL
from click.testing import CliRunner

from corruptkit.cli.main import main
from corruptkit.datasets import open_source
from corruptkit.datasets._io import image_dims, read_image, reduced_flag
from corruptkit.shards import GenerateConfig

KITTI = REAL / "kitti" / "000000"


def test_reduced_flag_picks_the_smallest_power_of_two_still_covering_the_target():
    assert reduced_flag((900, 1600), (160, 704)) == cv2.IMREAD_REDUCED_COLOR_2  # 450 x 800 covers it
    assert reduced_flag((900, 1600), (200, 400)) == cv2.IMREAD_REDUCED_COLOR_4  # 225 x 400
    assert reduced_flag((900, 1600), (112, 200)) == cv2.IMREAD_REDUCED_COLOR_8  # 112 x 200
    assert reduced_flag((370, 1224), (160, 704)) == cv2.IMREAD_COLOR  # 612 < 704: decode it whole
    assert reduced_flag((370, 1224), (370, 1224)) == cv2.IMREAD_COLOR


@pytest.mark.parametrize("ext,params", [(".png", []), (".jpg", []), (".jpg", [cv2.IMWRITE_JPEG_PROGRESSIVE, 1])])
def test_image_dims_reads_the_header(ext, params):
    ok, buf = cv2.imencode(ext, np.zeros((37, 53, 3), np.uint8), params)
    assert ok and image_dims(buf) == (37, 53)
    assert image_dims(b"not an image at all") is None


def test_read_image_resizes_to_the_target(tmp_path):
    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, (90, 160, 3), dtype=np.uint8)
    path = tmp_path / "x.png"
    cv2.imwrite(str(path), img)
    assert read_image(path, (40, 70)).shape == (40, 70, 3)
    assert read_image(path, (120, 200)).shape == (120, 200, 3)  # upscaling works too
    assert np.array_equal(read_image(path, (90, 160)), img[..., ::-1])  # the native size is left alone
    with pytest.raises(ValueError, match="image_size"):
        open_source(f"generic:{path}", image_size=(0, 5))


@pytest.mark.skipif(not KITTI.exists(), reason="real KITTI frame not present")
def test_kitti_projection_follows_the_resized_image():
    native, small = open_source(f"kitti:{KITTI}")[0], open_source(f"kitti:{KITTI}", image_size=(160, 704))[0]
    assert small.image.shape == (160, 704, 3) and small.calib["native_image_size"] == native.image.shape[:2]
    p = np.array([12.0, 1.5, -0.5, 1.0])  # a velodyne point ahead of the car
    cam = native.calib["Tr_velo_to_cam"] @ p
    cam = native.calib["R0_rect"] @ cam
    hom = np.append(cam, 1.0)
    (u, v, w), (u2, v2, w2) = native.calib["P2"] @ hom, small.calib["P2"] @ hom
    sy, sx = 160 / native.image.shape[0], 704 / native.image.shape[1]
    assert u2 / w2 == pytest.approx((u / w + 0.5) * sx - 0.5) and v2 / w2 == pytest.approx((v / w + 0.5) * sy - 0.5)


def test_config_without_size_keeps_its_old_dict():
    cfg = GenerateConfig(source="synthetic", split="train", n=2, seed=1, phase=1)
    assert "size" not in cfg.to_dict()
    sized = GenerateConfig(source="synthetic", split="train", n=2, seed=1, phase=1, size=(96, 320))
    assert sized.to_dict()["size"] == [96, 320]
    assert GenerateConfig.from_dict(json.loads(json.dumps(sized.to_dict()))) == sized


@pytest.mark.skipif(not KITTI.exists(), reason="real KITTI frame not present")
def test_generate_size_writes_camera_rows_of_that_size(tmp_path):
    res = CliRunner().invoke(main, ["generate", "--source", f"kitti:{KITTI}", "--split", "train", "--n", "2", "--phase", "3",
                                    "--seed", "1", "--size", "160x704", "--out", str(tmp_path / "o"), "--no-progress"])
    assert res.exit_code == 0, res.output
    t = pq.read_table(next((tmp_path / "o").glob("*.parquet"))).to_pylist()
    cams = [r for r in t if r["modality"] == "camera"]
    assert cams and all(r["data_shape"] == [160, 704, 3] and r["mask_shape"] == [160, 704] for r in cams)
    assert json.loads((tmp_path / "o" / "_manifest.json").read_text())["config"]["size"] == [160, 704]
    bad = CliRunner().invoke(main, ["generate", "--source", "synthetic", "--split", "train", "--n", "2", "--phase", "3",
                                    "--seed", "1", "--size", "160by704", "--out", str(tmp_path / "b")])
    assert bad.exit_code == 2 and "HxW" in bad.output
