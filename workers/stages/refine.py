"""Refine stage: render-and-compare of the full 6-DoF pose against the detected mask.

The fit stage places the chosen model from its bin-centre rotation and the detected box; the
rotation is off by up to half a bin (7.5 deg per axis) and the box ignores the silhouette's shape.
Here the pose is searched locally to maximise the IoU between the model's silhouette, rendered
depth-only in a small crop around the detection, and the detected mask:

1. a moment step: shift the object on the image plane so the rendered silhouette's centroid
   lands on the mask's, and move it along its ray so the areas agree (one render each);
2. compass (pattern) search over six parameters: rotation about the camera's x, y, z axes through
   the object's origin, image-plane shift and depth; every +/- step is tried, the best improving
   one is taken, and all steps halve when none improves, until the render budget is spent.

Gradient-free on purpose: a depth-only render at 96-128 px costs a few ms, the objective is
piecewise constant in the parameters, and the search needs no differentiable renderer.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import cv2
import numpy as np

from cad_store.frames import make_transform
from cad_store.views import bbox_crop_affine
from workers.stages.detect import mask_iou

# renders the model's silhouette (S, S) bool at T_cam_from_canon with crop intrinsics K_crop
SilhouetteRenderer = Callable[[np.ndarray, np.ndarray], np.ndarray]


@dataclass(frozen=True)
class RefineResult:
    T_cam_from_canon: np.ndarray  # (4, 4) refined
    iou: float  # silhouette IoU at the refined pose (crop resolution)
    iou_start: float  # ... at the pose it started from
    renders: int


def crop_frame(bbox, size: int, margin: float = 0.25) -> np.ndarray:
    """(3, 3) map from image pixels to a size x size crop: square, centred on bbox, side = longest
    bbox side * (1 + 2 margin) so a pose that overshoots the box is still seen."""
    return np.vstack([bbox_crop_affine(bbox, size, margin), [0.0, 0.0, 1.0]])


def crop_intrinsics(K: np.ndarray, A: np.ndarray) -> np.ndarray:
    """Intrinsics of the crop: the crop's pixel map (3, 3) after K."""
    return A @ np.asarray(K, np.float64)


def perturb(T: np.ndarray, K_crop: np.ndarray, p: np.ndarray) -> np.ndarray:
    """T moved by p = (rx, ry, rz deg about camera axes through the object's origin,
    du, dv crop pixels on the image plane, ds log-depth along the ray)."""
    R, t = T[:3, :3], T[:3, 3]
    R2 = cv2.Rodrigues(np.deg2rad(np.asarray(p[:3], np.float64)))[0] @ R
    z = t[2]
    t2 = t + np.array([p[3] * z / K_crop[0, 0], p[4] * z / K_crop[1, 1], 0.0])
    t2 = t2 * np.exp(p[5])  # along the ray through the origin: its projection stays put
    return make_transform(R2, t2)


def moment_step(T: np.ndarray, K_crop: np.ndarray, rendered: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Translate T so the rendered silhouette's centroid and area match the target's."""
    if not rendered.any() or not target.any():
        return T
    ry, rx = np.nonzero(rendered)
    ty, tx = np.nonzero(target)
    ds = 0.5 * np.log(len(rx) / len(tx))  # area ~ 1 / depth^2
    T1 = perturb(T, K_crop, np.array([0, 0, 0, tx.mean() - rx.mean(), ty.mean() - ry.mean(), 0.0]))
    return perturb(T1, K_crop, np.array([0, 0, 0, 0, 0, ds]))


def refine_pose(
    render: SilhouetteRenderer,
    T0: np.ndarray,
    K_crop: np.ndarray,
    target: np.ndarray,
    max_renders: int = 40,
    rot_step_deg: float = 6.0,
    shift_step_px: float = 2.0,
    depth_step: float = 0.03,
    min_rot_step_deg: float = 0.75,
) -> RefineResult:
    """target (S, S) bool: the detected mask in the crop whose intrinsics are K_crop."""
    target = np.asarray(target, bool)
    T = np.asarray(T0, np.float64)
    sil = render(T, K_crop)
    best = mask_iou(sil, target)
    start, renders = best, 1
    if renders < max_renders:
        T1 = moment_step(T, K_crop, sil, target)
        iou1 = mask_iou(render(T1, K_crop), target)
        renders += 1
        if iou1 > best:
            T, best = T1, iou1
    steps = np.array([rot_step_deg] * 3 + [shift_step_px] * 2 + [depth_step], np.float64)
    while renders < max_renders and steps[0] >= min_rot_step_deg:
        cand_T, cand_iou = None, best
        for k in range(6):
            for sign in (1.0, -1.0):
                if renders >= max_renders:
                    break
                p = np.zeros(6)
                p[k] = sign * steps[k]
                Tk = perturb(T, K_crop, p)
                iou = mask_iou(render(Tk, K_crop), target)
                renders += 1
                if iou > cand_iou + 1e-6:
                    cand_T, cand_iou = Tk, iou
        if cand_T is None:
            steps = steps / 2
        else:
            T, best = cand_T, cand_iou
    return RefineResult(T, best, start, renders)


@dataclass(frozen=True)
class Appearance:
    """What appearance_scores compares of one image: gray levels and blurred (r, g) chromaticity.
    The photo's is computed once per object, a candidate's render's once per placement."""

    gray: np.ndarray  # (S, S) float64
    chroma: np.ndarray  # (S, S, 2) float64, R / (R + G + B) and G / (R + G + B) after a blur

    @classmethod
    def of(cls, rgb: np.ndarray) -> "Appearance":
        gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(np.float64)
        # compared pixel by pixel after a blur, since the alignment is approximate
        x = cv2.GaussianBlur(rgb, (0, 0), 2.0).astype(np.float64) + 1.0
        return cls(gray, x[..., :2] / x.sum(axis=-1, keepdims=True))


@dataclass(frozen=True)
class CropView:
    """One detection seen in the refine crop: built once per object, shared by its candidates."""

    C: np.ndarray  # (3, 3) work image -> crop pixels
    target: np.ndarray  # (S, S) bool, the detected mask
    rgb: np.ndarray  # (S, S, 3) uint8, the photo
    photo: Appearance  # ... as appearance_scores compares it

    @classmethod
    def of(cls, rgb: np.ndarray, mask: np.ndarray, bbox, size: int, margin: float) -> "CropView":
        C = crop_frame(bbox, size, margin)
        target = cv2.warpAffine(mask.astype(np.uint8), C[:2], (size, size), flags=cv2.INTER_NEAREST) > 0
        # the photo is usually shrunk several times: warp at 2x, then area-average (less aliasing)
        C2 = np.diag([2.0, 2.0, 1.0]) @ C
        C2[:2, 2] += 0.5  # pixel centres: x2 = 2 x + 0.5
        big = cv2.warpAffine(rgb, C2[:2], (2 * size, 2 * size), flags=cv2.INTER_LINEAR)
        small = cv2.resize(big, (size, size), interpolation=cv2.INTER_AREA)
        return cls(C, target, small, Appearance.of(small))


def appearance_scores(photo: Appearance, render: Appearance, target: np.ndarray, rendered: np.ndarray) -> tuple[float, float]:
    """(ncc, colour) of a colour render against the photo where both masks agree.

    ncc: zero-mean normalised cross-correlation of the gray levels (shading and part layout,
    insensitive to exposure and contrast), in [-1, 1]. colour: the mean over those pixels of
    exp(-d / 0.1), d the distance between the photo's and the render's (r, g) chromaticities after
    a blur, in (0, 1] (brightness left out: it follows the lighting; per pixel rather than the mean
    colour: measured 61.9 vs 60.2 % top-1 on the tuning set)."""
    both = target & rendered
    if np.count_nonzero(both) < 20:
        return 0.0, 0.0
    g1, g2 = photo.gray[both], render.gray[both]
    g1 = g1 - g1.mean()
    g2 = g2 - g2.mean()
    den = np.sqrt((g1 ** 2).sum() * (g2 ** 2).sum())
    ncc = float((g1 * g2).sum() / den) if den > 1e-6 else 0.0
    d = np.linalg.norm(photo.chroma[both] - render.chroma[both], axis=1)
    return ncc, float(np.exp(-d / 0.1).mean())
