"""Weight initialisation from an explicit ``torch.Generator``; the global torch RNG is never touched.

Modules are built on the ``meta`` device (no memory, no random draws), moved to real storage with
``Module.to_empty`` and then initialised here, every tensor from the caller's generator. A module with
its own scheme defines ``reset_parameters(generator=...)``; the standard layers follow timm's RegNet
(Kaiming-normal fan-out convolutions, unit BatchNorm) and PyTorch's defaults for Linear and GRUCell.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch
from torch import nn

__all__ = ["build", "init_weights"]


def _init_standard(module: nn.Module, generator: torch.Generator) -> bool:
    if isinstance(module, nn.Conv2d):
        nn.init.kaiming_normal_(module.weight, mode="fan_out", nonlinearity="relu", generator=generator)
        if module.bias is not None:
            nn.init.zeros_(module.bias)
    elif isinstance(module, nn.Linear):
        nn.init.kaiming_uniform_(module.weight, a=math.sqrt(5), generator=generator)
        if module.bias is not None:
            bound = 1.0 / math.sqrt(module.in_features)
            nn.init.uniform_(module.bias, -bound, bound, generator=generator)
    elif isinstance(module, nn.GRUCell):
        bound = 1.0 / math.sqrt(module.hidden_size)
        for p in module.parameters(recurse=False):
            nn.init.uniform_(p, -bound, bound, generator=generator)
    elif isinstance(module, nn.modules.batchnorm._BatchNorm):
        module.reset_running_stats()
        if module.affine:
            nn.init.ones_(module.weight)
            nn.init.zeros_(module.bias)
    else:
        return False
    return True


def init_weights(model: nn.Module, generator: torch.Generator) -> nn.Module:
    """Initialise every parameter and buffer of ``model`` from ``generator``, in module order.

    Raises:
        TypeError: ``generator`` is not a torch.Generator.
        RuntimeError: a module owns tensors that neither a standard rule nor its own
            ``reset_parameters`` initialises (a bug in the model definition).
    """
    if not isinstance(generator, torch.Generator):
        raise TypeError(f"generator must be a torch.Generator; got {type(generator).__name__}")
    with torch.no_grad():
        # children before parents, so a parent's ``reset_parameters`` may refine its children's init
        # (e.g. the CenterNet heatmap prior bias)
        for name, module in reversed(list(model.named_modules())):
            owns = list(module.parameters(recurse=False)) + list(module.buffers(recurse=False))
            if _init_standard(module, generator):
                continue
            reset = getattr(module, "reset_parameters", None)
            if callable(reset):
                reset(generator=generator)
            elif owns:
                raise RuntimeError(f"no initialisation rule for {name or 'model'} ({type(module).__name__})")
    return model


def build(factory: Callable[[], nn.Module], generator: torch.Generator | None) -> nn.Module:
    """Construct ``factory()`` on the meta device and initialise it from ``generator`` on the CPU.

    Args:
        factory: builds the module (its constructor's own random init is skipped on ``meta``).
        generator: the stream every weight is drawn from; None means ``torch.Generator().manual_seed(0)``,
            so a model built twice is identical.
    """
    if generator is None:
        generator = torch.Generator().manual_seed(0)
    with torch.device("meta"):
        module = factory()
    module = module.to_empty(device="cpu")
    return init_weights(module, generator)
