"""Model configurations of the VG-SAF reference: a frozen dataclass and a name -> config table.

The family follows timm's ``models/regnet.py``: a backbone is described by the RegNet design-space
parameters (``w0``, ``wa``, ``wm``, ``depth``, ``group_size``) and expanded into per-stage widths and
depths by :func:`regnet_stages`; a new size is one entry in :data:`configs` and an override is
``dataclasses.replace(configs["tiny"], gru_hidden=32)``.

The paper (Supplementary S2) fixes the interfaces but not the RegNetY size. ``"paper"`` uses
RegNetY-3.2GF, the backbone of TransFuser (the paper's baseline), with the paper's widths around it:
C = 512 fused features, a 5 x 22 camera grid for 3 x 160 x 704 input, an 8 x 8 LiDAR grid for
2 x 256 x 256 input (stride 32), and a three-level feature pyramid with 64 channels at strides
16, 8 and 4 (16 x 16, 32 x 32 and 64 x 64 on the BEV) whose finest level carries the task heads.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

__all__ = ["BackboneConfig", "VGSAFConfig", "configs", "get_config", "regnet_stages"]

ATTENTION_CONFIGS: tuple[str, ...] = ("none", "local", "trust", "full")


def regnet_stages(
    w0: int, wa: float, wm: float, depth: int, group_size: int, quant: int = 8
) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """Expand RegNet design-space parameters into per-stage (widths, depths).

    The widths ``w0 + wa * j`` of the ``depth`` blocks are snapped to the geometric grid
    ``w0 * wm**k``, quantised to multiples of ``quant`` and then of ``group_size``; consecutive blocks
    of equal width form a stage (Radosavovic et al., "Designing Network Design Spaces", 2020).

    Returns:
        (widths, depths), one entry per stage; e.g. RegNetY-3.2GF gives
        ((72, 216, 576, 1512), (2, 5, 13, 1)).
    """
    if not (w0 > 0 and wa > 0 and wm > 1 and depth > 0 and group_size > 0):
        raise ValueError(f"regnet_stages needs w0 > 0, wa > 0, wm > 1, depth > 0, group_size > 0; got {(w0, wa, wm, depth, group_size)}")
    block_widths = []
    for j in range(depth):
        exponent = round(math.log((w0 + wa * j) / w0) / math.log(wm))
        width = int(round(w0 * wm**exponent / quant) * quant)
        group = min(group_size, width)
        block_widths.append(max(group, int(round(width / group) * group)))
    widths: list[int] = []
    depths: list[int] = []
    for w in block_widths:
        if widths and widths[-1] == w:
            depths[-1] += 1
        else:
            widths.append(w)
            depths.append(1)
    return tuple(widths), tuple(depths)


@dataclass(frozen=True)
class BackboneConfig:
    """A RegNetY backbone: a 3 x 3 stride-2 stem, then stages of Y blocks (group conv + SE).

    Attributes:
        widths: output channels of each stage; each stage halves the resolution in its first block.
        depths: number of Y blocks in each stage.
        stem_width: channels of the stem convolution.
        group_size: channels per group of the 3 x 3 grouped convolution.
        se_ratio: squeeze-excitation width as a fraction of the block's input channels.
        bottleneck_ratio: inner width / output width of a block (1.0 for RegNetY).
    """

    widths: tuple[int, ...]
    depths: tuple[int, ...]
    stem_width: int = 32
    group_size: int = 24
    se_ratio: float = 0.25
    bottleneck_ratio: float = 1.0

    def __post_init__(self) -> None:
        if len(self.widths) != len(self.depths) or len(self.widths) < 3:
            raise ValueError(f"widths and depths must have the same length >= 3; got {self.widths} and {self.depths}")
        if any(w <= 0 for w in self.widths) or any(d <= 0 for d in self.depths):
            raise ValueError(f"widths and depths must be positive; got {self.widths} and {self.depths}")

    @property
    def stride(self) -> int:
        """Total downsampling factor: 2 for the stem and 2 per stage."""
        return 2 ** (len(self.widths) + 1)

    @classmethod
    def regnet(cls, w0: int, wa: float, wm: float, depth: int, group_size: int, **kw: object) -> BackboneConfig:
        """Build from RegNet design-space parameters (see :func:`regnet_stages`)."""
        widths, depths = regnet_stages(w0, wa, wm, depth, group_size)
        return cls(widths=widths, depths=depths, group_size=group_size, **kw)  # type: ignore[arg-type]


@dataclass(frozen=True)
class VGSAFConfig:
    """Everything that sizes a VG-SAF model.

    Attributes:
        name: the table entry this config came from (informational).
        backbone: the RegNetY backbone shared by both experts (the LiDAR copy has a 2-channel stem).
        features: C, channels of the projected deepest feature map of each expert and of z_fuse.
        fpn_channels: channels of the feature-pyramid levels and of the task heads.
        head_channels: channels of each task head's shared decoder body.
        seg_classes: camera semantic classes (7 in the paper).
        bev_classes: LiDAR BEV segmentation classes (3 in the paper).
        det_classes: CenterNet heatmap classes.
        box_channels: CenterNet regression channels per centre: offset (2), size (2), yaw sin/cos (2).
        rgb_size: (H, W) of the camera input the config is meant for (any multiple of the stride works).
        bev_size: (H, W) of the BEV input.
        normalise_rgb: subtract the ImageNet mean and divide by its std inside the camera expert, so the
            model takes RGB as float in [0, 1].
        gru_hidden: D, hidden width of the waypoint GRU.
        waypoints: T, number of predicted waypoints (4).
        systemic_hidden: hidden width of the systemic-uncertainty MLP.
        v_eps: epsilon of V = softplus(rho) + eps for the segmentation, detection and systemic heads.
        sigma_min: floor of the depth standard deviation, sigma = sigma_min + softplus(rho).
        eta_floor: floor of the attention gains, eta = softplus(gamma) + eta_floor.
        gamma_init: initial value of the four attention logits (softplus(0.5413) = 1.0).
        tau: trust floor, t~ = tau + (1 - 2 tau) t.
        attention: default attention setting, one of none | local | trust | full (the paper's ablation).
    """

    name: str
    backbone: BackboneConfig
    features: int = 512
    fpn_channels: int = 64
    head_channels: int = 64
    seg_classes: int = 7
    bev_classes: int = 3
    det_classes: int = 1
    box_channels: int = 6
    rgb_size: tuple[int, int] = (160, 704)
    bev_size: tuple[int, int] = (256, 256)
    normalise_rgb: bool = True
    gru_hidden: int = 64
    waypoints: int = 4
    systemic_hidden: int = 64
    v_eps: float = 1e-2
    sigma_min: float = 0.05
    eta_floor: float = 1e-4
    gamma_init: float = 0.5413
    tau: float = 0.15
    attention: str = "full"

    def __post_init__(self) -> None:
        if self.attention not in ATTENTION_CONFIGS:
            raise ValueError(f"attention must be one of {ATTENTION_CONFIGS}; got {self.attention!r}")
        if not 0.0 <= self.tau < 0.5:
            raise ValueError(f"tau must be in [0, 0.5); got {self.tau}")
        stride = self.backbone.stride
        for label, size in (("rgb_size", self.rgb_size), ("bev_size", self.bev_size)):
            if len(size) != 2 or size[0] % stride or size[1] % stride:
                raise ValueError(f"{label} must be (H, W) multiples of the backbone stride {stride}; got {size}")

    @property
    def rgb_grid(self) -> tuple[int, int]:
        """(h_I, w_I) of the camera feature grid, e.g. (5, 22)."""
        s = self.backbone.stride
        return self.rgb_size[0] // s, self.rgb_size[1] // s

    @property
    def bev_grid(self) -> tuple[int, int]:
        """(h_B, w_B) of the LiDAR feature grid, e.g. (8, 8)."""
        s = self.backbone.stride
        return self.bev_size[0] // s, self.bev_size[1] // s

    @property
    def head_stride(self) -> int:
        """Downsampling of the task heads relative to the input (the finest pyramid level)."""
        return self.backbone.stride // 8

    def replace(self, **changes: object) -> VGSAFConfig:
        """``dataclasses.replace`` as a method: ``configs["tiny"].replace(gru_hidden=32)``."""
        return dataclasses.replace(self, **changes)  # type: ignore[arg-type]


#: Name -> config. "paper": the paper's widths on RegNetY-3.2GF; "tiny": a CPU-sized model with the
#: same interfaces and resolutions (a batch-2 forward at 160 x 704 / 256 x 256 in tens of ms).
configs: dict[str, VGSAFConfig] = {
    "paper": VGSAFConfig(
        name="paper",
        backbone=BackboneConfig.regnet(w0=80, wa=42.63, wm=2.66, depth=21, group_size=24),
    ),
    "tiny": VGSAFConfig(
        name="tiny",
        backbone=BackboneConfig(widths=(8, 16, 32, 48), depths=(1, 1, 1, 1), stem_width=8, group_size=8),
        features=32,
        fpn_channels=16,
        head_channels=16,
        gru_hidden=16,
        systemic_hidden=16,
    ),
}


def get_config(config: str | VGSAFConfig) -> VGSAFConfig:
    """Return ``config`` itself, or the table entry of that name.

    Raises:
        ValueError: an unknown name (with the known ones); TypeError for anything else.
    """
    if isinstance(config, VGSAFConfig):
        return config
    if isinstance(config, str):
        if config not in configs:
            import difflib

            close = difflib.get_close_matches(config, list(configs))
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise ValueError(f"config must be one of {sorted(configs)}; got {config!r}{hint}")
        return configs[config]
    raise TypeError(f"config must be a VGSAFConfig or a name in {sorted(configs)}; got {type(config).__name__}")
