"""/healthz (liveness), /readyz (queue reachable, a live worker, catalog loaded), /metrics."""
from __future__ import annotations

import redis
from fastapi import APIRouter, Request
from fastapi.responses import JSONResponse, PlainTextResponse

from app.deps import queue_of
from app.errors import CadposeError
from app.queue import STAGE_BUCKETS_MS

router = APIRouter(tags=["health"])


@router.get("/healthz")
def healthz() -> dict:
    return {"status": "ok"}


@router.get("/readyz")
def readyz(request: Request):
    checks: dict[str, object] = {}
    try:
        queue = queue_of(request)
        checks["queue"] = queue.ping()
        workers = queue.live_workers()
        checks["workers"] = len(workers)
        progress = queue.r.hgetall("cadpose:catalog")
        checks["catalog"] = {k.decode(): v.decode() for k, v in progress.items()}
        ready = bool(workers) and checks["catalog"].get("ready_models", "0") != "0"
    except (redis.RedisError, CadposeError) as exc:
        checks["queue"] = f"unreachable: {type(exc).__name__}"
        ready = False
    return JSONResponse({"ready": ready, "checks": checks}, status_code=200 if ready else 503)


@router.get("/metrics", response_class=PlainTextResponse)
def metrics(request: Request) -> str:
    lines = []
    try:
        queue = queue_of(request)
        lines += ["# TYPE cadpose_queue_depth gauge", f"cadpose_queue_depth {queue.depth()}",
                  "# TYPE cadpose_workers gauge", f"cadpose_workers {len(queue.live_workers())}",
                  "# TYPE cadpose_jobs_total counter"]
        for status, n in sorted(queue.r.hgetall("cadpose:metrics:jobs").items()):
            lines.append(f'cadpose_jobs_total{{status="{status.decode()}"}} {int(n)}')
        lines += _stage_histograms(queue.r.hgetall("cadpose:metrics:stage_ms"))
        lines += ["# TYPE cadpose_up gauge", "cadpose_up 1"]
    except (redis.RedisError, CadposeError):
        lines += ["# TYPE cadpose_up gauge", "cadpose_up 0"]
    return "\n".join(lines) + "\n"


def _stage_histograms(raw: dict) -> list[str]:
    """Redis hash {"stage|le": count, "stage|sum": ms, "stage|count": n} -> Prometheus histogram lines."""
    vals = {k.decode(): float(v) for k, v in raw.items()}
    stages = sorted({k.split("|")[0] for k in vals})
    lines = ["# HELP cadpose_stage_ms Per-job stage latency in milliseconds.", "# TYPE cadpose_stage_ms histogram"]
    for st in stages:
        for le in STAGE_BUCKETS_MS:
            lines.append(f'cadpose_stage_ms_bucket{{stage="{st}",le="{le}"}} {int(vals.get(f"{st}|{le}", 0))}')
        n = int(vals.get(f"{st}|count", 0))
        lines.append(f'cadpose_stage_ms_bucket{{stage="{st}",le="+Inf"}} {n}')
        lines.append(f'cadpose_stage_ms_sum{{stage="{st}"}} {vals.get(f"{st}|sum", 0.0):.1f}')
        lines.append(f'cadpose_stage_ms_count{{stage="{st}"}} {n}')
    return lines
