"""Training losses of VG-SAF (main paper III-D/III-E, Supplementary S4 and S5).

Perception (per expert, tasks T_rgb = {seg, dep}, T_lid = {bev, det}):

- L_het(y^, y; V) = a (l(y^, y) / V + log V), a = 1/2, with l the cross-entropy (segmentation), the
  squared error (depth: the Gaussian NLL with V = sigma**2) or the CenterNet focal loss (heatmap);
  the sparse box regression uses the Laplace NLL |y^ - y| / b + log b.
- L_sup = L_het(clean) + lambda_sup * W (.) L_het(noisy), W = 1 - M, lambda_sup = 1.
- L_con = W (.) KL(P_n || sg(P_c)) for the classification heads (softmax for segmentation, per-class
  Bernoulli for the heatmap), W (.) (y^_n - sg(y^_c))**2 for depth and boxes.
- L_cal = SmoothL1(log V_n, sg(log V_c) + alpha M), alpha = 3 for the cross-entropy heads and depth,
  4.6 for the focal-loss heatmap (SmoothL1 with beta = 1).
- L_percep = sum L_sup + lambda_con(e) sum L_con + lambda_cal(e) sum L_cal.

Reductions: dense terms are means over all head cells (a W-weighted mean still divides by the number of
cells, so supervision shrinks as damage grows); the sparse box regression uses CenterNet's
sum / num_pos, num_pos the number of object-centre cells (at least 1). The heatmap's L_het is dense
supervision of a sparse target and has two readings (``heatmap_het_reduction``, see
:func:`heatmap_het_loss`):

- ``"num_pos"``: the paper's literal sum(.) / af (Supplementary S4) over the whole term, focal / V
  and log V alike.
- ``"mean"`` (the default here, a deliberate departure from the literal reading): the focal
  supervision keeps sum / num_pos, the dense variance attenuation is a mean over cells like every
  other dense term. The literal reading weights the per-cell log V gradient by cells / num_pos
  against L_cal's 1 / cells (the tiny config's 64 x 64 heatmap holds about 11 object centres a
  frame: ~380x), so -log V summed over the empty cells swamps L_cal and pins V_det at its floor
  eps: in a 40-epoch LiDAR run on 160 synthetic scenes (the replication's setting) the last-epoch
  means were sup_det = -1542 against cal_det = 1.41, V_det's clean mean stayed at 0.0113
  (eps = 0.01), and its log(V_noisy / V_clean) inside the damage was 0.05 / 0.02 / -0.002 / 0.006
  for signal_drop / range_dropout / frustum_occlusion / local_speckle; the same training with
  ``"mean"`` gave 0.35 / 0.05 / 0.16 / 0.15, a clean mean of 0.048, and the same peak probability at
  object centres (0.35); see benchmarks/results/replication/FINDINGS.md. Both readings have the same
  stationary point V* = focal loss of the cell and the same gradient on the heatmap logits. The
  cost: V* is largest at object peaks, so an informative V_det makes the fusion stage's worst-case
  pooled LiDAR variance follow the objects (it falls when signal_drop removes them; FINDINGS.md).

Two more labelled options, both defaulting to the paper's letter:

- ``supervision_variance`` (the heatmap logits' supervision): ``"literal"`` is the paper's focal / V,
  whose gradient on the shared layers is amplified by 1 / V_det (about 1 / 0.05 in our runs, 5-10x
  L_cal's gradient there); ``"none"`` (alias ``"unweighted"``) supervises the logits with the focal
  loss alone, so the variance head is calibrated by its own attenuation term and L_cal; the
  variance attenuation a (sg(focal) / V + log V) is unchanged, so V* = focal of the cell still.
  The replication uses ``"none"`` as a labelled departure (benchmarks/replicate.py).
- ``cal_target`` (L_cal's target): ``"relative"`` is the paper's sg(log V_c) + alpha M, which has no
  anchor (a raised lambda_cal lets V_c and V_n climb together); ``"anchored"`` keeps the clean
  branch's spatial pattern but pins its scale to a frozen clean reference, per head
  sg(log V_c - log mean(V_c) + log n_ref) + alpha M, with n_ref the head's clean-validation mean
  measured once when Phase 2 begins (:func:`calibration_loss`).

Masks: M arrives at input resolution (N, H, W) and the heads sit at (H/4, W/4). :func:`resize_mask`
brings it there by area averaging: a head cell's M is the mean damage of the input pixels it covers,
which keeps K = 100 mean(M) unchanged when the sizes divide. ``mode="max"`` gives the worst-case
alternative. Label maps go to head resolution with :func:`resize_labels` (nearest).

Fusion: L_wp = mean_t(||y^_t - y_t||_1 / V_wp + 2 log V_wp), L_tb = mean over clean samples of
(t_rgb - 1/2)**2, L_fusion = L_wp + lambda_tb L_tb, lambda_tb = 0.5.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F

from corruptkit.torch.model.experts import CameraOutput, LidarOutput

__all__ = [
    "ALPHA_CE",
    "ALPHA_FOCAL",
    "CAL_TARGETS",
    "CameraTargets",
    "DEFAULT_CAL_TARGET",
    "DEFAULT_HEATMAP_HET_REDUCTION",
    "DEFAULT_SUPERVISION_VARIANCE",
    "HEATMAP_HET_REDUCTIONS",
    "SUPERVISION_VARIANCES",
    "normalise_supervision_variance",
    "LidarTargets",
    "calibration_loss",
    "camera_perception_loss",
    "centernet_focal_map",
    "consistency_bernoulli_kl",
    "consistency_kl",
    "consistency_sq",
    "fusion_loss",
    "heatmap_het_loss",
    "het_map",
    "laplace_nll",
    "lidar_perception_loss",
    "resize_labels",
    "resize_mask",
    "trust_balance_loss",
    "waypoint_loss",
]

#: alpha of L_cal for the cross-entropy (and depth) heads: a 20x variance ratio at M = 1.
ALPHA_CE = 3.0
#: alpha of L_cal for the focal-loss CenterNet heatmap: a 100x ratio at M = 1.
ALPHA_FOCAL = 4.6
HET_SCALE = 0.5
#: How the CenterNet heatmap's L_het is reduced (:func:`heatmap_het_loss`).
HEATMAP_HET_REDUCTIONS: tuple[str, ...] = ("num_pos", "mean")
#: The reference model's choice; ``"num_pos"`` is the paper's literal sum / af (see the module docstring).
DEFAULT_HEATMAP_HET_REDUCTION = "mean"
#: Whether the heatmap logits' focal supervision is divided by sg(V_det) (``"literal"``, the paper)
#: or not (``"none"``); ``"unweighted"`` is accepted as an alias of ``"none"``.
SUPERVISION_VARIANCES: tuple[str, ...] = ("literal", "none")
DEFAULT_SUPERVISION_VARIANCE = "literal"
_SUPERVISION_ALIASES = {"unweighted": "none"}
#: L_cal's target: the paper's ``"relative"`` sg(log V_c) + alpha M, or ``"anchored"`` to a frozen
#: clean reference scale (see the module docstring).
CAL_TARGETS: tuple[str, ...] = ("relative", "anchored")
DEFAULT_CAL_TARGET = "relative"


def normalise_supervision_variance(value: str) -> str:
    """``"literal"`` / ``"none"``, with ``"unweighted"`` read as ``"none"``.

    Raises:
        ValueError: any other value.
    """
    v = _SUPERVISION_ALIASES.get(value, value)
    if v not in SUPERVISION_VARIANCES:
        raise ValueError(f"supervision_variance must be one of {[*SUPERVISION_VARIANCES, *_SUPERVISION_ALIASES]}; got {value!r}")
    return v


# ----------------------------------------------------------------------------- masks and labels
def resize_mask(M: torch.Tensor, size: tuple[int, int], mode: str = "area") -> torch.Tensor:
    """Bring a damage mask (N, H, W) in [0, 1] to a head's (h, w).

    Args:
        M: (N, H, W) float mask at input resolution (or already at ``size``: returned as float).
        size: (h, w) of the head.
        mode: ``"area"`` (mean damage of the covered input pixels) or ``"max"`` (worst pixel).

    Raises:
        ValueError: ``M`` is not (N, H, W) or ``mode`` is unknown.
    """
    if not isinstance(M, torch.Tensor) or M.ndim != 3:
        got = tuple(M.shape) if isinstance(M, torch.Tensor) else type(M).__name__
        raise ValueError(f"M must be a tensor (N, H, W); got {got}")
    if mode not in ("area", "max"):
        raise ValueError(f"mode must be 'area' or 'max'; got {mode!r}")
    M = M.float()
    if tuple(M.shape[-2:]) == tuple(size):
        return M
    pool = F.adaptive_avg_pool2d if mode == "area" else F.adaptive_max_pool2d
    return pool(M[:, None], size)[:, 0]


def resize_labels(labels: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """Nearest resampling of an integer label map (N, H, W) to (N, h, w)."""
    if tuple(labels.shape[-2:]) == tuple(size):
        return labels
    return F.interpolate(labels[:, None].float(), size=size, mode="nearest")[:, 0].to(labels.dtype)


def _weights(W: torch.Tensor | None, like: torch.Tensor) -> torch.Tensor:
    return torch.ones_like(like) if W is None else W.to(like.dtype)


# ----------------------------------------------------------------------------- elementary terms
def het_map(ell: torch.Tensor, V: torch.Tensor, a: float = HET_SCALE) -> torch.Tensor:
    """Per-cell loss attenuation a (ell / V + log V) (eq. gnll); same shape as ``ell``."""
    return a * (ell / V + torch.log(V))


def laplace_nll(pred: torch.Tensor, target: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Per-element Laplace NLL |pred - target| / b + log b (Supplementary eq. S-lapnll)."""
    return (pred - target).abs() / b + torch.log(b)


def centernet_focal_map(logits: torch.Tensor, target: torch.Tensor, alpha: float = 2.0, beta: float = 4.0) -> torch.Tensor:
    """CenterNet's penalty-reduced focal loss per cell, summed over classes.

    ``-(1-p)^alpha log p`` where the Gaussian-splatted target is 1 (object centres) and
    ``-(1-y)^beta p^alpha log(1-p)`` elsewhere, p = sigmoid(logits) (Zhou et al., 2019).

    Args:
        logits: (N, K, h, w) heatmap logits. target: (N, K, h, w) in [0, 1].

    Returns:
        (N, h, w) focal loss per cell (not yet normalised).
    """
    log_p = F.logsigmoid(logits)
    log_1p = F.logsigmoid(-logits)
    p = log_p.exp()
    pos = target.eq(1).to(logits.dtype)
    pos_term = -((1 - p) ** alpha) * log_p * pos
    neg_term = -((1 - target) ** beta) * (p**alpha) * log_1p * (1 - pos)
    return (pos_term + neg_term).sum(1)


def consistency_kl(logits_n: torch.Tensor, logits_c: torch.Tensor, W: torch.Tensor | None = None) -> torch.Tensor:
    """W (.) KL(P_n || sg(P_c)) over a softmax class axis 1, mean over cells (eq. S-concls)."""
    log_pn = F.log_softmax(logits_n, dim=1)
    log_pc = F.log_softmax(logits_c.detach(), dim=1)
    kl = (log_pn.exp() * (log_pn - log_pc)).sum(1)
    return (_weights(W, kl) * kl).mean()


def consistency_bernoulli_kl(logits_n: torch.Tensor, logits_c: torch.Tensor, W: torch.Tensor | None = None) -> torch.Tensor:
    """W (.) KL(Bern(p_n) || sg(Bern(p_c))) summed over sigmoid classes (axis 1), mean over cells."""
    lc = logits_c.detach()
    pn = torch.sigmoid(logits_n)
    kl = pn * (F.logsigmoid(logits_n) - F.logsigmoid(lc)) + (1 - pn) * (F.logsigmoid(-logits_n) - F.logsigmoid(-lc))
    kl = kl.sum(1)
    return (_weights(W, kl) * kl).mean()


def consistency_sq(y_n: torch.Tensor, y_c: torch.Tensor, W: torch.Tensor | None = None) -> torch.Tensor:
    """W (.) (y^_n - sg(y^_c))**2, mean over all elements (eq. S-conreg).

    ``W`` is (N, h, w); for a multi-channel ``y`` (N, R, h, w) it is broadcast over channels.
    """
    sq = (y_n - y_c.detach()) ** 2
    if W is None:
        return sq.mean()
    W = W.to(sq.dtype)
    return ((W[:, None] if W.ndim == sq.ndim - 1 else W) * sq).mean()


def calibration_loss(V_n: torch.Tensor, V_c: torch.Tensor, M: torch.Tensor, alpha: float, anchor: float | None = None) -> torch.Tensor:
    """Cross-branch dense distillation SmoothL1(log V_n, log V_tgt), mean over cells (eq. calloss).

    Args:
        V_n, V_c: (N, h, w) noisy and clean variance of one head. M: (N, h, w) damage at the head.
        alpha: the head's log-ratio at M = 1.
        anchor: None for the paper's relative target log V_tgt = sg(log V_c) + alpha M; a positive
            clean reference scale n_ref for the anchored target
            log V_tgt = sg(log V_c - log mean(V_c) + log n_ref) + alpha M, which keeps the clean
            branch's pattern across cells but not its (drifting) overall scale.

    Raises:
        ValueError: ``anchor`` is not positive and finite.
    """
    log_c = torch.log(V_c).detach()
    if anchor is not None:
        if not (anchor > 0 and math.isfinite(anchor)):
            raise ValueError(f"anchor must be a positive finite clean reference scale; got {anchor!r}")
        log_c = log_c - torch.log(V_c.detach().mean()) + math.log(anchor)
    target = log_c + alpha * M.to(V_n.dtype)
    return F.smooth_l1_loss(torch.log(V_n), target)


def heatmap_het_loss(
    focal: torch.Tensor,
    V: torch.Tensor,
    num_pos: float | torch.Tensor,
    W: torch.Tensor | None = None,
    reduction: str = DEFAULT_HEATMAP_HET_REDUCTION,
    a: float = HET_SCALE,
    supervision_variance: str = DEFAULT_SUPERVISION_VARIANCE,
) -> torch.Tensor:
    """The CenterNet heatmap's heteroscedastic term a (focal / V + log V), W-weighted, as a scalar.

    ``reduction="num_pos"`` is the paper's literal CenterNet normalisation (Supplementary S4)::

        sum_cells W a (focal / V + log V) / num_pos

    ``reduction="mean"`` keeps that normalisation for the focal supervision of the logits and reduces
    the variance attenuation as the dense term it is, a mean over the C cells::

        sum_cells W a focal / sg(V) / num_pos  +  mean_cells W a (sg(focal) / V + log V)

    Its gradient on the logits (through ``focal``) is exactly the literal one, and its gradient on V
    is the literal one times num_pos / C, so the stationary point V* = focal of each cell is the same;
    only the weight of the V gradient against the other dense terms (L_cal above all, itself a mean
    over cells) changes, from C / num_pos times theirs to equal.

    ``supervision_variance="none"`` drops the 1 / V factor from the logits' supervision and keeps the
    variance attenuation of the chosen reduction, whose V gradient is unchanged::

        sum_cells W a focal / num_pos  +  R(W a (sg(focal) / V + log V))

    with R = sum / num_pos (``"num_pos"``) or the mean over cells (``"mean"``).

    Args:
        focal: (N, h, w) focal loss per cell (:func:`centernet_focal_map`).
        V: (N, h, w) positive heatmap variance V_det.
        num_pos: number of object-centre cells (already clamped to >= 1).
        W: (N, h, w) trust weights 1 - M of a noisy branch; None for the clean branch.
        reduction: one of :data:`HEATMAP_HET_REDUCTIONS`.
        supervision_variance: one of :data:`SUPERVISION_VARIANCES` (or ``"unweighted"``).

    Raises:
        ValueError: unknown ``reduction`` or ``supervision_variance``.
    """
    if reduction not in HEATMAP_HET_REDUCTIONS:
        raise ValueError(f"heatmap_het_reduction must be one of {list(HEATMAP_HET_REDUCTIONS)}; got {reduction!r}")
    weighted = normalise_supervision_variance(supervision_variance) == "literal"
    w = _weights(W, focal)
    if weighted and reduction == "num_pos":
        return (w * het_map(focal, V, a)).sum() / num_pos
    supervision = (w * (a * focal / V.detach() if weighted else a * focal)).sum() / num_pos
    att = w * het_map(focal.detach(), V, a)
    attenuation = att.sum() / num_pos if reduction == "num_pos" else att.mean()
    return supervision + attenuation


def _sup(het_c: torch.Tensor, het_n: torch.Tensor | None, W: torch.Tensor | None, lambda_sup: float, norm: float | torch.Tensor | None) -> torch.Tensor:
    # L_sup = L_het(clean) + lambda_sup W (.) L_het(noisy), each reduced the same way
    def reduce(x: torch.Tensor) -> torch.Tensor:
        return x.mean() if norm is None else x.sum() / norm

    loss = reduce(het_c)
    if het_n is not None:
        loss = loss + lambda_sup * reduce(_weights(W, het_n) * het_n)
    return loss


# ----------------------------------------------------------------------------- perception
@dataclass
class CameraTargets:
    """Camera labels at head resolution: seg (N, h, w) int64 class ids, depth (N, h, w) in [0, 1]."""

    seg: torch.Tensor
    depth: torch.Tensor


@dataclass
class LidarTargets:
    """LiDAR labels at head resolution.

    Attributes:
        bev: (N, h, w) int64 BEV classes.
        heatmap: (N, K, h, w) Gaussian-splatted centre heatmap in [0, 1] (1 exactly at centres).
        boxes: (N, R, h, w) regression targets, read where ``heatmap`` has a centre.
    """

    bev: torch.Tensor
    heatmap: torch.Tensor
    boxes: torch.Tensor


def _branch_masks(M: torch.Tensor | None, size: tuple[int, int], mode: str) -> tuple[torch.Tensor | None, torch.Tensor | None]:
    if M is None:
        return None, None
    Mh = resize_mask(M, size, mode)
    return Mh, 1.0 - Mh


def camera_perception_loss(
    clean: CameraOutput,
    targets: CameraTargets,
    noisy: CameraOutput | None = None,
    M: torch.Tensor | None = None,
    *,
    lambda_con: float = 0.0,
    lambda_cal: float = 0.0,
    lambda_sup: float = 1.0,
    mask_mode: str = "area",
    cal_anchor: dict[str, float] | None = None,
) -> dict[str, torch.Tensor]:
    """L_percep of the camera expert, T_rgb = {seg, dep} (eq. totalpercep).

    Args:
        clean: predictions of the clean half (or of the single Phase-1 branch).
        targets: labels at head resolution.
        noisy: predictions of the noisy half of a [clean | noisy] batch; None in Phase 1.
        M: (N, H, W) damage masks of the noisy half (any resolution; resized by ``mask_mode``).
        lambda_con, lambda_cal: the curriculum weights of the epoch.
        cal_anchor: None (the paper's relative L_cal target) or the clean reference scales
            ``{"seg_rgb": n, "dep": n}`` of the anchored target (:func:`calibration_loss`).

    Returns:
        dict with ``total`` and each term: ``sup_seg``, ``sup_dep``, ``con_seg``, ``con_dep``,
        ``cal_seg``, ``cal_dep`` (the latter four are zero without a noisy branch).
    """
    size = tuple(clean.seg_logits.shape[-2:])
    if noisy is not None and M is None:
        raise ValueError("M must be given with a noisy branch (the noisy half's damage masks (N, H, W))")
    Mh, W = _branch_masks(M, size, mask_mode)

    def het_seg(out: CameraOutput) -> torch.Tensor:
        return het_map(F.cross_entropy(out.seg_logits, targets.seg, reduction="none"), out.V_seg)

    def het_dep(out: CameraOutput) -> torch.Tensor:
        return het_map((out.depth - targets.depth) ** 2, out.V_dep)

    terms = {
        "sup_seg": _sup(het_seg(clean), het_seg(noisy) if noisy is not None else None, W, lambda_sup, None),
        "sup_dep": _sup(het_dep(clean), het_dep(noisy) if noisy is not None else None, W, lambda_sup, None),
    }
    zero = clean.V_seg.new_zeros(())
    if noisy is not None:
        terms["con_seg"] = consistency_kl(noisy.seg_logits, clean.seg_logits, W)
        terms["con_dep"] = consistency_sq(noisy.depth, clean.depth, W)
        anchor = cal_anchor or {}
        terms["cal_seg"] = calibration_loss(noisy.V_seg, clean.V_seg, Mh, ALPHA_CE, anchor.get("seg_rgb"))
        terms["cal_dep"] = calibration_loss(noisy.V_dep, clean.V_dep, Mh, ALPHA_CE, anchor.get("dep"))
    else:
        terms.update(con_seg=zero, con_dep=zero, cal_seg=zero, cal_dep=zero)
    terms["total"] = (
        terms["sup_seg"] + terms["sup_dep"]
        + lambda_con * (terms["con_seg"] + terms["con_dep"])
        + lambda_cal * (terms["cal_seg"] + terms["cal_dep"])
    )
    return terms


def lidar_perception_loss(
    clean: LidarOutput,
    targets: LidarTargets,
    noisy: LidarOutput | None = None,
    M: torch.Tensor | None = None,
    *,
    lambda_con: float = 0.0,
    lambda_cal: float = 0.0,
    lambda_sup: float = 1.0,
    mask_mode: str = "area",
    heatmap_het_reduction: str = DEFAULT_HEATMAP_HET_REDUCTION,
    supervision_variance: str = DEFAULT_SUPERVISION_VARIANCE,
    cal_anchor: dict[str, float] | None = None,
) -> dict[str, torch.Tensor]:
    """L_percep of the LiDAR expert, T_lid = {bev, det} (eq. totalpercep).

    The detection task is the heatmap (focal L_het with V_det, reduced by ``heatmap_het_reduction``:
    ``"mean"`` by default, ``"num_pos"`` for the paper's literal sum / af; see
    :func:`heatmap_het_loss`) plus the box regression (Laplace NLL with V_box at centre cells,
    sum / num_pos); its consistency term covers both, its calibration term the dense V_det
    (alpha = 4.6). ``supervision_variance`` says whether the heatmap logits' focal supervision is
    divided by sg(V_det) (``"literal"``) or not (``"none"``); ``cal_anchor`` as for the camera, with
    keys ``"seg_lid"`` and ``"det"``.

    Returns:
        dict with ``total``, ``sup_bev``, ``sup_det``, ``con_bev``, ``con_det``, ``cal_bev``, ``cal_det``.
    """
    size = tuple(clean.bev_logits.shape[-2:])
    if noisy is not None and M is None:
        raise ValueError("M must be given with a noisy branch (the noisy half's damage masks (N, H, W))")
    if heatmap_het_reduction not in HEATMAP_HET_REDUCTIONS:
        raise ValueError(f"heatmap_het_reduction must be one of {list(HEATMAP_HET_REDUCTIONS)}; got {heatmap_het_reduction!r}")
    supervision_variance = normalise_supervision_variance(supervision_variance)
    Mh, W = _branch_masks(M, size, mask_mode)
    centres = targets.heatmap.eq(1).any(1).to(clean.boxes.dtype)  # (N, h, w)
    num_pos = targets.heatmap.eq(1).sum().clamp(min=1).to(clean.boxes.dtype)

    def het_bev(out: LidarOutput) -> torch.Tensor:
        return het_map(F.cross_entropy(out.bev_logits, targets.bev, reduction="none"), out.V_bev)

    def sup_det(out: LidarOutput, W_: torch.Tensor | None) -> torch.Tensor:
        focal = centernet_focal_map(out.heatmap, targets.heatmap)
        heat = heatmap_het_loss(focal, out.V_det, num_pos, W_, heatmap_het_reduction, supervision_variance=supervision_variance)
        box = laplace_nll(out.boxes, targets.boxes, out.V_box).sum(1) * centres
        return heat + (_weights(W_, box) * box).sum() / num_pos

    det = sup_det(clean, None)
    if noisy is not None:
        det = det + lambda_sup * sup_det(noisy, W)
    terms = {
        "sup_bev": _sup(het_bev(clean), het_bev(noisy) if noisy is not None else None, W, lambda_sup, None),
        "sup_det": det,
    }
    zero = clean.V_bev.new_zeros(())
    if noisy is not None:
        box_con = ((noisy.boxes - clean.boxes.detach()) ** 2).sum(1) * centres * W
        terms["con_bev"] = consistency_kl(noisy.bev_logits, clean.bev_logits, W)
        terms["con_det"] = consistency_bernoulli_kl(noisy.heatmap, clean.heatmap, W) + box_con.sum() / num_pos
        anchor = cal_anchor or {}
        terms["cal_bev"] = calibration_loss(noisy.V_bev, clean.V_bev, Mh, ALPHA_CE, anchor.get("seg_lid"))
        terms["cal_det"] = calibration_loss(noisy.V_det, clean.V_det, Mh, ALPHA_FOCAL, anchor.get("det"))
    else:
        terms.update(con_bev=zero, con_det=zero, cal_bev=zero, cal_det=zero)
    terms["total"] = (
        terms["sup_bev"] + terms["sup_det"]
        + lambda_con * (terms["con_bev"] + terms["con_det"])
        + lambda_cal * (terms["cal_bev"] + terms["cal_det"])
    )
    return terms


# ----------------------------------------------------------------------------- fusion
def waypoint_loss(waypoints: torch.Tensor, target: torch.Tensor, V_wp: torch.Tensor) -> torch.Tensor:
    """L_wp = mean over batch and t of ||y^_t - y_t||_1 / V_wp + 2 log V_wp (eq. wpnll).

    Args:
        waypoints, target: (B, T, 2). V_wp: (B,) positive Laplace scale shared by all steps.
    """
    if waypoints.shape != target.shape or waypoints.ndim != 3 or V_wp.shape != waypoints.shape[:1]:
        raise ValueError(f"waypoints and target must be (B, T, 2) and V_wp (B,); got {tuple(waypoints.shape)}, {tuple(target.shape)}, {tuple(V_wp.shape)}")
    l1 = (waypoints - target).abs().sum(-1)  # (B, T)
    return (l1 / V_wp[:, None] + 2.0 * torch.log(V_wp)[:, None]).mean()


def trust_balance_loss(trust: torch.Tensor, clean: torch.Tensor) -> torch.Tensor:
    """L_tb = mean over clean samples of (t_rgb - 1/2)**2; zero (still in the graph) without any.

    Args:
        trust: (B, 2) softmax trust before the floor, ordered (rgb, lid).
        clean: (B,) bool, True where neither modality was corrupted (beta_rgb = beta_lid = 0).
    """
    sel = clean.to(torch.bool)
    if not bool(sel.any()):
        return trust.sum() * 0.0
    return ((trust[sel, 0] - 0.5) ** 2).mean()


def fusion_loss(
    waypoints: torch.Tensor,
    target: torch.Tensor,
    V_wp: torch.Tensor,
    trust: torch.Tensor,
    faults: torch.Tensor,
    *,
    lambda_tb: float = 0.5,
) -> dict[str, torch.Tensor]:
    """L_fusion = L_wp + lambda_tb L_tb (eq. S-fusionloss).

    Args:
        faults: (B, 2) fault flags (beta_rgb, beta_lid); a sample is clean when both are 0.

    Returns:
        dict with ``total``, ``wp`` and ``tb``.
    """
    wp = waypoint_loss(waypoints, target, V_wp)
    tb = trust_balance_loss(trust, ~faults.to(torch.bool).any(1))
    return {"total": wp + lambda_tb * tb, "wp": wp, "tb": tb}
