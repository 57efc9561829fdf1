"""Masks that err the way SegNet's do, made from exact ones: the mask refiner's training inputs.

SegNet reads masks off a map at 1/4 of a 384 px image (96 cells on the long side), its
probability upsampled bilinearly, so a mask is the exact one

* seen at that coarse resolution (area-averaged, upsampled back) with a smooth random error
  field added (objects that bleed into a similar background, or fade where they are thin), and
  cut at a random level;
* sometimes grown or shrunk by a few pixels, with its gaps filled or its thin parts gone (a
  closing / opening at up to 12 / 6 % of its size), missing a chunk, or with a blob of background stuck
  to its outline;
* without the pieces that do not touch the object.

Everything is drawn from the generator passed in.
"""
from __future__ import annotations

import cv2
import numpy as np


def _ellipse(hw: tuple[int, int], centre, radii, angle: float) -> np.ndarray:
    out = np.zeros(hw, np.uint8)
    cv2.ellipse(out, (int(centre[0]), int(centre[1])), (max(1, int(radii[0])), max(1, int(radii[1]))), angle, 0, 360, 1, -1)
    return out > 0


def simulate_coarse(mask: np.ndarray, rng: np.random.Generator, cells: int = 96,
                    noise: float = 0.3, morph_p: float = 0.4, cut_p: float = 0.25, blob_p: float = 0.3,
                    close_p: float = 0.0, open_p: float = 0.0) -> np.ndarray:
    """(H, W) bool exact mask -> (H, W) bool mask with SegNet-like errors (never empty when the
    exact one is not)."""
    H, W = mask.shape
    ys, xs = np.nonzero(mask)
    if len(xs) == 0:
        return mask.copy()
    f = max(H, W) / cells
    w, h = max(2, int(round(W / f))), max(2, int(round(H / f)))
    small = cv2.resize(mask.astype(np.float32), (w, h), interpolation=cv2.INTER_AREA)
    if noise > 0:
        field = cv2.GaussianBlur(rng.normal(0, 1, (h, w)).astype(np.float32), (0, 0), float(rng.uniform(1.0, 3.0)))
        small += field / (field.std() + 1e-6) * float(rng.uniform(0, noise))
    up = cv2.resize(small, (W, H), interpolation=cv2.INTER_LINEAR)
    out = up >= float(rng.uniform(0.35, 0.65))
    bw, bh = xs.max() - xs.min() + 1, ys.max() - ys.min() + 1
    if rng.random() < morph_p:
        r = int(rng.integers(1, max(2, int(0.05 * np.sqrt(len(xs)))) + 1))
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
        op = cv2.dilate if rng.random() < 0.5 else cv2.erode
        out = op(out.astype(np.uint8), k) > 0
    size = np.sqrt(len(xs))
    if rng.random() < close_p:  # gaps filled: between slats, legs, a clock's rays
        r = max(1, int(size * rng.uniform(0.03, 0.12)))
        out = cv2.morphologyEx(out.astype(np.uint8), cv2.MORPH_CLOSE,
                               cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))) > 0
    if rng.random() < open_p:  # thin parts lost: legs, rods, rays
        r = max(1, int(size * rng.uniform(0.02, 0.06)))
        out = cv2.morphologyEx(out.astype(np.uint8), cv2.MORPH_OPEN,
                               cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))) > 0
    if rng.random() < cut_p:  # a part missed (thin legs, a handle, a low-contrast side)
        i = int(rng.integers(len(xs)))
        out &= ~_ellipse((H, W), (xs[i], ys[i]), (bw * rng.uniform(0.08, 0.3), bh * rng.uniform(0.08, 0.3)),
                         float(rng.uniform(0, 180)))
    if rng.random() < blob_p:  # background of the object's colour taken along
        edge = mask & ~(cv2.erode(mask.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0)
        ey, ex = np.nonzero(edge)
        i = int(rng.integers(len(ex)))
        out |= _ellipse((H, W), (ex[i], ey[i]), (bw * rng.uniform(0.05, 0.25), bh * rng.uniform(0.05, 0.25)),
                        float(rng.uniform(0, 180)))
    # SegNet groups pixels around an object's centre: specks of the error field far from the
    # object are not part of its mask
    n, labels = cv2.connectedComponents(out.astype(np.uint8), connectivity=8)
    if n > 2:
        near = cv2.dilate(mask.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
        keep = np.unique(labels[near & out])
        out = np.isin(labels, keep[keep > 0])
    if not out.any():
        out = mask.copy()
    return out
