"""`cadpose bench features`: which local feature serves retrieval best (the paper's DELF is not
available in OpenCV). For each kind, the render cache of a few categories is built in a temp dir
and the pose + retrieve + fit stages run on seeded renders with ground-truth masks, so the
comparison isolates the features from detection."""
from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from app.schemas import CadModelStatus, Scorer
from app.settings import Settings
from cad_store import default_catalog
from cad_store.bins import view_angles
from cad_store.cache import CacheParams, RenderCache
from cad_store.cache_build import build_missing
from cad_store.catalog import Catalog
from cad_store.features import FEATURE_KINDS
from cad_store.frames import geodesic_deg, make_transform, rot_z, rotation_between, view_rotation
from cad_store.render import Light, get_renderer
from cad_store.views import mask_bbox
from workers.config import DEFAULT_CONFIG
from workers.stages.fit import fit_pose
from workers.stages.pose import estimate_rotation
from workers.stages.retrieve import make_query, retrieve


def _scenes(catalog: Catalog, cache: RenderCache, n: int, seed: int):
    """Seeded renders: (model, rgb, mask, T_cam_from_canon, K) on noise backgrounds."""
    rng = np.random.default_rng(seed)
    r = get_renderer()
    W, H, f = 800, 600, 700.0
    K = np.array([[f, 0, (W - 1) / 2], [0, f, (H - 1) / 2], [0, 0, 1]])
    models = sorted(cache.models.values(), key=lambda m: m.cad_id)
    for _ in range(n):
        m = models[rng.integers(len(models))]
        if not r.has_model(m.cad_id):
            r.add_model(m.cad_id, catalog.load_prepared(catalog.get(m.cad_id)).parts)
        a, e, i = rng.uniform(0, 360), rng.uniform(-5, 45), rng.normal(0, 5)
        u, v = rng.uniform(300, 500), rng.uniform(220, 380)
        ray = np.linalg.solve(K, [u, v, 1])
        ray /= np.linalg.norm(ray)
        T = make_transform(rotation_between(np.array([0, 0, 1.0]), ray) @ view_rotation(a, e, i),
                           f * 2 * m.radius / (0.5 * H) * ray)
        rgb, depth = r.render(m.cad_id, T, K, W, H, light=Light((0.3, 0.5, 1), 3.0, (1, 1, 1), 0.3))
        mask = depth > 0
        bg = rng.normal(120, 30, (H, W, 3)).clip(0, 255).astype(np.uint8)
        yield m, np.where(mask[..., None], rgb, bg), mask, T, K


def compare_features(categories=("chair", "car"), n: int = 40, seed: int = 7, jobs: int = 2) -> str:
    rows = ["| feature | cache build (s) | cache MB | top-1 SM-AT | Acc30 | MedErr | mean inliers | retrieve ms (mean) |",
            "|---|---|---|---|---|---|---|---|"]
    with tempfile.TemporaryDirectory(prefix="cadpose-features-") as tmp:
        s = Settings(data_dir=Path(tmp))
        catalog = Catalog.from_settings(s)
        default_catalog.seed(catalog, set(categories))
        for kind in FEATURE_KINDS:
            params = CacheParams(feature_kind=kind)
            rep = build_missing(catalog, s.cache_dir, params=params, jobs=jobs, progress=False)
            cache = RenderCache(s.cache_dir, params)
            cache.load(catalog.list(status=CadModelStatus.ready))
            ok, errs, inl, t_ret = 0, [], [], []
            for m, rgb, mask, T, K in _scenes(catalog, cache, n, seed):
                hyps = estimate_rotation(mask, cache, [m.category], DEFAULT_CONFIG)
                t = time.perf_counter()
                q = make_query(rgb, mask, mask_bbox(mask), params.crop_size, kind)
                best = retrieve(q, hyps, cache, [m.category], DEFAULT_CONFIG)[Scorer.sm_at][0]
                t_ret.append((time.perf_counter() - t) * 1000)
                a, e = view_angles(best.view)
                Rv = rot_z(best.inplane) @ view_rotation(a, e, 0)
                fit = fit_pose(cache.models[best.cad_id].hull, Rv, mask_bbox(mask), (rgb.shape[1], rgb.shape[0]), K,
                               DEFAULT_CONFIG)
                ok += best.cad_id == m.cad_id
                errs.append(geodesic_deg(fit.T_cam_from_canon[:3, :3], T[:3, :3]))
                inl.append(best.inliers)
            errs = np.array(errs)
            rows.append(f"| {kind} | {rep.seconds:.0f} | {rep.bytes_on_disk / 1e6:.0f} | {100 * ok / n:.1f} % | "
                        f"{100 * np.mean(errs < 30):.1f} % | {np.median(errs):.2f} | {np.mean(inl):.1f} | "
                        f"{np.mean(t_ret):.0f} |")
            # the next kind needs its own renders of the same models: reset status
            for info in catalog.list():
                catalog.set_status(info.cad_id, CadModelStatus.pending)
    return f"categories {', '.join(categories)}; {n} seeded renders (seed {seed}), ground-truth masks\n\n" + "\n".join(rows)
