"""Worker-side onboarding: render the cache and a preview for models uploaded through the API.

The API only validates and stores an upload (status `pending`); a worker, which owns the one
renderer of its process, builds the 288 views and the preview and marks the model `ready`.
"""
from __future__ import annotations

import logging

import cv2
import numpy as np

from app.schemas import CadModelInfo, CadModelStatus
from cad_store import bins
from cad_store.cache import RenderCache, build_model_views, save_views
from cad_store.catalog import Catalog
from cad_store.frames import make_transform, view_rotation
from cad_store.render import get_renderer, k_matrix

log = logging.getLogger("cadpose.onboard")


def preview_path(catalog: Catalog, cad_id: str):
    return catalog.meshes_dir / f"{cad_id}.preview.png"


def render_preview(catalog: Catalog, info: CadModelInfo, size: int = 384) -> None:
    """A 3/4 view (azimuth 35, elevation 20) of the model, PNG in the mesh directory."""
    prepared = catalog.load_prepared(info)
    r = get_renderer()
    key = f"preview:{info.cad_id}"
    r.add_model(key, prepared.parts)
    try:
        T = make_transform(view_rotation(35.0, 20.0, 0.0), [0.0, 0.0, 3.0 * prepared.radius])
        f = 0.5 * size / np.tan(np.arcsin(1 / 3.0)) * 0.95
        rgb, depth = r.render(key, T, k_matrix(f, f, (size - 1) / 2, (size - 1) / 2), size, size)
    finally:
        r.drop_model(key)
    rgba = np.dstack([rgb, (depth > 0).astype(np.uint8) * 255])
    cv2.imwrite(str(preview_path(catalog, info.cad_id)), cv2.cvtColor(rgba, cv2.COLOR_RGBA2BGRA))


def onboard_pending(catalog: Catalog, cache: RenderCache, max_models: int = 1) -> int:
    """Build cache entries and previews of up to max_models `pending` models (a few seconds each,
    so a worker interleaves onboarding with jobs); returns how many became ready."""
    n = 0
    for info in catalog.list(status=CadModelStatus.pending)[:max_models]:
        try:
            if not cache.has(info):
                save_views(cache.path_for(info), build_model_views(info.cad_id, catalog.load_prepared(info), cache.params))
            render_preview(catalog, info)
            catalog.set_status(info.cad_id, CadModelStatus.ready, bins.N_VIEWS)
            n += 1
        except Exception:  # one bad model must not stop the worker
            log.exception("onboarding %s failed", info.cad_id)
            catalog.set_status(info.cad_id, CadModelStatus.failed)
    return n
