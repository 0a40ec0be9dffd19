"""Adapters: the albumentations transform (mask as a named mask target through later geometric
transforms) and the torch tensors side (corrupt_batch, the Corrupt module, no torchvision needed)."""

from __future__ import annotations

import numpy as np
import pytest

import corruptkit as ck

from _frames import camera_frame


def test_albumentations_mask_follows_geometric_transforms():
    A = pytest.importorskip("albumentations")
    from corruptkit.adapters.albumentations import MASK_KEY, Compose, Corrupt

    img = camera_frame(2, 120, 200)
    plain = Compose([Corrupt("camera/local_occlusion", level=3)], seed=4)(image=img)
    assert plain[MASK_KEY].shape == (120, 200) and plain[MASK_KEY].dtype == np.float32
    rec = plain["corruption"]
    assert rec["K_target"] == ck.get_mode("camera/local_occlusion").spec.levels[2]
    # the record replays the uncropped corruption exactly
    r = ck.replay(img, rec["params"])
    assert np.array_equal(r.data, plain["image"]) and np.array_equal(r.mask, plain[MASK_KEY])
    # the same pipeline with a flip and a crop afterwards moves the mask with the image
    aug = Compose([Corrupt("camera/local_occlusion", level=3), A.HorizontalFlip(p=1.0), A.Crop(10, 20, 170, 100)], seed=4)
    out = aug(image=img)
    assert out["image"].shape == (80, 160, 3) and out[MASK_KEY].shape == (80, 160)
    expect_img = plain["image"][:, ::-1][20:100, 10:170]
    expect_mask = plain[MASK_KEY][:, ::-1][20:100, 10:170]
    assert np.array_equal(out["image"], expect_img) and np.array_equal(out[MASK_KEY], expect_mask)
    K = 100 * out[MASK_KEY].mean(dtype=np.float64)  # README: K of the transformed mask
    assert abs(K - 100 * np.ascontiguousarray(expect_mask).mean(dtype=np.float64)) < 1e-9
    assert abs(K - rec["K"]) > 0.01  # the crop changed the damage share: the record's K no longer applies
    # a user's own segmentation mask is untouched by the corruption and still transformed
    seg = (np.arange(120 * 200).reshape(120, 200) % 7).astype(np.uint8)
    out = aug(image=img, mask=seg)
    assert np.array_equal(out["mask"], seg[:, ::-1][20:100, 10:170])


def test_plain_compose_needs_the_declared_target():
    # the README's warning: a plain A.Compose without additional_targets leaves the mask untransformed
    A = pytest.importorskip("albumentations")
    from corruptkit.adapters.albumentations import MASK_KEY, TARGETS, Corrupt

    img = camera_frame(2, 64, 96)
    plain = A.Compose([Corrupt("camera/local_occlusion", level=3), A.HorizontalFlip(p=1.0)], seed=1)(image=img)
    declared = A.Compose([Corrupt("camera/local_occlusion", level=3), A.HorizontalFlip(p=1.0)], additional_targets=TARGETS, seed=1)(image=img)
    assert np.array_equal(declared[MASK_KEY], plain[MASK_KEY][:, ::-1]) and not np.array_equal(declared[MASK_KEY], plain[MASK_KEY])


def test_albumentations_K_range_p_and_errors():
    pytest.importorskip("albumentations")
    from corruptkit.adapters.albumentations import MASK_KEY, Compose, Corrupt

    img = camera_frame(3, 96, 128)
    aug = Compose([Corrupt("local_noise", K=(15.0, 25.0))], seed=1)
    Ks = [aug(image=img)["corruption"]["K_target"] for _ in range(4)]
    assert all(15.0 <= k <= 25.0 for k in Ks) and len(set(Ks)) == 4
    again = Compose([Corrupt("local_noise", K=(15.0, 25.0))], seed=1)
    assert [again(image=img)["corruption"]["K_target"] for _ in range(4)] == Ks  # seeded by A.Compose
    off = Compose([Corrupt("local_noise", K="20%", p=0.0)], seed=1)(image=img)
    assert np.array_equal(off["image"], img) and not off[MASK_KEY].any() and off["corruption"] is None
    with pytest.raises(ValueError, match="camera mode"):
        Corrupt("lidar/range_dropout")
    with pytest.raises(ValueError, match="not both"):
        Corrupt("local_noise", K=20.0, level=2)
    with pytest.raises(ValueError, match="level"):
        Corrupt("local_noise", level=7)


def test_corrupt_batch_uint8_and_float():
    torch = pytest.importorskip("torch")
    from corruptkit.torch import corrupt_batch
    from corruptkit.torch.transforms import item_seeds

    imgs = np.stack([camera_frame(s, 64, 96) for s in range(3)])
    x = torch.from_numpy(imgs.transpose(0, 3, 1, 2).copy())
    r = corrupt_batch(x, "camera/local_occlusion", level=2, seed=9)
    assert r.data.shape == x.shape and r.data.dtype == torch.uint8
    assert r.mask.shape == (3, 64, 96) and r.mask.dtype == torch.float32 and r.K.shape == (3,)
    assert r.seeds == item_seeds(9, 3) and len(set(r.seeds)) == 3
    for i in range(3):
        one = ck.corrupt(imgs[i], "camera/local_occlusion", level=2, seed=r.seeds[i])
        assert np.array_equal(one.data, r.data[i].numpy().transpose(1, 2, 0))
        assert np.array_equal(one.mask, r.mask[i].numpy())
        assert r.K[i].item() == pytest.approx(one.K, abs=1e-9)
    # float input in [0, 1]: damaged pixels are the 8-bit result / 255, untouched ones bit-identical
    xf = x.float() / 255.0 + 0.0001 * (x.float() < 128)
    rf = corrupt_batch(xf, "camera/local_occlusion", level=2, seed=9)
    assert rf.data.dtype == torch.float32
    keep = (rf.mask == 0).unsqueeze(1).expand_as(xf)
    assert torch.equal(rf.data[keep], xf[keep])
    assert torch.equal(torch.round(rf.data[~keep] * 255).to(torch.uint8), r.data[~keep])
    with pytest.raises(ValueError, match="\\[0, 1\\]"):
        corrupt_batch(xf * 2, "camera/local_occlusion", seed=0)
    with pytest.raises(ValueError, match="B, 3, H, W"):
        corrupt_batch(x[0], "camera/local_occlusion", seed=0)
    with pytest.raises(ValueError, match="camera mode"):
        corrupt_batch(x, "lidar/range_dropout", seed=0)


def test_corrupt_module_reproducible_without_torchvision():
    torch = pytest.importorskip("torch")
    from corruptkit.torch import Corrupt

    x = torch.from_numpy(camera_frame(5, 48, 80).transpose(2, 0, 1).copy())
    a, b = Corrupt("camera/motion_blur", K=(30.0, 50.0), seed=3, return_mask=True), Corrupt("camera/motion_blur", K=(30.0, 50.0), seed=3, return_mask=True)
    outs_a = [a(x) for _ in range(3)]
    outs_b = [b(x) for _ in range(3)]
    for (ia, ma), (ib, mb) in zip(outs_a, outs_b):
        assert torch.equal(ia, ib) and torch.equal(ma, mb)
        assert ia.shape == x.shape and ma.shape == x.shape[1:]
        assert 30.0 - 0.25 <= 100 * ma.float().mean().item() <= 50.0 + 0.25
    assert not torch.equal(outs_a[0][1], outs_a[1][1])  # a new draw on every call
    plain = Corrupt("camera/color_shift", level=1)(x.unsqueeze(0))
    assert plain.shape == (1, *x.shape)
    assert "motion_blur" in repr(a)


def test_readme_pipeline_block_runs():
    pytest.importorskip("albumentations")
    torch = pytest.importorskip("torch")
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    section = text.split("**Inside a training or test pipeline**", 1)[1]
    code = section.split("```python\n", 1)[1].split("```", 1)[0]
    img = camera_frame(6, 160, 256)
    scope = {"image": img, "images": torch.from_numpy(np.stack([img, img]).transpose(0, 3, 1, 2).copy())}
    exec(compile(code, "README.md", "exec"), scope)
    out, r = scope["out"], scope["r"]
    assert out["image"].shape == (128, 128, 3) and out["corruption_mask"].shape == (128, 128)
    assert r.mask.shape == (2, 160, 256) and r.K.shape == (2,)
    image_out, mask_out = scope["t"](scope["images"][0])
    assert mask_out.shape == (160, 256)


def test_missing_albumentations_names_the_extra(monkeypatch):
    import importlib
    import sys

    monkeypatch.setitem(sys.modules, "albumentations", None)  # as if not installed
    monkeypatch.delitem(sys.modules, "corruptkit.adapters.albumentations", raising=False)
    with pytest.raises(ImportError, match=r"corruptkit\[albumentations\]"):
        importlib.import_module("corruptkit.adapters.albumentations")
    monkeypatch.delitem(sys.modules, "corruptkit.adapters.albumentations", raising=False)
