"""The REST service against real Redis (127.0.0.1:6379, DB 14, flushed around each test) with an
in-process worker on the small test catalog."""
import io
import threading
import time

import numpy as np
import pytest
from fastapi.testclient import TestClient
from PIL import Image

from app.main import create_app
from app.schemas import EstimateOptions, Intrinsics
from app.queue import GROUP, STREAM, JobQueue
from cad_store.catalog import Catalog
from tests.scenes import render_scene
from workers.consumer import Consumer, ConsumerConfig

REDIS_DB = 14
REDIS_URL = f"redis://127.0.0.1:6379/{REDIS_DB}"


@pytest.fixture
def rds(redis_db):
    return redis_db


@pytest.fixture
def api(rds, small_settings):
    settings = small_settings.model_copy(update={"redis_url": REDIS_URL})
    return TestClient(create_app(settings))


@pytest.fixture(scope="module")
def chair_jpeg(small_settings):
    catalog = Catalog.from_settings(small_settings)
    cad_id = {m.name: m.cad_id for m in catalog.list()}["furniture-kit/chairDesk"]
    return render_scene(catalog, cad_id, 40, 20, 4, seed=1).jpeg(), cad_id


def _worker(rds, pipeline, **kw):
    return Consumer(JobQueue(rds), pipeline, ConsumerConfig(block_ms=100, **kw), name=kw.pop("name", None))


def _get_while_worker_serves(api, url, worker):
    """GET url from a thread while the worker serves in this one (the renderer's EGL context is
    bound to the thread that made it, as in a worker process)."""
    got = {}

    def client():
        try:
            got["r"] = api.get(url)
        finally:
            worker.stopping.set()

    t = threading.Thread(target=client)
    t.start()
    worker.run()
    t.join(timeout=30)
    return got["r"]


def _png(w, h):
    buf = io.BytesIO()
    Image.new("RGB", (w, h), (10, 200, 30)).save(buf, "PNG")
    return buf.getvalue()


def test_job_lifecycle(api, rds, small_pipeline, chair_jpeg):
    data, _ = chair_jpeg
    r = api.post("/v1/jobs", files={"image": ("chair.jpg", data, "image/jpeg")},
                 data={"intrinsics": '{"fx": 700, "fy": 700, "cx": 399.5, "cy": 299.5}'})
    assert r.status_code == 202, r.text
    job = r.json()
    assert job["status"] == "queued" and job["links"]["self"].endswith(job["job_id"])
    assert _worker(rds, small_pipeline).run(max_jobs=1) == 1
    done = api.get(f"/v1/jobs/{job['job_id']}").json()
    assert done["status"] == "succeeded" and done["stage"] == "done" and done["attempts"] == 1
    res = done["result"]
    # the job's result is the pipeline's own answer for these bytes and options, carried intact
    direct = small_pipeline.estimate(data, EstimateOptions(intrinsics=Intrinsics(fx=700, fy=700, cx=399.5, cy=299.5)))
    assert res["intrinsics_source"] == "client" and len(res["objects"]) == len(direct.objects) == 1
    assert res["objects"][0]["cad_id"] == direct.objects[0].cad_id and res["objects"][0]["pose"] == direct.objects[0].pose
    assert res["objects"][0]["category"] == "chair"
    # the photo is kept for the overlay window only; the overlay is drawn when first asked for
    assert 0 < rds.ttl(f"cadpose:img:{job['job_id']}") <= 900
    assert not rds.exists(f"cadpose:overlay:{job['job_id']}")
    png = _get_while_worker_serves(api, f"/v1/jobs/{job['job_id']}/overlay.png", _worker(rds, small_pipeline))
    assert png.status_code == 200 and png.content[:4] == b"\x89PNG"
    assert api.get(f"/v1/jobs/{job['job_id']}/overlay.png").content == png.content  # kept, no worker needed
    metrics = api.get("/metrics").text
    assert 'cadpose_jobs_total{status="succeeded"} 1' in metrics
    assert 'cadpose_stage_ms_count{stage="total"} 1' in metrics and 'le="+Inf"' in metrics
    assert api.delete(f"/v1/jobs/{job['job_id']}").status_code == 200
    assert api.get(f"/v1/jobs/{job['job_id']}").json()["error"]["code"] == "not_found"


@pytest.mark.parametrize(
    "files,form,status,code",
    [
        ({"image": ("a.jpg", b"just text", "image/jpeg")}, {}, 415, "unsupported_media_type"),
        ({"image": ("a.png", _png(1, 1), "image/png")}, {}, 422, "image_too_small"),
        ({"image": ("a.png", _png(400, 300), "image/png")}, {"intrinsics": '{"fx": -1}'}, 422, "invalid_intrinsics"),
        ({"image": ("a.png", _png(400, 300), "image/png")}, {"bbox": "[1, 2]"}, 422, "invalid_request"),
        ({"image": ("a.png", _png(400, 300), "image/png")}, {"category": "spaceship"}, 422, "unknown_category"),
        ({}, {}, 422, "invalid_request"),
    ],
)
def test_bad_uploads_refused_before_enqueue(api, rds, files, form, status, code):
    r = api.post("/v1/jobs", files=files, data=form)
    assert r.status_code == status and r.json()["error"]["code"] == code
    assert not rds.exists(STREAM) or rds.xlen(STREAM) == 0


def test_idempotency_list_and_cancel(api, rds, small_pipeline):
    img = {"image": ("a.png", _png(400, 300), "image/png")}
    a = api.post("/v1/jobs", files=img, headers={"Idempotency-Key": "k1"}).json()
    b = api.post("/v1/jobs", files={"image": ("a.png", _png(400, 300), "image/png")},
                 headers={"Idempotency-Key": "k1"}).json()
    assert a["job_id"] == b["job_id"]
    ids = [api.post("/v1/jobs", files={"image": ("a.png", _png(400, 300), "image/png")}).json()["job_id"]
           for _ in range(3)]
    page1 = api.get("/v1/jobs", params={"limit": 2}).json()
    assert page1["count"] == 2 and page1["next_after"]
    page2 = api.get("/v1/jobs", params={"limit": 2, "after": page1["next_after"]}).json()
    assert {j["job_id"] for j in page1["data"] + page2["data"]} == set(ids + [a["job_id"]])
    assert api.delete(f"/v1/jobs/{ids[0]}").json()["status"] == "cancelled"
    _worker(rds, small_pipeline).run(max_jobs=4)  # 4 stream entries: 3 + the idempotent one
    assert api.get(f"/v1/jobs/{ids[0]}").json()["status"] == "cancelled"  # the worker skipped it
    assert api.get("/v1/jobs", params={"status": "cancelled"}).json()["count"] == 1
    assert api.get("/v1/jobs", params={"since": "2999-01-01T00:00:00Z"}).json()["count"] == 0
    assert api.get("/v1/jobs", params={"since": "2000-01-01T00:00:00Z"}).json()["count"] == 4
    # grey images hold no catalog object: succeeded with objects = []
    assert api.get(f"/v1/jobs/{ids[1]}").json()["result"]["objects"] == []


def test_sync_estimate_times_out_to_202_then_returns_200(api, rds, small_pipeline):
    r = api.post("/v1/estimate", params={"timeout_s": 0.2}, files={"image": ("a.png", _png(400, 300), "image/png")})
    assert r.status_code == 202 and r.json()["status"] == "queued"
    worker = _worker(rds, small_pipeline)
    t = threading.Thread(target=worker.run, kwargs={"max_jobs": 2})
    t.start()
    r = api.post("/v1/estimate", params={"timeout_s": 30}, files={"image": ("a.png", _png(400, 300), "image/png")})
    t.join(timeout=60)
    assert r.status_code == 200 and r.json()["status"] == "succeeded"


def test_overlay_drawn_from_the_reported_pose(rds, small_pipeline, chair_jpeg):
    """The worker draws the result a client received: drawn on a black photo, the model's pixels
    agree with the detected object as well as the pipeline said its reported pose does
    (`silhouette_iou`), and nothing is drawn far from it."""
    import dataclasses

    import cv2

    from workers.overlay import overlay_image

    data, cad_id = chair_jpeg
    est = small_pipeline.estimate_detailed(data, EstimateOptions(category="chair"))
    obj = est.result.objects[0]
    assert obj.cad_id == cad_id
    black = dataclasses.replace(est.image, rgb=np.zeros_like(est.image.rgb))
    drawn = overlay_image(small_pipeline, data, est.result, image=black).max(axis=2) > 0
    mask = cv2.resize(est.objects[0].instance.mask.astype(np.uint8), drawn.shape[::-1]) > 0
    iou = (drawn & mask).sum() / (drawn | mask).sum()
    assert abs(iou - obj.silhouette_iou) < 0.08, (iou, obj.silhouette_iou)
    near = cv2.dilate(mask.astype(np.uint8), np.ones((41, 41), np.uint8)) > 0
    assert drawn[~near].mean() < 0.01  # only the label and the axes may leave the silhouette


def test_overlay_errors(api, rds, small_settings, small_pipeline, chair_jpeg):
    data, _ = chair_jpeg
    fast = small_settings.model_copy(update={"redis_url": REDIS_URL, "overlay_timeout_s": 0.3})
    client = TestClient(create_app(fast))
    job = client.post("/v1/jobs", files={"image": ("c.jpg", data, "image/jpeg")}).json()
    assert client.get(f"/v1/jobs/{job['job_id']}/overlay.png").json()["error"]["code"] == "not_found"  # queued
    assert _worker(rds, small_pipeline).run(max_jobs=1) == 1
    r = client.get(f"/v1/jobs/{job['job_id']}/overlay.png")  # succeeded, but no worker is running
    assert r.status_code == 503 and r.json()["error"]["code"] == "queue_unavailable" and r.headers["Retry-After"]
    rds.delete(f"cadpose:img:{job['job_id']}")  # past the overlay window
    r = client.get(f"/v1/jobs/{job['job_id']}/overlay.png")
    assert r.status_code == 404 and "CADPOSE_OVERLAY_WINDOW_S" in r.json()["error"]["message"]
    # a request whose photo vanished while it waited is answered at once, not after the timeout
    q = JobQueue(rds)
    q.store_overlay(job["job_id"], None)
    assert not rds.exists(f"cadpose:overlay:{job['job_id']}")


def test_no_overlay_window_deletes_the_photo(rds, small_pipeline, chair_jpeg):
    q = JobQueue(rds, overlay_window_s=0)
    job, _ = q.enqueue(chair_jpeg[0], EstimateOptions())
    Consumer(q, small_pipeline, ConsumerConfig(block_ms=100)).run(max_jobs=1)
    assert q.get(job.job_id).status.value == "succeeded" and not rds.exists(f"cadpose:img:{job.job_id}")


def test_abandoned_job_is_taken_over_once(api, rds, small_pipeline, chair_jpeg):
    job = api.post("/v1/jobs", files={"image": ("chair.jpg", chair_jpeg[0], "image/jpeg")}).json()
    q = JobQueue(rds)
    q.ensure_group()
    # worker A takes the entry and dies without acknowledging it
    taken = rds.xreadgroup(GROUP, "dead-worker", {STREAM: ">"}, count=1)
    assert taken and rds.xpending(STREAM, GROUP)["pending"] == 1
    time.sleep(0.3)
    b = _worker(rds, small_pipeline, visibility_timeout_s=0.2)
    assert b.run(max_jobs=1) == 1
    done = api.get(f"/v1/jobs/{job['job_id']}").json()
    assert done["status"] == "succeeded" and done["attempts"] == 2
    assert rds.xpending(STREAM, GROUP)["pending"] == 0
    assert int(rds.hget("cadpose:metrics:jobs", "succeeded")) == 1  # exactly one result


def test_auth_on_every_v1_route(rds, small_settings):
    app = create_app(small_settings.model_copy(update={"redis_url": REDIS_URL, "api_keys": "good,other"}))
    client = TestClient(app)
    paths = app.openapi()["paths"]  # every route the app serves (FastAPI nests included routers)
    v1 = [(m.upper(), p) for p, ops in paths.items() for m in ops if p.startswith("/v1")]
    assert len(v1) >= 6
    for method, path in v1:
        url = path.replace("{job_id}", "job_x").replace("{cad_id}", "cad_x")
        assert client.request(method, url).status_code == 401, (method, path)
        assert client.request(method, url, headers={"Authorization": "Bearer nope"}).status_code == 403
    assert client.get("/v1/jobs", headers={"Authorization": "Bearer good"}).status_code == 200
    assert client.get("/healthz").status_code == 200 and client.get("/metrics").status_code == 200


def test_redis_down_is_503_with_retry_after(small_settings):
    app = create_app(small_settings.model_copy(update={"redis_url": "redis://127.0.0.1:1/0"}))
    client = TestClient(app)
    r = client.post("/v1/jobs", files={"image": ("a.png", _png(400, 300), "image/png")})
    assert r.status_code == 503 and r.json()["error"]["code"] == "queue_unavailable"
    assert r.headers["Retry-After"]
    assert client.get("/readyz").status_code == 503 and client.get("/healthz").status_code == 200


def test_openapi_document_is_current():
    import json
    from pathlib import Path

    committed = json.loads((Path(__file__).parents[2] / "openapi" / "openapi.json").read_text())
    assert committed == json.loads(json.dumps(create_app().openapi(), sort_keys=True)), \
        "openapi/openapi.json is stale: run `cadpose openapi`"


def test_cad_model_upload_onboarding_and_delete(rds, small_settings, small_pipeline, tmp_path):
    import trimesh

    from app.settings import Settings

    settings = Settings(data_dir=tmp_path / "data", redis_url=REDIS_URL)
    client = TestClient(create_app(settings))
    bad = client.post("/v1/cad-models", files={"file": ("x.obj", b"v 0 0 0\nf 1 2 3\n", "text/plain")},
                      data={"category": "crate"})
    assert bad.status_code == 422 and bad.json()["error"]["code"] == "mesh_invalid"
    box = trimesh.creation.box(extents=(40, 30, 20)).export(file_type="obj").encode()
    r = client.post("/v1/cad-models", files={"file": ("crate.obj", box, "text/plain")},
                    data={"category": "Crate", "units": "cm", "name": "crate"})
    assert r.status_code == 201, r.text
    info = r.json()
    assert info["status"] == "pending" and info["category"] == "crate" and info["extents"] == pytest.approx([0.4, 0.3, 0.2])
    assert client.get(f"/v1/cad-models/{info['cad_id']}/preview.png").status_code == 404
    from workers.pipeline import Pipeline

    pipeline = Pipeline(settings=settings)  # a worker starting on this data dir onboards the pending upload
    assert pipeline.reload() == 0 and info["cad_id"] in pipeline.cache.models  # nothing changed since
    got = client.get(f"/v1/cad-models/{info['cad_id']}").json()
    assert got["status"] == "ready" and got["cached_bins"] == 288
    png = client.get(f"/v1/cad-models/{info['cad_id']}/preview.png")
    assert png.status_code == 200 and png.content[:4] == b"\x89PNG"
    assert client.get("/v1/cad-models").json()["count"] == 1
    assert client.delete(f"/v1/cad-models/{info['cad_id']}").status_code == 200
    assert client.get(f"/v1/cad-models/{info['cad_id']}").json()["error"]["code"] == "not_found"
    assert pipeline.reload() == 1 and info["cad_id"] not in pipeline.cache.models  # the running worker drops it


def test_full_queue_refuses_with_503(rds, small_settings):
    """max_queue_depth bounds Redis memory; the depth is re-read at most every 0.1 s per process."""
    settings = small_settings.model_copy(update={"redis_url": REDIS_URL, "max_queue_depth": 3})
    client = TestClient(create_app(settings))
    JobQueue(rds).ensure_group()
    for _ in range(3):
        assert client.post("/v1/jobs", files={"image": ("a.png", _png(400, 300), "image/png")}).status_code == 202
    time.sleep(0.15)
    r = client.post("/v1/jobs", files={"image": ("a.png", _png(400, 300), "image/png")})
    assert r.status_code == 503 and r.json()["error"]["code"] == "queue_unavailable" and r.headers["Retry-After"]
    assert rds.xlen(STREAM) == 3
