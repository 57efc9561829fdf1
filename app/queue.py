"""The job queue on Redis Streams: the one owner of stream/key names, job records and transitions.

- `cadpose:jobs` stream, consumer group `workers`: the API XADDs a QueueMessage; workers
  XREADGROUP it, XACK only after the result is stored; entries idle past the visibility timeout
  are taken over with XAUTOCLAIM (the pending list is rq's "started registry").
- `cadpose:job:{id}` hash: the SPEC job record (JSON under `doc`), with a TTL once finished.
- `cadpose:img:{id}`: the upload's bytes, with a TTL (bounded: uploads are capped in size and the
  queue in depth); when the job succeeds it is kept `overlay_window_s` more, so an overlay can be
  drawn on request, and deleted at once otherwise.
- `cadpose:overlays` stream, same group: overlay requests (GET .../overlay.png); the worker draws
  the picture from the stored result and photo into `cadpose:overlay:{id}` (same window). Drawing
  on request keeps ~100 ms of rendering per job off the queue's critical path.
- Pub/sub `cadpose:done:{id}` (job final) and `cadpose:overlay-ready:{id}` wake waiting requests
  (POST /v1/estimate, overlay) at once instead of polling.
- `cadpose:jobs:index` sorted set (created time) for listing; `cadpose:dead` stream: dead letters.
- `cadpose:idem:{key}` -> job id for Idempotency-Key; `cadpose:worker:{name}` heartbeats.
"""
from __future__ import annotations

import secrets
import time
from datetime import datetime, timezone

import redis

from app.errors import CadposeError, ErrorCode
from app.schemas import ErrorBody, EstimateOptions, Job, JobStage, JobStatus, QueueMessage, Result

STREAM = "cadpose:jobs"
OVERLAYS = "cadpose:overlays"
GROUP = "workers"
DEAD = "cadpose:dead"
INDEX = "cadpose:jobs:index"
FINAL = {JobStatus.succeeded, JobStatus.failed, JobStatus.cancelled}
STAGE_BUCKETS_MS = (5, 10, 25, 50, 100, 250, 500, 1000, 2500, 5000, 10000)  # Prometheus histogram "le" bounds


def job_key(job_id: str) -> str:
    return f"cadpose:job:{job_id}"


def image_key(job_id: str) -> str:
    return f"cadpose:img:{job_id}"


def overlay_key(job_id: str) -> str:
    return f"cadpose:overlay:{job_id}"


def overlay_request_key(job_id: str) -> str:
    """Set while a request for the job's overlay is waiting: one stream entry for concurrent requests."""
    return f"cadpose:overlay-req:{job_id}"


def done_channel(job_id: str) -> str:
    return f"cadpose:done:{job_id}"


def overlay_channel(job_id: str) -> str:
    return f"cadpose:overlay-ready:{job_id}"


def worker_key(name: str) -> str:
    return f"cadpose:worker:{name}"


def _now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="milliseconds")


class JobQueue:
    def __init__(self, client: redis.Redis, job_ttl_s: int = 86400, image_ttl_s: int = 3600, max_depth: int = 1000,
                 overlay_window_s: int = 900):
        self.r = client
        self.job_ttl_s = job_ttl_s
        self.image_ttl_s = image_ttl_s
        self.max_depth = max_depth
        self.overlay_window_s = overlay_window_s
        self._depth_checked = (0.0, 0)  # (monotonic time, depth): see enqueue

    @classmethod
    def from_settings(cls, client: redis.Redis, settings) -> "JobQueue":
        return cls(client, settings.job_ttl_s, settings.image_ttl_s, settings.max_queue_depth, settings.overlay_window_s)

    # -- setup / health ----------------------------------------------------------------------
    def ensure_group(self) -> None:
        for stream in (STREAM, OVERLAYS):
            try:
                self.r.xgroup_create(stream, GROUP, id="0", mkstream=True)
            except redis.ResponseError as exc:
                if "BUSYGROUP" not in str(exc):
                    raise

    def ping(self) -> bool:
        return bool(self.r.ping())

    def depth(self) -> int:
        """Entries not yet acknowledged (waiting + in progress)."""
        try:
            info = self.r.xinfo_groups(STREAM)
        except redis.ResponseError:
            return 0
        g = next((g for g in info if g["name"] in (GROUP, GROUP.encode())), None)
        lag = g.get("lag") if g else None
        pending = g["pending"] if g else 0
        return int(pending) + int(lag or 0)

    def live_workers(self) -> list[str]:
        return [k.decode().split(":", 2)[2] for k in self.r.scan_iter(match=worker_key("*"))]

    def publish_catalog(self, ready_models: int, total_models: int, categories: list[str]) -> None:
        """What the workers have loaded, for /readyz (the render cache may still be building)."""
        self.r.hset("cadpose:catalog", mapping={"ready_models": ready_models, "total_models": total_models,
                                                "categories": ",".join(categories)})

    def heartbeat(self, name: str, ttl_s: int, info: str = "") -> None:
        self.r.set(worker_key(name), info or _now(), ex=ttl_s)

    # -- records -------------------------------------------------------------------------------
    def _save(self, job: Job, ttl: int | None = None, pipe=None) -> None:
        target = pipe or self.r
        target.hset(job_key(job.job_id), mapping={"doc": job.model_dump_json(), "status": job.status.value})
        if ttl:
            target.expire(job_key(job.job_id), ttl)

    def get(self, job_id: str) -> Job:
        doc = self.r.hget(job_key(job_id), "doc")
        if doc is None:
            raise CadposeError(ErrorCode.not_found, f"no job with id '{job_id}' (jobs expire {self.job_ttl_s} s after they end)")
        return Job.model_validate_json(doc)

    def enqueue(self, data: bytes, options: EstimateOptions, idempotency_key: str | None = None) -> tuple[Job, bool]:
        """Store the upload and XADD the job. Returns (job, created); a repeated key returns the first job."""
        if idempotency_key:
            existing = self.r.get(f"cadpose:idem:{idempotency_key}")
            if existing is not None:
                try:
                    return self.get(existing.decode()), False
                except CadposeError:
                    pass
        if self._recent_depth() >= self.max_depth:
            raise CadposeError(ErrorCode.queue_unavailable, f"the queue holds {self.max_depth} jobs; retry later")
        job_id = "job_" + secrets.token_hex(10)
        now = _now()
        job = Job(job_id=job_id, status=JobStatus.queued, created_at=now, updated_at=now, attempts=0)
        if idempotency_key and not self.r.set(f"cadpose:idem:{idempotency_key}", job_id, nx=True, ex=self.job_ttl_s):
            return self.get(self.r.get(f"cadpose:idem:{idempotency_key}").decode()), False
        msg = QueueMessage(job_id=job_id, image_key=image_key(job_id), options=options)
        pipe = self.r.pipeline()
        pipe.set(image_key(job_id), data, ex=self.image_ttl_s)
        self._save(job, pipe=pipe)
        pipe.zadd(INDEX, {job_id: time.time()})
        pipe.xadd(STREAM, {"msg": msg.model_dump_json()})
        pipe.execute()
        return job, True

    def _recent_depth(self, max_age_s: float = 0.1) -> int:
        """depth() re-read at most every 0.1 s per process: an XINFO round trip per upload cost ~0.1 ms,
        and the bound it enforces (Redis memory) tolerates the few uploads of 0.1 s past it."""
        t, depth = self._depth_checked
        now = time.monotonic()
        if now - t > max_age_s or depth >= self.max_depth:
            self._depth_checked = (now, depth := self.depth())
        return depth

    def list(self, status: JobStatus | None = None, since: float | None = None, limit: int = 50,
             after: str | None = None) -> tuple[list[Job], str | None]:
        """Newest first; `after` is the last job id of the previous page."""
        hi = "+inf"
        if after:
            score = self.r.zscore(INDEX, after)
            if score is None:
                raise CadposeError(ErrorCode.invalid_request, f"cursor '{after}' is unknown or expired")
            hi = f"({score}"
        lo = since if since is not None else "-inf"
        out: list[Job] = []
        offset = 0
        while len(out) < limit:
            ids = self.r.zrevrangebyscore(INDEX, hi, lo, start=offset, num=limit * 2)
            if not ids:
                break
            offset += len(ids)
            for raw in ids:
                try:
                    job = self.get(raw.decode())
                except CadposeError:
                    self.r.zrem(INDEX, raw)  # expired record
                    continue
                if status is None or job.status == status:
                    out.append(job)
                    if len(out) == limit:
                        break
        return out, (out[-1].job_id if len(out) == limit else None)

    def cancel_or_delete(self, job_id: str) -> Job:
        job = self.get(job_id)
        if job.status in FINAL:
            pipe = self.r.pipeline()
            pipe.delete(job_key(job_id), image_key(job_id), overlay_key(job_id))
            pipe.zrem(INDEX, job_id)
            pipe.execute()
            return job
        job = job.model_copy(update={"status": JobStatus.cancelled, "updated_at": _now()})
        pipe = self.r.pipeline()
        self._save(job, ttl=self.job_ttl_s, pipe=pipe)
        pipe.delete(image_key(job_id))
        pipe.publish(done_channel(job_id), job.status.value)
        pipe.execute()
        return job

    # -- overlays (drawn on request by a worker) -----------------------------------------------
    def overlay(self, job_id: str) -> bytes | None:
        return self.r.get(overlay_key(job_id))

    def request_overlay(self, job_id: str, wait_s: float) -> bool:
        """Ask a worker to draw the overlay; False when the photo is no longer kept. Concurrent
        requests for one job make one stream entry (a marker that lives as long as a request waits)."""
        if not self.r.exists(image_key(job_id)):
            return False
        if self.r.set(overlay_request_key(job_id), 1, nx=True, ex=max(1, int(wait_s))):
            self.r.xadd(OVERLAYS, {"job_id": job_id}, maxlen=10_000, approximate=True)
        return True

    def store_overlay(self, job_id: str, png: bytes | None) -> None:
        """The drawn PNG (kept as long as the photo), or None when it cannot be drawn; wakes the waiters."""
        left = self.r.ttl(image_key(job_id))  # -2 gone, -1 no expiry
        pipe = self.r.pipeline()
        if png is not None:
            pipe.set(overlay_key(job_id), png, ex=left if left > 0 else max(1, self.overlay_window_s))
        pipe.delete(overlay_request_key(job_id))
        pipe.publish(overlay_channel(job_id), "ready" if png is not None else "unavailable")
        pipe.execute()

    # -- worker side ---------------------------------------------------------------------------
    def start(self, job_id: str, attempts: int) -> Job | None:
        """Mark running; None when the job is gone or already final (cancelled, or done before a redelivery)."""
        try:
            job = self.get(job_id)
        except CadposeError:
            return None
        if job.status in FINAL:
            return None
        job = job.model_copy(update={"status": JobStatus.running, "stage": JobStage.detect, "attempts": attempts,
                                     "updated_at": _now()})
        self._save(job)
        return job

    def set_stage(self, job_id: str, stage: JobStage) -> None:
        job = self.get(job_id)
        if job.status == JobStatus.running:
            self._save(job.model_copy(update={"stage": stage, "updated_at": _now()}))

    def image(self, job_id: str) -> bytes | None:
        return self.r.get(image_key(job_id))

    def finish(self, job_id: str, entry_id, result: Result | None = None, error: ErrorBody | None = None) -> None:
        """Store the outcome and XACK in one transaction; a finished job is never rewritten."""
        job = self.get(job_id)
        pipe = self.r.pipeline()
        if job.status not in FINAL:
            if result is not None:
                for stage, ms in result.timings_ms.items():  # histogram: per-bucket counts, sum, count
                    pipe.hincrbyfloat("cadpose:metrics:stage_ms", f"{stage}|sum", ms)
                    pipe.hincrby("cadpose:metrics:stage_ms", f"{stage}|count", 1)
                    for le in STAGE_BUCKETS_MS:
                        if ms <= le:
                            pipe.hincrby("cadpose:metrics:stage_ms", f"{stage}|{le}", 1)
            if result is not None:
                job = job.model_copy(update={"status": JobStatus.succeeded, "stage": JobStage.done, "result": result,
                                             "error": None, "updated_at": _now()})
            else:
                job = job.model_copy(update={"status": JobStatus.failed, "error": error, "updated_at": _now()})
                pipe.xadd(DEAD, {"job_id": job_id, "code": error.code if error else "internal"})
            self._save(job, ttl=self.job_ttl_s, pipe=pipe)
            pipe.hincrby("cadpose:metrics:jobs", job.status.value, 1)
        if job.status == JobStatus.succeeded and self.overlay_window_s > 0:
            pipe.expire(image_key(job_id), self.overlay_window_s)  # for an overlay drawn on request
        else:
            pipe.delete(image_key(job_id))
        pipe.xack(STREAM, GROUP, entry_id)
        pipe.publish(done_channel(job_id), job.status.value)
        pipe.execute()
