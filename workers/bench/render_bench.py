"""`cadpose bench render`: what one render costs, per model, at the sizes the stages use.

Depth-only at the refine crop (PipelineConfig.refine_size; ~30-40 per object) and colour at the
render cache's crop size (288 per model at cache build, one per candidate in the fused scorer).
"""
from __future__ import annotations

import time

import numpy as np

from cad_store.cache import CacheParams, crop_intrinsics, view_pose
from cad_store.render import get_renderer
from workers.config import DEFAULT_CONFIG


def render_bench(settings, every: int = 9, repeats: int = 30) -> str:
    from cad_store.catalog import Catalog

    catalog = Catalog.from_settings(settings)
    r = get_renderer()
    S, F = DEFAULT_CONFIG.refine_size, CacheParams().crop_size
    lines = [f"| model | faces | parts | depth {S} px (ms) | colour {F} px (ms) |", "|---|---|---|---|---|"]
    depth_ms, colour_ms = [], []
    for info in catalog.list()[::every]:
        prep = catalog.load_prepared(info)
        key = f"bench:{info.cad_id}"
        r.add_model(key, prep.parts)
        try:
            T = view_pose(40, prep.radius, CacheParams())
            K, _ = crop_intrinsics(prep.hull_vertices, T, F)
            Ks = K.copy()
            Ks[:2] *= S / F
            r.render(key, T, Ks, S, S, color=False)  # first draw uploads the buffers
            t = time.perf_counter()
            for _ in range(repeats):
                r.render(key, T, Ks, S, S, color=False)
            depth_ms.append((time.perf_counter() - t) / repeats * 1000)
            r.render(key, T, K, F, F)
            t = time.perf_counter()
            for _ in range(repeats // 3):
                r.render(key, T, K, F, F)
            colour_ms.append((time.perf_counter() - t) / (repeats // 3) * 1000)
        finally:
            r.drop_model(key)
        lines.append(f"| {info.name} | {sum(len(p.faces) for p in prep.parts)} | {len(prep.parts)} | "
                     f"{depth_ms[-1]:.2f} | {colour_ms[-1]:.2f} |")
    lines.append(f"| mean | | | {np.mean(depth_ms):.2f} | {np.mean(colour_ms):.2f} |")
    return "\n".join(lines)
