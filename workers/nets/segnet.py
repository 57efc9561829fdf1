"""SegNet: the embedded detector network (bottom-up instance segmentation, Panoptic-DeepLab style).

One forward pass of a MobileNetV3 backbone and a small FPN decoder gives, at 1/4 resolution:

* ``semantic`` (B, C + 1, h, w) logits: background (index 0) or one of the C catalog categories;
* ``center`` (B, 1, h, w) heatmap logits: a Gaussian peak at each instance's mask centroid;
* ``offset`` (B, 2, h, w): per pixel, (dy, dx) to its instance's centroid, in units of the output
  map's short side (so the values stay O(1) whatever the input size);
* ``boundary`` (B, 1, h, w) logits, only with ``config.boundary``: the cells where one object
  touches another (not the background), so the decoding can cut two neighbours that came out
  as one instance along the line between them.

Instances are read off by grouping foreground pixels to the nearest predicted centre
(``workers.nets.segnet_codec.decode``): overlapping objects of one category stay apart, which a
semantic map alone cannot do (Cheng et al., Panoptic-DeepLab, CVPR 2020).

The backbone is torchvision's MobileNetV3 built without weights (nothing is downloaded); a
torchvision-format backbone state dict can be loaded from a file (``load_backbone``).
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn as nn
import torch.nn.functional as F
import torchvision  # before any EGL context: importing it (triton) after one segfaults

from workers.nets.weights import JsonConfig


@dataclass(frozen=True)
class SegNetConfig(JsonConfig):
    categories: tuple[str, ...] = ()  # class k + 1 of the semantic head is categories[k]
    backbone: str = "mobilenet_v3_large"  # or mobilenet_v3_small
    width: int = 64  # decoder channels
    input_long_side: int = 384  # inference resizes the photo's long side to this (v6 and later train on 384 x 288 scenes)
    center_depth: int = 1  # separable convolutions of the centre head; the ones after the first dilated 2, 4, ...
    boundary: bool = False  # a head for the cells where two objects touch (older checkpoints have none)
    version: str = "segnet-1"



# torchvision feature indices whose outputs are at stride 4, 8, 16, 32
_TAPS = {"mobilenet_v3_large": (3, 6, 12, 16), "mobilenet_v3_small": (1, 3, 8, 12)}


def _sep_conv(cin: int, cout: int, dilation: int = 1) -> nn.Sequential:
    """Depthwise 3x3 (dilated: a wider view at the same cost) + pointwise 1x1, BN, ReLU (cheap on CPU)."""
    return nn.Sequential(
        nn.Conv2d(cin, cin, 3, padding=dilation, dilation=dilation, groups=cin, bias=False), nn.BatchNorm2d(cin),
        nn.ReLU(inplace=True),
        nn.Conv2d(cin, cout, 1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True),
    )


class SegNet(nn.Module):
    def __init__(self, config: SegNetConfig):
        super().__init__()
        if config.backbone not in _TAPS:
            raise ValueError(f"unknown backbone {config.backbone!r}; choose from {sorted(_TAPS)}")
        self.config = config
        self.backbone = getattr(torchvision.models, config.backbone)(weights=None).features
        self.taps = _TAPS[config.backbone]
        chans = self._tap_channels()
        w = config.width
        self.lateral = nn.ModuleList(nn.Conv2d(c, w, 1) for c in chans)
        self.smooth = nn.ModuleList(_sep_conv(w, w) for _ in chans[:-1])
        n_cls = len(config.categories) + 1
        self.sem_head = nn.Sequential(_sep_conv(w, w), nn.Conv2d(w, n_cls, 1))
        # one peak per object: deeper, dilated layers see both of two neighbours (config.center_depth)
        self.center_head = nn.Sequential(*(_sep_conv(w, w, 2 ** k) for k in range(config.center_depth)), nn.Conv2d(w, 1, 1))
        self.offset_head = nn.Sequential(_sep_conv(w, w), nn.Conv2d(w, 2, 1))
        nn.init.constant_(self.center_head[-1].bias, -4.0)  # start with "no centre anywhere"
        if config.boundary:
            self.boundary_head = nn.Sequential(_sep_conv(w, w), nn.Conv2d(w, 1, 1))
            nn.init.constant_(self.boundary_head[-1].bias, -3.0)  # rare: most cells are no contact
        self.register_buffer("mean", torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1) * 255)
        self.register_buffer("std", torch.tensor([0.229, 0.224, 0.225]).view(1, 3, 1, 1) * 255)

    def _tap_channels(self) -> list[int]:
        with torch.no_grad():
            feats = self._features(torch.zeros(1, 3, 64, 64))
        return [f.shape[1] for f in feats]

    def _features(self, x: torch.Tensor) -> list[torch.Tensor]:
        out = []
        for k, layer in enumerate(self.backbone):
            x = layer(x)
            if k in self.taps:
                out.append(x)
            if k == self.taps[-1]:
                break
        return out

    def laterals(self, image: torch.Tensor) -> list[torch.Tensor]:
        """The backbone's taps projected to the decoder's width, at strides 4, 8, 16, 32: all the
        decoder sees, so two backbones whose laterals agree give the same maps (train_detector's
        grow_from)."""
        feats = self._features((image - self.mean) / self.std)
        return [lat(f) for lat, f in zip(self.lateral, feats)]

    def forward(self, image: torch.Tensor) -> dict[str, torch.Tensor]:
        """image: (B, 3, H, W) float RGB in 0..255, H and W multiples of 32."""
        return self.decode(self.laterals(image))

    def decode(self, lats: list[torch.Tensor]) -> dict[str, torch.Tensor]:
        y = lats[-1]
        for k in range(len(lats) - 2, -1, -1):  # top-down: 1/32 -> 1/4
            lat = lats[k]
            y = F.interpolate(y, size=lat.shape[-2:], mode="bilinear", align_corners=False) + lat
            y = self.smooth[k](y)
        out = {"semantic": self.sem_head(y), "center": self.center_head(y), "offset": self.offset_head(y)}
        if self.config.boundary:
            out["boundary"] = self.boundary_head(y)
        return out


def load_backbone(model: SegNet, path: str) -> list[str]:
    """Load a torchvision-format MobileNetV3 state dict (keys 'features.N...' or 'N...') into the
    backbone; the classifier is ignored. Returns the backbone keys that were missing."""
    from workers.nets.weights import load_state_dict

    sd = load_state_dict(path)
    sd = {k[len("features."):] if k.startswith("features.") else k: v for k, v in sd.items()
          if not k.startswith("classifier.")}
    missing, _unexpected = model.backbone.load_state_dict(sd, strict=False)
    return list(missing)


# Panoptic-DeepLab's weight for its MSE heatmap loss (a mean over cells); CenterNet's for its focal
# loss (already a sum over cells per peak)
_CENTER_WEIGHT = {"mse": 200.0, "focal": 1.0}


@dataclass
class SegNetLossWeights:
    semantic: float = 1.0
    dice: float = 1.0
    center: float | None = None  # None: the centre loss's own weight (_CENTER_WEIGHT)
    offset: float = 1.0
    center_loss: str = "mse"  # or "focal": CenterNet's penalty-reduced focal loss, one peak a centre
    boundary: float = 1.0  # the contact head's class-balanced BCE (networks with config.boundary)
    distill: float = 0.0  # > 0: KL from a teacher's semantic softmax (target "teacher_semantic"), which holds its categories
    mimic: float = 0.0  # > 0: the student's laterals regressed on a teacher's (lateral_mimic_loss; train_detector's grow_from)
    task: bool = True  # False, with mimic: the laterals' regression alone (no decoder pass: a grown backbone's first stage)

    def __post_init__(self):
        if self.center_loss not in _CENTER_WEIGHT:
            raise ValueError(f"unknown centre loss {self.center_loss!r}; choose from {sorted(_CENTER_WEIGHT)}")
        if self.center is None:
            self.center = _CENTER_WEIGHT[self.center_loss]


def center_focal_loss(logits: torch.Tensor, target: torch.Tensor, alpha: float = 2.0, beta: float = 4.0) -> torch.Tensor:
    """CenterNet's heatmap loss (Zhou et al., Objects as Points, 2019, Eq. 1): each instance's
    peak cell (the target's local maximum, >= 0.5) is a positive, weighted (1 - p)^alpha; every
    other cell a negative weighted p^alpha (1 - y)^beta, so cells near a centre cost little.
    Summed and divided by the number of peaks: every object's centre counts the same, however
    small the object or large the photo (MSE's mean lets a missed second peak cost next to nothing)."""
    pos = (target >= 0.5) & (target == F.max_pool2d(target, 3, stride=1, padding=1))
    log_p, log_q = F.logsigmoid(logits), F.logsigmoid(-logits)
    p = log_p.exp()
    pos_loss = -(((1 - p) ** alpha) * log_p)[pos].sum()
    neg_loss = -((p ** alpha) * ((1 - target) ** beta) * log_q)[~pos].sum()
    return (pos_loss + neg_loss) / pos.sum().clamp(min=1)


def boundary_loss(logits: torch.Tensor, target: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """Class-balanced BCE (as HED's edges): the mean over contact cells and the mean over the
    other valid cells, halved, so the few contact cells weigh as much as the rest of the photo."""
    bce = F.binary_cross_entropy_with_logits(logits, target, reduction="none")
    pos, neg = (target > 0.5) & valid, (target <= 0.5) & valid
    pos_term = bce[pos].mean() if pos.any() else bce.new_zeros(())
    return 0.5 * pos_term + 0.5 * bce[neg].mean()


def segnet_loss(out: dict, target: dict, w: SegNetLossWeights | None = None) -> dict[str, torch.Tensor]:
    """Losses of one batch. target: semantic (B, h, w) long (255 = ignore), center (B, 1, h, w) in
    0..1, offset (B, 2, h, w), offset_weight (B, 1, h, w) (1 on instance pixels), boundary
    (B, 1, h, w) 0/1 (used when the network has the contact head)."""
    w = w or SegNetLossWeights()
    sem = target["semantic"]
    ce = F.cross_entropy(out["semantic"], sem, ignore_index=255)
    valid = (sem != 255).float()
    p_fg = 1.0 - out["semantic"].softmax(1)[:, 0]
    g_fg = ((sem > 0) & (sem != 255)).float()
    inter = (p_fg * g_fg * valid).sum((1, 2))
    dice = 1.0 - (2 * inter + 1.0) / ((p_fg * valid).sum((1, 2)) + (g_fg * valid).sum((1, 2)) + 1.0)
    if w.center_loss == "focal":
        center = center_focal_loss(out["center"], target["center"])
    else:
        center = F.mse_loss(torch.sigmoid(out["center"]), target["center"])
    ow = target["offset_weight"]
    off = (F.smooth_l1_loss(out["offset"], target["offset"], reduction="none", beta=0.02) * ow).sum() / ow.sum().clamp(min=1.0)
    parts = {"semantic": ce, "dice": dice.mean(), "center": center, "offset": off}
    total = w.semantic * ce + w.dice * dice.mean() + w.center * center + w.offset * off
    if "boundary" in out:
        parts["boundary"] = boundary_loss(out["boundary"], target["boundary"], (sem != 255)[:, None])
        total = total + w.boundary * parts["boundary"]
    if w.distill > 0 and "teacher_semantic" in target:
        parts["distill"] = semantic_distill_loss(out["semantic"], target["teacher_semantic"], sem != 255)
        total = total + w.distill * parts["distill"]
    return {"total": total, **parts}


def semantic_distill_loss(student: torch.Tensor, teacher: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """KL(teacher || student) of the per-cell class softmax, the mean over valid cells (B, h, w):
    a fine-tune that moves the features for the centres keeps the teacher's categories and masks
    (Hinton et al., 2015, at temperature 1)."""
    log_t = F.log_softmax(teacher, 1)
    kl = (log_t.exp() * (log_t - F.log_softmax(student, 1))).sum(1)
    return kl[valid].mean() if valid.any() else kl.new_zeros(())


def lateral_mimic_loss(student: list[torch.Tensor], teacher: list[torch.Tensor]) -> torch.Tensor:
    """Mean over the decoder's four inputs of the MSE between the student's and the teacher's
    laterals, each divided by the teacher's variance there: every stride counts the same, and 1.0
    is what a student that outputs the teacher's mean would score (FitNets, Romero et al., 2015)."""
    terms = [F.mse_loss(s, t) / t.var(correction=0).clamp(min=1e-6) for s, t in zip(student, teacher)]
    return torch.stack(terms).mean()
