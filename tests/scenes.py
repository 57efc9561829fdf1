"""Test scenes: a catalog model rendered at a known pose over a real panorama crop."""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from cad_store.default_catalog import ASSETS
from cad_store.frames import make_transform, rotation_between, view_rotation
from cad_store.render import Light, get_renderer


@dataclass
class Scene:
    rgb: np.ndarray  # (H, W, 3) uint8
    mask: np.ndarray  # (H, W) bool
    K: np.ndarray  # (3, 3)
    T_cam_from_canon: np.ndarray  # (4, 4)
    cad_id: str

    def jpeg(self, quality: int = 92) -> bytes:
        ok, buf = cv2.imencode(".jpg", cv2.cvtColor(self.rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality])
        return buf.tobytes()


def _background(W: int, H: int, seed: int) -> np.ndarray:
    """A tone-mapped crop of a shipped HDR panorama (not a perspective warp: enough for tests)."""
    hdr = sorted((ASSETS / "backgrounds").glob("*.hdr"))[seed % 12]
    img = cv2.imread(str(hdr), cv2.IMREAD_ANYDEPTH | cv2.IMREAD_COLOR)[:, :, ::-1]
    h, w = img.shape[:2]
    crop = img[h // 4 : h // 4 + h // 2, (seed * 97) % (w // 2) : (seed * 97) % (w // 2) + w // 2]
    crop = cv2.resize(crop, (W, H), interpolation=cv2.INTER_LINEAR)
    ldr = (crop / (1.0 + crop)) ** (1 / 2.2)
    return (255 * ldr / max(ldr.max(), 1e-6)).clip(0, 255).astype(np.uint8)


def render_scene(catalog, cad_id: str, a: float, e: float, i: float, centre=(430, 320), size_frac: float = 0.5,
                 W: int = 800, H: int = 600, f: float = 700.0, seed: int = 0) -> Scene:
    info = catalog.get(cad_id)
    prepared = catalog.load_prepared(info)
    r = get_renderer()
    r.add_model(cad_id, prepared.parts)
    K = np.array([[f, 0, (W - 1) / 2], [0, f, (H - 1) / 2], [0, 0, 1.0]])
    ray = np.linalg.solve(K, [centre[0], centre[1], 1.0])
    ray /= np.linalg.norm(ray)
    d = f * 2 * prepared.radius / (size_frac * H)
    T = make_transform(rotation_between(np.array([0, 0, 1.0]), ray) @ view_rotation(a, e, i), d * ray)
    rgb, depth = r.render(cad_id, T, K, W, H, light=Light((0.4, 0.6, 1.0), 3.5, (1.0, 0.97, 0.9), 0.3))
    mask = depth > 0
    out = np.where(mask[..., None], rgb, _background(W, H, seed))
    return Scene(out, mask, K, T, cad_id)
