"""Inference-only speed-ups on the CPU, same outputs to float rounding.

* Conv + BatchNorm folded into one conv (torch.fx's ``fuse``): an eval-mode BN is an affine map
  per channel, so it becomes part of the conv's weights and bias. A module torch.fx cannot trace
  as a whole (data-dependent control flow) has its traceable parts folded instead.
* Channels-last memory: oneDNN's depthwise and 1x1 convolutions run faster on NHWC than on NCHW.

Measured on SegNet at 384 x 288 (docs/BENCHMARKS.md, "Faster network inference"): about 2x.
``fast_cpu`` checks the new module against the original on an example input and keeps the
original when they disagree or the new one fails.
"""
from __future__ import annotations

import copy
import logging

import torch
import torch.nn as nn

log = logging.getLogger(__name__)


class ChannelsLast(nn.Module):
    """Wraps a channels-last model: inputs are converted on the way in."""

    def __init__(self, inner: nn.Module):
        super().__init__()
        self.inner = inner

    def forward(self, x: torch.Tensor):
        return self.inner(x.contiguous(memory_format=torch.channels_last))


def _fold(module: nn.Module) -> nn.Module:
    """module with its Conv+BN pairs folded where torch.fx can trace; containers stay containers
    (their owners may iterate or index them)."""
    from torch.fx.experimental.optimization import fuse

    if not isinstance(module, (nn.Sequential, nn.ModuleList, nn.ModuleDict)):
        try:
            return fuse(module)
        except Exception:  # noqa: BLE001 - any tracing failure: fold inside it instead
            pass
    for name, child in module.named_children():
        setattr(module, name, _fold(child))
    return module


def _close(a, b, tol: float) -> bool:
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_close(a[k], b[k], tol) for k in a)
    if isinstance(a, (tuple, list)):
        return len(a) == len(b) and all(_close(x, y, tol) for x, y in zip(a, b))
    if isinstance(a, torch.Tensor):
        return a.shape == b.shape and bool(torch.allclose(a, b, atol=tol * (1 + float(a.abs().max())), rtol=0))
    return a == b


def fast_cpu(model: nn.Module, example: torch.Tensor, tol: float = 1e-3) -> nn.Module:
    """An eval-mode model on the CPU -> a faster module with the same inputs and outputs (checked
    on `example`, to tol x the output's scale); anything else, or a failed check, gives the model
    back as it is. The original is left untouched."""
    if model.training or next(model.parameters()).device.type != "cpu":
        return model
    try:
        fast = ChannelsLast(_fold(copy.deepcopy(model)).to(memory_format=torch.channels_last).eval())
        with torch.inference_mode():
            ok = _close(model(example), fast(example), tol)
    except Exception as err:  # noqa: BLE001 - never worse than the original
        log.warning("fast_cpu: keeping %s as it is (%s)", type(model).__name__, err)
        return model
    if not ok:
        log.warning("fast_cpu: keeping %s as it is (outputs differ)", type(model).__name__)
        return model
    return fast
