"""VG-SAF reference model: shapes for both configs, the hybrid attention's invariants, and the pure
attention function against the model's fusion stage."""

from __future__ import annotations

import dataclasses
import pickle
import subprocess
import sys

import pytest

torch = pytest.importorskip("torch")

import corruptkit.torch as ckt  # noqa: E402
from corruptkit.torch import VGSAF, configs, variance_guided_attention  # noqa: E402
from corruptkit.torch.config import regnet_stages  # noqa: E402
from corruptkit.torch.model import freeze_batchnorm_stats, split_batch  # noqa: E402

torch.set_num_threads(1)


def gen(seed: int = 0) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def inputs(B: int, cfg, seed: int = 1):
    g = gen(seed)
    rgb = torch.rand(B, 3, *cfg.rgb_size, generator=g)
    bev = torch.rand(B, 2, *cfg.bev_size, generator=g)
    goal = torch.randn(B, 2, generator=g)
    return rgb, bev, goal


@pytest.fixture(scope="module")
def tiny():
    return VGSAF("tiny", generator=gen(0)).eval()


def check_shapes(out, cfg, B):
    hi, wi = cfg.rgb_grid
    hb, wb = cfg.bev_grid
    s = cfg.head_stride
    rh, rw = cfg.rgb_size[0] // s, cfg.rgb_size[1] // s
    bh, bw = cfg.bev_size[0] // s, cfg.bev_size[1] // s
    assert out.waypoints.shape == (B, cfg.waypoints, 2)
    assert out.V_wp.shape == (B,) and bool((out.V_wp >= cfg.v_eps).all())
    assert out.trust.shape == (B, 2) and out.trust_floored.shape == (B, 2)
    assert out.A_rgb.shape == out.Vbar_rgb.shape == (B, hi, wi)
    assert out.A_lid.shape == out.Vbar_lid.shape == (B, hb, wb)
    assert out.z_fuse.shape == (B, cfg.features)
    cam, lid = out.camera, out.lidar
    assert cam.features.shape == (B, cfg.features, hi, wi)
    assert cam.seg_logits.shape == (B, cfg.seg_classes, rh, rw)
    assert cam.V_seg.shape == cam.depth.shape == cam.V_dep.shape == (B, rh, rw)
    assert lid.features.shape == (B, cfg.features, hb, wb)
    assert lid.bev_logits.shape == (B, cfg.bev_classes, bh, bw)
    assert lid.heatmap.shape == (B, cfg.det_classes, bh, bw)
    assert lid.V_bev.shape == lid.V_det.shape == (B, bh, bw)
    assert lid.boxes.shape == lid.V_box.shape == (B, cfg.box_channels, bh, bw)
    assert bool((cam.V_seg >= cfg.v_eps).all()) and bool((lid.V_det >= cfg.v_eps).all())
    assert bool((cam.V_dep >= cfg.sigma_min**2 - 1e-7).all())
    assert bool(((cam.depth > 0) & (cam.depth < 1)).all())


def test_tiny_shapes_at_paper_resolution(tiny):
    cfg = configs["tiny"]
    with torch.no_grad():
        out = tiny(*inputs(2, cfg))
    check_shapes(out, cfg, 2)
    assert cfg.rgb_grid == (5, 22) and cfg.bev_grid == (8, 8)


def test_paper_config_at_paper_resolution():
    cfg = configs["paper"]
    assert cfg.features == 512 and cfg.fpn_channels == 64
    assert cfg.rgb_size == (160, 704) and cfg.bev_size == (256, 256)
    assert cfg.rgb_grid == (5, 22) and cfg.bev_grid == (8, 8)
    model = VGSAF("paper", generator=gen(0)).eval()
    with torch.no_grad():
        out = model(*inputs(1, cfg))
    check_shapes(out, cfg, 1)
    # the pyramid levels of the LiDAR expert are 16, 32 and 64 cells wide with 64 channels
    with torch.no_grad():
        feats = model.lidar.backbone(torch.zeros(1, 2, 256, 256))
        _, levels = model.lidar.fpn(feats)
    assert [tuple(lv.shape[1:]) for lv in levels] == [(64, 16, 16), (64, 32, 32), (64, 64, 64)]


def test_regnety_032_widths():
    # RegNetY-3.2GF of Radosavovic et al. / timm's regnety_032
    assert regnet_stages(80, 42.63, 2.66, 21, 24) == ((72, 216, 576, 1512), (2, 5, 13, 1))
    assert configs["paper"].backbone.widths == (72, 216, 576, 1512)


def test_config_overrides_and_errors():
    cfg = dataclasses.replace(configs["tiny"], gru_hidden=8, waypoints=6)
    model = VGSAF(cfg, generator=gen(0)).eval()
    with torch.no_grad():
        out = model(*inputs(1, cfg))
    assert out.waypoints.shape == (1, 6, 2)
    with pytest.raises(ValueError, match="tiny"):
        VGSAF("tinyy")
    with pytest.raises(ValueError, match="attention"):
        configs["tiny"].replace(attention="softmax")
    with pytest.raises(ValueError, match="rgb"):
        model(torch.zeros(1, 4, 160, 704), torch.zeros(1, 2, 256, 256), torch.zeros(1, 2))
    with pytest.raises(ValueError, match="multiples of 32"):
        model(torch.zeros(1, 3, 150, 704), torch.zeros(1, 2, 256, 256), torch.zeros(1, 2))
    with pytest.raises(ValueError, match="goal"):
        model(torch.zeros(1, 3, 160, 704), torch.zeros(1, 2, 256, 256), torch.zeros(1, 3))


def test_initialisation_is_explicit_and_reproducible():
    state = torch.random.get_rng_state().clone()
    a = VGSAF("tiny", generator=gen(5))
    b = VGSAF("tiny", generator=gen(5))
    c = VGSAF("tiny", generator=gen(6))
    assert torch.equal(state, torch.random.get_rng_state()), "building a model touched the global RNG"
    sa, sb, sc = a.state_dict(), b.state_dict(), c.state_dict()
    assert all(torch.equal(sa[k], sb[k]) for k in sa)
    assert any(not torch.equal(sa[k], sc[k]) for k in sa if sa[k].is_floating_point())
    assert all(bool(torch.isfinite(v).all()) for v in sa.values() if v.is_floating_point())
    # the BatchNorm statistics and the normalisers start from their defined values, not garbage
    assert torch.equal(a.fusion.normalisers, torch.ones(4))
    bn = a.camera.backbone.stem[1]
    assert torch.equal(bn.running_mean, torch.zeros_like(bn.running_mean))
    assert torch.allclose(a.lidar.det.out.bias[:1], torch.tensor([-2.19]))


def test_import_corruptkit_does_not_import_torch():
    code = "import sys, corruptkit; import corruptkit.curriculum; print('torch' in sys.modules)"
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert res.stdout.strip() == "False"


# ----------------------------------------------------------------------------- attention
def test_pure_attention_equals_model_fusion(tiny):
    cfg = configs["tiny"]
    model = VGSAF("tiny", generator=gen(3)).eval()
    with torch.no_grad():
        model.fusion.gamma_loc.copy_(torch.tensor([0.3, -1.2]))
        model.fusion.gamma_tru.copy_(torch.tensor([-0.5, 2.0]))
    model.set_normalisers(seg_rgb=2.0, dep=0.5, seg_lid=1.5, det=0.25)
    rgb, bev, goal = inputs(3, cfg, seed=4)
    for config in ("none", "local", "trust", "full"):
        with torch.no_grad():
            out = model(rgb, bev, goal, attention=config)
            A_rgb, A_lid, t = variance_guided_attention(
                out.Vbar_rgb, out.Vbar_lid, model.fusion.gamma_loc, model.fusion.gamma_tru, tau=0.15, config=config
            )
        assert torch.equal(A_rgb, out.A_rgb) and torch.equal(A_lid, out.A_lid) and torch.equal(t, out.trust), config
    # the pooled maps are the normalised sums of eq. vsum, max-pooled 8 x 8
    cam, lid = out.camera, out.lidar
    V_rgb = cam.V_seg / 2.0 + cam.V_dep / 0.5
    V_lid = lid.V_bev / 1.5 + lid.V_det / 0.25
    assert torch.allclose(out.Vbar_rgb, torch.nn.functional.max_pool2d(V_rgb[:, None], 8)[:, 0])
    assert torch.allclose(out.Vbar_lid, torch.nn.functional.max_pool2d(V_lid[:, None], 8)[:, 0])
    # and the systemic head sees the worst cells
    assert model.get_submodule("fusion").get_normalisers() == {"seg_rgb": 2.0, "dep": 0.5, "seg_lid": 1.5, "det": 0.25}


def test_attention_by_hand():
    Vr = torch.tensor([[[0.0, 1.0], [2.0, 3.0]]])  # Q0.25 = 0.75
    Vl = torch.tensor([[[1.0, 1.0, 1.0]]])  # Q0.25 = 1
    gl = torch.tensor([0.0, 1.0])
    gt = torch.tensor([1.0, -1.0])
    sp = torch.nn.functional.softplus
    eta_l = sp(gl) + 1e-4
    eta_t = sp(gt) + 1e-4
    logits = torch.tensor([-eta_t[0] * 0.75, -eta_t[1] * 1.0])
    t = torch.softmax(logits, 0)
    tf = 0.15 + 0.7 * t
    A_rgb, A_lid, t_out = variance_guided_attention(Vr, Vl, gl, gt)
    assert torch.allclose(t_out[0], t)
    assert torch.allclose(A_rgb[0], tf[0] * torch.exp(-eta_l[0] * Vr[0]))
    assert torch.allclose(A_lid[0], tf[1] * torch.exp(-eta_l[1] * Vl[0]))
    a, b, _ = variance_guided_attention(Vr, Vl, gl, gt, config="none")
    assert torch.equal(a, torch.ones_like(Vr)) and torch.equal(b, torch.ones_like(Vl))
    a, _, _ = variance_guided_attention(Vr, Vl, gl, gt, config="local")
    assert torch.allclose(a[0], torch.exp(-eta_l[0] * Vr[0]))
    a, b, _ = variance_guided_attention(Vr, Vl, gl, gt, config="trust")
    assert torch.allclose(a[0], tf[0].expand(2, 2)) and torch.allclose(b[0], tf[1].expand(1, 3))
    a, _, _ = variance_guided_attention(Vr, Vl, gl, gt, tau=0.0)
    assert torch.allclose(a[0], t[0] * torch.exp(-eta_l[0] * Vr[0]))


def test_attention_errors():
    V = torch.ones(2, 3, 3)
    g = torch.zeros(2)
    with pytest.raises(ValueError, match="config"):
        variance_guided_attention(V, V, g, g, config="both")
    with pytest.raises(ValueError, match="gamma_loc"):
        variance_guided_attention(V, V, torch.zeros(3), g)
    with pytest.raises(ValueError, match="Vbar_lid"):
        variance_guided_attention(V, torch.ones(2, 9), g, g)
    with pytest.raises(ValueError, match="batch"):
        variance_guided_attention(V, torch.ones(3, 3, 3), g, g)
    with pytest.raises(ValueError, match="tau"):
        variance_guided_attention(V, V, g, g, tau=0.5)


@pytest.mark.parametrize("seed", range(6))
def test_attention_monotone_and_trust_floor(seed):
    g = gen(seed)
    B = 4
    Vr = torch.rand(B, 5, 22, generator=g) * 10 ** (4 * torch.rand(1, generator=g).item() - 2)
    Vl = torch.rand(B, 8, 8, generator=g) * 10 ** (4 * torch.rand(1, generator=g).item() - 2)
    gl = torch.randn(2, generator=g) * 3
    gt = torch.randn(2, generator=g) * 3
    tau = 0.15
    for config in ("none", "local", "trust", "full"):
        A_r, A_l, t = variance_guided_attention(Vr, Vl, gl, gt, tau=tau, config=config)
        tf = tau + (1 - 2 * tau) * t
        assert bool(((tf >= tau - 1e-7) & (tf <= 1 - tau + 1e-7)).all())
        assert torch.allclose(t.sum(1), torch.ones(B))
        # A in (0, 1] mathematically; exp(-eta V) may underflow to 0 in float32
        assert bool((A_r <= 1).all() and (A_l <= 1).all() and (A_r >= 0).all() and (A_l >= 0).all())
        # raise the camera variance (everywhere by a random non-negative amount)
        bump = torch.rand(B, 5, 22, generator=g) * 5 * (torch.rand(B, 5, 22, generator=g) < 0.5)
        A_r2, A_l2, t2 = variance_guided_attention(Vr + bump, Vl, gl, gt, tau=tau, config=config)
        assert bool((A_r2 <= A_r + 1e-7).all()), config
        assert bool((t2[:, 0] <= t[:, 0] + 1e-7).all()), config
        # and the LiDAR variance
        bump = torch.rand(B, 8, 8, generator=g) * 5
        A_r3, A_l3, t3 = variance_guided_attention(Vr, Vl + bump, gl, gt, tau=tau, config=config)
        assert bool((A_l3 <= A_l + 1e-7).all()), config
        assert bool((t3[:, 1] <= t[:, 1] + 1e-7).all()), config


def test_trust_reaches_the_floor():
    Vr = torch.full((1, 5, 22), 1e4)
    Vl = torch.zeros(1, 8, 8)
    _, A_l, t = variance_guided_attention(Vr, Vl, torch.zeros(2), torch.zeros(2))
    tf = 0.15 + 0.7 * t
    assert torch.allclose(tf, torch.tensor([[0.15, 0.85]]))
    assert torch.allclose(A_l, torch.full_like(A_l, 0.85))


# ----------------------------------------------------------------------------- training helpers
def test_gradients_reach_gains_and_freeze_experts():
    cfg = configs["tiny"]
    model = VGSAF("tiny", generator=gen(0))
    model.freeze_experts()
    model.train()
    assert not model.camera.training and model.fusion.training
    out = model(*inputs(2, cfg))
    (out.waypoints.sum() + out.V_wp.sum() + out.trust[:, 0].sum()).backward()
    assert model.fusion.gamma_loc.grad is not None and model.fusion.gamma_tru.grad is not None
    assert all(p.grad is None for p in model.camera.parameters())
    assert model.fusion.normalisers.requires_grad is False


def test_freeze_batchnorm_stats_and_split():
    cfg = configs["tiny"]
    model = VGSAF("tiny", generator=gen(0))
    n = freeze_batchnorm_stats(model.camera)
    assert n > 0 and freeze_batchnorm_stats(model.camera) == 0
    model.train()
    bn = model.camera.backbone.stem[1]
    before = bn.running_mean.clone()
    rgb, _, _ = inputs(4, cfg)
    out = model.camera(rgb)
    assert torch.equal(before, bn.running_mean)
    out.V_seg.sum().backward()
    assert bn.weight.grad is not None  # affine parameters still train
    clean, noisy = split_batch(out, 2)
    assert clean.seg_logits.shape[0] == 2 and noisy.V_dep.shape[0] == 2
    pickle.loads(pickle.dumps(model))  # the frozen layers still pickle


def test_estimate_normalisers():
    cfg = configs["tiny"]
    model = VGSAF("tiny", generator=gen(0))
    rgb, bev, _ = inputs(2, cfg)
    got = model.estimate_normalisers([(rgb, bev)])
    assert model.training
    model.eval()
    with torch.no_grad():
        cam, lid = model.camera(rgb), model.lidar(bev)
    assert got["seg_rgb"] == pytest.approx(float(cam.V_seg.mean()), rel=1e-5)
    assert got["det"] == pytest.approx(float(lid.V_det.mean()), rel=1e-5)
    with pytest.raises(ValueError, match="normaliser dep"):
        model.set_normalisers(1.0, 0.0, 1.0, 1.0)


def test_public_names():
    for name in ("VGSAF", "configs", "variance_guided_attention", "ShardDataset", "OnlineCorruption", "collate"):
        assert hasattr(ckt, name)
    assert set(configs) >= {"tiny", "paper"}


def test_attention_accepts_half_precision_maps():
    # autocast hands the fusion float16/bfloat16 maps; the quartile is taken in float32
    Vr = torch.rand(2, 5, 22, generator=gen(0))
    Vl = torch.rand(2, 8, 8, generator=gen(1))
    g = torch.tensor([0.2, -0.3])
    ref = variance_guided_attention(Vr, Vl, g, g)
    low = variance_guided_attention(Vr.bfloat16(), Vl.bfloat16(), g, g)
    for a, b in zip(ref, low, strict=True):
        assert torch.allclose(a, b.float(), atol=2e-2)
