"""Overlay pictures: the photo with each chosen CAD model rendered at its estimated pose."""
from __future__ import annotations

import cv2
import numpy as np

from cad_store.render import Light, get_renderer

_COLORS = [(0, 255, 0), (255, 160, 0), (0, 200, 255), (255, 0, 200)]


def draw_overlay(
    rgb: np.ndarray, models: list[tuple[str, np.ndarray, str]], K: np.ndarray, alpha: float = 0.55
) -> np.ndarray:
    """rgb (H, W, 3) uint8 at ORIGINAL resolution; models = [(render key, T_cam_from_canon, label)],
    keys already registered with the renderer; K (3, 3) for that resolution -> (H, W, 3) uint8."""
    out = rgb.copy()
    H, W = rgb.shape[:2]
    r = get_renderer()
    for k, (key, T, label) in enumerate(models):
        colour, depth = r.render(key, T, K, W, H, color=True, light=Light(ambient=0.45))
        m = depth > 0
        out[m] = (alpha * colour[m] + (1 - alpha) * out[m]).astype(np.uint8)
        contours, _ = cv2.findContours(m.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        c = _COLORS[k % len(_COLORS)]
        cv2.drawContours(out, contours, -1, c, max(1, W // 400), cv2.LINE_AA)
        ys, xs = np.nonzero(m)
        if len(xs):
            cv2.putText(out, label, (int(xs.min()), max(12, int(ys.min()) - 6)), cv2.FONT_HERSHEY_SIMPLEX,
                        max(0.4, W / 1600), c, max(1, W // 800), cv2.LINE_AA)
        _draw_axes(out, T, K, r_len=float(np.abs(T[:3, 3]).max()) * 0.08)
    return out


def _draw_axes(img: np.ndarray, T: np.ndarray, K: np.ndarray, r_len: float) -> None:
    """Canonical axes at the model origin: x red, y green, z (up) blue."""
    pts = np.array([[0, 0, 0], [r_len, 0, 0], [0, r_len, 0], [0, 0, r_len]], float)
    pc = pts @ T[:3, :3].T + T[:3, 3]
    if (pc[:, 2] <= 0).any():
        return
    uv = (pc @ K.T)[:, :2] / pc[:, 2:3]
    o = tuple(int(round(x)) for x in uv[0])
    for j, col in zip(range(1, 4), [(255, 0, 0), (0, 255, 0), (0, 0, 255)]):
        cv2.line(img, o, tuple(int(round(x)) for x in uv[j]), col, 2, cv2.LINE_AA)
