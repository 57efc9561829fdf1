"""/healthz (liveness), /readyz (queue reachable, a live worker, catalog loaded), /metrics."""
from __future__ import annotations

import redis
from fastapi import APIRouter, Request
from fastapi.responses import JSONResponse, PlainTextResponse

from app.deps import get_queue
from app.errors import CadposeError

router = APIRouter(tags=["health"])


@router.get("/healthz")
def healthz() -> dict:
    return {"status": "ok"}


@router.get("/readyz")
def readyz(request: Request):
    checks: dict[str, object] = {}
    try:
        queue = get_queue(request)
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
        queue = get_queue(request)
        lines += ["# TYPE cadpose_queue_depth gauge", f"cadpose_queue_depth {queue.depth()}",
                  "# TYPE cadpose_workers gauge", f"cadpose_workers {len(queue.live_workers())}",
                  "# TYPE cadpose_jobs_total counter"]
        for status, n in sorted(queue.r.hgetall("cadpose:metrics:jobs").items()):
            lines.append(f'cadpose_jobs_total{{status="{status.decode()}"}} {int(n)}')
        lines.append("# TYPE cadpose_stage_ms_sum counter")
        for stage, v in sorted(queue.r.hgetall("cadpose:metrics:stage_ms").items()):
            lines.append(f'cadpose_stage_ms_sum{{stage="{stage.decode()}"}} {float(v):.1f}')
        lines += ["# TYPE cadpose_up gauge", "cadpose_up 1"]
    except (redis.RedisError, CadposeError):
        lines += ["# TYPE cadpose_up gauge", "cadpose_up 0"]
    return "\n".join(lines) + "\n"
