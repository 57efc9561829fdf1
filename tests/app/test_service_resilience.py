"""Failure paths with real processes: a worker SIGKILLed mid-job, Redis stopped and restarted."""
import os
import shutil
import signal
import subprocess
import sys
import time

import pytest
import redis
from fastapi.testclient import TestClient

from app.main import create_app
from app.queue import GROUP, STREAM, JobQueue
from cad_store.catalog import Catalog
from tests.scenes import render_scene
from workers.consumer import Consumer, ConsumerConfig

REDIS_DB = 13
REDIS_URL = f"redis://127.0.0.1:6379/{REDIS_DB}"


@pytest.fixture
def rds(redis_db):
    return redis_db


def test_sigkilled_worker_job_completes_on_another_exactly_once(rds, small_settings, small_pipeline):
    catalog = Catalog.from_settings(small_settings)
    cad_id = {m.name: m.cad_id for m in catalog.list()}["furniture-kit/chairDesk"]
    photo = render_scene(catalog, cad_id, 40, 20, 4, seed=1, W=1600, H=1200, f=1400.0).jpeg()
    env = dict(os.environ, REDIS_URL=REDIS_URL, CADPOSE_DATA_DIR=str(small_settings.data_dir))
    worker = subprocess.Popen([sys.executable, "-m", "app.cli", "worker"], env=env,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        queue = JobQueue(rds)
        deadline = time.monotonic() + 180  # a loaded 2-core machine takes over a minute to import torch
        while not queue.live_workers():  # the worker has loaded its cache and joined the group
            assert time.monotonic() < deadline and worker.poll() is None
            time.sleep(0.1)
        deadline = time.monotonic() + 60
        client = TestClient(create_app(small_settings.model_copy(update={"redis_url": REDIS_URL})))
        job_id = client.post("/v1/jobs", files={"image": ("c.jpg", photo, "image/jpeg")}).json()["job_id"]
        while queue.get(job_id).status.value != "running":
            assert time.monotonic() < deadline
            time.sleep(0.005)
        worker.send_signal(signal.SIGKILL)  # dies mid-job: the entry stays pending
        worker.wait(timeout=10)
        assert queue.get(job_id).status.value == "running"
        assert rds.xpending(STREAM, GROUP)["pending"] == 1
    finally:
        if worker.poll() is None:
            worker.kill()
    time.sleep(0.6)
    rescuer = Consumer(queue, small_pipeline, ConsumerConfig(visibility_timeout_s=0.5, block_ms=100), name="rescuer")
    assert rescuer.run(max_jobs=1) == 1
    job = queue.get(job_id)
    assert job.status.value == "succeeded" and job.attempts == 2 and job.result is not None
    assert rds.xpending(STREAM, GROUP)["pending"] == 0
    assert int(rds.hget("cadpose:metrics:jobs", "succeeded")) == 1


@pytest.mark.skipif(shutil.which("redis-server") is None, reason="needs the redis-server binary")
def test_redis_stopped_then_restarted(small_settings, tmp_path):
    port = 6391
    start = ["redis-server", "--port", str(port), "--bind", "127.0.0.1", "--save", "", "--appendonly", "no",
             "--daemonize", "yes", "--dir", str(tmp_path)]
    subprocess.run(start, check=True, capture_output=True)
    url = f"redis://127.0.0.1:{port}/0"
    r = redis.Redis.from_url(url)
    for _ in range(50):
        try:
            r.ping()
            break
        except redis.ConnectionError:
            time.sleep(0.1)
    client = TestClient(create_app(small_settings.model_copy(update={"redis_url": url})))
    from tests.app.test_service import _png

    upload = {"image": ("a.png", _png(400, 300), "image/png")}
    try:
        assert client.post("/v1/jobs", files=upload).status_code == 202
        subprocess.run(["redis-cli", "-p", str(port), "shutdown", "nosave"], capture_output=True)
        time.sleep(0.3)
        down = client.post("/v1/jobs", files={"image": ("a.png", _png(400, 300), "image/png")})
        assert down.status_code == 503 and down.json()["error"]["code"] == "queue_unavailable"
        assert down.headers["Retry-After"]
        subprocess.run(start, check=True, capture_output=True)
        for _ in range(50):  # the service recovers by itself once Redis is back
            up = client.post("/v1/jobs", files={"image": ("a.png", _png(400, 300), "image/png")})
            if up.status_code == 202:
                break
            time.sleep(0.1)
        assert up.status_code == 202
    finally:
        subprocess.run(["redis-cli", "-p", str(port), "shutdown", "nosave"], capture_output=True)
