"""Torch data pipeline: rows split across ranks x workers exactly once, online corruption draws that
never repeat and do not depend on the worker count, the collate layout, pickling under spawn."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from torch.utils.data import DataLoader  # noqa: E402

import corruptkit as ck  # noqa: E402
from corruptkit.torch.data import MODE_NAMES, OnlineCorruption, ShardDataset, collate, mode_id  # noqa: E402

torch.set_num_threads(1)
# 3 workers on a 2-core machine is the point of the test, not a mistake
pytestmark = pytest.mark.filterwarnings("ignore:This DataLoader will create")


class FakeShards:
    """The reader interface of corruptkit.shards (row_groups, read_row_group) over generated rows."""

    def __init__(self, sizes: list[int]) -> None:
        self.row_groups = [(f"train-{i // 3:05d}-of-00004.parquet", i % 3, n) for i, n in enumerate(sizes)]
        self.reads = 0

    def read_row_group(self, i: int) -> list[dict]:
        self.reads += 1
        start = sum(n for _, _, n in self.row_groups[:i])
        rows = []
        for j in range(self.row_groups[i][2]):
            k = start + j
            rows.append(
                {
                    "sample_id": f"s{k:04d}",
                    "modality": "lidar",
                    "mode": "lidar/range_dropout" if k % 2 else "clean",
                    "K": float(k % 7),
                    "params": {"mode": "lidar/range_dropout"},
                    "data": np.full((2, 4, 4), k, np.float32),
                    "mask": np.full((4, 4), (k % 7) / 100, np.float32),
                }
            )
        return rows


SIZES = [5, 3, 8, 1, 4, 6, 2, 7, 3, 5, 4]  # 11 row groups, 48 rows


def all_ids() -> list[str]:
    return [f"s{k:04d}" for k in range(sum(SIZES))]


def read_ids(ds: ShardDataset, workers: int) -> list[str]:
    loader = DataLoader(ds, batch_size=4, num_workers=workers, collate_fn=collate)
    return [sid for batch in loader for sid in batch["sample_id"]]


def test_ranks_times_workers_see_every_row_exactly_once():
    seen = []
    for rank in range(2):
        ds = ShardDataset(FakeShards(SIZES), rank=rank, world_size=2)
        seen += read_ids(ds, workers=3)
    assert sorted(seen) == all_ids()  # nothing lost, nothing twice
    # and a single reader sees the same rows
    assert sorted(read_ids(ShardDataset(FakeShards(SIZES), rank=0, world_size=1), workers=0)) == all_ids()


def test_shuffle_per_epoch_keeps_exactly_once():
    orders = []
    for epoch in (0, 1):
        seen = []
        for rank in range(2):
            ds = ShardDataset(FakeShards(SIZES), rank=rank, world_size=2, shuffle=True, seed=3)
            ds.set_epoch(epoch)
            seen += read_ids(ds, workers=3)
        assert sorted(seen) == all_ids()
        orders.append(seen)
    assert orders[0] != orders[1]
    again = ShardDataset(FakeShards(SIZES), rank=0, world_size=2, shuffle=True, seed=3)
    again.set_epoch(1)
    first = ShardDataset(FakeShards(SIZES), rank=0, world_size=2, shuffle=True, seed=3)
    first.set_epoch(1)
    assert [r["sample_id"] for r in again] == [r["sample_id"] for r in first]


def test_shard_rows_are_tensors_and_collate():
    ds = ShardDataset(FakeShards(SIZES), rank=0, world_size=1)
    row = next(iter(ds))
    assert isinstance(row["data"], torch.Tensor) and row["data"].dtype == torch.float32
    assert row["sample_id"] == "s0000" and row["params"] == {"mode": "lidar/range_dropout"}
    batch = collate([row, next(r for r in ds if r["sample_id"] == "s0001")])
    assert batch["bev"].shape == (2, 2, 4, 4) and batch["mask"].shape == (2, 4, 4)
    assert batch["mode_id"].tolist() == [0, mode_id("lidar/range_dropout")]
    assert batch["fault"].tolist() == [False, True]
    assert batch["K"].dtype == torch.float32 and batch["K"].tolist() == [0.0, 1.0]
    assert ds.total_rows == sum(SIZES)


def test_shard_dataset_arguments():
    with pytest.raises(ValueError, match="rank"):
        ShardDataset(FakeShards(SIZES), rank=2, world_size=2)
    with pytest.raises(ValueError, match="both rank and world_size"):
        ShardDataset(FakeShards(SIZES), rank=0)
    with pytest.raises(TypeError, match="path"):
        ShardDataset(object())
    ds = ShardDataset("/nonexistent/shards", rank=0, world_size=1)
    assert pickle.loads(pickle.dumps(ds)).rank == 0  # a path-backed dataset pickles without a reader


# ----------------------------------------------------------------------------- online corruption
def camera_modes() -> tuple[str, ...]:
    return tuple(m for m in ck.modes() if m.startswith("camera/") and m != "camera/signal_drop")


def frames(n: int = 18) -> list[np.ndarray]:
    rng = np.random.default_rng(0)
    return [rng.integers(0, 256, (64, 96, 3), dtype=np.uint8) for _ in range(n)]


def online(seed: int = 7, phase: int = 1) -> OnlineCorruption:
    modes = camera_modes()
    if not modes:
        pytest.skip("no camera mode besides signal_drop is registered yet")
    return OnlineCorruption(frames(), ck.Augmentor("camera", phase=phase, seed=seed, modes=modes))


def load(ds, workers: int, **kw) -> list[dict]:
    return list(DataLoader(ds, batch_size=4, num_workers=workers, collate_fn=collate, **kw))


def test_no_two_workers_share_a_draw_and_worker_count_does_not_matter():
    ds = online()
    b0 = load(ds, 0)
    b3 = load(ds, 3)
    seeds = [s for b in b3 for s in b["seed"].tolist()]
    assert len(set(seeds)) == len(seeds) == len(ds)
    assert [i for b in b3 for i in b["index"].tolist()] == list(range(len(ds)))
    for a, b in zip(b0, b3, strict=True):
        assert torch.equal(a["image"], b["image"]) and torch.equal(a["mask"], b["mask"])
        assert torch.equal(a["seed"], b["seed"]) and a["mode"] == b["mode"]
    # phase 1 corrupts a fraction of the frames: both kinds appear, flagged consistently
    faults = torch.cat([b["fault"] for b in b0])
    ids = torch.cat([b["mode_id"] for b in b0])
    assert bool(faults.any()) and not bool(faults.all())
    assert torch.equal(faults, ids != 0)
    K = torch.cat([b["K"] for b in b0])
    masks = torch.cat([b["mask"] for b in b0])
    assert torch.allclose(K, 100 * masks.double().mean((1, 2)).float(), atol=1e-4)


def test_epochs_draw_afresh_and_reproducibly():
    ds = online()
    e0 = [s for b in load(ds, 0) for s in b["seed"].tolist()]
    ds.set_epoch(1)
    e1 = [s for b in load(ds, 2) for s in b["seed"].tolist()]
    assert not set(e0) & set(e1)
    ds2 = online()
    ds2.set_epoch(1)
    assert [s for b in load(ds2, 0) for s in b["seed"].tolist()] == e1
    # epoch 0 is the augmentor's own stream
    r = ds.augmentor(frames()[5], index=5)
    assert online()[5]["seed"] == r.seed


def test_online_corruption_under_spawn_and_factory():
    ds = online()
    ref = load(ds, 0)
    got = load(ds, 1, multiprocessing_context="spawn")
    for a, b in zip(ref, got, strict=True):
        assert torch.equal(a["image"], b["image"]) and torch.equal(a["seed"], b["seed"])
    aug = pickle.loads(pickle.dumps(ds.augmentor))
    assert aug.seed == ds.augmentor.seed and aug.phase == ds.augmentor.phase
    modes = camera_modes()
    factory = OnlineCorruption(frames(4), lambda e: ck.Augmentor("camera", epoch=e + 1, seed=1, modes=modes))
    factory.set_epoch(60)
    assert factory.augmentor.phase == 2 and factory[0]["clean"].shape == (64, 96, 3)


def test_collate_layout():
    ds = online()
    batch = collate([ds[i] for i in range(3)])
    assert batch["image"].shape == (3, 3, 64, 96) and batch["image"].dtype == torch.float32
    assert batch["image"].is_contiguous()  # plain NCHW, not a permuted HWC view
    ref = torch.stack([torch.from_numpy(ds[i]["data"].numpy()) for i in range(3)]).permute(0, 3, 1, 2).float() / 255
    assert torch.equal(batch["image"], ref)
    assert float(batch["image"].max()) <= 1.0 and float(batch["image"].min()) >= 0.0
    assert batch["mask"].shape == (3, 64, 96) and batch["mask"].dtype == torch.float32
    assert batch["mode_id"].dtype == torch.int64 and batch["fault"].dtype == torch.bool
    assert MODE_NAMES[0] == "clean" and MODE_NAMES[1:] == tuple(s.qualified for s in ck.catalog())
    with pytest.raises(ValueError, match="empty"):
        collate([])
    with pytest.raises(ValueError, match="mode"):
        mode_id("camera/fog")


def _curriculum(epoch: int) -> ck.Augmentor:
    # run epochs 0, 1, 2 stand for paper epochs 1, 51, 101: phases 1, 2, 3 (a phase change the
    # workers must follow, not only a new draw index)
    return ck.Augmentor("camera", epoch=1 + 50 * epoch, seed=7, modes=camera_modes())


def _epochs(ds, workers: int, persistent: bool, n_epochs: int = 3, **kw) -> list[list[dict]]:
    if persistent:
        loader = DataLoader(ds, batch_size=4, num_workers=workers, collate_fn=collate, persistent_workers=True, **kw)
    out = []
    for e in range(n_epochs):
        ds.set_epoch(e)
        if not persistent:
            loader = DataLoader(ds, batch_size=4, num_workers=workers, collate_fn=collate, **kw)
        out.append(list(loader))
    return out


def test_set_epoch_reaches_persistent_workers_of_online_corruption():
    if not camera_modes():
        pytest.skip("no camera mode besides signal_drop is registered yet")
    ref = _epochs(OnlineCorruption(frames(8), _curriculum), 2, persistent=False)
    got = _epochs(OnlineCorruption(frames(8), _curriculum), 2, persistent=True)
    for e, (a_epoch, b_epoch) in enumerate(zip(ref, got, strict=True)):
        for a, b in zip(a_epoch, b_epoch, strict=True):
            assert b["aug_index"].tolist() == [e * 8 + i for i in a["index"].tolist()]
            assert a["mode"] == b["mode"] and torch.equal(a["seed"], b["seed"])
            assert torch.equal(a["image"], b["image"]) and torch.equal(a["mask"], b["mask"])
            assert ("clean_image" in a) == ("clean_image" in b) == (e >= 1)  # phase 2 on: dual batches
    # the three epochs really differ (else the test could not tell a stale worker)
    assert len({tuple(s for b in ep for s in b["seed"].tolist()) for ep in got}) == 3


def test_set_epoch_reaches_persistent_workers_of_shard_dataset():
    def make() -> ShardDataset:
        return ShardDataset(FakeShards(SIZES), rank=0, world_size=1, shuffle=True, seed=3)

    ref = [[sid for b in ep for sid in b["sample_id"]] for ep in _epochs(make(), 2, persistent=False)]
    got = [[sid for b in ep for sid in b["sample_id"]] for ep in _epochs(make(), 2, persistent=True)]
    assert got == ref
    assert len({tuple(o) for o in got}) == 3 and all(sorted(o) == all_ids() for o in got)


def test_set_epoch_reaches_a_persistent_spawned_worker():
    # under spawn the dataset travels by torch's multiprocessing pickler: the epoch storage is
    # shared, not copied
    if not camera_modes():
        pytest.skip("no camera mode besides signal_drop is registered yet")
    ds = online()
    got = _epochs(ds, 1, persistent=True, n_epochs=2, multiprocessing_context="spawn")
    assert [b["aug_index"].tolist() for b in got[1]] == [[len(ds) + i for i in b["index"].tolist()] for b in got[1]]
    assert pickle.loads(pickle.dumps(ds)).epoch == 1  # a plain pickle copies the value


def test_collate_of_frames_of_different_sizes_is_one_error_naming_sizes_and_option():
    def row(h: int, w: int) -> dict:
        return {"modality": "camera", "mode": "clean", "K": 0.0, "data": np.zeros((h, w, 3), np.uint8), "mask": np.zeros((h, w), np.float32)}

    with pytest.raises(ValueError) as info:
        collate([row(160, 704), row(160, 704), row(375, 1242)])
    msg = str(info.value)
    assert "\n" not in msg and msg.startswith("camera frames in one batch must share one size")
    assert "160x704x3 (2 rows)" in msg and "375x1242x3 (1 row)" in msg and "generate --size HxW" in msg
    bev = [{"modality": "lidar", "mode": "clean", "K": 0.0, "data": np.zeros((2, n, n), np.float32), "mask": np.zeros((n, n), np.float32)} for n in (256, 128)]
    with pytest.raises(ValueError, match=r"BEV frames in one batch must share one size; got 2x256x256 \(1 row\), 2x128x128"):
        collate(bev)
    odd_mask = [row(64, 96), {**row(64, 96), "mask": np.zeros((32, 48), np.float32)}]
    with pytest.raises(ValueError, match=r"masks in one batch must share one size; got 64x96 \(1 row\), 32x48 \(1 row\)"):
        collate(odd_mask)


def test_online_corruption_of_dict_items_passes_labels_through():
    modes = camera_modes()
    if not modes:
        pytest.skip("no camera mode besides signal_drop is registered yet")
    base = [{"image": f, "seg": np.full((64, 96), i, np.int64), "sample_id": f"f{i}"} for i, f in enumerate(frames(4))]
    ds = OnlineCorruption(base, ck.Augmentor("camera", phase=2, seed=2, modes=modes))
    item = ds[3]
    assert item["sample_id"] == "f3" and int(item["seg"][0, 0]) == 3 and "clean" in item
    batch = collate([ds[i] for i in range(4)])
    assert batch["seg"].shape == (4, 64, 96) and batch["clean_image"].shape == (4, 3, 64, 96)
    assert bool(batch["fault"].all())  # from phase 2 on the noisy branch is always corrupted
    with pytest.raises(TypeError, match="augmentor"):
        OnlineCorruption(base, "camera")


def test_rank_comes_from_torch_distributed(monkeypatch):
    import torch.distributed as dist

    if not dist.is_available():
        pytest.skip("torch.distributed is not available in this build")
    # rank 1 of 2, as an initialised process group would report it
    monkeypatch.setattr(dist, "is_initialized", lambda: True)
    monkeypatch.setattr(dist, "get_rank", lambda: 1)
    monkeypatch.setattr(dist, "get_world_size", lambda: 2)
    ds = ShardDataset(FakeShards(SIZES))
    assert ds.assigned_row_groups() == [1, 3, 5, 7, 9]
    explicit = ShardDataset(FakeShards(SIZES), rank=1, world_size=2)
    assert [r["sample_id"] for r in ds] == [r["sample_id"] for r in explicit]


# ----------------------------------------------------------------------------- real shards
@pytest.fixture(scope="module")
def shards(tmp_path_factory):
    shards_api = pytest.importorskip("corruptkit.shards")
    out = tmp_path_factory.mktemp("shards")
    # 4 synthetic frames x 2 modalities = 8 rows, one row per row group, over 2 files
    cfg = shards_api.GenerateConfig(source="synthetic", split="train", n=4, seed=11, phase=2, rows_per_shard=4, row_group_rows=1)
    shards_api.generate(cfg, out, progress=False)
    reader = shards_api.open_dataset(out)
    ids = sorted(r["sample_id"] for g in range(len(reader.row_groups)) for r in reader.read_row_group(g))
    return out, ids


def test_real_shards_ranks_times_workers(shards):
    out, ids = shards
    assert len(ids) == 8 == len(set(ids))
    seen = []
    for rank in range(2):
        for modality in ("camera", "lidar"):
            ds = ShardDataset(out, rank=rank, world_size=2, modality=modality)
            seen += read_ids(ds, workers=3)
    assert sorted(seen) == ids


def test_real_shards_collate_and_spawn(shards):
    out, _ = shards
    cam = ShardDataset(out, rank=0, world_size=1, modality="camera")
    batch = next(iter(DataLoader(cam, batch_size=4, num_workers=1, collate_fn=collate, multiprocessing_context="spawn")))
    assert batch["image"].shape == (4, 3, 160, 704) and batch["image"].is_contiguous()
    assert batch["mask"].shape == (4, 160, 704)
    K = 100 * batch["mask"].double().mean((1, 2))
    assert torch.allclose(batch["K"].double(), K, atol=1e-4)  # K as stored equals 100 mean(M)
    assert bool((batch["mode_id"] > 0).all()) and bool(batch["fault"].all())  # phase 2: all corrupted
    lid = ShardDataset(out, rank=0, world_size=1, modality="lidar")
    b = collate(list(lid))
    assert b["bev"].shape == (4, 2, 256, 256) and b["bev"].dtype == torch.float32
    assert all(m.startswith("lidar/") for m in b["mode"])
    with pytest.raises(ValueError, match="one modality"):
        collate(list(ShardDataset(out, rank=0, world_size=1))[:2])
