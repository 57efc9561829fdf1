"""`cadpose bench cache`: cold build of the default catalog's render cache, its size on disk,
the worker's load time, and warm (category, bin) lookup latency."""
from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from app.schemas import CadModelStatus
from app.settings import Settings
from cad_store import bins, default_catalog
from cad_store.cache import RenderCache
from cad_store.cache_build import build_missing
from cad_store.catalog import Catalog


def cache_bench(settings: Settings, jobs: int = 2, lookups: int = 2000) -> str:
    with tempfile.TemporaryDirectory(prefix="cadpose-cache-bench-") as tmp:
        s = Settings(data_dir=Path(tmp))
        catalog = Catalog.from_settings(s)
        default_catalog.seed(catalog)
        n_models = len(catalog.list())
        report = build_missing(catalog, s.cache_dir, jobs=jobs, progress=True)
        t = time.perf_counter()
        cache = RenderCache(s.cache_dir)
        cache.load(catalog.list(status=CadModelStatus.ready))
        load_s = time.perf_counter() - t
        cats = cache.categories()
        rng = np.random.default_rng(0)
        times = []
        for _ in range(lookups):
            c = cats[rng.integers(len(cats))]
            v = int(rng.integers(bins.N_VIEWS))
            t = time.perf_counter()
            found = cache.lookup(c, v)
            times.append((time.perf_counter() - t) * 1000)
            assert found
        times = np.array(times)
        return "\n".join([
            f"models: {n_models} in {len(cats)} categories, {bins.N_VIEWS} views each; cache key {cache.params.key()}",
            f"cold build ({jobs} processes): {report.seconds:.1f} s ({report.seconds / 60:.2f} min), failed: {len(report.failed)}",
            f"size on disk: {report.bytes_on_disk / 1e6:.1f} MB",
            f"worker load of the whole cache: {load_s:.2f} s",
            f"warm (category, bin) lookup over {lookups} random keys: p50 {np.percentile(times, 50):.4f} ms, "
            f"p99 {np.percentile(times, 99):.4f} ms, max {times.max():.4f} ms",
        ])
