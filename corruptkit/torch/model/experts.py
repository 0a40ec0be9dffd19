"""The two uncertainty-aware perception experts (main paper III-B/III-D, Supplementary S2-B/C).

Each expert is a RegNetY backbone, a feature pyramid and task heads on its finest level (stride 4:
40 x 176 for a 160 x 704 frame, 64 x 64 for a 256 x 256 BEV). Every head predicts an unconstrained
rho next to its output and turns it into a positive reliability scale:

- camera: 7-class segmentation with V_seg = softplus(rho) + 1e-2, and a normalised depth in (0, 1)
  (a sigmoid) with sigma = 0.05 + softplus(rho), V_dep = sigma**2;
- LiDAR: 3-class BEV segmentation with V_bev = softplus(rho) + 1e-2, and a CenterNet detector: a
  heatmap (logits; the focal loss applies the sigmoid) with V_det = softplus(rho) + 1e-2, and box
  regression (offset 2, size 2, yaw sin/cos 2) with per-channel Laplace scales b = softplus(rho) + 1e-2.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import TypeVar

import torch
from torch import nn

from corruptkit.torch.config import VGSAFConfig
from corruptkit.torch.model.backbone import RegNetY
from corruptkit.torch.model.heads import FeaturePyramid, TaskHead, positive_scale

__all__ = ["CameraExpert", "CameraOutput", "LidarExpert", "LidarOutput", "split_batch"]

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
#: CenterNet's heatmap bias, sigmoid(-2.19) = 0.1, so the focal loss starts stable.
HEATMAP_PRIOR_BIAS = -2.19

_T = TypeVar("_T")


def split_batch(out: _T, n: int) -> tuple[_T, _T]:
    """Split every tensor field of an output record after the first ``n`` samples.

    With a [clean | noisy] batch of 2N frames, ``clean, noisy = split_batch(out, N)``.
    """
    fields = dataclasses.fields(out)  # type: ignore[arg-type]
    first = {f.name: getattr(out, f.name)[:n] for f in fields}
    rest = {f.name: getattr(out, f.name)[n:] for f in fields}
    return type(out)(**first), type(out)(**rest)  # type: ignore[call-arg]


@dataclass
class CameraOutput:
    """Camera expert predictions for B frames of H x W; heads at (h, w) = (H/4, W/4).

    Attributes:
        features: f_rgb (B, C, H/32, W/32), the map the fusion gates.
        seg_logits: (B, seg_classes, h, w).
        V_seg: (B, h, w) segmentation reliability scale.
        depth: (B, h, w) normalised depth in (0, 1).
        V_dep: (B, h, w) depth variance sigma**2.
    """

    features: torch.Tensor
    seg_logits: torch.Tensor
    V_seg: torch.Tensor
    depth: torch.Tensor
    V_dep: torch.Tensor


@dataclass
class LidarOutput:
    """LiDAR expert predictions for B BEVs of H x W; heads at (h, w) = (H/4, W/4).

    Attributes:
        features: f_lid (B, C, H/32, W/32).
        bev_logits: (B, bev_classes, h, w).
        V_bev: (B, h, w) BEV segmentation reliability scale.
        heatmap: (B, det_classes, h, w) CenterNet heatmap logits.
        V_det: (B, h, w) detection reliability scale.
        boxes: (B, box_channels, h, w) regression at every cell (read at object centres).
        V_box: (B, box_channels, h, w) Laplace scales of the regression.
    """

    features: torch.Tensor
    bev_logits: torch.Tensor
    V_bev: torch.Tensor
    heatmap: torch.Tensor
    V_det: torch.Tensor
    boxes: torch.Tensor
    V_box: torch.Tensor


def _check_input(x: torch.Tensor, name: str, channels: int, stride: int) -> None:
    if not isinstance(x, torch.Tensor):
        raise TypeError(f"{name} must be a torch.Tensor (B, {channels}, H, W); got {type(x).__name__}")
    if x.ndim != 4 or x.shape[1] != channels or not x.is_floating_point():
        raise ValueError(f"{name} must be float (B, {channels}, H, W); got {x.dtype} {tuple(x.shape)}")
    if x.shape[2] % stride or x.shape[3] % stride:
        raise ValueError(f"{name} height and width must be multiples of {stride}; got {tuple(x.shape[2:])}")


class CameraExpert(nn.Module):
    """RegNetY + pyramid + segmentation and depth heads. Input: RGB float (B, 3, H, W) in [0, 1]."""

    def __init__(self, cfg: VGSAFConfig) -> None:
        super().__init__()
        self.backbone = RegNetY(cfg.backbone, in_chans=3)
        self.fpn = FeaturePyramid(cfg.backbone.widths, cfg.features, cfg.fpn_channels)
        self.seg = TaskHead(cfg.fpn_channels, cfg.head_channels, cfg.seg_classes, 1)
        self.dep = TaskHead(cfg.fpn_channels, cfg.head_channels, 1, 1)
        self.register_buffer("mean", torch.empty(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.empty(1, 3, 1, 1), persistent=False)
        self.normalise = cfg.normalise_rgb
        self.v_eps = cfg.v_eps
        self.sigma_min = cfg.sigma_min
        self.stride = cfg.backbone.stride

    def reset_parameters(self, generator: torch.Generator | None = None) -> None:
        self.mean.copy_(torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1))
        self.std.copy_(torch.tensor(IMAGENET_STD).view(1, 3, 1, 1))

    def forward(self, rgb: torch.Tensor) -> CameraOutput:
        _check_input(rgb, "rgb", 3, self.stride)
        # contiguous NCHW: a permuted (channels-last) view of an HWC batch has been seen to corrupt
        # the heap in torch 2.13's CPU backward of strided 1 x 1 convolutions
        x = (rgb - self.mean) / self.std if self.normalise else rgb
        x = x.contiguous()
        f, levels = self.fpn(self.backbone(x))
        seg_logits, rho_seg = self.seg(levels[-1])
        depth, rho_dep = self.dep(levels[-1])
        sigma = self.sigma_min + torch.nn.functional.softplus(rho_dep[:, 0])
        return CameraOutput(
            features=f,
            seg_logits=seg_logits,
            V_seg=positive_scale(rho_seg[:, 0], self.v_eps),
            depth=torch.sigmoid(depth[:, 0]),
            V_dep=sigma * sigma,
        )


class LidarExpert(nn.Module):
    """RegNetY (2-channel stem) + pyramid + BEV segmentation and CenterNet heads. Input (B, 2, H, W)."""

    def __init__(self, cfg: VGSAFConfig) -> None:
        super().__init__()
        self.backbone = RegNetY(cfg.backbone, in_chans=2)
        self.fpn = FeaturePyramid(cfg.backbone.widths, cfg.features, cfg.fpn_channels)
        self.bev = TaskHead(cfg.fpn_channels, cfg.head_channels, cfg.bev_classes, 1)
        self.det = TaskHead(cfg.fpn_channels, cfg.head_channels, cfg.det_classes, 1, pred_bias=HEATMAP_PRIOR_BIAS)
        self.box = TaskHead(cfg.fpn_channels, cfg.head_channels, cfg.box_channels, cfg.box_channels)
        self.v_eps = cfg.v_eps
        self.stride = cfg.backbone.stride

    def forward(self, bev: torch.Tensor) -> LidarOutput:
        _check_input(bev, "bev", 2, self.stride)
        f, levels = self.fpn(self.backbone(bev.contiguous()))
        top = levels[-1]
        bev_logits, rho_bev = self.bev(top)
        heatmap, rho_det = self.det(top)
        boxes, rho_box = self.box(top)
        return LidarOutput(
            features=f,
            bev_logits=bev_logits,
            V_bev=positive_scale(rho_bev[:, 0], self.v_eps),
            heatmap=heatmap,
            V_det=positive_scale(rho_det[:, 0], self.v_eps),
            boxes=boxes,
            V_box=positive_scale(rho_box, self.v_eps),
        )
