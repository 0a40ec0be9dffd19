"""VG-SAF losses against hand-computed values, and stop-gradients where the paper writes sg()."""

from __future__ import annotations

import math

import pytest

torch = pytest.importorskip("torch")

from corruptkit.torch import losses as L  # noqa: E402
from corruptkit.torch.model import CameraOutput, LidarOutput  # noqa: E402

torch.set_num_threads(1)
LOG2, LOG3 = math.log(2.0), math.log(3.0)


def t(*values, grad=False):
    return torch.tensor(values, dtype=torch.float32, requires_grad=grad)


def approx(x, rel=1e-5, abs=1e-6):
    return pytest.approx(x, rel=rel, abs=abs)


# ----------------------------------------------------------------------------- elementary terms
def test_het_and_laplace_by_hand():
    assert float(L.het_map(t(2.0), t(4.0))) == approx(0.5 * (2 / 4 + math.log(4)))
    assert float(L.laplace_nll(t(1.0), t(3.0), t(2.0))) == approx(2 / 2 + LOG2)


def test_focal_by_hand():
    logits = torch.zeros(1, 1, 1, 3)
    target = t(1.0, 0.5, 0.0).view(1, 1, 1, 3)
    got = L.centernet_focal_map(logits, target)[0, 0]
    pos = (0.5**2) * LOG2  # -(1-p)^2 log p at p = 1/2
    neg_half = (0.5**4) * (0.5**2) * LOG2  # -(1-y)^4 p^2 log(1-p), y = 1/2
    neg_zero = (0.5**2) * LOG2
    assert got.tolist() == [approx(pos), approx(neg_half), approx(neg_zero)]


def test_consistency_by_hand():
    # P_n = (1/2, 1/2), P_c = (3/4, 1/4) at cell 0; identical at cell 1
    ln = torch.tensor([[[[0.0, 1.0]], [[0.0, 1.0]]]])  # (1, 2 classes, 1, 2 cells)
    lc = torch.tensor([[[[LOG3, 1.0]], [[0.0, 1.0]]]])
    kl = 0.5 * math.log(0.5 / 0.75) + 0.5 * math.log(0.5 / 0.25)
    W = torch.tensor([[[0.5, 1.0]]])
    assert float(L.consistency_kl(ln, lc, W)) == approx((0.5 * kl + 0.0) / 2)
    # the Bernoulli KL of p_n = 1/2 against p_c = 3/4 is the same number
    assert float(L.consistency_bernoulli_kl(torch.zeros(1, 1, 1, 1), torch.full((1, 1, 1, 1), LOG3))) == approx(kl)
    assert float(L.consistency_sq(t(1.0, 3.0), t(0.0, 1.0), t(1.0, 0.25))) == approx((1 * 1 + 0.25 * 4) / 2)


def test_calibration_by_hand():
    V_n = torch.tensor([[math.e, math.exp(4.0)]])
    V_c = torch.ones(1, 2)
    M = torch.tensor([[0.5, 0.0]])
    # log V_n - target = 1 - 1.5 (SmoothL1: 0.5 * 0.25) and 4 - 0 (4 - 0.5)
    assert float(L.calibration_loss(V_n, V_c, M, alpha=3.0)) == approx((0.125 + 3.5) / 2)
    assert L.ALPHA_CE == 3.0 and L.ALPHA_FOCAL == 4.6


def test_waypoint_trust_balance_and_fusion_by_hand():
    pred = torch.zeros(1, 2, 2)
    target = torch.tensor([[[1.0, 2.0], [0.0, -1.0]]])
    V = t(2.0)
    assert float(L.waypoint_loss(pred, target, V)) == approx(((3 / 2 + 2 * LOG2) + (1 / 2 + 2 * LOG2)) / 2)
    trust = torch.tensor([[0.7, 0.3], [0.4, 0.6], [0.9, 0.1]])
    assert float(L.trust_balance_loss(trust, torch.tensor([True, False, True]))) == approx((0.04 + 0.16) / 2)
    none = L.trust_balance_loss(trust.clone().requires_grad_(), torch.zeros(3, dtype=torch.bool))
    assert float(none.detach()) == 0.0 and none.requires_grad
    faults = torch.tensor([[0, 0], [1, 0], [0, 0]])
    out = L.fusion_loss(torch.zeros(3, 2, 2), target.expand(3, 2, 2), torch.full((3,), 2.0), trust, faults)
    assert float(out["tb"]) == approx(0.1)
    assert float(out["total"]) == approx(1 + 2 * LOG2 + 0.5 * 0.1)
    with pytest.raises(ValueError, match="V_wp"):
        L.waypoint_loss(pred, target, torch.ones(2))


def test_resize_mask():
    M = torch.zeros(1, 8, 8)
    M[0, :4, :4] = 1.0
    M[0, 4, 4] = 1.0
    area = L.resize_mask(M, (2, 2))
    assert area[0].tolist() == [[1.0, 0.0], [0.0, 1 / 16]]
    assert float(area.mean()) == approx(float(M.mean()))  # K is preserved when the sizes divide
    assert L.resize_mask(M, (2, 2), mode="max")[0].tolist() == [[1.0, 0.0], [0.0, 1.0]]
    with pytest.raises(ValueError, match="mode"):
        L.resize_mask(M, (2, 2), mode="mean")
    labels = torch.arange(16).view(1, 4, 4)
    assert L.resize_labels(labels, (2, 2))[0].tolist() == [[0, 2], [8, 10]]


# ----------------------------------------------------------------------------- perception
def camera_pair(grad=False):
    # one frame, two classes, a 1 x 2 head grid
    clean = CameraOutput(
        features=torch.zeros(1, 1, 1, 1),
        seg_logits=torch.tensor([[[[0.0, LOG3]], [[0.0, 0.0]]]], requires_grad=grad),
        V_seg=torch.tensor([[[1.0, 2.0]]], requires_grad=grad),
        depth=torch.tensor([[[0.5, 0.5]]], requires_grad=grad),
        V_dep=torch.tensor([[[0.25, 1.0]]], requires_grad=grad),
    )
    noisy = CameraOutput(
        features=torch.zeros(1, 1, 1, 1),
        seg_logits=torch.tensor([[[[LOG3, 0.0]], [[0.0, 0.0]]]], requires_grad=grad),
        V_seg=torch.tensor([[[math.e, 1.0]]], requires_grad=grad),
        depth=torch.tensor([[[0.75, 0.5]]], requires_grad=grad),
        V_dep=torch.tensor([[[1.0, 1.0]]], requires_grad=grad),
    )
    targets = L.CameraTargets(seg=torch.tensor([[[0, 1]]]), depth=torch.tensor([[[0.25, 0.5]]]))
    M = torch.tensor([[[0.5, 0.0]]])
    return clean, noisy, targets, M


def test_camera_perception_loss_by_hand():
    clean, noisy, targets, M = camera_pair()
    out = L.camera_perception_loss(clean, targets, noisy, M, lambda_con=0.5, lambda_cal=0.25)
    ce_c = [LOG2, -math.log(0.25)]  # CE of (0, 0) for class 0; of (log 3, 0) for class 1
    ce_n = [-math.log(0.75), LOG2]
    het_c = [0.5 * (ce_c[0] / 1 + 0), 0.5 * (ce_c[1] / 2 + LOG2)]
    het_n = [0.5 * (ce_n[0] / math.e + 1), 0.5 * (ce_n[1] / 1 + 0)]
    W = [0.5, 1.0]
    sup_seg = sum(het_c) / 2 + (W[0] * het_n[0] + W[1] * het_n[1]) / 2
    assert float(out["sup_seg"]) == approx(sup_seg)
    dep_c = [0.5 * (0.0625 / 0.25 + math.log(0.25)), 0.0]
    dep_n = [0.5 * (0.25 / 1.0), 0.0]
    assert float(out["sup_dep"]) == approx(sum(dep_c) / 2 + W[0] * dep_n[0] / 2)
    # KL((3/4, 1/4) || sg((1/2, 1/2))) at cell 0, KL((1/2,1/2) || (3/4,1/4)) at cell 1
    kl0 = 0.75 * math.log(0.75 / 0.5) + 0.25 * math.log(0.25 / 0.5)
    kl1 = 0.5 * math.log(0.5 / 0.75) + 0.5 * math.log(0.5 / 0.25)
    assert float(out["con_seg"]) == approx((W[0] * kl0 + W[1] * kl1) / 2)
    assert float(out["con_dep"]) == approx(W[0] * 0.25**2 / 2)

    def sl1(d):
        return 0.5 * d * d if abs(d) < 1 else abs(d) - 0.5

    # cal: log V_n vs log V_c + 3 M
    cal_seg = (sl1(1 - (0 + 1.5)) + sl1(0 - (LOG2 + 0))) / 2
    cal_dep = (sl1(0 - (math.log(0.25) + 1.5)) + sl1(0 - 0)) / 2
    assert float(out["cal_seg"]) == approx(cal_seg)
    assert float(out["cal_dep"]) == approx(cal_dep)
    total = out["sup_seg"] + out["sup_dep"] + 0.5 * (out["con_seg"] + out["con_dep"]) + 0.25 * (cal_seg + cal_dep)
    assert float(out["total"]) == approx(float(total))
    # Phase 1: a single branch, only L_het
    single = L.camera_perception_loss(clean, targets)
    assert float(single["total"]) == approx(sum(het_c) / 2 + sum(dep_c) / 2)
    with pytest.raises(ValueError, match="M must be given"):
        L.camera_perception_loss(clean, targets, noisy)


def test_mask_is_resized_by_area():
    clean, noisy, targets, _ = camera_pair()
    M_full = torch.zeros(1, 4, 8)  # input resolution 4x the head's
    M_full[0, :, :2] = 1.0  # half of the first head cell's 4 x 4 input pixels
    a = L.camera_perception_loss(clean, targets, noisy, M_full, lambda_con=1, lambda_cal=1)
    b = L.camera_perception_loss(clean, targets, noisy, torch.tensor([[[0.5, 0.0]]]), lambda_con=1, lambda_cal=1)
    assert float(a["total"]) == approx(float(b["total"]))


def test_lidar_centernet_normalisation_by_hand():
    lid = LidarOutput(
        features=torch.zeros(1, 1, 1, 1),
        bev_logits=torch.zeros(1, 3, 1, 3),
        V_bev=torch.ones(1, 1, 3),
        heatmap=torch.zeros(1, 1, 1, 3),
        V_det=torch.ones(1, 1, 3),
        boxes=torch.tensor([[[[1.0, 0.0, 2.0]]]]),
        V_box=torch.tensor([[[[2.0, 1.0, 1.0]]]]),
    )
    targets = L.LidarTargets(
        bev=torch.zeros(1, 1, 3, dtype=torch.int64),
        heatmap=torch.tensor([[[[1.0, 0.5, 1.0]]]]),
        boxes=torch.tensor([[[[3.0, 9.0, 2.0]]]]),
    )
    out = L.lidar_perception_loss(lid, targets, heatmap_het_reduction="num_pos")
    pos = 0.25 * LOG2
    neg = 0.0625 * 0.25 * LOG2
    focal_het = 0.5 * (2 * pos + neg)  # V_det = 1: log V = 0
    box = (2 / 2 + LOG2) + 0.0  # Laplace NLL at the two centres (the middle cell is no centre)
    assert float(out["sup_det"]) == approx((focal_het + box) / 2)  # sum / num_pos, num_pos = 2
    assert float(out["sup_bev"]) == approx(0.5 * LOG3)
    assert float(out["total"]) == approx(0.5 * LOG3 + (focal_het + box) / 2)
    # the default reduction: focal supervision / num_pos plus the attenuation's mean over the 3 cells
    assert L.DEFAULT_HEATMAP_HET_REDUCTION == "mean"
    dflt = L.lidar_perception_loss(lid, targets)
    assert float(dflt["sup_det"]) == approx(focal_het / 2 + focal_het / 3 + box / 2)
    with pytest.raises(ValueError, match="heatmap_het_reduction must be one of"):
        L.lidar_perception_loss(lid, targets, heatmap_het_reduction="sum")


def test_heatmap_het_reductions_by_hand():
    # 4 cells, 2 object centres: focal per cell and V_det
    focal = t(0.2, 0.0, 0.4, 0.1, grad=True)
    V = t(0.5, 1.0, 2.0, 1.0, grad=True)
    ratio = focal.detach() / V.detach()  # 0.4, 0, 0.2, 0.1 (sum 0.7)
    lit = L.heatmap_het_loss(focal, V, 2.0, reduction="num_pos")
    assert lit.item() == approx(0.5 * 0.7 / 2)  # log 0.5 + log 2 cancel: 0.5 * sum(focal / V) / 2
    mean = L.heatmap_het_loss(focal, V, 2.0, reduction="mean")
    assert mean.item() == approx(0.5 * 0.7 / 2 + 0.5 * 0.7 / 4)
    g_lit = torch.autograd.grad(lit, [focal, V])
    g_mean = torch.autograd.grad(mean, [focal, V])
    # the logits' supervision is the literal one: d/d focal = a / (V num_pos) = 0.5, 0.25, 0.125, 0.25
    assert g_mean[0].tolist() == [approx(v) for v in (0.5, 0.25, 0.125, 0.25)]
    assert torch.allclose(g_mean[0], g_lit[0])
    # d/dV = a (1 / V - focal / V**2) / 4 cells = 0.125 * (1.2, 1, 0.4, 0.9); the literal one / num_pos
    assert g_mean[1].tolist() == [approx(v) for v in (0.15, 0.125, 0.05, 0.1125)]
    assert g_lit[1].tolist() == [approx(2 * v) for v in (0.15, 0.125, 0.05, 0.1125)]
    # the same stationary point V* = focal in both readings
    for red in L.HEATMAP_HET_REDUCTIONS:
        V_star = torch.tensor([0.2, 0.4], requires_grad=True)
        g = torch.autograd.grad(L.heatmap_het_loss(t(0.2, 0.4), V_star, 1.0, reduction=red), V_star)[0]
        assert g.abs().max().item() < 1e-6
    # W = 1 - M weights both parts cell by cell
    W = t(1.0, 0.5, 0.0, 1.0)
    got = L.heatmap_het_loss(focal, V, 2.0, W, reduction="mean")
    weighted_ratio = float((W * ratio).sum())  # 0.5
    weighted_log = float((W * torch.log(V.detach())).sum())  # log 0.5
    assert got.item() == approx(0.5 * weighted_ratio / 2 + 0.5 * (weighted_ratio + weighted_log) / 4)
    assert L.heatmap_het_loss(focal, V, 2.0, W, reduction="num_pos").item() == approx(0.5 * (weighted_ratio + weighted_log) / 2)
    with pytest.raises(ValueError, match="heatmap_het_reduction must be one of"):
        L.heatmap_het_loss(focal, V, 2.0, reduction="sum")


def test_supervision_variance_none_drops_the_inverse_variance_from_the_logits_only():
    focal = t(0.2, 0.0, 0.4, 0.1, grad=True)
    V = t(0.5, 1.0, 2.0, 1.0, grad=True)
    logV = float(torch.log(V.detach()).sum())  # log 0.5 + log 2 = 0
    for red, R in (("mean", 4.0), ("num_pos", 2.0)):
        lit = L.heatmap_het_loss(focal, V, 2.0, reduction=red, supervision_variance="literal")
        none = L.heatmap_het_loss(focal, V, 2.0, reduction=red, supervision_variance="none")
        # supervision a sum(focal) / num_pos = 0.5 * 0.7 / 2; attenuation a (sum focal / V + sum log V) / R
        assert none.item() == approx(0.5 * 0.7 / 2 + 0.5 * (0.7 + logV) / R)
        g_lit, g_none = torch.autograd.grad(lit, [focal, V]), torch.autograd.grad(none, [focal, V])
        # d/d focal = a / num_pos = 0.25 everywhere: no 1 / V amplification of the logits' gradient
        assert g_none[0].tolist() == [approx(0.25)] * 4
        assert not torch.allclose(g_none[0], g_lit[0])
        # the V gradient, and so the stationary point V* = focal, is the literal reading's
        assert torch.allclose(g_none[1], g_lit[1])
    assert L.heatmap_het_loss(focal, V, 2.0, supervision_variance="unweighted").item() == L.heatmap_het_loss(focal, V, 2.0, supervision_variance="none").item()
    with pytest.raises(ValueError, match="supervision_variance must be one of"):
        L.heatmap_het_loss(focal, V, 2.0, supervision_variance="half")
    assert L.DEFAULT_SUPERVISION_VARIANCE == "literal"


def test_anchored_calibration_target_by_hand():
    # clean V (1, 3) has mean 2: anchored at n_ref = 4 the target is log(V_c * 4 / 2) + alpha M
    V_c = torch.tensor([[1.0, 3.0]])
    M = torch.tensor([[0.0, 0.5]])
    V_n = torch.tensor([[2.0, 6.0 * math.exp(1.5)]])  # exactly on the anchored target (alpha = 3)
    assert float(L.calibration_loss(V_n, V_c, M, 3.0, anchor=4.0)) == approx(0.0)
    # the relative target sits log 2 lower in every cell: SmoothL1(log 2) = 0.5 * log(2)**2
    assert float(L.calibration_loss(V_n, V_c, M, 3.0)) == approx(0.5 * LOG2**2)
    # a drifting clean scale does not move the anchored target: V_c * 10 gives the same loss
    assert float(L.calibration_loss(V_n, 10 * V_c, M, 3.0, anchor=4.0)) == approx(0.0)
    with pytest.raises(ValueError, match="anchor must be a positive finite"):
        L.calibration_loss(V_n, V_c, M, 3.0, anchor=0.0)
    assert L.CAL_TARGETS == ("relative", "anchored") and L.DEFAULT_CAL_TARGET == "relative"


# ----------------------------------------------------------------------------- stop-gradients
def test_stop_gradients_where_sg_is_written():
    ln, lc = torch.randn(2, 3, 2, 2, requires_grad=True), torch.randn(2, 3, 2, 2, requires_grad=True)
    L.consistency_kl(ln, lc).backward()
    assert lc.grad is None and ln.grad is not None and bool(ln.grad.abs().sum() > 0)
    yn, yc = torch.randn(4, requires_grad=True), torch.randn(4, requires_grad=True)
    L.consistency_sq(yn, yc).backward()
    assert yc.grad is None and yn.grad is not None
    Vn = torch.rand(2, 3, requires_grad=True)
    Vc = (torch.rand(2, 3) + 0.1).requires_grad_()
    L.calibration_loss(Vn + 0.1, Vc, torch.rand(2, 3), 3.0).backward()
    assert Vc.grad is None and Vn.grad is not None


def test_clean_branch_gradient_comes_from_supervision_only():
    clean, noisy, targets, M = camera_pair(grad=True)
    out = L.camera_perception_loss(clean, targets, noisy, M, lambda_con=1.0, lambda_cal=1.0)
    g_total = torch.autograd.grad(out["total"], [clean.seg_logits, clean.V_seg, clean.depth], retain_graph=True)
    g_sup = torch.autograd.grad(out["sup_seg"] + out["sup_dep"], [clean.seg_logits, clean.V_seg, clean.depth], retain_graph=True)
    for a, b in zip(g_total, g_sup, strict=True):
        assert torch.allclose(a, b)
    # while the noisy branch gets the consistency and calibration gradients too
    gn_total = torch.autograd.grad(out["total"], noisy.V_seg, retain_graph=True)[0]
    gn_sup = torch.autograd.grad(out["sup_seg"], noisy.V_seg, retain_graph=True)[0]
    assert not torch.allclose(gn_total, gn_sup)
    # W = 1 - M scales the noisy branch's supervised gradient: a fully destroyed cell gets none
    M1 = torch.tensor([[[1.0, 0.0]]])
    out1 = L.camera_perception_loss(clean, targets, noisy, M1)
    g = torch.autograd.grad(out1["sup_seg"], noisy.seg_logits)[0]
    assert float(g[..., 0].abs().sum()) == 0.0 and float(g[..., 1].abs().sum()) > 0


def test_losses_train_the_tiny_model():
    from corruptkit.torch import VGSAF, split_batch

    model = VGSAF("tiny", generator=torch.Generator().manual_seed(0))
    g = torch.Generator().manual_seed(2)
    rgb = torch.rand(4, 3, 160, 704, generator=g)
    bev = torch.rand(4, 2, 256, 256, generator=g)
    cam = model.camera(rgb)
    lid = model.lidar(bev)
    cc, cn = split_batch(cam, 2)
    lc, ln = split_batch(lid, 2)
    M_rgb = torch.rand(2, 160, 704, generator=g)
    M_bev = torch.rand(2, 256, 256, generator=g)
    ct = L.CameraTargets(seg=torch.randint(0, 7, (2, 40, 176), generator=g), depth=torch.rand(2, 40, 176, generator=g))
    heat = torch.rand(2, 1, 64, 64, generator=g) * 0.9
    heat[:, 0, 10, 10] = 1.0
    lt = L.LidarTargets(bev=torch.randint(0, 3, (2, 64, 64), generator=g), heatmap=heat, boxes=torch.randn(2, 6, 64, 64, generator=g))
    total = L.camera_perception_loss(cc, ct, cn, M_rgb, lambda_con=0.5, lambda_cal=1.0)["total"]
    total = total + L.lidar_perception_loss(lc, lt, ln, M_bev, lambda_con=0.5, lambda_cal=1.0)["total"]
    assert bool(torch.isfinite(total))
    total.backward()
    grads = [p.grad for p in model.camera.parameters()] + [p.grad for p in model.lidar.parameters()]
    assert all(gr is not None and bool(torch.isfinite(gr).all()) for gr in grads)
