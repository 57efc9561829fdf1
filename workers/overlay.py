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


def overlay_image(pipeline, data: bytes, result, max_side: int = 1600, image=None) -> np.ndarray:
    """A Result (the SPEC body) drawn over its photo -> (h, w, 3) uint8 RGB, long side <= max_side.

    It draws the reported poses themselves (model frame, metres, back through each model's
    canonical transform), so the picture shows exactly what a client received. image: the decoded
    photo when the caller has it (estimate_detailed's), else the bytes are decoded again."""
    from workers.stages.decode import decode_image

    img = image if image is not None else decode_image(data, pipeline.settings)
    rgb = img.rgb
    if max(rgb.shape[:2]) > max_side:
        f = max_side / max(rgb.shape[:2])
        rgb = cv2.resize(rgb, (round(rgb.shape[1] * f), round(rgb.shape[0] * f)), interpolation=cv2.INTER_AREA)
    k = result.intrinsics
    sx, sy = rgb.shape[1] / img.original_width, rgb.shape[0] / img.original_height
    Kw = np.array([[k.fx * sx, 0, (k.cx + 0.5) * sx - 0.5], [0, k.fy * sy, (k.cy + 0.5) * sy - 0.5], [0, 0, 1]])
    models = []
    for obj in result.objects:
        views = pipeline.cache.models.get(obj.cad_id)
        if views is None:  # removed from the catalog since
            continue
        pipeline.ensure_render_model(obj.cad_id)
        T_cam_from_canon = np.asarray(obj.pose, float) @ np.linalg.inv(views.T_canon_from_model)
        models.append((obj.cad_id, T_cam_from_canon, f"{obj.name} ({obj.confidence:.2f})"))
    return draw_overlay(rgb, models, Kw)


def write_overlay(pipeline, data: bytes, est, out) -> None:
    """overlay_image of an Estimate (workers.pipeline) written as a PNG file."""
    from pathlib import Path

    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    picture = overlay_image(pipeline, data, est.result, image=est.image)
    cv2.imwrite(str(out), cv2.cvtColor(picture, cv2.COLOR_RGB2BGR))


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
