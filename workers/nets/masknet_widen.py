"""A trained MaskNet widened to more channels, computing exactly what it computed (Net2Net-style).

Why: a wider MaskNet trained from scratch would need the narrow one's whole chain of schedules
to catch up with it; widened, it starts where the narrow one is and its new channels only add.

How: every layer keeps its old channels first and gains new ones after them, freshly
initialised. Each convolution's weights from the new input channels to the old output channels
are zero, so an old channel never sees a new one: the old channels' values, BatchNorm's batch
statistics of them included, and therefore the output are the narrow network's, in training and
in eval mode. The new channels still get gradients through the zeroed weights, so they start
learning at the first step (Chen et al., Net2Net, ICLR 2016, with zero rather than split weights:
Evci et al., GradMax, ICLR 2022). A concatenation's layout moves with the widths: [y | skip]
keeps each part's old channels at the front of that part.
"""
from __future__ import annotations

from dataclasses import replace

import torch
import torch.nn as nn

from workers.nets.masknet import MaskNet, MaskNetConfig


def _first(n_old: int) -> torch.Tensor:
    return torch.arange(n_old)


def _joined(a_old: int, a_new: int, b_old: int) -> torch.Tensor:
    """Where [a | b]'s old channels sit once a has a_new channels (b's start after a's)."""
    return torch.cat([torch.arange(a_old), a_new + torch.arange(b_old)])


@torch.no_grad()
def _conv(old: nn.Conv2d, new: nn.Conv2d, out_at: torch.Tensor, in_at: torch.Tensor) -> None:
    if old.groups > 1:  # depthwise: one filter per channel, in and out the same channels
        new.weight[out_at] = old.weight
    else:
        new.weight[out_at] = 0.0  # an old output reads no new input
        new.weight[out_at[:, None], in_at[None, :]] = old.weight
    if old.bias is not None:
        new.bias[out_at] = old.bias


@torch.no_grad()
def _bn(old: nn.BatchNorm2d, new: nn.BatchNorm2d, at: torch.Tensor) -> None:
    for name in ("weight", "bias", "running_mean", "running_var"):
        getattr(new, name)[at] = getattr(old, name)
    new.num_batches_tracked.copy_(old.num_batches_tracked)


def _conv_bn(old: nn.Sequential, new: nn.Sequential, out_at, in_at) -> None:
    _conv(old[0], new[0], out_at, in_at)
    _bn(old[1], new[1], out_at)


def _sep(old: nn.Sequential, new: nn.Sequential, out_at, in_at) -> None:
    _conv(old[0], new[0], in_at, in_at)
    _bn(old[1], new[1], in_at)
    _conv(old[3], new[3], out_at, in_at)
    _bn(old[4], new[4], out_at)


def widen(narrow: MaskNet, width: int, seed: int = 0) -> MaskNet:
    """A MaskNet of `width` whose output equals narrow's (to float rounding) on every input; its
    new channels drawn from torch's default initialisation under `seed`."""
    cfg: MaskNetConfig = narrow.config
    if width < cfg.width:
        raise ValueError(f"cannot widen a width-{cfg.width} MaskNet to {width}")
    with torch.random.fork_rng():  # the caller's random stream is left as it was
        torch.manual_seed(seed)
        wide = MaskNet(replace(cfg, width=width))
    old = [cfg.width * m for m in MaskNet.MULT]
    new = [width * m for m in MaskNet.MULT]
    rgbm = _first(4)
    _conv_bn(narrow.stem[0], wide.stem[0], _first(old[0]), rgbm)
    _sep(narrow.stem[1], wide.stem[1], _first(old[0]), _first(old[0]))
    for k in range(3):
        _conv_bn(narrow.down[k][0], wide.down[k][0], _first(old[k + 1]), _first(old[k]))
        _sep(narrow.down[k][1], wide.down[k][1], _first(old[k + 1]), _first(old[k + 1]))
    for k in range(2):
        _sep(narrow.middle[k], wide.middle[k], _first(old[3]), _first(old[3]))
    for k in range(3):  # input [y (the stage below's channels) | skip k]
        _sep(narrow.up[k], wide.up[k], _first(old[k]), _joined(old[k + 1], new[k + 1], old[k]))
    _conv_bn(narrow.fine[0], wide.fine[0], _first(8), _joined(old[0], new[0], 4))  # [y | the crop]
    _conv(narrow.fine[1], wide.fine[1], _first(1), _first(8))
    return wide.train(narrow.training)

