"""PoseNet: the class-agnostic rotation network (PoseContrast + VUF, GCE, CBAM, CGF; PAPER.md §3.3).

An object crop (B, 3, S, S) float RGB 0..255 -> for each Euler angle (azimuth a, elevation e,
in-plane i, Pascal3D+ meaning, see cad_store.frames) bin logits and a per-bin offset (Eq. 4).

Bins and offsets (the PoseContrast reference convention, the same as cad_store.bins, so cached
views and network bins are one grid): the *label* of an angle is
    azimuth   a % 360            in [0, 360)  -> 24 bins of 15 degrees
    elevation clip(e + 90)       in [0, 180)  -> 12 bins (e = +90 is clipped into the last bin)
    in-plane  (i + 180) % 360    in [0, 360)  -> 24 bins
bin = floor(label / 15) and offset = label / 15 - bin, the fraction in [0, 1) of the bin measured
from its lower edge, so label = 15 * (bin + offset) (Eq. 4). The paper's text says the offset lies in
[-1, 1]; PAPER.md allows either, and this fraction is what the reference code regresses (raw linear
output, supervised only at the true bin). decode_angles clamps it to [0, 1] so a decoded angle
never leaves its bin.

Variants (the rows of the paper's Table 9); X is the backbone map (C, h, w), V the VUF map:
    baseline   PoseContrast: GAP(X) -> predictor.
    vuf        + VUF: GAP(sigmoid(V) * X) -> predictor.
    vuf_gce    + GCE and the CBAM that follows it: Y = CBAM(GCE(X, V)) -> GAP -> predictor.
    vuf_full   + CGF and the second CBAM: Z = CBAM(CGF(Y, V)) -> GAP -> predictor.
    proposed   the vuf_full network; the difference is the loss (quaternion loss on, see
               pose_losses.PoseLossWeights.for_variant). Table 9 has no CBAM column: the two CBAMs
               go with the module they follow in Fig. 5 (GCE, CGF).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn as nn
import torch.nn.functional as F
import torchvision  # before any EGL context: importing it (triton) after one segfaults

from workers.nets.weights import JsonConfig

BIN_DEG = 15.0
N_BINS = {"azimuth": 24, "elevation": 12, "inplane": 24}
ANGLES = ("azimuth", "elevation", "inplane")
# label = angle + shift (mod 360 for azimuth and in-plane); see the module docstring
_LABEL_SHIFT = {"azimuth": 0.0, "elevation": 90.0, "inplane": 180.0}

BACKBONES = {"resnet18": 512, "resnet50": 2048, "mobilenet_v3_small": 576, "mobilenet_v3_large": 960}
VARIANTS = ("baseline", "vuf", "vuf_gce", "vuf_full", "proposed")
# which modules each variant builds (Table 9 columns; Q loss lives in pose_losses)
_MODULES = {
    "baseline": (False, False, False),
    "vuf": (True, False, False),
    "vuf_gce": (True, True, False),
    "vuf_full": (True, True, True),
    "proposed": (True, True, True),
}


@dataclass(frozen=True)
class PoseNetConfig(JsonConfig):
    backbone: str = "resnet50"  # one of BACKBONES (torchvision, built with weights=None)
    variant: str = "proposed"  # one of VARIANTS
    input_size: int = 128  # crops are resized to input_size x input_size before the network
    vuf_channels: int = 200  # per-angle VUF feature width (paper: 200)
    vuf_expand: str = "broadcast"  # "broadcast": MLP -> C, tiled over h x w; "dense": MLP -> C*h*w
    predictor_channels: int = 200  # PoseContrast BaselineEstimator feat_dim
    categories: tuple[str, ...] = ()  # optional category head: logits over these
    version: str = "posenet-1"

    def __post_init__(self):
        if self.backbone not in BACKBONES:
            raise ValueError(f"unknown backbone {self.backbone!r}; choose from {sorted(BACKBONES)}")
        if self.variant not in VARIANTS:
            raise ValueError(f"unknown variant {self.variant!r}; choose from {VARIANTS}")
        if self.vuf_expand not in ("broadcast", "dense"):
            raise ValueError("vuf_expand must be 'broadcast' or 'dense'")

    @property
    def uses_vuf(self) -> bool:
        return _MODULES[self.variant][0]

    @property
    def uses_gce(self) -> bool:
        return _MODULES[self.variant][1]

    @property
    def uses_cgf(self) -> bool:
        return _MODULES[self.variant][2]



# ----------------------------------------------------------------------------------------------
# Bins <-> angles


def encode_angles(angles: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(B, 3) degrees (a, e, i) -> (bins (B, 3) long, offsets (B, 3) float in [0, 1))."""
    a, e, i = angles.double().unbind(-1)
    labels = torch.stack([a % 360.0, (e + 90.0).clamp(0.0, 180.0 - 1e-9), (i + 180.0) % 360.0], -1)
    bins = torch.floor(labels / BIN_DEG)
    offsets = labels / BIN_DEG - bins
    return bins.long(), offsets.to(angles.dtype if angles.is_floating_point() else torch.float32)


def bins_to_angles(bins: torch.Tensor, offsets: torch.Tensor) -> torch.Tensor:
    """Inverse of encode_angles: (..., 3) bins + offsets -> (..., 3) degrees, a in [0, 360),
    e in [-90, 90], i in [-180, 180)."""
    labels = BIN_DEG * (bins.to(offsets.dtype) + offsets)
    a = labels[..., 0] % 360.0
    e = labels[..., 1] - 90.0
    i = labels[..., 2] % 360.0 - 180.0
    return torch.stack([a, e, i], -1)


def decode_angles(out: dict[str, torch.Tensor], clamp_offset: bool = True) -> torch.Tensor:
    """Network output -> (B, 3) degrees: argmax bin + that bin's offset (Eq. 4) for each angle.
    clamp_offset=False keeps the raw offset (the quaternion loss's argmax mode needs its gradient)."""
    bins, offs = [], []
    for name in ANGLES:
        b = out[f"{name}_logits"].argmax(-1)
        o = out[f"{name}_offset"].gather(-1, b[:, None])[:, 0]
        bins.append(b)
        offs.append(o.clamp(0.0, 1.0) if clamp_offset else o)
    return bins_to_angles(torch.stack(bins, -1), torch.stack(offs, -1))


def top_bins(out: dict[str, torch.Tensor], k: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The k most likely (azimuth bin, elevation bin) pairs per image, treating the two softmaxes
    as independent: p(a, e) = p_a * p_e. -> (bins (B, k, 2) long, probs (B, k) float, descending).
    The pair indexes the cached views of cad_store.bins (view = az_bin * 12 + el_bin)."""
    pa = out["azimuth_logits"].softmax(-1)
    pe = out["elevation_logits"].softmax(-1)
    joint = (pa[:, :, None] * pe[:, None, :]).flatten(1)  # (B, 24 * 12), index az * 12 + el
    k = min(k, joint.shape[1])
    probs, idx = joint.topk(k, dim=1)
    n_el = pe.shape[1]
    return torch.stack([idx // n_el, idx % n_el], -1), probs


def mirror_average(out: dict[str, torch.Tensor], out_mirrored: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Test-time flip: combine the outputs for a crop and for its left-right mirror image.

    Mirroring the image about its vertical axis is, for an object symmetric about its canonical
    x = 0 plane (front -y, up +z: most furniture, vehicles, bottles), the same object seen from
    (-a, e, -i) (cad_store.frames: R(a, e, i) = Rz(i) Rx(e + 90) Rz(a), and Mx Rz(t) Mx = Rz(-t)).
    An angle label L -> 360 - L, so the mirrored output's bin b is this one's bin 23 - b with
    offset 1 - o; elevation is unchanged. Probabilities (and offsets) are averaged; the logits
    returned are the log of the mean probabilities, so softmax / argmax downstream still apply."""
    avg: dict[str, torch.Tensor] = {}
    for name in ANGLES:
        p1 = out[f"{name}_logits"].softmax(-1)
        p2 = out_mirrored[f"{name}_logits"].softmax(-1)
        o1, o2 = out[f"{name}_offset"], out_mirrored[f"{name}_offset"]
        if name != "elevation":
            p2, o2 = p2.flip(-1), 1.0 - o2.flip(-1)
        avg[f"{name}_logits"] = ((p1 + p2) / 2).clamp_min(1e-12).log()
        avg[f"{name}_offset"] = (o1 + o2) / 2
    if "category_logits" in out:
        avg["category_logits"] = ((out["category_logits"].softmax(-1) + out_mirrored["category_logits"].softmax(-1))
                                  / 2).clamp_min(1e-12).log()
    return avg


# ----------------------------------------------------------------------------------------------
# VUF (Eqs. 7-9)


def vuf_uncertainty(prob: torch.Tensor) -> torch.Tensor:
    """Eqs. 7-8: prob (B, n) bin probabilities -> V_uncer (B,) = sum_i log((i - i_max)^2 + 1) Pr(i).
    i - i_max is the plain index difference, as written (no wrap for azimuth/in-plane); log is
    natural (the paper writes log in Eq. 7 and ln in Eq. 9: read both as ln)."""
    idx = torch.arange(prob.shape[-1], device=prob.device, dtype=prob.dtype)
    i_max = prob.argmax(-1, keepdim=True).to(prob.dtype)
    v_diff = torch.log((idx - i_max) ** 2 + 1.0)
    return (v_diff * prob).sum(-1)


def vuf_weight(prob: torch.Tensor) -> torch.Tensor:
    """Eq. 9 (reading): w = 1 / ln(V_uncer + e) in (0, 1]; w = 1 for a one-bin spike."""
    return 1.0 / torch.log(vuf_uncertainty(prob) + math.e)


def _mlp(dims: list[int]) -> nn.Sequential:
    """Linear-BN-ReLU stack (PoseContrast's compress block)."""
    layers: list[nn.Module] = []
    for cin, cout in zip(dims[:-1], dims[1:]):
        layers += [nn.Linear(cin, cout), nn.BatchNorm1d(cout), nn.ReLU(inplace=True)]
    return nn.Sequential(*layers)


class VUF(nn.Module):
    """Variance uncertainty feature sub-network.

    First MLP (per angle): pooled backbone feature (B, C) -> 200-channel feature f_k -> bin logits.
    Each f_k is multiplied by its w_k (Eq. 9), the three are concatenated (B, 600), and the second
    MLP expands them to a (B, C, h, w) map. The paper says "expanded to 2048 x 7 x 7": "dense"
    does that literally (a Linear to C*h*w: 60 M weights for ResNet50 at 224), "broadcast" (the
    default) predicts C channels and tiles them over h x w, so V acts as channel guidance.
    The first MLP's bin logits are returned so the loss can supervise them (reading: the paper
    says VUF "also predicts" the three angles; unsupervised, its Pr(i) would mean nothing).
    Gradients flow through w (the argmax i_max is piecewise constant)."""

    def __init__(self, in_ch: int, vuf_ch: int = 200, expand: str = "broadcast", hw: tuple[int, int] = (1, 1)):
        super().__init__()
        self.expand, self.hw, self.out_ch = expand, hw, in_ch
        self.project = nn.ModuleDict({n: _mlp([in_ch, 2 * vuf_ch, vuf_ch]) for n in ANGLES})
        self.cls = nn.ModuleDict({n: nn.Linear(vuf_ch, N_BINS[n]) for n in ANGLES})
        n_out = in_ch * (hw[0] * hw[1] if expand == "dense" else 1)
        self.expand_mlp = nn.Sequential(nn.Linear(3 * vuf_ch, in_ch), nn.BatchNorm1d(in_ch), nn.ReLU(inplace=True),
                                        nn.Linear(in_ch, n_out))

    @staticmethod
    def fuse(feats: list[torch.Tensor], logits: list[torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """[f_a, f_e, f_i] (B, 200) each, their bin logits -> (cat(w_k f_k) (B, 600), w (B, 3))."""
        w = torch.stack([vuf_weight(lg.softmax(-1)) for lg in logits], -1)
        return torch.cat([f * w[:, k:k + 1] for k, f in enumerate(feats)], -1), w

    def forward(self, pooled: torch.Tensor, hw: tuple[int, int]) -> dict[str, torch.Tensor]:
        feats = [self.project[n](pooled) for n in ANGLES]
        logits = [self.cls[n](f) for n, f in zip(ANGLES, feats)]
        fused, w = self.fuse(feats, logits)
        v = self.expand_mlp(fused)
        if self.expand == "dense":
            v = v.view(-1, self.out_ch, *self.hw)
            if tuple(v.shape[-2:]) != tuple(hw):  # crop size differs from config.input_size
                v = F.interpolate(v, size=hw, mode="bilinear", align_corners=False)
        else:
            v = v[:, :, None, None].expand(-1, -1, *hw)
        out = {"map": v, "weight": w}
        out.update({f"vuf_{n}_logits": lg for n, lg in zip(ANGLES, logits)})
        return out


# ----------------------------------------------------------------------------------------------
# Attention modules


def _conv_bn_relu(cin: int, cout: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, 1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True))


def _sep5(c: int, relu: bool) -> nn.Sequential:
    """Depthwise 5x5 + pointwise 1x1 (+BN, ReLU): CGI-Stereo's 5x5 conv at C=2048 would be 105 M
    weights, so the 5x5 is made depthwise-separable (deviation from CGF's full conv)."""
    layers: list[nn.Module] = [nn.Conv2d(c, c, 5, padding=2, groups=c, bias=False), nn.Conv2d(c, c, 1, bias=not relu)]
    if relu:
        layers += [nn.BatchNorm2d(c), nn.ReLU(inplace=True)]
    return nn.Sequential(*layers)


class GCE(nn.Module):
    """Guided cost-volume excitation (CoEx): a sigmoid attention computed from the guide (the VUF
    map) excites the backbone map: X * sigmoid(g(V)). The paper then feeds CBAM "the excited
    features and the original features": read as their sum, so out = X * sigmoid(g(V)) + X
    (this is also what lets GCE compensate the VUF-only variant's attenuation)."""

    def __init__(self, c: int, guide_ch: int):
        super().__init__()
        self.att = nn.Sequential(_conv_bn_relu(guide_ch, guide_ch // 2), nn.Conv2d(guide_ch // 2, c, 1))

    def forward(self, x: torch.Tensor, guide: torch.Tensor) -> torch.Tensor:
        return x * torch.sigmoid(self.att(guide)) + x


class CBAM(nn.Module):
    """Convolutional block attention (Woo et al. 2018): channel attention from avg- and max-pooled
    features through a shared MLP, then spatial attention from channel mean/max by a 7x7 conv."""

    def __init__(self, c: int, reduction: int = 16, kernel: int = 7):
        super().__init__()
        hidden = max(c // reduction, 8)
        self.mlp = nn.Sequential(nn.Conv2d(c, hidden, 1, bias=False), nn.ReLU(inplace=True),
                                 nn.Conv2d(hidden, c, 1, bias=False))
        self.spatial = nn.Sequential(nn.Conv2d(2, 1, kernel, padding=kernel // 2, bias=False), nn.BatchNorm2d(1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        ca = torch.sigmoid(self.mlp(x.mean((2, 3), keepdim=True)) + self.mlp(x.amax((2, 3), keepdim=True)))
        x = x * ca
        sa = torch.sigmoid(self.spatial(torch.cat([x.mean(1, keepdim=True), x.amax(1, keepdim=True)], 1)))
        return x * sa


class CGF(nn.Module):
    """Context and geometry fusion (CGI-Stereo): the context (the VUF map) is projected, a spatial
    attention is computed from context + main stream, and out = agg(sigmoid(att) * ctx + x)."""

    def __init__(self, c: int, ctx_ch: int):
        super().__init__()
        self.semantic = nn.Sequential(_conv_bn_relu(ctx_ch, ctx_ch // 2), nn.Conv2d(ctx_ch // 2, c, 1))
        self.att = _sep5(c, relu=False)
        self.agg = _sep5(c, relu=True)

    def forward(self, x: torch.Tensor, ctx: torch.Tensor) -> torch.Tensor:
        ctx = self.semantic(ctx)
        att = self.att(ctx + x)
        return self.agg(torch.sigmoid(att) * ctx + x)


class BinPredictor(nn.Module):
    """PoseContrast's BaselineEstimator: C -> 4f -> 2f -> f, then per angle bin logits and per-bin
    offsets (Eq. 4)."""

    def __init__(self, in_ch: int, feat: int = 200):
        super().__init__()
        self.compress = _mlp([in_ch, 4 * feat, 2 * feat, feat])
        self.cls = nn.ModuleDict({n: nn.Linear(feat, N_BINS[n]) for n in ANGLES})
        self.reg = nn.ModuleDict({n: nn.Linear(feat, N_BINS[n]) for n in ANGLES})

    def forward(self, pooled: torch.Tensor) -> dict[str, torch.Tensor]:
        x = self.compress(pooled)
        out = {f"{n}_logits": self.cls[n](x) for n in ANGLES}
        out.update({f"{n}_offset": self.reg[n](x) for n in ANGLES})
        return out


# ----------------------------------------------------------------------------------------------
# The network


def _feature_hw(size: int) -> int:
    """Spatial size of the stride-32 map: five stride-2 layers, each ceil(n / 2) (k3p1, k5p2, k7p3)."""
    for _ in range(5):
        size = (size + 1) // 2
    return size


class PoseNet(nn.Module):
    def __init__(self, config: PoseNetConfig):
        super().__init__()
        self.config = config
        c = BACKBONES[config.backbone]
        tv = getattr(torchvision.models, config.backbone)(weights=None)
        if config.backbone.startswith("resnet"):
            tv.fc = nn.Identity()  # torchvision keys stay conv1/bn1/layer1..4, fc dropped on load
            self.backbone = tv
        else:
            self.backbone = tv.features
        hw = _feature_hw(config.input_size)
        self.vuf = VUF(c, config.vuf_channels, config.vuf_expand, (hw, hw)) if config.uses_vuf else None
        self.gce = GCE(c, c) if config.uses_gce else None
        self.cbam1 = CBAM(c) if config.uses_gce else None
        self.cgf = CGF(c, c) if config.uses_cgf else None
        self.cbam2 = CBAM(c) if config.uses_cgf else None
        self.predictor = BinPredictor(c, config.predictor_channels)
        self.category_head = nn.Linear(c, len(config.categories)) if config.categories else None
        self.register_buffer("mean", torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1) * 255)
        self.register_buffer("std", torch.tensor([0.229, 0.224, 0.225]).view(1, 3, 1, 1) * 255)

    def features(self, x: torch.Tensor) -> torch.Tensor:
        """Normalised image -> backbone map (B, C, h, w) at stride 32."""
        b = self.backbone
        if isinstance(b, torchvision.models.ResNet):
            x = b.maxpool(b.relu(b.bn1(b.conv1(x))))
            return b.layer4(b.layer3(b.layer2(b.layer1(x))))
        return b(x)

    def forward(self, image: torch.Tensor) -> dict[str, torch.Tensor]:
        """image: (B, 3, S, S) float RGB 0..255 (S = config.input_size; any multiple of 32 works).
        -> {azimuth,elevation,inplane}_{logits,offset} (B, n_bins), feature (B, C) pooled backbone
        (the PoseNCE embedding), feature_max (B, C) its max-pooled map, pooled (B, C) the attended
        map the predictor reads, pooled; and where built:
        vuf_*_logits, vuf_weight (B, 3), category_logits."""
        x = self.features((image - self.mean) / self.std)
        out: dict[str, torch.Tensor] = {"feature": x.mean((2, 3)), "feature_max": x.amax((2, 3))}
        if self.vuf is not None:
            v = self.vuf(out["feature"], tuple(x.shape[-2:]))
            out.update({k: t for k, t in v.items() if k.startswith("vuf_")})
            out["vuf_weight"] = v["weight"]
            if self.gce is None:
                x = x * torch.sigmoid(v["map"])  # VUF only: uncertainty weight on the backbone map
            else:
                x = self.cbam1(self.gce(x, v["map"]))
                if self.cgf is not None:
                    x = self.cbam2(self.cgf(x, v["map"]))
        pooled = x.mean((2, 3))
        out["pooled"] = pooled
        out.update(self.predictor(pooled))
        if self.category_head is not None:
            out["category_logits"] = self.category_head(pooled)
        return out


def load_backbone(model: PoseNet, path: str) -> list[str]:
    """Load a torchvision-format backbone state dict (.pth/.pt/.safetensors) into model.backbone;
    the classifier (fc. / classifier.) is ignored, a 'features.' prefix (MobileNetV3) stripped.
    Returns the backbone keys that were missing; raises if none of the file's keys fit."""
    from workers.nets.weights import load_state_dict

    sd = load_state_dict(path)
    if model.config.backbone.startswith("resnet"):
        sd = {k: v for k, v in sd.items() if not k.startswith("fc.")}
    else:
        sd = {k[len("features."):] if k.startswith("features.") else k: v for k, v in sd.items()
              if not k.startswith("classifier.")}
    own = model.backbone.state_dict()
    if not any(k in own and own[k].shape == v.shape for k, v in sd.items()):
        raise ValueError(f"{path} holds no {model.config.backbone} backbone weights")
    missing, _unexpected = model.backbone.load_state_dict(sd, strict=False)
    return list(missing)
