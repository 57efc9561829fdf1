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
from typing import Callable, NamedTuple

import cv2
import numpy as np

from cad_store.frames import make_transform
from cad_store.views import bbox_crop_affine
from workers.stages.detect import mask_iou

# renders the model's silhouette (S, S) bool at T_cam_from_canon with crop intrinsics K_crop
SilhouetteRenderer = Callable[[np.ndarray, np.ndarray], np.ndarray]
# ... the silhouettes of several poses at once: (list of T_cam_from_canon, K_crop) -> list of (S, S) bool
ManyRenderer = Callable[[list, np.ndarray], list]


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
    render_many: ManyRenderer | None = None,
) -> RefineResult:
    """target (S, S) bool: the detected mask in the crop whose intrinsics are K_crop.
    render_many: renders a step's poses at once (the same silhouettes as render's, cheaper);
    the search and its result do not change."""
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
        tries = []  # every +/- step, in order, as far as the budget goes
        for k in range(6):
            for sign in (1.0, -1.0):
                if renders + len(tries) < max_renders:
                    p = np.zeros(6)
                    p[k] = sign * steps[k]
                    tries.append(perturb(T, K_crop, p))
        sils = render_many(tries, K_crop) if render_many is not None else [render(Tk, K_crop) for Tk in tries]
        renders += len(tries)
        cand_T, cand_iou = None, best
        for Tk, sil_k in zip(tries, sils):
            iou = mask_iou(sil_k, target)
            if iou > cand_iou + 1e-6:
                cand_T, cand_iou = Tk, iou
        if cand_T is None:
            steps = steps / 2
        else:
            T, best = cand_T, cand_iou
    return RefineResult(T, best, start, renders)


HOG_CELLS = 7  # gradient-orientation histograms on a 7 x 7 grid of cells ...
HOG_BINS = 9  # ... of 9 unsigned orientations (20 deg each)
HIST_BINS = (18, 8)  # hue x saturation bins of the colour histogram
LAB_SCALE = 10.0  # a/b distance (OpenCV 8-bit Lab units) at which the lab score falls to 1/e


@dataclass(frozen=True)
class Appearance:
    """What appearance_scores compares of one image: gray levels, blurred (r, g) chromaticity and
    Lab (a, b), gradients for the orientation histograms, and hue / saturation. The photo's is
    computed once per object, a candidate's render's once per placement."""

    gray: np.ndarray  # (S, S) float64
    chroma: np.ndarray  # (S, S, 2) float64, R / (R + G + B) and G / (R + G + B) after a blur
    lab_ab: np.ndarray  # (S, S, 2) float64, Lab a and b (8-bit units) after the same blur
    grad_mag: np.ndarray  # (S, S) float64 Sobel gradient magnitude
    grad_bin: np.ndarray  # (S, S) int orientation bin in [0, HOG_BINS)
    hsv: np.ndarray  # (S, S, 3) uint8 (OpenCV: hue 0..179)

    @classmethod
    def of(cls, rgb: np.ndarray) -> "Appearance":
        gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(np.float64)
        # compared pixel by pixel after a blur, since the alignment is approximate
        blurred = cv2.GaussianBlur(rgb, (0, 0), 2.0)
        x = blurred.astype(np.float64) + 1.0
        gx = cv2.Sobel(gray, cv2.CV_64F, 1, 0, ksize=3)
        gy = cv2.Sobel(gray, cv2.CV_64F, 0, 1, ksize=3)
        b = ((np.arctan2(gy, gx) % np.pi) / np.pi * HOG_BINS).astype(int)
        return cls(gray, x[..., :2] / x.sum(axis=-1, keepdims=True),
                   cv2.cvtColor(blurred, cv2.COLOR_RGB2LAB)[..., 1:].astype(np.float64),
                   np.hypot(gx, gy), np.minimum(b, HOG_BINS - 1), cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV))


class AppearanceScores(NamedTuple):
    """A colour render against the photo where both masks agree (appearance_scores)."""

    ncc: float = 0.0
    colour: float = 0.0
    lab: float = 0.0
    hog: float = 0.0
    hist: float = 0.0


def orientation_histograms(a: Appearance, mask: np.ndarray) -> np.ndarray:
    """HOG-like descriptor: per cell of a HOG_CELLS grid, the gradient magnitude (inside mask)
    summed per orientation bin; all cells concatenated, unit L2 norm (0 where no gradient)."""
    S = mask.shape[0]
    cell = np.minimum(np.arange(S) * HOG_CELLS // S, HOG_CELLS - 1)
    idx = (cell[:, None] * HOG_CELLS + cell[None, :]) * HOG_BINS + a.grad_bin
    h = np.bincount(idx[mask], a.grad_mag[mask], HOG_CELLS * HOG_CELLS * HOG_BINS)
    n = np.linalg.norm(h)
    return h / n if n > 0 else h


def hue_saturation_histogram(a: Appearance, mask: np.ndarray) -> np.ndarray:
    """Hue x saturation histogram of the pixels in mask, summing to 1."""
    h = cv2.calcHist([a.hsv], [0, 1], mask.astype(np.uint8), list(HIST_BINS), [0, 180, 0, 256])
    return h / max(float(h.sum()), 1e-9)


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


def appearance_scores(photo: Appearance, render: Appearance, target: np.ndarray, rendered: np.ndarray) -> AppearanceScores:
    """How a colour render looks against the photo where both masks agree (all 0 when they
    overlap on fewer than 20 pixels):

    ncc: zero-mean normalised cross-correlation of the gray levels (shading and part layout,
    insensitive to exposure and contrast), in [-1, 1]. colour: the mean over those pixels of
    exp(-d / 0.1), d the distance between the photo's and the render's (r, g) chromaticities after
    a blur, in (0, 1] (brightness left out: it follows the lighting; per pixel rather than the mean
    colour: measured 61.9 vs 60.2 % top-1 on the tuning set). lab: the same with the Lab (a, b)
    distance, exp(-d / LAB_SCALE) (perceptual: separates colours rg chromaticity crowds together).
    hog: cosine of the two orientation_histograms (internal edges and their layout, lighting-
    invariant), in [0, 1]. hist: intersection of the two hue_saturation_histograms, in [0, 1]
    (colour proportions, insensitive to misalignment). lab, hog and hist together: tuning-set
    top-1 71 -> 77 %, docs/BENCHMARKS.md "Appearance features"."""
    both = target & rendered
    if np.count_nonzero(both) < 20:
        return AppearanceScores()
    g1, g2 = photo.gray[both], render.gray[both]
    g1 = g1 - g1.mean()
    g2 = g2 - g2.mean()
    den = np.sqrt((g1 ** 2).sum() * (g2 ** 2).sum())
    ncc = float((g1 * g2).sum() / den) if den > 1e-6 else 0.0
    d = np.linalg.norm(photo.chroma[both] - render.chroma[both], axis=1)
    d_lab = np.linalg.norm(photo.lab_ab[both] - render.lab_ab[both], axis=1)
    hog = float(orientation_histograms(photo, both) @ orientation_histograms(render, both))
    hist = float(np.minimum(hue_saturation_histogram(photo, both), hue_saturation_histogram(render, both)).sum())
    return AppearanceScores(ncc, float(np.exp(-d / 0.1).mean()), float(np.exp(-d_lab / LAB_SCALE).mean()), hog, hist)
