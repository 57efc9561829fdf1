"""MaskNet: re-segments one detected object from a square crop of the photo and its coarse mask.

SegNet's masks come from a 1/4-resolution map of a 384 px image: outlines are blobby and thin
parts go missing. MaskNet sees the object's crop at full crop resolution (``size`` px square,
the coarse mask's box plus ``context`` of its long side) together with that coarse mask, and
predicts the object's mask at the crop's resolution: a small U-Net (stride-2 stages down to 1/16,
depthwise separable convolutions, skip connections, one full-resolution layer at the end). Inputs: RGB 0..255 and the coarse mask 0/1 as a
fourth channel, one (B, 4, S, S) tensor; output: (B, 1, size, size) logits.

Trained here on catalog sprites over the panoramas with simulated SegNet errors
(workers/training/train_mask_refiner.py); the crop geometry shared by training and inference is
workers/stages/mask_refine_net.py.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn as nn
import torch.nn.functional as F

from workers.nets.weights import JsonConfig


@dataclass(frozen=True)
class MaskNetConfig(JsonConfig):
    size: int = 128  # crop side (px); a multiple of 16
    width: int = 16  # channels of the half-resolution stage; deeper stages: x 2, 3, 4
    context: float = 0.4  # crop side = the coarse mask's box long side x (1 + context)
    version: str = "masknet-1"


def _conv_bn(cin: int, cout: int, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, 3, stride, 1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True))


def _sep(cin: int, cout: int, dilation: int = 1) -> nn.Sequential:
    """Depthwise 3x3 + pointwise 1x1, BN, ReLU (cheap on the CPU)."""
    return nn.Sequential(
        nn.Conv2d(cin, cin, 3, padding=dilation, dilation=dilation, groups=cin, bias=False), nn.BatchNorm2d(cin),
        nn.ReLU(inplace=True), nn.Conv2d(cin, cout, 1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True),
    )


class MaskNet(nn.Module):
    MULT = (1, 2, 3, 4)  # channel multipliers of the stride 2, 4, 8, 16 stages

    def __init__(self, config: MaskNetConfig = MaskNetConfig()):
        super().__init__()
        if config.size % 16:
            raise ValueError(f"MaskNet's crop size must be a multiple of 16, not {config.size}")
        self.config = config
        ch = [config.width * m for m in self.MULT]
        # the work is done from half resolution down (full-resolution stages cost most of the time)
        self.stem = nn.Sequential(_conv_bn(4, ch[0], stride=2), _sep(ch[0], ch[0]))
        self.down = nn.ModuleList(
            nn.Sequential(_conv_bn(ch[k], ch[k + 1], stride=2), _sep(ch[k + 1], ch[k + 1])) for k in range(3))
        # the coarsest stage sees the whole crop: dilated convolutions widen its reach
        self.middle = nn.Sequential(_sep(ch[3], ch[3], 2), _sep(ch[3], ch[3], 4))
        self.up = nn.ModuleList(_sep(ch[k + 1] + ch[k], ch[k]) for k in range(3))
        # full resolution: the upsampled features and the crop itself place the outline
        self.fine = nn.Sequential(_conv_bn(ch[0] + 4, 8), nn.Conv2d(8, 1, 1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x (B, 4, S, S): RGB 0..255 and the coarse mask 0/1 -> (B, 1, S, S) logits."""
        x = torch.cat([x[:, :3] / 127.5 - 1.0, x[:, 3:] * 2.0 - 1.0], 1)
        skips = [self.stem(x)]
        for d in self.down:
            skips.append(d(skips[-1]))
        y = self.middle(skips[-1])
        for k in reversed(range(3)):
            y = F.interpolate(y, size=skips[k].shape[-2:], mode="bilinear", align_corners=False)
            y = self.up[k](torch.cat([y, skips[k]], 1))
        y = F.interpolate(y, size=x.shape[-2:], mode="bilinear", align_corners=False)
        return self.fine(torch.cat([y, x], 1))


def masknet_loss(logits: torch.Tensor, target: torch.Tensor) -> dict[str, torch.Tensor]:
    """Binary cross-entropy + soft Dice (1 - 2|P.T| / (|P| + |T|), per crop): the cross-entropy
    is dominated by the easy interior and background, the Dice term by the outline's share of
    the object."""
    bce = F.binary_cross_entropy_with_logits(logits, target)
    p = torch.sigmoid(logits).flatten(1)
    t = target.flatten(1)
    dice = 1.0 - (2 * (p * t).sum(1) + 1.0) / (p.sum(1) + t.sum(1) + 1.0)
    dice = dice.mean()
    return {"total": bce + dice, "bce": bce, "dice": dice}
