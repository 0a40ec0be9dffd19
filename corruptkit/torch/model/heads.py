"""Decoder pieces: the feature pyramid, task heads with a reliability output, the waypoint GRU and
the systemic-uncertainty head (Supplementary S2-B to S2-D)."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from corruptkit.torch.model.backbone import ConvBN

__all__ = ["FeaturePyramid", "TaskHead", "WaypointGRU", "SystemicHead", "positive_scale"]


def positive_scale(rho: torch.Tensor, eps: float) -> torch.Tensor:
    """V = softplus(rho) + eps: smooth, positive, asymptotically linear (Supplementary eq. S2)."""
    return F.softplus(rho) + eps


class FeaturePyramid(nn.Module):
    """Top-down pyramid over the three finer backbone stages (strides 16, 8, 4).

    The deepest stage is first projected to the expert's feature width C (the map the fusion stage
    gates); the pyramid starts from that projection, adds 1 x 1 laterals of the finer stages after
    nearest upsampling, and smooths each level with a 3 x 3 conv. For a 256 x 256 BEV the levels are
    16 x 16, 32 x 32 and 64 x 64.
    """

    def __init__(self, stage_widths: tuple[int, ...], features: int, channels: int) -> None:
        super().__init__()
        self.project = ConvBN(stage_widths[-1], features, 1)
        self.top = nn.Conv2d(features, channels, 1)
        finer = stage_widths[-4:-1][::-1]  # strides 16, 8, 4
        self.laterals = nn.ModuleList(nn.Conv2d(w, channels, 1) for w in finer)
        self.smooth = nn.ModuleList(ConvBN(channels, channels, 3) for _ in finer)

    def forward(self, feats: list[torch.Tensor]) -> tuple[torch.Tensor, list[torch.Tensor]]:
        """Returns (f, levels): f (B, C, h, w) and the pyramid levels, coarsest first."""
        f = self.project(feats[-1])
        x = self.top(f)
        levels = []
        for lateral, smooth, skip in zip(self.laterals, self.smooth, feats[-2::-1], strict=False):
            x = F.interpolate(x, size=skip.shape[-2:], mode="nearest") + lateral(skip)
            x = smooth(x)
            levels.append(x)
        return f, levels


class TaskHead(nn.Module):
    """A shared decoder body and one 1 x 1 output conv carrying both the prediction and rho.

    Prediction and reliability come from the same body, so the two maps are spatially aligned.
    """

    def __init__(self, cin: int, hidden: int, n_pred: int, n_rho: int, pred_bias: float = 0.0) -> None:
        super().__init__()
        self.body = ConvBN(cin, hidden, 3)
        self.out = nn.Conv2d(hidden, n_pred + n_rho, 1)
        self.n_pred = n_pred
        self.pred_bias = pred_bias

    def reset_parameters(self, generator: torch.Generator | None = None) -> None:
        # the children are initialised already; only the prediction bias gets its prior here
        with torch.no_grad():
            self.out.bias[: self.n_pred].fill_(self.pred_bias)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Returns (prediction (B, n_pred, H, W), rho (B, n_rho, H, W))."""
        y = self.out(self.body(x))
        return y[:, : self.n_pred], y[:, self.n_pred :]


class WaypointGRU(nn.Module):
    """Autoregressive waypoint decoder of TransFuser (Supplementary eq. S4-S6).

    h_0 = MLP_wp(z); h_t = GRU([y_{t-1}; p], h_{t-1}); y_t = y_{t-1} + W_o h_t, with y_0 = 0 and p the
    navigation goal in the ego frame.
    """

    def __init__(self, features: int, hidden: int, steps: int) -> None:
        super().__init__()
        self.init_state = nn.Sequential(nn.Linear(features, 2 * hidden), nn.ReLU(inplace=True), nn.Linear(2 * hidden, hidden))
        self.gru = nn.GRUCell(4, hidden)
        self.readout = nn.Linear(hidden, 2)
        self.steps = steps

    def forward(self, z: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        """z (B, C), goal (B, 2) -> waypoints (B, T, 2)."""
        h = self.init_state(z)
        y = z.new_zeros(z.shape[0], 2)
        out = []
        for _ in range(self.steps):
            h = self.gru(torch.cat([y, goal], dim=1), h)
            y = y + self.readout(h)
            out.append(y)
        return torch.stack(out, dim=1)


class SystemicHead(nn.Module):
    """V_wp = softplus(MLP([z; max Vbar_rgb; max Vbar_lid])) + eps (main paper eq. Vwp)."""

    def __init__(self, features: int, hidden: int, eps: float) -> None:
        super().__init__()
        self.mlp = nn.Sequential(nn.Linear(features + 2, hidden), nn.ReLU(inplace=True), nn.Linear(hidden, 1))
        self.eps = eps

    def forward(self, z: torch.Tensor, Vbar_rgb: torch.Tensor, Vbar_lid: torch.Tensor) -> torch.Tensor:
        """z (B, C), Vbar_* (B, h, w) -> V_wp (B,)."""
        worst = torch.stack([Vbar_rgb.flatten(1).amax(1), Vbar_lid.flatten(1).amax(1)], dim=1)
        return positive_scale(self.mlp(torch.cat([z, worst], dim=1))[:, 0], self.eps)
