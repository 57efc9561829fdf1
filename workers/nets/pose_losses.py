"""PoseNet losses: bin CE (Eq. 5) + offset Smooth-L1 (Eq. 6) + quaternion loss (Eqs. 10-15) + PoseNCE.

Offsets follow workers.nets.posenet (fraction in [0, 1) of the true bin, PoseContrast reference):
Smooth-L1 on 5 x offset, at the true bin only. The quaternion of Eqs. 11-14 is that of
cad_store.frames.paper_quaternion, with a, e, i the true angles (e in [-90, 90], not the label).
Note: Eqs. 11-14 are the ZYX (yaw-pitch-roll) quaternion of Rz(a) Ry(e) Rx(i), not of the ZXZ
rotation of Eqs. 26-31; the loss keeps the paper's formula. For a change of one angle by d it is
alpha * sin^2(d / 2) in either convention: 0 at the truth, symmetric, largest at d = 180 (Fig. 6).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F

from workers.nets.posenet import ANGLES, BIN_DEG, encode_angles


@dataclass
class PoseLossWeights:
    bins: float = 1.0  # CE over bins, summed over the three angles (PoseContrast)
    offset: float = 1.0  # Smooth-L1 on 5 x the true bin's offset
    quaternion: float = 0.0  # L_Q weight; "proposed" turns it on
    alpha: float = 3.0  # Eq. 15
    quaternion_mode: str = "expected"  # or "argmax" (see quaternion_loss_from_output)
    vuf_bins: float = 1.0  # CE on the VUF sub-network's own bin logits (when built)
    category: float = 1.0  # CE on category_logits (when built and target has 'category')
    pose_nce: float = 0.0  # PoseContrast's contrastive loss; needs target['positive_feature']
    nce_tau: float = 0.5

    @classmethod
    def for_variant(cls, variant: str, **kw) -> "PoseLossWeights":
        """Table 9: only 'proposed' trains with the quaternion loss."""
        kw.setdefault("quaternion", 1.0 if variant == "proposed" else 0.0)
        return cls(**kw)


def paper_quaternion(angles: torch.Tensor) -> torch.Tensor:
    """Eqs. 11-14: (..., 3) degrees (a, e, i) -> (..., 4) unit quaternion [x, y, z, w]."""
    h = torch.deg2rad(angles) / 2.0
    ca, ce, ci = torch.cos(h).unbind(-1)
    sa, se, si = torch.sin(h).unbind(-1)
    x = ca * ce * si - sa * se * ci
    y = ca * se * ci + sa * ce * si
    z = sa * ce * ci - ca * se * si
    w = ca * ce * ci + sa * se * si
    return torch.stack([x, y, z, w], -1)


def quaternion_loss(pred_deg: torch.Tensor, gt_deg: torch.Tensor, alpha: float = 3.0) -> torch.Tensor:
    """Eq. 15 per sample: alpha * (1 - <Q(pred), Q(gt)>^2); (..., 3) degrees -> (...)."""
    dot = (paper_quaternion(pred_deg) * paper_quaternion(gt_deg)).sum(-1)
    return alpha * (1.0 - dot ** 2)


def _bin_angles(out: dict, name: str, shift: float) -> torch.Tensor:
    """(B, n) angle of every bin with its own predicted offset: 15 * (b + off_b) - shift."""
    off = out[f"{name}_offset"]
    idx = torch.arange(off.shape[1], device=off.device, dtype=off.dtype)
    return BIN_DEG * (idx + off) - shift


def expected_quaternion_loss(out: dict, gt_deg: torch.Tensor, alpha: float = 3.0) -> torch.Tensor:
    """(B,) E[L_Q] over all 24 x 12 x 24 bin triples, each weighted by p_a p_e p_i and placed at
    its predicted offset. Differentiable in the logits, which the argmax reading is not.
    <Q, G> is trilinear in (cos, sin) of the three half angles, so it is an einsum."""
    half = [torch.deg2rad(_bin_angles(out, n, s)) / 2 for n, s in zip(ANGLES, (0.0, 90.0, 180.0))]
    cs = [torch.stack([torch.cos(h), torch.sin(h)], -1) for h in half]  # (B, n, 2), index 0 cos 1 sin
    gx, gy, gz, gw = paper_quaternion(gt_deg.to(cs[0].dtype)).unbind(-1)
    # coefficient of (a-term, e-term, i-term) in <Q, G>, from Eqs. 11-14 (0 = cos, 1 = sin)
    m = torch.stack([torch.stack([torch.stack([gw, gx], -1), torch.stack([gy, -gz], -1)], -2),
                     torch.stack([torch.stack([gz, gy], -1), torch.stack([-gx, gw], -1)], -2)], -3)  # (B,2,2,2)
    dot = torch.einsum("bpu,bqv,brt,buvt->bpqr", cs[0], cs[1], cs[2], m)
    pa, pe, pi = (out[f"{n}_logits"].softmax(-1) for n in ANGLES)
    prob = pa[:, :, None, None] * pe[:, None, :, None] * pi[:, None, None, :]
    return alpha * (prob * (1.0 - dot ** 2)).sum((1, 2, 3))


def quaternion_loss_from_output(out: dict, gt_deg: torch.Tensor, alpha: float = 3.0,
                                mode: str = "expected") -> torch.Tensor:
    """Batch mean of L_Q. 'argmax': the literal reading (decoded angles of the top bins; gradient
    only through the offsets). 'expected' (default): expected_quaternion_loss."""
    if mode == "argmax":
        from workers.nets.posenet import decode_angles

        return quaternion_loss(decode_angles(out, clamp_offset=False), gt_deg, alpha).mean()
    if mode != "expected":
        raise ValueError("quaternion_mode must be 'expected' or 'argmax'")
    return expected_quaternion_loss(out, gt_deg, alpha).mean()


def view_rotation_t(angles: torch.Tensor) -> torch.Tensor:
    """Torch cad_store.frames.view_rotation: (..., 3) degrees -> (..., 3, 3)."""
    a, e, i = torch.deg2rad(angles).unbind(-1)
    e = e + math.pi / 2
    ca, sa, ce, se, ci, si = a.cos(), a.sin(), e.cos(), e.sin(), i.cos(), i.sin()
    r = torch.stack([ci * ca - si * ce * sa, si * ca + ci * ce * sa, se * sa,
                     -ci * sa - si * ce * ca, -si * sa + ci * ce * ca, se * ca,
                     si * se, -ci * se, ce], -1).view(*angles.shape[:-1], 3, 3)
    return r.transpose(-1, -2)


def geodesic_deg_t(angles1: torch.Tensor, angles2: torch.Tensor) -> torch.Tensor:
    """Rotation error (Section 4.2) between viewpoints (..., 3) degrees -> (...) degrees."""
    r1, r2 = view_rotation_t(angles1), view_rotation_t(angles2)
    c = ((r1 * r2).sum((-1, -2)) - 1.0) / 2.0
    return torch.rad2deg(torch.acos(c.clamp(-1.0, 1.0)))


def pose_nce(feat: torch.Tensor, feat_pos: torch.Tensor, angles_deg: torch.Tensor, tau: float = 0.5) -> torch.Tensor:
    """PoseContrast's PoseNCE (linear weighting): features (B, D) of the images and of their
    positive views, angles (B, 3). Negatives are the other images of the batch, each weighted by
    its rotation distance / 180, so same-pose images do not repel.
    loss_n = -log(exp(s_nn+ / tau) / (exp(s_nn+ / tau) + sum_m d_nm exp(s_nm / tau)))."""
    f = F.normalize(feat, dim=-1)
    fp = F.normalize(feat_pos, dim=-1)
    b = f.shape[0]
    dist = geodesic_deg_t(angles_deg[:, None, :].expand(b, b, 3), angles_deg[None, :, :].expand(b, b, 3)) / 180.0
    dist = dist * (1.0 - torch.eye(b, device=f.device, dtype=dist.dtype))  # acos clamp noise on the diagonal
    pos = (f * fp).sum(-1, keepdim=True) / tau
    neg = f @ f.t() / tau + torch.log(dist.to(f.dtype))  # log 0 = -inf: zero weight
    logits = torch.cat([pos, neg], 1)
    return (torch.logsumexp(logits, 1) - pos[:, 0]).mean()


def pose_loss(out: dict, target: dict, weights: PoseLossWeights | None = None) -> dict[str, torch.Tensor]:
    """Losses of one batch. target: azimuth, elevation, inplane (B,) degrees; optional category
    (B,) long (-1 = unknown), positive_feature (B, C) (PoseNCE). -> named losses + 'total'."""
    w = weights or PoseLossWeights()
    gt = torch.stack([target["azimuth"], target["elevation"], target["inplane"]], -1).float()
    bins, offs = encode_angles(gt)
    parts: dict[str, torch.Tensor] = {}
    parts["bins"] = sum(F.cross_entropy(out[f"{n}_logits"], bins[:, k]) for k, n in enumerate(ANGLES))
    pred_off = torch.stack([out[f"{n}_offset"].gather(1, bins[:, k:k + 1])[:, 0] for k, n in enumerate(ANGLES)], -1)
    parts["offset"] = F.smooth_l1_loss(5.0 * pred_off, 5.0 * offs.to(pred_off.dtype))
    total = w.bins * parts["bins"] + w.offset * parts["offset"]
    if w.quaternion:
        parts["quaternion"] = quaternion_loss_from_output(out, gt, w.alpha, w.quaternion_mode)
        total = total + w.quaternion * parts["quaternion"]
    if w.vuf_bins and "vuf_azimuth_logits" in out:
        parts["vuf_bins"] = sum(F.cross_entropy(out[f"vuf_{n}_logits"], bins[:, k]) for k, n in enumerate(ANGLES))
        total = total + w.vuf_bins * parts["vuf_bins"]
    if w.category and "category_logits" in out and "category" in target and (target["category"] >= 0).any():
        parts["category"] = F.cross_entropy(out["category_logits"], target["category"], ignore_index=-1)
        total = total + w.category * parts["category"]
    if w.pose_nce:
        parts["pose_nce"] = pose_nce(out["feature"], target["positive_feature"], gt, w.nce_tau)
        total = total + w.pose_nce * parts["pose_nce"]
    return {"total": total, **parts}
