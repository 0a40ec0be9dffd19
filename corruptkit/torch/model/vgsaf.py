"""The VG-SAF model: two perception experts and the variance-guided fusion stage."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from corruptkit.torch.config import VGSAFConfig, get_config
from corruptkit.torch.model.experts import CameraExpert, CameraOutput, LidarExpert, LidarOutput
from corruptkit.torch.model.fusion import FusionOutput, VGSAFFusion
from corruptkit.torch.model.init import build

__all__ = ["VGSAF", "VGSAFOutput"]


@dataclass
class VGSAFOutput(FusionOutput):
    """Everything one forward pass produces (Algorithm S2): the fusion outputs plus the experts' predictions.

    Attributes:
        waypoints: (B, T, 2). V_wp: (B,). trust: (B, 2) softmax trust (rgb, lid) before the floor.
        trust_floored: (B, 2). A_rgb, A_lid, Vbar_rgb, Vbar_lid: (B, h, w) on each feature grid.
        V_rgb, V_lid: (B, H/4, W/4) normalised summed variance. z_fuse: (B, C).
        camera: :class:`CameraOutput` (seg_logits, V_seg, depth, V_dep, features).
        lidar: :class:`LidarOutput` (bev_logits, V_bev, heatmap, V_det, boxes, V_box, features).
    """

    camera: CameraOutput
    lidar: LidarOutput


class _Model(nn.Module):
    def __init__(self, cfg: VGSAFConfig) -> None:
        super().__init__()
        self.camera = CameraExpert(cfg)
        self.lidar = LidarExpert(cfg)
        self.fusion = VGSAFFusion(cfg)


class VGSAF(nn.Module):
    """Variance-Guided Spatial Attention Fusion (the paper's reference network).

    >>> model = VGSAF("tiny", generator=torch.Generator().manual_seed(0))      # doctest: +SKIP
    >>> out = model(rgb, bev, goal)   # (B,3,160,704) in [0,1], (B,2,256,256), (B,2)  # doctest: +SKIP
    >>> out.waypoints.shape, out.trust.shape                                   # doctest: +SKIP
    (torch.Size([B, 4, 2]), torch.Size([B, 2]))

    The experts can be run alone for Stage 1 (``model.camera(rgb)``, ``model.lidar(bev)``); Stage 2
    freezes them with :meth:`freeze_experts`, sets the clean-data normalisers with
    :meth:`set_normalisers` and trains ``model.fusion``.

    Args:
        config: a :class:`VGSAFConfig` or a name in ``corruptkit.torch.configs`` ("tiny", "paper").
        generator: the stream every initial weight is drawn from; None means seed 0 (a model built
            twice is identical). The global torch RNG is never used.
    """

    def __init__(self, config: str | VGSAFConfig = "tiny", *, generator: torch.Generator | None = None) -> None:
        super().__init__()
        cfg = get_config(config)
        self.config = cfg
        parts = build(lambda: _Model(cfg), generator)
        self.camera: CameraExpert = parts.camera
        self.lidar: LidarExpert = parts.lidar
        self.fusion: VGSAFFusion = parts.fusion

    def set_normalisers(self, seg_rgb: float, dep: float, seg_lid: float, det: float) -> None:
        """Set the frozen clean-data normalisers of eq. vsum (see :meth:`VGSAFFusion.set_normalisers`)."""
        self.fusion.set_normalisers(seg_rgb, dep, seg_lid, det)

    @torch.no_grad()
    def estimate_normalisers(self, batches: list[tuple[torch.Tensor, torch.Tensor]]) -> dict[str, float]:
        """Measure and set the normalisers as clean-data means of V_seg, V_dep, V_bev and V_det.

        Args:
            batches: iterable of clean (rgb, bev) batches, e.g. from a validation split. The experts
                run in eval mode; the model's training flag is restored afterwards.

        Returns:
            The normalisers set, by name.
        """
        was_training = self.training
        self.eval()
        sums = torch.zeros(4, dtype=torch.float64)
        count = 0
        for rgb, bev in batches:
            cam, lid = self.camera(rgb), self.lidar(bev)
            sums += torch.stack([cam.V_seg.mean(), cam.V_dep.mean(), lid.V_bev.mean(), lid.V_det.mean()]).double() * rgb.shape[0]
            count += rgb.shape[0]
        self.train(was_training)
        if count == 0:
            raise ValueError("batches must contain at least one clean (rgb, bev) batch; got none")
        means = (sums / count).tolist()
        self.set_normalisers(*means)
        return self.fusion.get_normalisers()

    def freeze_experts(self) -> None:
        """Stage 2: stop gradients into both experts and keep them in eval mode (BatchNorm included)."""
        for expert in (self.camera, self.lidar):
            expert.requires_grad_(False)
            expert.eval()
        self._experts_frozen = True

    def train(self, mode: bool = True) -> VGSAF:
        super().train(mode)
        if getattr(self, "_experts_frozen", False):
            self.camera.eval()
            self.lidar.eval()
        return self

    def forward(
        self, rgb: torch.Tensor, bev: torch.Tensor, goal: torch.Tensor, *, attention: str | None = None
    ) -> VGSAFOutput:
        """Run both experts and the fusion stage.

        Args:
            rgb: (B, 3, H, W) float in [0, 1] (ImageNet normalisation happens inside); H, W multiples of 32.
            bev: (B, 2, H', W') float BEV (height, intensity).
            goal: (B, 2) navigation goal in the ego frame.
            attention: override the config's attention setting for this pass
                (``"none"`` | ``"local"`` | ``"trust"`` | ``"full"``), as in the paper's ablation sweep.

        Raises:
            ValueError: inputs of the wrong rank, channels, dtype or size, or batch sizes that differ.
        """
        if not isinstance(goal, torch.Tensor) or goal.ndim != 2 or goal.shape[1] != 2:
            got = tuple(goal.shape) if isinstance(goal, torch.Tensor) else type(goal).__name__
            raise ValueError(f"goal must be a tensor (B, 2); got {got}")
        if not (rgb.shape[0] == bev.shape[0] == goal.shape[0]):
            raise ValueError(f"rgb, bev and goal must have the same batch size; got {rgb.shape[0]}, {bev.shape[0]}, {goal.shape[0]}")
        cam = self.camera(rgb)
        lid = self.lidar(bev)
        fused: FusionOutput = self.fusion(cam, lid, goal.to(cam.features.dtype), attention=attention)
        return VGSAFOutput(**{k: getattr(fused, k) for k in fused.__dataclass_fields__}, camera=cam, lidar=lid)
