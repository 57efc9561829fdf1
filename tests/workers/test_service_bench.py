"""A reduced [service] benchmark on the real Redis (DB 12) and the small test catalog."""
import re

import pytest

REDIS_URL = "redis://127.0.0.1:6379/12"


def _redis_or_skip():
    redis = pytest.importorskip("redis")
    client = redis.Redis.from_url(REDIS_URL, socket_connect_timeout=1)
    try:
        client.ping()
    except redis.RedisError as exc:
        pytest.skip(f"Redis at {REDIS_URL} is unreachable: {exc}")
    return client


def test_service_bench_reduced(small_settings, tmp_path):
    import shutil
    from pathlib import Path

    from workers.bench.service_bench import jpeg_variant, reencode_jpeg, service_bench

    client = _redis_or_skip()
    photo = Path(__file__).resolve().parents[1] / "data" / "photos" / "sample_car.jpg"
    photos = tmp_path / "photos"  # one photo keeps the in-process part short
    photos.mkdir()
    shutil.copy(photo, photos / photo.name)

    # the upload helpers: ~200 KB JPEGs, distinct bytes per upload, still a JPEG
    base = reencode_jpeg(photo)
    assert 150_000 <= len(base) <= 250_000
    a, b = jpeg_variant(base, 1), jpeg_variant(base, 2)
    assert a != b and a[:3] == b"\xff\xd8\xff"

    # the budget only caps the run: on a busy machine each worker pool's start took 40 s (CI, 121 s at 120)
    try:
        report = service_bench(data_dir=small_settings.data_dir, redis_url=REDIS_URL, clients=4, duration_s=2.0,
                               photos_dir=photos, e2e_jobs=3, overhead_jobs=2, estimate_repeats=1, budget_s=240.0,
                               profile=False)
    finally:
        client.flushdb()
    assert "## 1. Accept path" in report
    assert "## 2. End to end" in report
    assert "## 3. Queue overhead per job beyond estimate()" in report

    rate = float(re.search(r"\| accepted uploads/s \| ([0-9.]+) \|", report).group(1))
    assert rate > 0

    rows = re.findall(r"^\| ([12]) \| 4 \| (\d+) \| (\d+) \| (\d+) \| (\d+) \|", report, re.M)
    assert [r[0] for r in rows] == ["1", "2"], report
    for _, jobs, ok, failed, other in rows:
        assert int(jobs) == 3 and int(ok) == 3 and failed == "0" and other == "0", report
    q = re.search(r"\| \*\*queue overhead\*\*.*?\| \*\*([0-9.]+)\*\* \|", report)
    assert q and 0 < float(q.group(1)) < 1000, report
    first = re.search(r"first fetch median ([0-9]+) ms, cached fetch median ([0-9.]+) ms \(([0-9]) jobs\)", report)
    assert first and int(first.group(3)) == 2 and "errors" not in first.group(0), report
    assert client.dbsize() == 0
