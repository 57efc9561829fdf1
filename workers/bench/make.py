"""The seeded synthetic test set ("the yardstick"): catalog models composited over real panoramas.

Every image i of a set is drawn from ``np.random.default_rng(SeedSequence([seed, i]))`` alone, so
any one image can be regenerated without the others (``make_sample``).

Layout written by ``make_test_set(catalog, out_dir, n, seed)``:

* ``images/000000.jpg``: (H, W, 3) uint8 RGB photo, JPEG.
* ``masks/000000.png``: (H, W) uint8, 255 where the object is visible (after occlusion), else 0.
* ``gt.jsonl``: one JSON object per image: ``file``, ``width``, ``height``, ``K`` (3x3, OpenCV,
  pixel (0, 0) = centre of the top-left pixel), ``objects`` (``[]`` for a pure background), each
  with ``cad_id``, ``category``, ``name``, ``pose`` (4x4 T_cam_from_model, uploaded model frame,
  metres), ``T_cam_from_canon`` (4x4, canonical frame), ``azimuth``/``elevation``/``inplane``
  (degrees: the viewpoint seen by a virtual camera looking straight at the object centre, i.e.
  ``R_cam_from_canon = rotation_between(z, ray) @ view_rotation(a, e, i)``), ``bbox`` of the
  visible mask in pixel-edge coordinates, ``visible_fraction`` (visible / unoccluded pixels);
  ``background`` (panorama name) and ``params`` (every random draw).
* ``manifest.json``: seed, n, categories, catalog cad_ids, code version.

Background camera: the panorama crop uses the image's K; its orientation is derived from the
object's up direction in the camera (so the horizon tilts/rolls with the object) plus noise,
clipped to pitch +-15 deg, with a random yaw.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np

from cad_store.frames import make_transform, rot_x, rot_z, rotation_between, view_rotation
from cad_store.render import RENDERER_VERSION, Light, get_renderer

MAKE_VERSION = "bench-make-1"
IMAGE_SIZES = ((640, 480), (800, 600), (1024, 768), (480, 640), (600, 800))  # (W, H)
BACKGROUNDS_DIR = Path(__file__).resolve().parents[2] / "cad_store" / "assets" / "backgrounds"
NO_OBJECT_P = 0.05
OCCLUDER_P = 0.30
BLUR_P = 0.30


@dataclass(frozen=True)
class SampleModel:
    """One catalog model ready to render: key = cad_id in the process renderer."""

    cad_id: str
    category: str
    name: str
    hull: np.ndarray  # (N, 3) float64, canonical frame, metres
    T_canon_from_model: np.ndarray  # (4, 4) float64


# ----------------------------------------------------------------------------- assets


@lru_cache(maxsize=1)
def panoramas() -> tuple[tuple[str, np.ndarray], ...]:
    """(name, (Hp, Wp, 3) float32 linear RGB) for every background panorama, sorted by name."""
    out = []
    for p in sorted(BACKGROUNDS_DIR.glob("*.hdr")):
        bgr = cv2.imread(str(p), cv2.IMREAD_ANYDEPTH | cv2.IMREAD_COLOR)
        if bgr is None:
            continue
        rgb = np.ascontiguousarray(bgr[..., ::-1], dtype=np.float32)
        out.append((p.stem, np.maximum(rgb, 0.0)))
    if not out:
        raise FileNotFoundError(f"no .hdr panoramas in {BACKGROUNDS_DIR}")
    return tuple(out)


_PREPARED: dict[str, SampleModel] = {}


def sample_models(catalog, categories=None) -> list[SampleModel]:
    """Catalog models (optionally only `categories`) in catalog order, registered with the renderer."""
    renderer = get_renderer()
    out = []
    for info in catalog.list():
        if categories and info.category not in categories:
            continue
        if info.cad_id not in _PREPARED:
            prepared = catalog.load_prepared(info)
            renderer.add_model(info.cad_id, prepared.parts)
            _PREPARED[info.cad_id] = SampleModel(
                info.cad_id, info.category, info.name, prepared.hull_vertices, prepared.T_canon_from_model
            )
        elif not renderer.has_model(info.cad_id):
            renderer.add_model(info.cad_id, catalog.load_prepared(info).parts)
        out.append(_PREPARED[info.cad_id])
    return out


# ----------------------------------------------------------------------------- geometry


def project(K: np.ndarray, R: np.ndarray, t: np.ndarray, X: np.ndarray) -> np.ndarray:
    """Points X (N, 3) in the object frame -> (N, 2) pixels (OpenCV) under camera pose (R, t)."""
    P = X @ R.T + t
    return (P[:, :2] / P[:, 2:3]) * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]


def _bbox_of(uv: np.ndarray) -> np.ndarray:
    return np.concatenate([uv.min(axis=0), uv.max(axis=0)])


def _pose_at(K: np.ndarray, R_virtual: np.ndarray, u: float, v: float, hull: np.ndarray, size_px: float):
    """The pose construction (fixed): object centre on the ray through (u, v), depth for size_px."""
    ray = np.linalg.inv(K) @ np.array([u, v, 1.0])
    ray /= np.linalg.norm(ray)
    R = rotation_between(np.array([0.0, 0.0, 1.0]), ray) @ R_virtual
    radius = float(np.linalg.norm(hull, axis=1).max())
    d = K[0, 0] * 2.0 * radius / size_px
    for _ in range(4):  # extent ~ 1/d: a few fixed-point steps make max(bbox w, h) = size_px
        box = _bbox_of(project(K, R, d * ray, hull))
        d *= max(box[2] - box[0], box[3] - box[1]) / size_px
        d = max(d, 1.05 * radius + 0.01)
    box = _bbox_of(project(K, R, d * ray, hull))
    return R, d * ray, d, box


def _inside(box: np.ndarray, W: int, H: int) -> bool:
    return box[0] >= -0.5 and box[1] >= -0.5 and box[2] <= W - 0.5 and box[3] <= H - 0.5


# ----------------------------------------------------------------------------- background


def background_crop(pano: np.ndarray, K: np.ndarray, W: int, H: int, R_cam_from_world: np.ndarray) -> np.ndarray:
    """Perspective view (H, W, 3) float32 of an equirectangular pano; world: x right, y down."""
    Hp, Wp = pano.shape[:2]
    xs, ys = np.meshgrid(np.arange(W, dtype=np.float32), np.arange(H, dtype=np.float32))
    rays = np.stack([(xs - K[0, 2]) / K[0, 0], (ys - K[1, 2]) / K[1, 1], np.ones_like(xs)], axis=-1)
    w = rays @ R_cam_from_world.astype(np.float32)  # row-vector form of R^T r
    lon = np.arctan2(w[..., 0], w[..., 2])
    lat = np.arctan2(-w[..., 1], np.hypot(w[..., 0], w[..., 2]))
    map_x = ((lon / (2 * np.pi) + 0.5) * Wp - 0.5).astype(np.float32)
    map_y = np.clip((0.5 - lat / np.pi) * Hp - 0.5, 0, Hp - 1).astype(np.float32)
    return cv2.remap(pano, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)


def tone_map(hdr: np.ndarray, key: float, curve: str) -> np.ndarray:
    """Linear HDR (H, W, 3) float32 -> uint8 sRGB-ish: exposure to `key`, Reinhard/filmic, gamma 2.2."""
    lum = hdr @ np.array([0.2126, 0.7152, 0.0722], np.float32)
    x = hdr * (key / float(np.exp(np.mean(np.log(lum + 1e-4)))))
    if curve == "reinhard":
        y = x / (1.0 + x)
    else:  # ACES filmic fit (Narkowicz 2015)
        y = (x * (2.51 * x + 0.03)) / (x * (2.43 * x + 0.59) + 0.14)
    return (np.clip(y, 0, 1) ** (1 / 2.2) * 255.0 + 0.5).astype(np.uint8)


def _bg_rotation(up_cam: np.ndarray, yaw: float, rng: np.random.Generator):
    """Background camera R = Rz(roll) Rx(tilt) Ry(yaw); tilt/roll follow the object's up + noise."""
    tilt = math.degrees(math.asin(float(np.clip(-up_cam[2], -1, 1))))  # > 0: looking down
    roll = math.degrees(math.atan2(up_cam[0], -up_cam[1]))
    pitch = float(np.clip(-tilt + rng.normal(0, 3.0), -15.0, 15.0))  # > 0: looking up
    roll = float(np.clip(roll + rng.normal(0, 1.5), -15.0, 15.0))
    return rot_z(roll) @ rot_x(-pitch) @ _yaw(yaw), pitch, roll


def _yaw(deg: float) -> np.ndarray:
    """Rotation about the world's vertical (y) axis, degrees -> (3, 3)."""
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


# ----------------------------------------------------------------------------- image effects


def _contact_shadow(K, R, t, hull, d_cam, W, H, strength, softness):
    """Soft planar shadow (H, W) float32 in 0..strength: the hull cast along the light onto the
    plane under the object (canonical z = min z); straight down when the light is near-horizontal."""
    L = R.T @ np.asarray(d_cam, float)
    L = L / np.linalg.norm(L)
    if L[2] > -0.35:
        L = np.array([0.0, 0.0, -1.0])
    zmin = hull[:, 2].min()
    ground = hull - ((hull[:, 2] - zmin) / L[2])[:, None] * L[None, :]
    P = ground @ R.T + t
    if np.any(P[:, 2] <= 1e-3):
        return None
    uv = project(K, R, t, ground)
    hull2d = cv2.convexHull(uv.astype(np.float32))
    sh = np.zeros((H, W), np.float32)
    cv2.fillPoly(sh, [np.round(hull2d).astype(np.int32)], 1.0, lineType=cv2.LINE_AA)
    box = _bbox_of(uv)
    sigma = max(1.0, softness * max(box[2] - box[0], box[3] - box[1]))
    return cv2.GaussianBlur(sh, (0, 0), sigma) * strength


def _composite(bg: np.ndarray, rgb: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Object over background (float32) with a 1-px feathered edge; edge colours are taken from the
    object interior so the renderer's antialiasing against black leaves no dark fringe."""
    m = mask.astype(np.float32)
    inner = cv2.erode(m, np.ones((3, 3), np.uint8))
    num = cv2.boxFilter(rgb.astype(np.float32) * inner[..., None], -1, (5, 5), normalize=False)
    den = cv2.boxFilter(inner, -1, (5, 5), normalize=False)[..., None]
    fill = np.where(den > 0, num / np.maximum(den, 1e-6), rgb.astype(np.float32))
    obj = np.where(inner[..., None] > 0, rgb.astype(np.float32), fill)
    alpha = cv2.GaussianBlur(m, (3, 3), 0.6)[..., None]
    return bg.astype(np.float32) * (1 - alpha) + obj * alpha


def _occluder(rng, box, W, H, pano_img):
    """Random convex polygon on the object bbox's boundary covering <= 25 % of the bbox area."""
    x0, y0, x1, y1 = box
    bw, bh = x1 - x0, y1 - y0
    side = int(rng.integers(4))
    f = rng.uniform(0.1, 0.9)
    g = rng.uniform(0.0, 0.2)  # inward shift of the centre, fraction of the bbox
    cx, cy = [(x0 + f * bw, y0 + g * bh), (x1 - g * bw, y0 + f * bh), (x0 + f * bw, y1 - g * bh),
              (x0 + g * bw, y0 + f * bh)][side]
    rad = rng.uniform(0.15, 0.4) * min(bw, bh)
    k = int(rng.integers(3, 8))
    ang = np.sort(rng.uniform(0, 2 * np.pi, k))
    r = rad * rng.uniform(0.6, 1.4, k)
    pts = np.stack([cx + r * np.cos(ang), cy + r * np.sin(ang)], axis=1)
    occ = np.zeros((H, W), np.uint8)
    cv2.fillPoly(occ, [np.round(pts).astype(np.int32)], 1)
    ix0, iy0, ix1, iy1 = int(max(0, x0 + 0.5)), int(max(0, y0 + 0.5)), int(min(W, x1 + 0.5)), int(min(H, y1 + 0.5))
    frac = occ[iy0:iy1, ix0:ix1].sum() / max(1.0, bw * bh)
    if frac > 0.25:
        pts = (pts - [cx, cy]) * math.sqrt(0.25 / frac) * 0.97 + [cx, cy]
        occ[:] = 0
        cv2.fillPoly(occ, [np.round(pts).astype(np.int32)], 1)
    textured = bool(rng.random() < 0.5)
    color = rng.uniform(20, 235, 3)
    fill = pano_img.astype(np.float32) if textured else np.broadcast_to(color.astype(np.float32), (H, W, 3))
    params = {"side": side, "vertices": pts.round(2).tolist(), "textured": textured,
              "color": None if textured else color.round(1).tolist()}
    return occ.astype(bool), fill, params


def _jitter(img: np.ndarray, rng: np.random.Generator, p: dict) -> np.ndarray:
    """Brightness/contrast/saturation/hue jitter, noise, optional blur; float32 in, float32 out."""
    b, c, s, h = rng.uniform(0.85, 1.15), rng.uniform(0.85, 1.15), rng.uniform(0.8, 1.2), rng.uniform(-5, 5)
    img = np.clip(img * b, 0, 255)
    img = np.clip((img - img.mean()) * c + img.mean(), 0, 255)
    hsv = cv2.cvtColor(img / 255.0, cv2.COLOR_RGB2HSV)
    hsv[..., 0] = (hsv[..., 0] + h) % 360.0
    hsv[..., 1] = np.clip(hsv[..., 1] * s, 0, 1)
    img = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB) * 255.0
    sigma = float(rng.uniform(0, 6))
    img = img + rng.standard_normal(img.shape, dtype=np.float32) * sigma
    p.update(brightness=round(b, 4), contrast=round(c, 4), saturation=round(s, 4), hue_deg=round(h, 3),
             noise_sigma=round(sigma, 3), blur=None)
    if rng.random() < BLUR_P:
        if rng.random() < 0.6:
            bs = float(rng.uniform(0.5, 1.5))
            img = cv2.GaussianBlur(img, (0, 0), bs)
            p["blur"] = {"kind": "gaussian", "sigma": round(bs, 3)}
        else:
            length, ang = int(rng.integers(3, 10)), float(rng.uniform(0, 180))
            k = np.zeros((length, length), np.float32)
            cc = (length - 1) / 2
            dx, dy = math.cos(math.radians(ang)) * cc, math.sin(math.radians(ang)) * cc
            cv2.line(k, (round(cc - dx), round(cc - dy)), (round(cc + dx), round(cc + dy)), 1.0, 1)
            img = cv2.filter2D(img, -1, k / k.sum())
            p["blur"] = {"kind": "motion", "length": length, "angle_deg": round(ang, 2)}
    return img


def _place(K, R_virtual, hull, size_px, W, H, rng):
    """Random object centre pixel (u, v) keeping the projected hull inside the image; -> (u, v, R, t, d)."""
    _, _, _, box_c = _pose_at(K, R_virtual, K[0, 2], K[1, 2], hull, size_px)
    u, v = K[0, 2], K[1, 2]
    lo_u, hi_u = -0.5 + (K[0, 2] - box_c[0]), W - 0.5 - (box_c[2] - K[0, 2])
    lo_v, hi_v = -0.5 + (K[1, 2] - box_c[1]), H - 0.5 - (box_c[3] - K[1, 2])
    for _ in range(12):  # feasible range from the centred box, then an exact check off-axis
        cu, cv_ = float(rng.uniform(lo_u, max(lo_u, hi_u))), float(rng.uniform(lo_v, max(lo_v, hi_v)))
        if _inside(_pose_at(K, R_virtual, cu, cv_, hull, size_px)[3], W, H):
            u, v = cu, cv_
            break
    R, t, d, _ = _pose_at(K, R_virtual, u, v, hull, size_px)
    return float(u), float(v), R, t, d


def _random_light(rng, bg: np.ndarray) -> Light:
    """Directional light from the upper hemisphere (camera frame; mostly frontal), intensity 1.5-5,
    colour slightly tinted towards the background's mean colour, ambient 0.15-0.5."""
    tint = bg.reshape(-1, 3).mean(axis=0) + 1.0
    tint = 0.75 + 0.25 * tint / tint.max() + rng.uniform(-0.04, 0.04, 3)
    th = math.radians(rng.uniform(15, 75))  # above the camera's horizontal plane
    ph = math.radians(rng.uniform(-70, 70) if rng.random() < 0.8 else rng.uniform(-150, 150))
    return Light(direction_cam=(math.sin(ph) * math.cos(th), math.sin(th), math.cos(ph) * math.cos(th)),
                 intensity=float(rng.uniform(1.5, 5.0)), color=tuple(float(x) for x in tint / tint.max()),
                 ambient=float(rng.uniform(0.15, 0.5)))


# ----------------------------------------------------------------------------- one sample


def draw_object(models: list[SampleModel], rng: np.random.Generator, short_side: int, size_frac: tuple[float, float]):
    """A random object: category uniform, then model; azimuth uniform, elevation mostly -5..50,
    in-plane ~ N(0, 6) within +-20; size_px = U(size_frac) * short_side.
    -> (model, a, e, i, size_px, R_virtual). The draw order is part of the set's seeding."""
    cats = sorted({m.category for m in models})
    cat = cats[int(rng.integers(len(cats)))]
    pool = [m for m in models if m.category == cat]
    model = pool[int(rng.integers(len(pool)))]
    a = float(rng.uniform(0, 360))
    e = float(rng.uniform(-5, 50) if rng.random() < 0.8 else rng.uniform(-30, 80))
    i = float(np.clip(rng.normal(0, 6), -20, 20))
    size_px = float(rng.uniform(*size_frac)) * short_side
    return model, a, e, i, size_px, view_rotation(a, e, i)


def make_sample(models: list[SampleModel], seed: int, index: int) -> tuple[bytes, np.ndarray, dict]:
    """Image `index` of the set `seed` -> (JPEG bytes, (H, W) uint8 mask 0/255, gt record)."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), int(index)]))
    W, H = IMAGE_SIZES[int(rng.integers(len(IMAGE_SIZES)))]
    hfov = float(rng.uniform(45.0, 75.0))
    f = (W / 2.0) / math.tan(math.radians(hfov) / 2.0)
    K = np.array([[f, 0, (W - 1) / 2.0], [0, f, (H - 1) / 2.0], [0, 0, 1.0]])
    pano_idx = int(rng.integers(len(panoramas())))
    pano_name, pano = panoramas()[pano_idx]
    yaw = float(rng.uniform(0, 360))
    key, curve = float(rng.uniform(0.10, 0.30)), ("reinhard" if rng.random() < 0.5 else "filmic")
    params: dict = {"size": [W, H], "hfov_deg": round(hfov, 4), "pano": pano_name, "yaw_deg": round(yaw, 3),
                    "key": round(key, 4), "curve": curve}
    no_object = bool(rng.random() < NO_OBJECT_P) or not models
    params["no_object"] = no_object
    mask = np.zeros((H, W), bool)
    objects = []
    if no_object:
        R_bg, pitch, roll = _bg_rotation(np.array([0.0, -1.0, 0.0]), yaw, rng)
        img = tone_map(background_crop(pano, K, W, H, R_bg), key, curve).astype(np.float32)
    else:
        model, a, e, i, size_px, R_virtual = draw_object(models, rng, min(W, H), (0.25, 0.70))
        u, v, R, t, d = _place(K, R_virtual, model.hull, size_px, W, H, rng)
        R_bg, pitch, roll = _bg_rotation(R[:, 2], yaw, rng)
        bg = tone_map(background_crop(pano, K, W, H, R_bg), key, curve)
        light = _random_light(rng, bg)
        T = make_transform(R, t)
        shadow = None
        if rng.random() < 0.6:
            strength, softness = float(rng.uniform(0.25, 0.6)), float(rng.uniform(0.03, 0.10))
            shadow = {"strength": round(strength, 3), "softness": round(softness, 3)}
            sh = _contact_shadow(K, R, t, model.hull, light.direction_cam, W, H, strength, softness)
            if sh is not None:
                bg = (bg.astype(np.float32) * (1.0 - sh[..., None])).astype(np.uint8)
        rgb, depth = get_renderer().render(model.cad_id, T, K, W, H, color=True, light=light)
        full = depth > 0
        img = _composite(bg, rgb, full)
        mask = full.copy()
        occ_params = None
        ys, xs = np.nonzero(full)
        if len(xs) and rng.random() < OCCLUDER_P:
            box_full = (xs.min() - 0.5, ys.min() - 0.5, xs.max() + 0.5, ys.max() + 0.5)
            pname2, pano2 = panoramas()[int(rng.integers(len(panoramas())))]
            R2 = rot_x(float(rng.uniform(-10, 10))) @ _yaw(float(rng.uniform(0, 360)))
            tex = tone_map(background_crop(pano2, K, W, H, R2), key, curve)
            occ, fill, occ_params = _occluder(rng, box_full, W, H, tex)
            occ_params["pano"] = pname2
            a_occ = cv2.GaussianBlur(occ.astype(np.float32), (3, 3), 0.6)[..., None]
            img = img * (1 - a_occ) + fill * a_occ
            mask &= ~occ
        visible = int(mask.sum())
        params.update(cad_index=models.index(model), azimuth=a, elevation=e, inplane=i, u=u, v=v,
                      distance=d, size_px=size_px, light={"direction_cam": list(light.direction_cam),
                      "intensity": light.intensity, "color": list(light.color), "ambient": light.ambient},
                      occluder=occ_params, shadow=shadow)
        if visible > 0:
            ys, xs = np.nonzero(mask)
            objects.append({
                "cad_id": model.cad_id, "category": model.category, "name": model.name,
                "pose": (T @ model.T_canon_from_model).tolist(), "T_cam_from_canon": T.tolist(),
                "azimuth": a, "elevation": e, "inplane": i,
                "bbox": [float(xs.min() - 0.5), float(ys.min() - 0.5), float(xs.max() + 0.5), float(ys.max() + 0.5)],
                "visible_fraction": visible / max(1, int(full.sum())),
            })
    params.update(bg_pitch_deg=round(pitch, 3), bg_roll_deg=round(roll, 3))
    img = _jitter(img, rng, params)
    quality = int(rng.integers(60, 96))
    params["jpeg_quality"] = quality
    out = np.clip(img + 0.5, 0, 255).astype(np.uint8)
    ok, jpg = cv2.imencode(".jpg", cv2.cvtColor(out, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality])
    assert ok
    record = {"file": f"images/{index:06d}.jpg", "width": W, "height": H, "K": K.tolist(),
              "objects": objects, "background": pano_name, "params": params}
    return jpg.tobytes(), mask.astype(np.uint8) * 255, record


# ----------------------------------------------------------------------------- the set


def make_test_set(catalog, out_dir: Path, n: int, seed: int, categories=None, progress: bool = True) -> Path:
    """Write n images + masks + gt.jsonl + manifest.json under out_dir (see module docstring)."""
    from tqdm import tqdm

    out_dir = Path(out_dir)
    (out_dir / "images").mkdir(parents=True, exist_ok=True)
    (out_dir / "masks").mkdir(parents=True, exist_ok=True)
    cats = sorted(categories) if categories else None
    models = sample_models(catalog, set(cats) if cats else None)
    if not models:
        raise ValueError(f"the catalog has no models{' in ' + str(cats) if cats else ''}")
    with (out_dir / "gt.jsonl").open("w") as gt:
        for idx in tqdm(range(n), desc="test set", unit="img", disable=not progress):
            jpg, mask, record = make_sample(models, seed, idx)
            (out_dir / record["file"]).write_bytes(jpg)
            cv2.imwrite(str(out_dir / "masks" / f"{idx:06d}.png"), mask)
            gt.write(json.dumps(record) + "\n")
    manifest = {"seed": seed, "n": n, "categories": sorted({m.category for m in models}),
                "categories_requested": cats, "cad_ids": [m.cad_id for m in models],
                "version": f"{MAKE_VERSION}+{RENDERER_VERSION}"}
    (out_dir / "manifest.json").write_text(json.dumps(manifest, indent=1))
    return out_dir


def load_test_set(out_dir: Path) -> list[dict]:
    """gt.jsonl records with K (3, 3), pose / T_cam_from_canon (4, 4) and bbox (4,) as float64 arrays,
    plus `path` (image) and `mask_path` (absolute)."""
    out_dir = Path(out_dir)
    records = []
    for line in (out_dir / "gt.jsonl").read_text().splitlines():
        if not line.strip():
            continue
        r = json.loads(line)
        r["K"] = np.asarray(r["K"], dtype=np.float64)
        r["path"] = out_dir / r["file"]
        r["mask_path"] = out_dir / "masks" / (Path(r["file"]).stem + ".png")
        for o in r["objects"]:
            for k in ("pose", "T_cam_from_canon", "bbox"):
                o[k] = np.asarray(o[k], dtype=np.float64)
        records.append(r)
    return records


def contact_sheet(out_dir: Path, out_png: Path, n: int = 24, cols: int = 6, tile: int = 320) -> Path:
    """Grid of the first n images, GT mask outlined (green) and bbox (yellow), labelled."""
    records = load_test_set(out_dir)[:n]
    rows = max(1, math.ceil(len(records) / cols))
    sheet = np.full((rows * tile, cols * tile, 3), 40, np.uint8)
    for k, r in enumerate(records):
        img = cv2.imread(str(r["path"]))
        mask = cv2.imread(str(r["mask_path"]), cv2.IMREAD_GRAYSCALE)
        s = tile / max(img.shape[:2])
        img = cv2.resize(img, None, fx=s, fy=s, interpolation=cv2.INTER_AREA)
        small = cv2.resize(mask, (img.shape[1], img.shape[0]), interpolation=cv2.INTER_NEAREST)
        contours, _ = cv2.findContours((small > 127).astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        cv2.drawContours(img, contours, -1, (0, 255, 0), 1)
        label = "none"
        for o in r["objects"]:
            x0, y0, x1, y1 = (o["bbox"] * s).round().astype(int)
            cv2.rectangle(img, (x0, y0), (x1, y1), (0, 220, 255), 1)
            label = f"{o['category']} e{o['elevation']:.0f} v{o['visible_fraction']:.2f}"
        cv2.putText(img, f"{k} {label}", (3, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (255, 255, 255), 1, cv2.LINE_AA)
        y, x = (k // cols) * tile, (k % cols) * tile
        sheet[y:y + img.shape[0], x:x + img.shape[1]] = img
    out_png = Path(out_png)
    out_png.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(out_png), sheet)
    return out_png
