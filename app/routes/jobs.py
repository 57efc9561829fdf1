"""/v1/jobs: create (202), get, list, cancel/delete, overlay."""
from __future__ import annotations

from datetime import datetime
from typing import Annotated

from fastapi import APIRouter, File, Form, Header, Query, Request, UploadFile
from fastapi.responses import JSONResponse, Response

from app.deps import QueueDep, SettingsDep
from app.errors import CadposeError, ErrorCode
from app.schemas import Job, JobList, JobStatus
from app.uploads import parse_options, read_photo

router = APIRouter(prefix="/v1/jobs", tags=["jobs"])


def with_links(job: Job, request: Request) -> Job:
    base = str(request.url_for("get_job", job_id=job.job_id))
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
def get_overlay(job_id: str, queue: QueueDep) -> Response:
    job = queue.get(job_id)
    png = queue.r.get(f"cadpose:overlay:{job_id}")
    if png is None:
        why = "it is rendered just after the result; retry in a moment" if job.status.value == "succeeded" else \
            "its overlay exists once it succeeds"
        raise CadposeError(ErrorCode.not_found, f"job '{job_id}' is {job.status.value}; {why}")
    return Response(png, media_type="image/png")
