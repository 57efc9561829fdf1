"""Training scenes for the detector: sprites pasted over panorama crops, with clutter and labels.

A scene holds 0-3 catalog objects (partial overlap allowed, later ones in front), background
clutter that is *not* an object (textured and flat blobs), contact shadows, occluders, and the
yardstick's photometric jitter (brightness/contrast/saturation/hue, noise, blur) and JPEG.
Labels: ``instances`` (H, W) int (0 = background, k = k-th object), ``semantic`` (H, W) uint8
(0 = background, c + 1 = category c, 255 = ignore: slivers of objects too hidden to count), and
one record per counted object.

Everything is drawn from the generator passed in: a scene is reproducible from its seed.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from workers.bench.make import _jitter, _occluder, _yaw, background_crop, panoramas, tone_map
from cad_store.frames import rot_x, rot_z
from workers.training.sprites import SpriteSet

IGNORE = 255


@dataclass(frozen=True)
class SceneParams:
    width: int = 256
    height: int = 192
    n_objects_p: tuple[float, ...] = (0.06, 0.54, 0.25, 0.15)  # P(0), P(1), P(2), P(3 objects)
    size_single: tuple[float, float] = (0.2, 0.85)  # object's long side / image short side
    size_multi: tuple[float, float] = (0.15, 0.6)
    min_visible: float = 0.3  # objects hidden more than this are 'ignore', not instances
    clutter_p: float = 0.6
    occluder_p: float = 0.3
    shadow_p: float = 0.6
    truncate_p: float = 0.15  # an object may reach past the image border ...
    truncate_slack: float = 0.3  # ... by up to this fraction of its size
    near_p: float = 0.0  # a later object is placed next to an earlier one (boxes overlapping, as in make_multi)
    # P(a scene is one of the 3D-rendered banks', workers/training/rendered_scenes.py, resized to
    # width x height) instead of a sprite composite; rendered_dirs hold the banks
    rendered_p: float = 0.0
    rendered_dirs: tuple[str, ...] = ()


class BackgroundBank:
    """Tone-mapped perspective crops of the panoramas (random yaw/pitch/roll/FOV/exposure),
    computed once and re-cropped/flipped per scene."""

    def __init__(self, rng: np.random.Generator, n: int = 300, width: int = 384, height: int = 288):
        self.images = []
        panos = panoramas()
        for _ in range(n):
            _, pano = panos[int(rng.integers(len(panos)))]
            hfov = float(rng.uniform(40, 80))
            f = (width / 2) / math.tan(math.radians(hfov) / 2)
            K = np.array([[f, 0, (width - 1) / 2], [0, f, (height - 1) / 2], [0, 0, 1.0]])
            R = rot_z(float(rng.normal(0, 4))) @ rot_x(float(rng.uniform(-20, 15))) @ _yaw(float(rng.uniform(0, 360)))
            hdr = background_crop(pano, K, width, height, R)
            curve = "reinhard" if rng.random() < 0.5 else "filmic"
            self.images.append(tone_map(hdr, float(rng.uniform(0.08, 0.35)), curve))

    def sample(self, rng: np.random.Generator, W: int, H: int) -> np.ndarray:
        img = self.images[int(rng.integers(len(self.images)))]
        h0, w0 = img.shape[:2]
        lo = max(W / w0, H / h0)
        s = float(rng.uniform(lo, max(lo, 1.0)))  # random zoom (up only when asked for more), then random crop
        cw, ch = min(w0, int(math.ceil(W / s))), min(h0, int(math.ceil(H / s)))
        x0, y0 = int(rng.integers(0, w0 - cw + 1)), int(rng.integers(0, h0 - ch + 1))
        crop = cv2.resize(img[y0:y0 + ch, x0:x0 + cw], (W, H), interpolation=cv2.INTER_AREA)
        return crop[:, ::-1].copy() if rng.random() < 0.5 else crop


def _rotate_rgba(rgba: np.ndarray, scale: float, angle: float) -> np.ndarray:
    """Scale then rotate (degrees, counter-clockwise on screen) an RGBA sprite onto a canvas that
    holds all of it."""
    h, w = rgba.shape[:2]
    c, s = abs(math.cos(math.radians(angle))), abs(math.sin(math.radians(angle)))
    W2, H2 = int(math.ceil(scale * (w * c + h * s))) + 2, int(math.ceil(scale * (w * s + h * c))) + 2
    M = cv2.getRotationMatrix2D(((w - 1) / 2, (h - 1) / 2), angle, scale)
    M[:, 2] += [(W2 - 1) / 2 - (w - 1) / 2, (H2 - 1) / 2 - (h - 1) / 2]
    interp = cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR
    return cv2.warpAffine(rgba, M, (W2, H2), flags=interp, borderMode=cv2.BORDER_CONSTANT, borderValue=0)


def _clutter(img: np.ndarray, bank: BackgroundBank, rng: np.random.Generator) -> None:
    """1-4 blobs (polygons, ellipses, bars) of texture or flat colour with a shading ramp: things
    that stand out from the background but are not catalog objects."""
    H, W = img.shape[:2]
    for _ in range(int(rng.integers(1, 5))):
        m = np.zeros((H, W), np.uint8)
        cx, cy = rng.uniform(0, W), rng.uniform(0, H)
        r = rng.uniform(0.05, 0.35) * min(W, H)
        kind = int(rng.integers(3))
        if kind == 0:
            k = int(rng.integers(3, 9))
            ang = np.sort(rng.uniform(0, 2 * np.pi, k))
            pts = np.stack([cx + r * rng.uniform(0.5, 1.3, k) * np.cos(ang), cy + r * rng.uniform(0.5, 1.3, k) * np.sin(ang)], 1)
            cv2.fillPoly(m, [np.round(pts).astype(np.int32)], 1)
        elif kind == 1:
            cv2.ellipse(m, (int(cx), int(cy)), (int(r), int(r * rng.uniform(0.3, 1.0))), float(rng.uniform(0, 180)), 0, 360, 1, -1)
        else:
            p2 = (int(cx + r * rng.uniform(-2, 2)), int(cy + r * rng.uniform(-2, 2)))
            cv2.line(m, (int(cx), int(cy)), p2, 1, max(2, int(r * rng.uniform(0.1, 0.4))))
        if rng.random() < 0.5:
            fill = bank.sample(rng, W, H).astype(np.float32)
        else:
            fill = np.broadcast_to(rng.uniform(10, 245, 3).astype(np.float32), (H, W, 3))
        ramp = np.linspace(rng.uniform(0.6, 1.0), rng.uniform(0.8, 1.2), H, dtype=np.float32)[:, None, None]
        a = cv2.GaussianBlur(m.astype(np.float32), (3, 3), 0.7)[..., None]
        img[:] = img * (1 - a) + np.clip(fill * ramp, 0, 255) * a


def _shadow(img: np.ndarray, box, rng: np.random.Generator) -> None:
    """Soft dark ellipse under an object's box (a contact shadow on the floor)."""
    H, W = img.shape[:2]
    x0, y0, x1, y1 = box
    sh = np.zeros((H, W), np.float32)
    cx, cy = (x0 + x1) / 2 + rng.uniform(-0.1, 0.1) * (x1 - x0), y1 - rng.uniform(0.0, 0.08) * (y1 - y0)
    cv2.ellipse(sh, (int(cx), int(cy)), (max(1, int(0.55 * (x1 - x0))), max(1, int(rng.uniform(0.05, 0.2) * (y1 - y0)))),
                0, 0, 360, 1.0, -1)
    sigma = max(1.0, rng.uniform(0.03, 0.1) * max(x1 - x0, y1 - y0))
    sh = cv2.GaussianBlur(sh, (0, 0), sigma) * rng.uniform(0.25, 0.6)
    img *= (1 - sh)[..., None]


def _near(anchor, w: int, h: int, W: int, H: int, rng: np.random.Generator, fallback) -> tuple[int, int]:
    """Top-left corner of a w x h sprite whose centre lies next to the anchor box (x, y, w, h):
    centre distance 0.35-0.85 x the two sizes' mean, like the multi-object yardstick, so the two
    overlap partly. The centre stays inside the image; fallback when 12 draws miss."""
    ax, ay, aw, ah = anchor
    for _ in range(12):
        ang = rng.uniform(0, 2 * math.pi)
        r = rng.uniform(0.35, 0.85) * (max(aw, ah) + max(w, h)) / 2
        u, v = ax + aw / 2 + r * math.cos(ang), ay + ah / 2 + r * math.sin(ang)
        if 0 <= u < W and 0 <= v < H:
            return int(round(u - w / 2)), int(round(v - h / 2))
    return fallback


def make_scene(sprites: list[SpriteSet], categories: list[str], bank: BackgroundBank,
               rng: np.random.Generator, p: SceneParams = SceneParams()):
    """-> (image (H, W, 3) uint8 RGB, instances (H, W) int32, semantic (H, W) uint8, records)."""
    W, H = p.width, p.height
    img = bank.sample(rng, W, H).astype(np.float32)
    if rng.random() < p.clutter_p:
        _clutter(img, bank, rng)
    by_cat: dict[str, list[SpriteSet]] = {}
    for s in sprites:
        by_cat.setdefault(s.category, []).append(s)
    cats = sorted(by_cat)
    n = int(rng.choice(len(p.n_objects_p), p=np.asarray(p.n_objects_p) / sum(p.n_objects_p)))
    inst = np.zeros((H, W), np.int32)
    placed, boxes = [], []
    for k in range(1, n + 1):
        s = by_cat[cats[int(rng.integers(len(cats)))]]
        s = s[int(rng.integers(len(s)))]
        j = int(rng.integers(len(s.hw)))
        spr = s.sprite(j)
        lo, hi = p.size_single if n == 1 else p.size_multi
        scale = float(rng.uniform(lo, hi)) * min(W, H) / max(spr.shape[:2])
        angle = float(np.clip(rng.normal(0, 6), -20, 20) if rng.random() < 0.9 else rng.uniform(-45, 45))
        r = _rotate_rgba(spr, scale, angle)
        h, w = r.shape[:2]
        slack = p.truncate_slack if rng.random() < p.truncate_p else 0.0  # sometimes cut by the image border
        x = int(rng.integers(int(-slack * w), max(int(-slack * w) + 1, W - w + int(slack * w) + 1)))
        y = int(rng.integers(int(-slack * h), max(int(-slack * h) + 1, H - h + int(slack * h) + 1)))
        if boxes and p.near_p > 0 and rng.random() < p.near_p:  # no draw at 0: v1's scenes unchanged
            x, y = _near(boxes[int(rng.integers(len(boxes)))], w, h, W, H, rng, (x, y))
        boxes.append((x, y, w, h))
        xs0, ys0, xs1, ys1 = max(0, x), max(0, y), min(W, x + w), min(H, y + h)
        if xs1 <= xs0 or ys1 <= ys0:
            continue
        sub = r[ys0 - y:ys1 - y, xs0 - x:xs1 - x].astype(np.float32)
        alpha = sub[..., 3:] / 255.0
        if rng.random() < p.shadow_p:
            _shadow(img, (x, y, x + w, y + h), rng)
        colour = sub[..., :3] * rng.uniform(0.85, 1.15, 3).astype(np.float32)  # per-object white balance
        region = img[ys0:ys1, xs0:xs1]
        region[:] = region * (1 - alpha) + np.clip(colour, 0, 255) * alpha
        inst[ys0:ys1, xs0:xs1][alpha[..., 0] > 0.5] = k
        full_px = int((r[..., 3] > 127).sum())
        placed.append({"k": k, "cad_id": s.cad_id, "category": s.category, "azimuth": float(s.azimuth[j]),
                       "elevation": float(s.elevation[j]), "inplane": -angle, "full_px": full_px})  # cv2 turns counter-clockwise, Rz(i) clockwise
    if placed and rng.random() < p.occluder_p:
        rec = placed[int(rng.integers(len(placed)))]
        ys, xs = np.nonzero(inst == rec["k"])
        if len(xs):
            box = (xs.min() - 0.5, ys.min() - 0.5, xs.max() + 0.5, ys.max() + 0.5)
            occ, fill, _ = _occluder(rng, box, W, H, bank.sample(rng, W, H))
            a = cv2.GaussianBlur(occ.astype(np.float32), (3, 3), 0.6)[..., None]
            img = img * (1 - a) + fill * a
            inst[occ] = 0
    img = _jitter(img, rng, {})
    q = int(rng.integers(55, 96))
    ok, jpg = cv2.imencode(".jpg", cv2.cvtColor(np.clip(img + 0.5, 0, 255).astype(np.uint8), cv2.COLOR_RGB2BGR),
                           [cv2.IMWRITE_JPEG_QUALITY, q])
    image = cv2.cvtColor(cv2.imdecode(jpg, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    semantic = np.zeros((H, W), np.uint8)
    records = []
    out_inst = np.zeros((H, W), np.int32)
    for rec in placed:
        m = inst == rec["k"]
        vis = int(m.sum())
        if vis == 0:
            continue
        if vis < p.min_visible * rec["full_px"] or vis < 40:
            semantic[m] = IGNORE
            continue
        semantic[m] = categories.index(rec["category"]) + 1
        out_inst[m] = len(records) + 1
        ys, xs = np.nonzero(m)
        records.append({**rec, "visible_fraction": vis / max(1, rec["full_px"]),
                        "bbox": [float(xs.min() - 0.5), float(ys.min() - 0.5), float(xs.max() + 0.5), float(ys.max() + 0.5)]})
    return image, out_inst, semantic, records
