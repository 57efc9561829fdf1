"""Fit stage: focal length and translation of the chosen model (PAPER.md Section 3.5, Eq. 25).

The rotation comes from a virtual camera looking straight at the object (the crop). Here:
1. depth d (and f when unknown) by maximising the IoU between the projected model's bbox and the
   detected bbox, both centred (reading: the paper compares them inside the crop, where only size
   and shape are informative), on the paper's (f, tz) grid for a unit-size model;
2. (u, v) = where the model origin lands in the original image, from the detected box;
3. Eq. 25: tx = tz (u - cx) / f, ty = tz (v - cy) / f with tz the depth along the ray;
4. R_cam = R_ray @ R_virtual, R_ray turning the optical axis onto the ray through (u, v).
All pixel quantities are in the upright ORIGINAL image; vertices in the canonical frame, metres.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cad_store.frames import make_transform, rotation_between
from workers.config import PipelineConfig


@dataclass(frozen=True)
class FitResult:
    T_cam_from_canon: np.ndarray  # (4, 4)
    K: np.ndarray  # (3, 3) original image pixels
    iou: float  # bbox IoU of the fitted projection
    f_estimated: bool


def eq25_translation(tz: float, u: float, v: float, cx: float, cy: float, fx: float, fy: float | None = None) -> np.ndarray:
    """Eq. 25 (reading with the principal point): t = (tz (u - cx) / f, tz (v - cy) / f, tz)."""
    return np.array([tz * (u - cx) / fx, tz * (v - cy) / (fy or fx), tz])


def project_boxes(hull: np.ndarray, R: np.ndarray, f: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Projected bboxes of hull (H, 3) rotated by R at depth d (G,) with focal f (G,) and
    principal point 0 -> (G, 4) [x0, y0, x1, y1]. Points behind the camera are clamped."""
    p = hull @ R.T  # (H, 3)
    z = np.maximum(p[None, :, 2] + d[:, None], 1e-6)  # (G, H)
    u = f[:, None] * p[None, :, 0] / z
    v = f[:, None] * p[None, :, 1] / z
    return np.stack([u.min(1), v.min(1), u.max(1), v.max(1)], axis=1)


def centred_iou(boxes: np.ndarray, w: float, h: float) -> np.ndarray:
    """IoU of (G, 4) boxes with a w x h box after centring both."""
    bw = boxes[:, 2] - boxes[:, 0]
    bh = boxes[:, 3] - boxes[:, 1]
    inter = np.minimum(bw, w) * np.minimum(bh, h)
    return inter / (bw * bh + w * h - inter)


def fit_pose(
    hull: np.ndarray,
    R_virtual: np.ndarray,
    bbox: tuple[float, float, float, float],
    image_size: tuple[int, int],
    K_known: np.ndarray | None,
    config: PipelineConfig,
) -> FitResult:
    """hull (H, 3) canonical metres; bbox detected in original pixels; image_size (W, H)."""
    x0, y0, x1, y1 = bbox
    bw, bh = x1 - x0, y1 - y0
    W, H = image_size
    diameter = 2.0 * float(np.linalg.norm(hull, axis=1).max())
    unit = hull / diameter
    if K_known is None:
        # the paper's grid, in a fit_crop_px crop around the box (crop side = longest box side)
        crop = max(bw, bh)
        s = config.fit_crop_px / crop
        fs = np.arange(*config.f_grid[:2], config.f_grid[2])
        fs = np.append(fs, config.f_grid[1]) if fs[-1] < config.f_grid[1] else fs
        tzs = np.arange(config.tz_grid[0], config.tz_grid[1] + 1e-9, config.tz_grid[2])
        F, TZ = (g.ravel() for g in np.meshgrid(fs, tzs))
        ious = centred_iou(project_boxes(unit, R_virtual, F, TZ), bw * s, bh * s)
        f_of_fov = lambda fov: 0.5 * max(W, H) / np.tan(np.deg2rad(fov) / 2) * s  # noqa: E731 (crop px)
        f_prior = f_of_fov(config.f_prior_fov_deg)
        # beyond the paper: the grid is crop-relative, so keep only focal lengths that give the whole
        # photo a camera-like field of view; among near-ties on the IoU ridge prefer the prior
        lo, hi = f_of_fov(config.fov_range_deg[1]), f_of_fov(config.fov_range_deg[0])
        ok = (F >= lo) & (F <= hi)
        if ok.any():
            near = ok & (ious >= ious[ok].max() - config.f_tie_iou)
            j = np.flatnonzero(near)[np.argmin(np.abs(np.log(F[near] / f_prior)))]
            f = F[j] / s
        else:  # the object is so small in the photo that the grid holds no plausible f
            f = f_prior / s
        K = np.array([[f, 0, (W - 1) / 2.0], [0, f, (H - 1) / 2.0], [0, 0, 1.0]])
        estimated = True
    else:
        K = np.asarray(K_known, dtype=np.float64)
        f = float((K[0, 0] + K[1, 1]) / 2)
        estimated = False
    # depth at that f: fine 1-D search, log-spaced around the size-based guess (the paper's tz
    # step of 0.05 model sizes is too coarse for metric translation)
    size_guess = diameter * f / max(bw, bh, 1.0)
    ds = size_guess * np.exp(np.linspace(np.log(0.4), np.log(2.5), config.depth_steps))
    ious = centred_iou(project_boxes(hull, R_virtual, np.full_like(ds, f), ds), bw, bh)
    d = float(ds[int(ious.argmax())])
    iou = float(centred_iou(project_boxes(hull, R_virtual, np.array([f]), np.array([d])), bw, bh)[0])
    # where the model origin lands: detected-box centre minus the projected box's offset from the origin
    box = project_boxes(hull, R_virtual, np.array([f]), np.array([d]))[0]
    off = np.array([(box[0] + box[2]) / 2, (box[1] + box[3]) / 2])
    u, v = (x0 + x1) / 2 - off[0], (y0 + y1) / 2 - off[1]
    cx, cy = K[0, 2], K[1, 2]
    ray = np.linalg.solve(K, np.array([u, v, 1.0]))
    ray /= np.linalg.norm(ray)
    tz = d * ray[2]
    t = eq25_translation(tz, u, v, cx, cy, K[0, 0], K[1, 1])
    R = rotation_between(np.array([0.0, 0.0, 1.0]), ray) @ R_virtual
    return FitResult(make_transform(R, t), K, iou, estimated)
