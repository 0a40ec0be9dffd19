"""RegNetY backbone (Radosavovic et al., 2020): a stride-2 stem, then stages of Y blocks.

A Y block is the RegNet X bottleneck (1 x 1 conv, 3 x 3 grouped conv, 1 x 1 conv, each with
BatchNorm) with a squeeze-excitation gate after the grouped conv and a projected shortcut where the
shape changes. The layout follows timm's ``models/regnet.py`` so pretrained RegNetY weights map onto
it layer by layer; the camera and LiDAR experts use the same definition with 3 and 2 input channels.
"""

from __future__ import annotations

import torch
from torch import nn

from corruptkit.torch.config import BackboneConfig

__all__ = ["ConvBN", "SqueezeExcite", "YBlock", "RegNetY", "freeze_batchnorm_stats"]


class ConvBN(nn.Sequential):
    """Conv2d (no bias) + BatchNorm2d, optionally followed by ReLU."""

    def __init__(self, cin: int, cout: int, kernel: int = 1, stride: int = 1, groups: int = 1, relu: bool = True) -> None:
        layers: list[nn.Module] = [
            nn.Conv2d(cin, cout, kernel, stride=stride, padding=kernel // 2, groups=groups, bias=False),
            nn.BatchNorm2d(cout),
        ]
        if relu:
            layers.append(nn.ReLU(inplace=True))
        super().__init__(*layers)


class SqueezeExcite(nn.Module):
    """Channel gate x * sigmoid(W2 relu(W1 GAP(x))) with a bottleneck of ``reduced`` channels."""

    def __init__(self, channels: int, reduced: int) -> None:
        super().__init__()
        self.fc1 = nn.Conv2d(channels, reduced, 1)
        self.fc2 = nn.Conv2d(reduced, channels, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        s = x.mean((2, 3), keepdim=True)
        return x * torch.sigmoid(self.fc2(torch.relu(self.fc1(s))))


class YBlock(nn.Module):
    """RegNetY bottleneck: 1x1 -> 3x3 grouped (stride) -> SE -> 1x1, plus shortcut, then ReLU."""

    def __init__(self, cin: int, cout: int, stride: int, group_size: int, se_ratio: float, bottleneck_ratio: float) -> None:
        super().__init__()
        mid = int(round(cout * bottleneck_ratio))
        groups = max(1, mid // group_size)
        self.conv1 = ConvBN(cin, mid, 1)
        self.conv2 = ConvBN(mid, mid, 3, stride=stride, groups=groups)
        self.se = SqueezeExcite(mid, max(1, int(round(cin * se_ratio)))) if se_ratio > 0 else nn.Identity()
        self.conv3 = ConvBN(mid, cout, 1, relu=False)
        self.shortcut = ConvBN(cin, cout, 1, stride=stride, relu=False) if (stride != 1 or cin != cout) else nn.Identity()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.conv3(self.se(self.conv2(self.conv1(x))))
        return torch.relu(y + self.shortcut(x))


class RegNetY(nn.Module):
    """Stem plus stages; ``forward`` returns every stage's output, finest first.

    For ``widths`` of length S the outputs have strides 4, 8, ..., 2**(S+1): for 3 x 160 x 704 input
    and four stages, (w1, 40, 176), (w2, 20, 88), (w3, 10, 44), (w4, 5, 22).
    """

    def __init__(self, cfg: BackboneConfig, in_chans: int) -> None:
        super().__init__()
        self.stem = ConvBN(in_chans, cfg.stem_width, 3, stride=2)
        stages = []
        cin = cfg.stem_width
        for width, depth in zip(cfg.widths, cfg.depths, strict=True):
            blocks = [
                YBlock(cin if i == 0 else width, width, 2 if i == 0 else 1, cfg.group_size, cfg.se_ratio, cfg.bottleneck_ratio)
                for i in range(depth)
            ]
            stages.append(nn.Sequential(*blocks))
            cin = width
        self.stages = nn.ModuleList(stages)
        self.widths = tuple(cfg.widths)

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        x = self.stem(x)
        feats = []
        for stage in self.stages:
            x = stage(x)
            feats.append(x)
        return feats


def _use_running_stats(module: nn.Module, args: tuple) -> None:
    # a forward pre-hook (a plain function, so the model still pickles): whatever ``train()`` said,
    # the layer normalises with its stored statistics and never updates them
    module.training = False


def freeze_batchnorm_stats(module: nn.Module) -> int:
    """Freeze the running statistics of every BatchNorm in ``module``, keeping its affine weights trainable.

    The perception curriculum does this from Phase 2 on (Supplementary S6): a [clean | noisy] batch
    would otherwise make the running statistics describe neither distribution. The layers normalise
    with their stored statistics from then on, also after a later ``module.train()``; calling this
    twice changes nothing.

    Returns:
        The number of BatchNorm layers frozen by this call.
    """
    n = 0
    for m in module.modules():
        if isinstance(m, nn.modules.batchnorm._BatchNorm) and not getattr(m, "_stats_frozen", False):
            m.register_forward_pre_hook(_use_running_stats)
            m._stats_frozen = True
            m.eval()
            n += 1
    return n
