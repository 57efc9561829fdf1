"""POST /v1/estimate: the synchronous form of POST /v1/jobs (200 with the job, or 202 on timeout)."""
from __future__ import annotations

import asyncio
import time
from typing import Annotated

from fastapi import APIRouter, File, Form, Header, Query, Request, UploadFile
from fastapi.responses import JSONResponse

from app.deps import QueueDep, SettingsDep
from app.queue import FINAL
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
    deadline = time.monotonic() + (timeout_s or settings.estimate_timeout_s)
    while time.monotonic() < deadline:
        job = queue.get(job.job_id)
        if job.status in FINAL:
            return JSONResponse(with_links(job, request).model_dump(mode="json"), status_code=200)
        await asyncio.sleep(0.05)
    return JSONResponse(with_links(job, request).model_dump(mode="json"), status_code=202)
