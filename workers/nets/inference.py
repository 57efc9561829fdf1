"""Inference-only speed-ups on the CPU, same outputs to float rounding.

* Conv + BatchNorm folded into one conv (torch.fx's ``fuse``): an eval-mode BN is an affine map
  per channel, so it becomes part of the conv's weights and bias. A module torch.fx cannot trace
  as a whole (data-dependent control flow) has its traceable parts folded instead.
* Channels-last memory: oneDNN's depthwise and 1x1 convolutions run faster on NHWC than on NCHW.

Measured on SegNet at 384 x 288 (docs/BENCHMARKS.md, "Faster network inference"): about 2x.
ONNX Runtime (workers/nets/onnx_cpu.py), the default where it is installed, is about 2x faster
again. ``fast_cpu`` checks the new module against the original on an example input and keeps the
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


RUNTIMES = ("auto", "onnxruntime", "torch")


def fast_cpu(model: nn.Module, example: torch.Tensor, tol: float = 1e-3, runtime: str = "auto",
             dynamic: dict[int, str] | None = None) -> nn.Module:
    """An eval-mode model on the CPU -> a faster module with the same inputs and outputs (checked
    on `example`, to tol x the output's scale); anything else, or a failed check, gives the model
    back as it is. The original is left untouched.

    runtime: "auto" / "onnxruntime" run it in ONNX Runtime (workers/nets/onnx_cpu.py; its input
    axes in `dynamic` free) when that works, else the folded torch module; "torch": the folded
    torch module."""
    if runtime not in RUNTIMES:
        raise ValueError(f"unknown network runtime {runtime!r}; choose from {', '.join(RUNTIMES)}")
    if model.training or next(model.parameters()).device.type != "cpu":
        return model
    if runtime != "torch":
        from workers.nets.onnx_cpu import ort_cpu

        fast = ort_cpu(model, example, dynamic, tol)
        if fast is not None:
            return fast
    fast = checked_copy(
        model, lambda: ChannelsLast(_fold(copy.deepcopy(model)).to(memory_format=torch.channels_last).eval()),
        [example], tol, "folded torch")
    return model if fast is None else fast


def checked_copy(model: nn.Module, build, inputs: list[torch.Tensor], tol: float, what: str):
    """build()'s module when it builds and gives model's outputs on every input (to tol x their
    scale), else None, with the reason logged: a speed-up is never allowed to change an answer."""
    try:
        fast = build()
        with torch.inference_mode():
            ok = all(_close(model(x), fast(x), tol) for x in inputs)
    except Exception as err:  # noqa: BLE001 - any failure: the caller keeps what it has
        log.warning("%s: not used for %s (%s)", what, type(model).__name__, err)
        return None
    if not ok:
        log.warning("%s: not used for %s (outputs differ)", what, type(model).__name__)
    return fast if ok else None
