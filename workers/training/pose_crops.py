"""Training crops for the rotation network: one sprite, rotated in-plane, over a background crop.

The crop is made the way the pipeline crops a detection (cad_store.views.bbox_crop_affine: a
square about the box centre, side = long side * (1 + 2 margin)), with the box jittered in
scale and position as a detector's box would be. Labels in the paper's convention: azimuth,
elevation of the sprite, in-plane = the 2D rotation in the sense of Rz(i) (clockwise on screen).
Crop i of a run comes from SeedSequence([seed, i]) alone.

A share of the crops (``rendered_p``) may instead come from whole 3D-rendered scenes
(workers/training/rendered_scenes.py): perspective, the panorama's light, contact shadows and
occluders as photos have them, cut about the object's visible box with the same jitter.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from cad_store.views import BBOX_MARGIN, bbox_crop_affine, warp
from workers.bench.make import _jitter
from workers.training.scenes import BackgroundBank, _rotate_rgba
from workers.training.sprites import SpriteSet


@dataclass(frozen=True)
class PoseCropParams:
    size: int = 128
    inplane_sigma: float = 8.0  # degrees; photos are mostly upright
    inplane_max: float = 30.0
    box_scale_jitter: float = 0.12  # detector boxes are this much too large or small
    box_shift_jitter: float = 0.06  # ... and off by this fraction of their size
    occluder_p: float = 0.2
    # P(a crop is one of a 3D-rendered scene's objects, RenderedObjects of rendered_dir) instead
    # of a sprite's
    rendered_p: float = 0.0
    rendered_dir: str = ""


def _jittered_crop(img: np.ndarray, bbox, rng: np.random.Generator, p: PoseCropParams) -> np.ndarray:
    """The pipeline's crop of img about bbox (x0, y0, x1, y1) jittered as a detector's box is, then
    photometric jitter -> (S, S, 3) uint8."""
    bx0, by0, bx1, by1 = bbox
    sc = 1 + rng.uniform(-p.box_scale_jitter, p.box_scale_jitter)
    cx = (bx0 + bx1) / 2 + rng.uniform(-p.box_shift_jitter, p.box_shift_jitter) * (bx1 - bx0)
    cy = (by0 + by1) / 2 + rng.uniform(-p.box_shift_jitter, p.box_shift_jitter) * (by1 - by0)
    hw_, hh = (bx1 - bx0) * sc / 2, (by1 - by0) * sc / 2
    M = bbox_crop_affine((cx - hw_, cy - hh, cx + hw_, cy + hh), p.size, BBOX_MARGIN)
    crop = warp(img, M, p.size).astype(np.float32, copy=False)  # the crop, not the whole photo, as float
    return np.clip(_jitter(crop, rng, {}), 0, 255).astype(np.uint8)


def make_rendered_pose_crop(objects, categories: list[str], rng: np.random.Generator,
                            p: PoseCropParams = PoseCropParams()):
    """objects: RenderedObjects. -> (crop, label dict as make_pose_crop's)."""
    rgb, o = objects[int(rng.integers(len(objects)))]
    label = {"azimuth": float(o["azimuth"]), "elevation": float(o["elevation"]), "inplane": float(o["inplane"]),
             "category": categories.index(o["category"]), "cad_id": o["cad_id"]}
    return _jittered_crop(rgb, o["bbox"], rng, p), label


def make_pose_crop(sprites: list[SpriteSet], categories: list[str], bank: BackgroundBank, rng: np.random.Generator,
                   p: PoseCropParams = PoseCropParams()):
    """-> (crop (S, S, 3) uint8 RGB, label dict: azimuth, elevation, inplane (degrees), category index,
    cad_id)."""
    s = sprites[int(rng.integers(len(sprites)))]
    j = int(rng.integers(len(s.hw)))
    inplane = float(np.clip(rng.normal(0, p.inplane_sigma), -p.inplane_max, p.inplane_max))
    spr = _rotate_rgba(s.sprite(j), float(rng.uniform(0.6, 1.2)), -inplane)  # cv2: counter-clockwise
    h, w = spr.shape[:2]
    # canvas twice the sprite: room for the jittered box and its margin
    H, W = 2 * h, 2 * w
    bg = bank.sample(rng, W, H).astype(np.float32)
    y0, x0 = (H - h) // 2, (W - w) // 2
    a = spr[..., 3:].astype(np.float32) / 255.0
    bg[y0:y0 + h, x0:x0 + w] = bg[y0:y0 + h, x0:x0 + w] * (1 - a) + spr[..., :3].astype(np.float32) * a
    ys, xs = np.nonzero(spr[..., 3] > 127)
    bx0, by0, bx1, by1 = x0 + xs.min() - 0.5, y0 + ys.min() - 0.5, x0 + xs.max() + 0.5, y0 + ys.max() + 0.5
    if rng.random() < p.occluder_p:  # a flat blob over part of the object
        r = rng.uniform(0.1, 0.3) * max(bx1 - bx0, by1 - by0)
        c = (int(rng.uniform(bx0, bx1)), int(rng.uniform(by0, by1)))
        cv2.circle(bg, c, int(r), tuple(float(v) for v in rng.uniform(20, 235, 3)), -1)
    crop = _jittered_crop(bg, (bx0, by0, bx1, by1), rng, p)
    label = {"azimuth": float(s.azimuth[j]), "elevation": float(s.elevation[j]), "inplane": inplane,
             "category": categories.index(s.category), "cad_id": s.cad_id}
    return crop, label

