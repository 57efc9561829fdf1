"""Shared fixtures: an isolated data dir and a small real catalog with its render cache.

The small catalog (3 chairs, 3 cars from the default assets) is built once per session, in
about 20 s; tests that need the pipeline share it.
"""
import os
import tempfile
from pathlib import Path

import pytest

_SESSION_DIR = Path(tempfile.mkdtemp(prefix="cadpose-tests-"))
os.environ["CADPOSE_DATA_DIR"] = str(_SESSION_DIR / "default")
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

SMALL_CATALOG = {
    "chair": ["furniture-kit/chair", "furniture-kit/chairDesk", "house_interior_pack/Chair_2"],
    "car": ["car-kit/sedan", "car-kit/van", "car-kit/race"],
}


@pytest.fixture(scope="session")
def small_settings():
    from app.settings import Settings
    from cad_store import default_catalog
    from cad_store.cache_build import build_missing
    from cad_store.catalog import Catalog

    settings = Settings(data_dir=_SESSION_DIR / "small")
    catalog = Catalog.from_settings(settings)
    wanted = {n for names in SMALL_CATALOG.values() for n in names}
    for e in default_catalog.entries():
        if e.name in wanted:
            data = e.path.read_bytes()
            catalog.add(data, e.path.name, e.category, name=e.name, scale=default_catalog.metric_scale(e, data),
                        up_axis=e.up_axis, front_axis=e.front_axis, license=e.license)
    report = build_missing(catalog, settings.cache_dir, jobs=2, progress=False)
    assert not report.failed, report.failed
    return settings


@pytest.fixture(scope="session")
def small_pipeline(small_settings):
    from workers.pipeline import Pipeline

    return Pipeline(settings=small_settings)


@pytest.fixture
def redis_db(request):
    """A real Redis DB (index from the test module's REDIS_DB, default 14), flushed around the test."""
    import redis

    url = f"redis://127.0.0.1:6379/{getattr(request.module, 'REDIS_DB', 14)}"
    client = redis.Redis.from_url(url)
    try:
        client.ping()
    except redis.ConnectionError:
        pytest.skip("no Redis at 127.0.0.1:6379")
    client.flushdb()
    yield client
    client.flushdb()
