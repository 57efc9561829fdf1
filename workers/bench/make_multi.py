"""The multi-object yardstick: 2-3 catalog objects per photo, overlapping, occluding each other.

Same conventions and layout as workers/bench/make.py (gt.jsonl records, images/, masks/ with
the union of visible objects), plus ``instances/000000.png``: (H, W) uint8, 0 = background,
k = the k-th object of the record's ``objects`` list (its visible pixels). Objects are rendered
one by one and composited by depth, so who hides whom follows the geometry; the second and
third objects are placed next to an earlier one so that partial overlap is common.
Image i of set `seed` comes from SeedSequence([seed, 7, i]) alone (disjoint from make.py's).
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np

from cad_store.frames import make_transform
from cad_store.render import RENDERER_VERSION, get_renderer
from workers.bench.make import (IMAGE_SIZES, MAKE_VERSION, _bg_rotation, _composite, _contact_shadow, _inside,
                                _jitter, _place, _pose_at, _random_light, background_crop, draw_object, panoramas,
                                sample_models, tone_map)


def _near(K, R_virtual, hull, size_px, W, H, anchor, rng):
    """A centre next to `anchor` (u, v, size) so the boxes overlap partly; falls back to _place."""
    u0, v0, s0 = anchor
    for _ in range(12):
        ang = rng.uniform(0, 2 * math.pi)
        r = rng.uniform(0.35, 0.85) * (s0 + size_px) / 2
        u, v = u0 + r * math.cos(ang), v0 + r * math.sin(ang)
        if 0 <= u < W and 0 <= v < H:
            R, t, d, box = _pose_at(K, R_virtual, u, v, hull, size_px)
            if _inside(box, W, H):
                return u, v, R, t, d
    return _place(K, R_virtual, hull, size_px, W, H, rng)


def make_multi_sample(models, seed: int, index: int):
    """-> (JPEG bytes, union mask (H, W) uint8 0/255, instances (H, W) uint8, gt record)."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 7, int(index)]))
    W, H = IMAGE_SIZES[int(rng.integers(len(IMAGE_SIZES)))]
    hfov = float(rng.uniform(45.0, 75.0))
    f = (W / 2.0) / math.tan(math.radians(hfov) / 2.0)
    K = np.array([[f, 0, (W - 1) / 2.0], [0, f, (H - 1) / 2.0], [0, 0, 1.0]])
    pano_name, pano = panoramas()[int(rng.integers(len(panoramas())))]
    yaw = float(rng.uniform(0, 360))
    key, curve = float(rng.uniform(0.10, 0.30)), ("reinhard" if rng.random() < 0.5 else "filmic")
    n = int(rng.integers(2, 4))
    placed = []
    for k in range(n):
        model, a, e, i, size_px, Rv = draw_object(models, rng, min(W, H), (0.2, 0.5))
        if placed:
            anchor = placed[int(rng.integers(len(placed)))]
            u, v, R, t, d = _near(K, Rv, model.hull, size_px, W, H, (anchor["u"], anchor["v"], anchor["size_px"]), rng)
        else:
            u, v, R, t, d = _place(K, Rv, model.hull, size_px, W, H, rng)
        placed.append({"model": model, "a": a, "e": e, "i": i, "u": u, "v": v, "size_px": size_px, "R": R, "t": t})
    R_bg, _, _ = _bg_rotation(placed[0]["R"][:, 2], yaw, rng)
    img = tone_map(background_crop(pano, K, W, H, R_bg), key, curve)
    light = _random_light(rng, img)
    zbuf = np.full((H, W), np.inf, np.float32)
    owner = np.zeros((H, W), np.uint8)
    layers = []
    for k, p in enumerate(placed, start=1):
        T = make_transform(p["R"], p["t"])
        if rng.random() < 0.6:
            sh = _contact_shadow(K, p["R"], p["t"], p["model"].hull, light.direction_cam, W, H,
                                 float(rng.uniform(0.25, 0.6)), float(rng.uniform(0.03, 0.10)))
            if sh is not None:
                img = (img.astype(np.float32) * (1.0 - sh[..., None])).astype(np.uint8)
        rgb, depth = get_renderer().render(p["model"].cad_id, T, K, W, H, color=True, light=light)
        front = (depth > 0) & (depth < zbuf)
        zbuf[front] = depth[front]
        owner[front] = k
        layers.append((rgb, depth > 0))
        p["T"], p["full_px"] = T, int((depth > 0).sum())
    comp = img.astype(np.float32)
    for k in sorted(range(1, n + 1), key=lambda k: -float(np.median(zbuf[owner == k])) if (owner == k).any() else 0):
        rgb, full = layers[k - 1]
        comp = _composite(comp, rgb, owner == k)  # far to near; each object's visible part only
    params: dict = {"size": [W, H], "hfov_deg": round(hfov, 4), "pano": pano_name, "n_objects": n}
    comp = _jitter(comp, rng, params)
    quality = int(rng.integers(60, 96))
    out = np.clip(comp + 0.5, 0, 255).astype(np.uint8)
    ok, jpg = cv2.imencode(".jpg", cv2.cvtColor(out, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality])
    objects, inst = [], np.zeros((H, W), np.uint8)
    for k, p in enumerate(placed, start=1):
        vis = owner == k
        if not vis.any():
            continue
        inst[vis] = len(objects) + 1
        ys, xs = np.nonzero(vis)
        m = p["model"]
        objects.append({"cad_id": m.cad_id, "category": m.category, "name": m.name,
                        "pose": (p["T"] @ m.T_canon_from_model).tolist(), "T_cam_from_canon": p["T"].tolist(),
                        "azimuth": p["a"], "elevation": p["e"], "inplane": p["i"],
                        "bbox": [float(xs.min() - 0.5), float(ys.min() - 0.5), float(xs.max() + 0.5), float(ys.max() + 0.5)],
                        "visible_fraction": int(vis.sum()) / max(1, p["full_px"])})
    record = {"file": f"images/{index:06d}.jpg", "width": W, "height": H, "K": K.tolist(), "objects": objects,
              "background": pano_name, "params": params}
    return jpg.tobytes(), (inst > 0).astype(np.uint8) * 255, inst, record


def make_multi_set(catalog, out_dir: Path, n: int, seed: int, progress: bool = True) -> Path:
    from tqdm import tqdm

    out_dir = Path(out_dir)
    for sub in ("images", "masks", "instances"):
        (out_dir / sub).mkdir(parents=True, exist_ok=True)
    models = sample_models(catalog)
    with (out_dir / "gt.jsonl").open("w") as gt:
        for idx in tqdm(range(n), desc="multi-object set", unit="img", disable=not progress):
            jpg, mask, inst, record = make_multi_sample(models, seed, idx)
            (out_dir / record["file"]).write_bytes(jpg)
            cv2.imwrite(str(out_dir / "masks" / f"{idx:06d}.png"), mask)
            cv2.imwrite(str(out_dir / "instances" / f"{idx:06d}.png"), inst)
            gt.write(json.dumps(record) + "\n")
    (out_dir / "manifest.json").write_text(json.dumps({
        "seed": seed, "n": n, "kind": "multi", "categories": sorted({m.category for m in models}),
        "cad_ids": [m.cad_id for m in models], "version": f"{MAKE_VERSION}-multi+{RENDERER_VERSION}"}, indent=1))
    return out_dir
