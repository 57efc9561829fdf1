"""POST /v1/estimate: the synchronous form of POST /v1/jobs (200 with the job, or 202 on timeout)."""
from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, File, Form, Header, Query, Request, UploadFile
from fastapi.responses import JSONResponse

from app.deps import QueueDep, SettingsDep
from app.notify import next_message, subscription
from app.queue import FINAL, done_channel
from app.routes.jobs import submit, with_links
from app.schemas import Job

router = APIRouter(prefix="/v1", tags=["estimate"])


@router.post("/estimate", response_model=Job, responses={202: {"model": Job}})
async def estimate(
    request: Request,
    queue: QueueDep,
    settings: SettingsDep,
    image: Annotated[UploadFile, File()],
    intrinsics: Annotated[str | None, Form()] = None,
    category: Annotated[str | None, Form()] = None,
    max_objects: Annotated[int | None, Form()] = None,
    bbox: Annotated[str | None, Form()] = None,
    timeout_s: Annotated[float | None, Query(gt=0, le=300)] = None,
    idempotency_key: Annotated[str | None, Header(alias="Idempotency-Key")] = None,
):
    job, _ = await submit(request, queue, settings, image, intrinsics, category, max_objects, bbox, idempotency_key)
    if job.status not in FINAL:  # the worker publishes on done_channel when the job ends (or is cancelled)
        async with subscription(settings.redis_url, done_channel(job.job_id)) as pubsub:
            job = queue.get(job.job_id)  # it may have ended before we subscribed
            if job.status not in FINAL:
                await next_message(pubsub, timeout_s or settings.estimate_timeout_s)
                job = queue.get(job.job_id)
    return JSONResponse(with_links(job, request).model_dump(mode="json"), status_code=200 if job.status in FINAL else 202)
