"""The sprite bank: every catalog model rendered at many random viewpoints and lights, cropped.

Training scenes (``workers.training.scenes``) paste sprites over background crops instead of
rendering each scene: one colour render per sprite, once, and thousands of scenes a minute.
A sprite is rendered on the optical axis, so its (azimuth, elevation) is the viewpoint that a
camera looking straight at the object sees -- the label convention of the yardstick
(workers/bench/make.py); in-plane rotation is added in 2D when pasting.

File per model: ``<dir>/<cad_id>.npz`` with ``rgba`` (N, S, S, 4) uint8 (sprite top-left aligned,
``hw`` (N, 2) its size), ``azimuth``/``elevation`` (N,) degrees, ``hfov`` (N,) degrees, and the
model's ``category``. ``SPRITE_VERSION`` changes when any of this changes.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cad_store.frames import make_transform, view_rotation
from cad_store.render import Light, get_renderer

SPRITE_VERSION = "sprites-1"


@dataclass(frozen=True)
class SpriteParams:
    per_model: int = 96
    size: int = 160  # the model's bounding sphere spans this many px (its silhouette a bit less)
    seed: int = 0


@dataclass
class SpriteSet:
    """All sprites of one model."""

    cad_id: str
    category: str
    rgba: np.ndarray  # (N, S, S, 4) uint8
    hw: np.ndarray  # (N, 2) int
    azimuth: np.ndarray  # (N,) degrees
    elevation: np.ndarray  # (N,) degrees

    def sprite(self, k: int) -> np.ndarray:
        h, w = self.hw[k]
        return self.rgba[k, :h, :w]


def _viewpoint(rng: np.random.Generator) -> tuple[float, float]:
    """Azimuth uniform; elevation mostly -5..50 (photos are taken from above the horizon), wider
    20 % of the time -- the yardstick's distribution, so nothing is out of range at test time."""
    a = float(rng.uniform(0, 360))
    e = float(rng.uniform(-5, 50) if rng.random() < 0.8 else rng.uniform(-30, 80))
    return a, e


def _light(rng: np.random.Generator) -> Light:
    th = math.radians(rng.uniform(15, 75))
    ph = math.radians(rng.uniform(-70, 70) if rng.random() < 0.8 else rng.uniform(-150, 150))
    tint = 0.8 + 0.2 * rng.uniform(0, 1, 3)
    return Light(direction_cam=(math.sin(ph) * math.cos(th), math.sin(th), math.cos(ph) * math.cos(th)),
                 intensity=float(rng.uniform(1.5, 5.0)), color=tuple(float(x) for x in tint / tint.max()),
                 ambient=float(rng.uniform(0.15, 0.5)))


def _fill_edges(rgb: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Edge pixels take colours from the object's interior: the renderer antialiases against
    black, which would leave a dark fringe wherever the sprite is scaled or blended."""
    import cv2

    inner = cv2.erode(mask.astype(np.float32), np.ones((3, 3), np.uint8))
    num = cv2.boxFilter(rgb.astype(np.float32) * inner[..., None], -1, (5, 5), normalize=False)
    den = cv2.boxFilter(inner, -1, (5, 5), normalize=False)[..., None]
    fill = np.where(den > 0, num / np.maximum(den, 1e-6), rgb.astype(np.float32))
    return np.where(inner[..., None] > 0, rgb, np.clip(fill + 0.5, 0, 255).astype(np.uint8))


def model_rng(cad_id: str, seed: int) -> np.random.Generator:
    """A generator that depends on the model's content id and a run seed only (not on which
    other models exist or the order they are visited in)."""
    return np.random.default_rng(np.random.SeedSequence([seed, int(cad_id.removeprefix("cad_")[:12], 16)]))


def render_sprites(cad_id: str, category: str, hull: np.ndarray, params: SpriteParams) -> SpriteSet:
    """Render params.per_model sprites of a model already registered with the process renderer."""
    rng = model_rng(cad_id, params.seed)
    S = params.size
    pad = S // 8
    W = H = S + 2 * pad
    radius = float(np.linalg.norm(hull, axis=1).max())
    N = params.per_model
    rgba = np.zeros((N, S + 4, S + 4, 4), np.uint8)
    hw = np.zeros((N, 2), np.int32)
    az, el = np.zeros(N), np.zeros(N)
    for k in range(N):
        a, e = _viewpoint(rng)
        hfov = float(rng.uniform(45, 75))
        R = view_rotation(a, e, 0.0)
        # distance so the object spans ~S px at this FOV (perspective strength follows the FOV)
        f = 0.5 * W / math.tan(math.radians(hfov) / 2)
        d = max(1.05 * radius + 0.01, f * 2 * radius / S)
        K = np.array([[f, 0, (W - 1) / 2], [0, f, (H - 1) / 2], [0, 0, 1.0]])
        rgb, depth = get_renderer().render(cad_id, make_transform(R, np.array([0, 0, d])), K, W, H,
                                           color=True, light=_light(rng))
        m = depth > 0
        ys, xs = np.nonzero(m)
        if len(xs) == 0:
            continue
        y0, y1, x0, x1 = ys.min(), ys.max() + 1, xs.min(), xs.max() + 1
        crop = np.dstack([_fill_edges(rgb, m)[y0:y1, x0:x1], m[y0:y1, x0:x1].astype(np.uint8) * 255])
        h, w = min(crop.shape[0], S + 4), min(crop.shape[1], S + 4)
        rgba[k, :h, :w] = crop[:h, :w]
        hw[k] = (h, w)
        az[k], el[k] = a, e
    ok = hw[:, 0] > 0
    return SpriteSet(cad_id, category, rgba[ok], hw[ok], az[ok], el[ok])


def save_sprites(s: SpriteSet, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.npz")
    np.savez(tmp, rgba=s.rgba, hw=s.hw, azimuth=s.azimuth, elevation=s.elevation,
             category=np.array(s.category), version=np.array(SPRITE_VERSION))
    tmp.replace(path)


def load_sprites(path: Path) -> SpriteSet | None:
    """None when the file is missing or from another SPRITE_VERSION."""
    if not path.is_file():
        return None
    z = np.load(path)
    if str(z["version"]) != SPRITE_VERSION:
        return None
    return SpriteSet(path.stem, str(z["category"]), z["rgba"], z["hw"], z["azimuth"], z["elevation"])


def build_sprite_bank(catalog, out_dir: Path, params: SpriteParams = SpriteParams(), progress: bool = True) -> list[SpriteSet]:
    """Sprites of every ready catalog model (rendering only what out_dir lacks)."""
    from tqdm import tqdm

    from workers.bench.make import sample_models

    out_dir = Path(out_dir) / f"{SPRITE_VERSION}-{params.per_model}-{params.size}-{params.seed}"
    sets = []
    models = sample_models(catalog)
    for m in tqdm(models, desc="sprite bank", unit="model", disable=not progress):
        path = out_dir / f"{m.cad_id}.npz"
        s = load_sprites(path)
        if s is None:
            s = render_sprites(m.cad_id, m.category, m.hull, params)
            save_sprites(s, path)
        sets.append(s)
    return sets
