"""Build the render cache for every catalog model that lacks it (`cadpose cache build`).

Models are rendered in `jobs` spawned processes (each owns its one pyrender renderer); the parent
shows progress and marks each model `ready` once its 288 views are on disk.
"""
from __future__ import annotations

import multiprocessing as mp
import time
from dataclasses import dataclass
from pathlib import Path

from app.schemas import CadModelInfo, CadModelStatus
from cad_store import bins
from cad_store.cache import CacheParams, RenderCache, build_model_views, save_views
from cad_store.catalog import Catalog


@dataclass(frozen=True)
class BuildReport:
    built: int
    skipped: int
    failed: list[tuple[str, str]]
    seconds: float
    bytes_on_disk: int


def _build_one(args) -> tuple[str, str | None]:
    db, meshes, cache_dir, params, info_json = args
    info = CadModelInfo.model_validate_json(info_json)
    try:
        catalog = Catalog(Path(db), Path(meshes))
        cache = RenderCache(Path(cache_dir), params)
        prepared = catalog.load_prepared(info)
        arrays = build_model_views(info.cad_id, prepared, params)
        save_views(cache.path_for(info), arrays)
        return info.cad_id, None
    except Exception as exc:  # one bad model must not stop the build
        return info.cad_id, f"{type(exc).__name__}: {exc}"


def build_missing(
    catalog: Catalog,
    cache_dir: Path,
    params: CacheParams | None = None,
    jobs: int = 2,
    progress: bool = True,
    only: list[CadModelInfo] | None = None,
) -> BuildReport:
    params = params or CacheParams()
    cache = RenderCache(cache_dir, params)
    infos = only if only is not None else catalog.list()
    todo, skipped = [], 0
    for info in infos:
        if cache.has(info):
            skipped += 1
            if info.status != CadModelStatus.ready:
                catalog.set_status(info.cad_id, CadModelStatus.ready, bins.N_VIEWS)
        else:
            todo.append(info)
    t0 = time.perf_counter()
    failed: list[tuple[str, str]] = []
    args = [(str(catalog.db_path), str(catalog.meshes_dir), str(cache_dir), params, i.model_dump_json()) for i in todo]
    bar = None
    if progress and todo:
        from tqdm import tqdm

        bar = tqdm(total=len(todo), unit="model", desc="render cache")

    def done(cad_id: str, err: str | None) -> None:
        if err is None:
            catalog.set_status(cad_id, CadModelStatus.ready, bins.N_VIEWS)
        else:
            catalog.set_status(cad_id, CadModelStatus.failed)
            failed.append((cad_id, err))
        if bar is not None:
            bar.update(1)

    if jobs <= 1 or len(todo) <= 1:
        for a in args:
            done(*_build_one(a))
    elif todo:
        with mp.get_context("spawn").Pool(min(jobs, len(todo))) as pool:
            for cad_id, err in pool.imap_unordered(_build_one, args):
                done(cad_id, err)
    if bar is not None:
        bar.close()
    size = sum(p.stat().st_size for p in cache.root.glob("*.npz")) if cache.root.exists() else 0
    return BuildReport(len(todo) - len(failed), skipped, failed, time.perf_counter() - t0, size)
