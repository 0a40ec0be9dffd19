"""``generate --lidar-form bev|points|both``: point clouds in shards, decoded by readers without
corruptkit through data_shape / data_dtype, replayed by verify; generic schemes and clean records on
point clouds keep the BEV honest."""

from __future__ import annotations

import glob
import json

import numpy as np
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner

from corruptkit.cli.main import main
from corruptkit.curriculum import clean_corruption
from corruptkit.datasets.bev import encode_bev
from corruptkit.protocol import elliptical_occlusion, replay, uniform_mask
from corruptkit.shards.plan import GenerateConfig

from _frames import point_cloud


def _gen(tmp_path, name, *extra):
    out = tmp_path / name
    res = CliRunner().invoke(main, ["generate", "--source", "synthetic", "--n", "3", "--seed", "2", "--out", str(out),
                                    "--no-progress", "--frames-per-route", "3", *extra], catch_exceptions=False)
    assert res.exit_code == 0, res.output
    res = CliRunner().invoke(main, ["verify", str(out), "--no-progress"], catch_exceptions=False)
    assert res.exit_code == 0 and "OK" in res.output, res.output
    return [r for f in sorted(glob.glob(str(out / "*.parquet"))) for r in pq.read_table(f).to_pylist()]


def test_points_form_stores_the_cloud_in_data(tmp_path):
    rows = _gen(tmp_path, "pts", "--split", "train", "--phase", "3", "--modality", "lidar", "--lidar-form", "points")
    assert len(rows) == 3
    for r in rows:  # plain pyarrow + numpy, no corruptkit
        data = np.frombuffer(r["data"], r["data_dtype"]).reshape(r["data_shape"])
        mask = np.frombuffer(r["mask"], r["mask_dtype"]).reshape(r["mask_shape"])
        assert data.dtype == np.float32 and data.ndim == 2 and data.shape[1] == 4
        assert mask.shape == (256, 256) and abs(100 * mask.mean(dtype=np.float64) - r["K"]) <= 1e-9
        assert json.loads(r["params"])["mode"].startswith("lidar/")


def test_both_form_and_eval_split(tmp_path):
    rows = _gen(tmp_path, "both", "--split", "eval", "--lidar-form", "both")
    lidar = [r for r in rows if r["modality"] == "lidar"]
    assert lidar and all(r["data_shape"] == [2, 256, 256] and r["points_shape"][1] == 4 for r in lidar)
    cam = [r for r in rows if r["modality"] == "camera"]
    assert all(r["points_shape"] == [0, 4] for r in cam)


def test_torch_shard_dataset_decodes_points(tmp_path):
    pytest.importorskip("torch")
    from corruptkit.torch import ShardDataset

    _gen(tmp_path, "tds", "--split", "train", "--phase", "3", "--modality", "lidar", "--lidar-form", "points")
    items = list(ShardDataset(str(tmp_path / "tds")))
    assert len(items) == 3
    for item in items:
        assert item["data"].ndim == 2 and item["data"].shape[1] == 4 and tuple(item["mask"].shape) == (256, 256)


def test_lidar_form_config():
    with pytest.raises(ValueError, match="lidar_form"):
        GenerateConfig(source="synthetic", split="eval", n=1, seed=0, lidar_form="cloud")
    assert "lidar_form" not in GenerateConfig(source="synthetic", split="eval", n=1, seed=0).to_dict()
    assert GenerateConfig(source="synthetic", split="eval", n=1, seed=0, lidar_form="both").to_dict()["lidar_form"] == "both"


@pytest.mark.parametrize("scheme", [uniform_mask, elliptical_occlusion])
def test_generic_schemes_on_points_drop_the_masked_cells_only(scheme):
    pts = point_cloud(4, 8000)
    bev0 = encode_bev(pts, ground_z=-1.7)[0]
    r = scheme(pts, "lidar", 30.0, seed=3)
    assert r.mask.shape == (256, 256) and abs(r.K - 30.0) <= 0.25
    bev1 = encode_bev(r.data, ground_z=-1.7)[0]
    untouched = r.mask == 0
    assert np.array_equal(bev1[:, untouched], bev0[:, untouched])
    assert not bev1[:, r.mask > 0].any()
    assert np.array_equal(replay(pts, r.params).data, r.data)


def test_clean_record_of_points():
    pts = point_cloud(1, 500)
    c = clean_corruption(pts, "lidar")
    assert c.mask.shape == (256, 256) and c.K == 0.0 and np.array_equal(c.data, pts)


def _recorded_grounds(rows) -> list[float]:
    """The ``ground_z`` of every LiDAR row whose mode records one in its params."""
    return [p["ground_z"] for r in rows if r["modality"] == "lidar" and "ground_z" in (p := json.loads(r["params"]))]


@pytest.mark.parametrize("split", ["train", "eval"])
def test_point_rows_use_the_sources_ground_instead_of_fitting_it(split):
    # a cloud whose points put the fitted ground near -1.73; its source says -1.5
    from corruptkit.datasets.frame import Frame
    from corruptkit.shards.plan import RowMaker

    frames = [Frame(source="test", frame_id=str(i), points=point_cloud(i, 4000), ground_z=-1.5) for i in range(3)]
    phase = {"phase": 3} if split == "train" else {}
    modes = ("lidar/feature_noise", "lidar/frustum_occlusion", "lidar/local_speckle", "lidar/range_dropout")
    grounds = []
    for seed in range(6):  # phase 3 mixes every mode uniformly: enough rows reach the modes that record a ground
        cfg = GenerateConfig(source="synthetic", split=split, n=3, seed=seed, modalities=("lidar",), lidar_form="points",
                             frames_per_route=1, **phase)
        maker = RowMaker(cfg, source=frames)
        rows = [maker.row(r) for r in range(cfg.rows)]
        assert all(r["mode"] != m or "ground_z" in json.loads(r["params"]) for r in rows for m in modes)
        grounds += _recorded_grounds(rows)
    assert len(grounds) >= 3 and set(grounds) == {-1.5}


def test_augmentor_passes_a_known_ground_to_point_modes_only():
    from corruptkit.curriculum import Augmentor

    pts = point_cloud(3, 4000)
    bev = encode_bev(pts, ground_z=-1.73)[0]
    aug = Augmentor("lidar", phase=3, seed=1, modes=("lidar/feature_noise",))
    assert aug(pts, index=0, ground_z=-1.5).params["ground_z"] == -1.5
    assert aug(pts, index=0).params["ground_z"] != -1.5  # fitted on the cloud (about -1.73)
    assert aug(bev, index=0, ground_z=-1.5).params["ground_z"] is None  # a BEV has no ground to use
