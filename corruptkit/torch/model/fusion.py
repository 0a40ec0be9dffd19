"""Variance-guided spatial attention fusion (main paper III-E, Supplementary S5).

The four dense reliability maps of the experts are made comparable by frozen clean-data scalar
normalisers and summed per modality (eq. vsum), max-pooled onto each modality's own feature grid
(eq. vpool: 5 x 22 for the camera, 8 x 8 for the LiDAR), and turned into attention by two mechanisms
with independent gains: a per-cell local gate and a cross-modal trust softmax over each map's lower
quartile. The two grids never need to match: the local gate acts on each modality's own grid and the
trust softmax only compares the two scalar quartiles, which is how the paper combines them.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from corruptkit.torch.config import ATTENTION_CONFIGS, VGSAFConfig
from corruptkit.torch.model.experts import CameraOutput, LidarOutput
from corruptkit.torch.model.heads import SystemicHead, WaypointGRU

__all__ = ["FusionOutput", "VGSAFFusion", "pool_variance", "variance_guided_attention", "NORMALISER_NAMES"]

#: Order of the normaliser buffer: n^{seg,rgb}, n^{dep}, n^{seg,lid}, n^{det}.
NORMALISER_NAMES: tuple[str, ...] = ("seg_rgb", "dep", "seg_lid", "det")


def _check_vbar(Vbar: torch.Tensor, name: str) -> None:
    if not isinstance(Vbar, torch.Tensor) or Vbar.ndim != 3 or not Vbar.is_floating_point():
        got = f"{Vbar.dtype} {tuple(Vbar.shape)}" if isinstance(Vbar, torch.Tensor) else type(Vbar).__name__
        raise ValueError(f"{name} must be a float tensor (B, h, w); got {got}")


def _lower_quartile(Vbar: torch.Tensor) -> torch.Tensor:
    # Q0.25 over the h * w cells with linear interpolation; torch.quantile takes float32/64 only, so
    # half-precision maps (autocast) are summarised in float32
    flat = Vbar.flatten(1)
    if flat.dtype not in (torch.float32, torch.float64):
        flat = flat.float()
    return torch.quantile(flat, 0.25, dim=1)


def variance_guided_attention(
    Vbar_rgb: torch.Tensor,
    Vbar_lid: torch.Tensor,
    gamma_loc: torch.Tensor,
    gamma_tru: torch.Tensor,
    tau: float = 0.15,
    config: str = "full",
    *,
    eta_floor: float = 1e-4,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The hybrid attention of VG-SAF as a pure function.

    With eta = softplus(gamma) + 1e-4 (eq. S-gammasp), the local gate is A_loc_m = exp(-eta_loc_m Vbar_m)
    (eq. Aloc), the trust is t = softmax([-eta_tru_rgb Q0.25(Vbar_rgb), -eta_tru_lid Q0.25(Vbar_lid)])
    (eq. trust, linear-interpolated quartile over the h * w cells), the floored trust is
    t~ = tau + (1 - 2 tau) t (eq. S-trustfloor), and the attention is A_m = t~_m A_loc_m (eq. Atotal).
    ``config`` selects the paper's ablation settings A_m in {1, A_loc_m, t_m, t_m A_loc_m}
    (section IV-C): ``"none"``, ``"local"``, ``"trust"`` and ``"full"``; the trust factor is the floored
    t~_m in both "trust" and "full", so "full" is exactly eq. Atotal.

    Args:
        Vbar_rgb: (B, h_I, w_I) pooled camera variance, >= 0.
        Vbar_lid: (B, h_B, w_B) pooled LiDAR variance; its grid may differ from the camera's.
        gamma_loc: (2,) unconstrained local-gate logits, ordered (rgb, lid).
        gamma_tru: (2,) unconstrained trust logits, ordered (rgb, lid).
        tau: trust floor in [0, 0.5).
        config: ``"none"`` | ``"local"`` | ``"trust"`` | ``"full"``.
        eta_floor: the positive floor added to the softplus gains.

    Returns:
        (A_rgb (B, h_I, w_I), A_lid (B, h_B, w_B), t (B, 2)), with t the softmax trust before the
        floor, ordered (rgb, lid); t is computed (and differentiable) in every configuration.

    Raises:
        ValueError: wrong shapes, batch sizes that differ, tau outside [0, 0.5) or an unknown config.
    """
    _check_vbar(Vbar_rgb, "Vbar_rgb")
    _check_vbar(Vbar_lid, "Vbar_lid")
    if Vbar_rgb.shape[0] != Vbar_lid.shape[0]:
        raise ValueError(f"Vbar_rgb and Vbar_lid must have the same batch size; got {Vbar_rgb.shape[0]} and {Vbar_lid.shape[0]}")
    for name, g in (("gamma_loc", gamma_loc), ("gamma_tru", gamma_tru)):
        if not isinstance(g, torch.Tensor) or tuple(g.shape) != (2,):
            got = tuple(g.shape) if isinstance(g, torch.Tensor) else type(g).__name__
            raise ValueError(f"{name} must be a tensor of shape (2,) ordered (rgb, lid); got {got}")
    if not 0.0 <= tau < 0.5:
        raise ValueError(f"tau must be in [0, 0.5); got {tau}")
    if config not in ATTENTION_CONFIGS:
        raise ValueError(f"config must be one of {ATTENTION_CONFIGS}; got {config!r}")

    eta_loc = F.softplus(gamma_loc) + eta_floor
    eta_tru = F.softplus(gamma_tru) + eta_floor
    quartiles = torch.stack([_lower_quartile(Vbar_rgb), _lower_quartile(Vbar_lid)], dim=1)
    t = torch.softmax(-eta_tru * quartiles, dim=1)
    t_floor = tau + (1.0 - 2.0 * tau) * t

    attention = []
    for m, Vbar in enumerate((Vbar_rgb, Vbar_lid)):
        if config in ("local", "full"):
            A = torch.exp(-eta_loc[m] * Vbar)
        else:
            A = torch.ones_like(Vbar)
        if config in ("trust", "full"):
            A = t_floor[:, m, None, None] * A
        attention.append(A)
    return attention[0], attention[1], t


def pool_variance(V: torch.Tensor, grid: tuple[int, int]) -> torch.Tensor:
    """Worst-case max-pool of a dense variance map (B, H, W) onto a feature grid (B, h, w) (eq. vpool).

    Adaptive pooling, so it is the plain ``H/h x W/w`` max-pool where the sizes divide (40 x 176 ->
    5 x 22 and 64 x 64 -> 8 x 8 use 8 x 8 windows) and still covers every cell where they do not.
    """
    return F.adaptive_max_pool2d(V[:, None], grid)[:, 0]


@dataclass
class FusionOutput:
    """Fusion-stage outputs for B samples.

    Attributes:
        waypoints: (B, T, 2) in the ego frame.
        V_wp: (B,) trajectory-level Laplace scale.
        trust: (B, 2) softmax trust (t_rgb, t_lid) before the floor.
        trust_floored: (B, 2) t~ = tau + (1 - 2 tau) t.
        A_rgb / A_lid: (B, h, w) attention on each feature grid.
        Vbar_rgb / Vbar_lid: (B, h, w) pooled normalised variance.
        V_rgb / V_lid: (B, H/4, W/4) normalised summed variance before pooling (eq. vsum).
        z_fuse: (B, C) fused representation.
    """

    waypoints: torch.Tensor
    V_wp: torch.Tensor
    trust: torch.Tensor
    trust_floored: torch.Tensor
    A_rgb: torch.Tensor
    A_lid: torch.Tensor
    Vbar_rgb: torch.Tensor
    Vbar_lid: torch.Tensor
    V_rgb: torch.Tensor
    V_lid: torch.Tensor
    z_fuse: torch.Tensor


class VGSAFFusion(nn.Module):
    """Normalisers, the four attention gains, FFN_fuse, the waypoint GRU and the systemic head."""

    def __init__(self, cfg: VGSAFConfig) -> None:
        super().__init__()
        C = cfg.features
        self.gamma_loc = nn.Parameter(torch.empty(2))
        self.gamma_tru = nn.Parameter(torch.empty(2))
        # frozen scalars (eq. vsum): a buffer, so it is saved with the model and never trained
        self.register_buffer("normalisers", torch.empty(4))
        self.ffn_fuse = nn.Sequential(nn.Linear(2 * C, C), nn.ReLU(inplace=True), nn.Linear(C, C))
        self.waypoint_head = WaypointGRU(C, cfg.gru_hidden, cfg.waypoints)
        self.systemic_head = SystemicHead(C, cfg.systemic_hidden, cfg.v_eps)
        self.tau = cfg.tau
        self.eta_floor = cfg.eta_floor
        self.attention = cfg.attention
        self.gamma_init = cfg.gamma_init

    def reset_parameters(self, generator: torch.Generator | None = None) -> None:
        with torch.no_grad():
            self.gamma_loc.fill_(self.gamma_init)
            self.gamma_tru.fill_(self.gamma_init)
            self.normalisers.fill_(1.0)

    def set_normalisers(self, seg_rgb: float, dep: float, seg_lid: float, det: float) -> None:
        """Set the clean-data means n^{seg,rgb}, n^{dep}, n^{seg,lid}, n^{det} (frozen afterwards).

        Raises:
            ValueError: a value that is not a positive finite number.
        """
        values = {"seg_rgb": seg_rgb, "dep": dep, "seg_lid": seg_lid, "det": det}
        for name, v in values.items():
            try:
                value = float(v)
            except (TypeError, ValueError):
                value = float("nan")
            if not (0.0 < value < float("inf")):
                raise ValueError(f"normaliser {name} must be a positive finite number; got {v!r}")
        with torch.no_grad():
            self.normalisers.copy_(torch.tensor([float(values[n]) for n in NORMALISER_NAMES]))

    def get_normalisers(self) -> dict[str, float]:
        """The current normalisers by name."""
        return {n: float(v) for n, v in zip(NORMALISER_NAMES, self.normalisers.tolist(), strict=True)}

    def forward(
        self, camera: CameraOutput, lidar: LidarOutput, goal: torch.Tensor, attention: str | None = None
    ) -> FusionOutput:
        n = self.normalisers
        V_rgb = camera.V_seg / n[0] + camera.V_dep / n[1]
        V_lid = lidar.V_bev / n[2] + lidar.V_det / n[3]
        Vbar_rgb = pool_variance(V_rgb, tuple(camera.features.shape[-2:]))
        Vbar_lid = pool_variance(V_lid, tuple(lidar.features.shape[-2:]))
        A_rgb, A_lid, t = variance_guided_attention(
            Vbar_rgb,
            Vbar_lid,
            self.gamma_loc,
            self.gamma_tru,
            tau=self.tau,
            config=self.attention if attention is None else attention,
            eta_floor=self.eta_floor,
        )
        pooled = torch.cat(
            [(A_rgb[:, None] * camera.features).mean((2, 3)), (A_lid[:, None] * lidar.features).mean((2, 3))], dim=1
        )
        z = self.ffn_fuse(pooled)
        return FusionOutput(
            waypoints=self.waypoint_head(z, goal),
            V_wp=self.systemic_head(z, Vbar_rgb, Vbar_lid),
            trust=t,
            trust_floored=self.tau + (1.0 - 2.0 * self.tau) * t,
            A_rgb=A_rgb,
            A_lid=A_lid,
            Vbar_rgb=Vbar_rgb,
            Vbar_lid=Vbar_lid,
            V_rgb=V_rgb,
            V_lid=V_lid,
            z_fuse=z,
        )
