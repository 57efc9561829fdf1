"""/v1/jobs: create (202), get, list, cancel/delete, overlay."""
from __future__ import annotations

from datetime import datetime
from typing import Annotated

from fastapi import APIRouter, File, Form, Header, Query, Request, UploadFile
from fastapi.responses import JSONResponse, Response

from app.deps import QueueDep, SettingsDep
from app.errors import CadposeError, ErrorCode
from app.notify import next_message, subscription
from app.queue import overlay_channel
from app.schemas import Job, JobList, JobStatus
from app.uploads import parse_options, read_photo

router = APIRouter(prefix="/v1/jobs", tags=["jobs"])


def with_links(job: Job, request: Request) -> Job:
    # built from the router's prefix: url_for scans every route (~0.1 ms, 8 % of an upload's CPU)
    base = f"{str(request.base_url).rstrip('/')}{router.prefix}/{job.job_id}"
    return job.model_copy(update={"links": {"self": base, "overlay": base + "/overlay.png"}})


async def submit(request: Request, queue, settings, image, intrinsics, category, max_objects, bbox, idem) -> tuple[Job, bool]:
    options = parse_options(intrinsics, category, max_objects, bbox)
    if options.category is not None:
        from cad_store.catalog import Catalog

        known = Catalog.from_settings(settings).categories()
        if options.category.strip().lower() not in known:
            raise CadposeError(ErrorCode.unknown_category,
                               f"category '{options.category}' is not in the catalog; known: {', '.join(known)}")
    data = await read_photo(image, settings)
    job, created = queue.enqueue(data, options, idem)
    return with_links(job, request), created


@router.post("", status_code=202, response_model=Job)
async def create_job(
    request: Request,
    queue: QueueDep,
    settings: SettingsDep,
    image: Annotated[UploadFile, File(description="JPEG, PNG, WebP or HEIC photo")],
    intrinsics: Annotated[str | None, Form(description='JSON {"fx", "fy", "cx", "cy"} in original pixels')] = None,
    category: Annotated[str | None, Form()] = None,
    max_objects: Annotated[int | None, Form()] = None,
    bbox: Annotated[str | None, Form(description="JSON [x0, y0, x1, y1]")] = None,
    idempotency_key: Annotated[str | None, Header(alias="Idempotency-Key")] = None,
):
    job, _ = await submit(request, queue, settings, image, intrinsics, category, max_objects, bbox, idempotency_key)
    return JSONResponse(job.model_dump(mode="json"), status_code=202)


@router.get("/{job_id}", response_model=Job)
def get_job(job_id: str, request: Request, queue: QueueDep) -> Job:
    return with_links(queue.get(job_id), request)


@router.get("", response_model=JobList)
def list_jobs(
    request: Request,
    queue: QueueDep,
    status: JobStatus | None = None,
    since: datetime | None = None,
    limit: Annotated[int, Query(ge=1, le=500)] = 50,
    after: str | None = None,
) -> JobList:
    jobs, nxt = queue.list(status, since.timestamp() if since else None, limit, after)
    jobs = [with_links(j, request) for j in jobs]
    return JobList(data=jobs, count=len(jobs), next_after=nxt)


@router.delete("/{job_id}", response_model=Job)
def delete_job(job_id: str, request: Request, queue: QueueDep) -> Job:
    return with_links(queue.cancel_or_delete(job_id), request)


@router.get("/{job_id}/overlay.png", responses={200: {"content": {"image/png": {}}}})
async def get_overlay(job_id: str, queue: QueueDep, settings: SettingsDep) -> Response:
    """Drawn by a worker on the first request (from the stored result and photo), then kept."""
    job = queue.get(job_id)
    png = queue.overlay(job_id)
    if png is not None:
        return Response(png, media_type="image/png")
    if job.status != JobStatus.succeeded:
        raise CadposeError(ErrorCode.not_found, f"job '{job_id}' is {job.status.value}; its overlay exists once it succeeds")
    gone = CadposeError(ErrorCode.not_found, f"the photo of job '{job_id}' is kept {settings.overlay_window_s} s after "
                                             "the job ends (CADPOSE_OVERLAY_WINDOW_S); its overlay can no longer be drawn")
    async with subscription(settings.redis_url, overlay_channel(job_id)) as pubsub:
        png = queue.overlay(job_id)
        if png is None:
            if not queue.request_overlay(job_id, settings.overlay_timeout_s):
                raise gone
            outcome = await next_message(pubsub, settings.overlay_timeout_s)
            png = queue.overlay(job_id)
            if png is None and outcome is None:
                raise CadposeError(ErrorCode.queue_unavailable,
                                   f"no worker drew the overlay within {settings.overlay_timeout_s:g} s; retry later")
    if png is None:
        raise gone
    return Response(png, media_type="image/png")
