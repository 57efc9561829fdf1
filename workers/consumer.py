"""The worker loop: XREADGROUP -> estimate -> store result -> XACK. No vision code here.

- One XREADGROUP reads two streams: jobs, and overlay requests (drawn first: a client is waiting
  on each, and one costs ~100 ms). An overlay request is acknowledged when read: at most once,
  as a lost one is simply asked for again when its request times out.

- New entries come from XREADGROUP; entries another worker left idle past the visibility timeout
  are taken over with XAUTOCLAIM (that worker died or hung).
- While a job runs, a heartbeat thread renews this worker's key (for /readyz) and XCLAIMs the
  running entry to itself, which resets its idle time so nobody steals a job that is progressing.
- A job that raises a CadposeError fails at once with that code (bad input never retries); any
  other exception leaves the entry pending, so it is redelivered after the visibility timeout;
  after `max_attempts` deliveries it fails with `internal` and goes to the dead-letter stream.
- SIGTERM / SIGINT: finish the current job, then exit. Losing Redis stops the loop with an error.
"""
from __future__ import annotations

import logging
import os
import signal
import socket
import threading
import time
from dataclasses import dataclass

import redis

from app.errors import CadposeError
from app.queue import GROUP, OVERLAYS, STREAM, JobQueue
from app.schemas import ErrorBody, QueueMessage

log = logging.getLogger("cadpose.worker")


@dataclass(frozen=True)
class ConsumerConfig:
    visibility_timeout_s: float = 60.0
    max_attempts: int = 3
    batch: int = 1
    block_ms: int = 1000
    heartbeat_s: float = 2.0


class Consumer:
    def __init__(self, queue: JobQueue, pipeline, config: ConsumerConfig = ConsumerConfig(), name: str | None = None):
        self.queue = queue
        self.pipeline = pipeline
        self.config = config
        self.name = name or f"{socket.gethostname()}-{os.getpid()}"
        self.stopping = threading.Event()  # set by SIGTERM / SIGINT
        self._beat_stop = threading.Event()
        self._current: str | None = None
        self._beat_lock = threading.Lock()

    # -- lifecycle ---------------------------------------------------------------------------
    def install_signal_handlers(self) -> None:
        for sig in (signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, lambda *_: self.stopping.set())

    def _heartbeat_loop(self) -> None:
        ttl = max(2, int(self.config.heartbeat_s * 3))
        while not self._beat_stop.wait(self.config.heartbeat_s):
            try:
                self.queue.heartbeat(self.name, ttl)
                with self._beat_lock:
                    entry = self._current
                if entry is not None:  # reset the running entry's idle time
                    self.queue.r.xclaim(STREAM, GROUP, self.name, 0, [entry], justid=True)
            except redis.RedisError:
                pass  # the main loop notices a lost Redis

    def run(self, max_jobs: int | None = None) -> int:
        """Serve until stopped (or max_jobs processed). Returns the number of jobs processed."""
        self.queue.ensure_group()
        self._publish_catalog()
        self.queue.heartbeat(self.name, max(2, int(self.config.heartbeat_s * 3)))
        self._beat_stop.clear()
        beat = threading.Thread(target=self._heartbeat_loop, daemon=True)
        beat.start()
        done = 0
        last_reload = time.monotonic()
        try:
            while not self.stopping.is_set() and (max_jobs is None or done < max_jobs):
                overlays, entries = self._next_entries()
                for entry_id, fields in overlays:
                    self.draw_overlay(entry_id, fields)
                if not entries and time.monotonic() - last_reload > 5.0:  # idle: pick up new models
                    last_reload = time.monotonic()
                    if self.pipeline.reload():
                        self._publish_catalog()
                for entry_id, fields in entries:
                    self.process(entry_id, fields)
                    done += 1
                    if self.stopping.is_set():
                        break
        finally:
            self._beat_stop.set()
            try:
                self.queue.r.delete(f"cadpose:worker:{self.name}")
            except redis.RedisError:
                pass
        return done

    def _next_entries(self):
        idle_ms = int(self.config.visibility_timeout_s * 1000)
        _, claimed, *_ = self.queue.r.xautoclaim(STREAM, GROUP, self.name, idle_ms, "0-0", count=self.config.batch)
        claimed = [(e, f) for e, f in claimed if f]  # entries trimmed meanwhile come back empty
        if claimed:
            return [], claimed
        resp = self.queue.r.xreadgroup(GROUP, self.name, {OVERLAYS: ">", STREAM: ">"}, count=self.config.batch,
                                       block=self.config.block_ms)
        got = {(name.decode() if isinstance(name, bytes) else name): entries for name, entries in resp or []}
        return got.get(OVERLAYS, []), got.get(STREAM, [])

    def _deliveries(self, entry_id) -> int:
        info = self.queue.r.xpending_range(STREAM, GROUP, entry_id, entry_id, 1)
        return int(info[0]["times_delivered"]) if info else 1

    # -- one job -------------------------------------------------------------------------------
    def process(self, entry_id, fields) -> None:
        raw = _field(fields, "msg")
        try:
            msg = QueueMessage.model_validate_json(raw)
        except Exception:
            log.error("dropping malformed stream entry %s", entry_id)
            self.queue.r.xack(STREAM, GROUP, entry_id)
            return
        attempts = self._deliveries(entry_id)
        if attempts > self.config.max_attempts:
            self._fail(msg.job_id, entry_id, "internal", f"the job failed {self.config.max_attempts} times; giving up")
            return
        job = self.queue.start(msg.job_id, attempts)
        if job is None:  # cancelled, expired or already finished by an earlier delivery
            self.queue.r.xack(STREAM, GROUP, entry_id)
            return
        data = self.queue.image(msg.job_id)
        if data is None:
            self._fail(msg.job_id, entry_id, "image_expired", "the upload expired before a worker took it; send it again")
            return
        with self._beat_lock:
            self._current = entry_id
        try:
            if self.pipeline.reload():  # models that became ready since the last job
                self._publish_catalog()
            result = self.pipeline.estimate(data, msg.options, on_stage=lambda s: self.queue.set_stage(msg.job_id, s))
            self.queue.finish(msg.job_id, entry_id, result=result)
        except CadposeError as err:
            self._fail(msg.job_id, entry_id, err.code.value, err.message)
        except redis.RedisError:
            raise
        except Exception:
            log.exception("job %s failed on attempt %d; it will be retried", msg.job_id, attempts)
            if attempts >= self.config.max_attempts:
                self._fail(msg.job_id, entry_id, "internal", "the job failed on every attempt; the error is logged")
        finally:
            with self._beat_lock:
                self._current = None

    def _publish_catalog(self) -> None:
        cache = self.pipeline.cache
        self.queue.publish_catalog(len(cache.models), len(self.pipeline.catalog.list()), cache.categories())

    def draw_overlay(self, entry_id, fields) -> None:
        """GET /v1/jobs/{id}/overlay.png asked for it: draw the stored result over the kept photo."""
        self.queue.r.xack(OVERLAYS, GROUP, entry_id)
        job_id = _field(fields, "job_id") or ""
        png = None
        try:
            job = self.queue.get(job_id)
            data = self.queue.image(job_id)
            if job.result is not None and data is not None:
                png = self._overlay_png(data, job.result)
        except CadposeError:
            pass  # the job expired or was deleted
        except Exception:  # a picture must never take the worker down
            log.exception("overlay of %s failed", job_id)
        self.queue.store_overlay(job_id, png)

    def _overlay_png(self, data: bytes, result) -> bytes | None:
        import cv2

        from workers.overlay import overlay_image

        picture = overlay_image(self.pipeline, data, result, max_side=800)  # a preview, not a deliverable
        ok, buf = cv2.imencode(".png", cv2.cvtColor(picture, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_PNG_COMPRESSION, 1])
        return buf.tobytes() if ok else None

    def _fail(self, job_id: str, entry_id, code: str, message: str) -> None:
        try:
            self.queue.finish(job_id, entry_id, error=ErrorBody(code=code, message=message))
        except CadposeError:  # the record expired: nothing to report to
            self.queue.r.xack(STREAM, GROUP, entry_id)


def run_worker(settings, max_jobs: int | None = None, config: ConsumerConfig = ConsumerConfig()) -> int:
    """`cadpose worker`: load the pipeline once, then serve jobs from settings.redis_url."""
    from workers.pipeline import Pipeline

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    if settings.worker_threads > 0:  # several workers on one host: each gets its share of the cores
        import cv2
        import torch

        torch.set_num_threads(settings.worker_threads)
        cv2.setNumThreads(settings.worker_threads)
    client = redis.Redis.from_url(settings.redis_url)
    consumer = Consumer(JobQueue.from_settings(client, settings), Pipeline(settings=settings), config)
    consumer.install_signal_handlers()
    log.info("worker %s serving %s", consumer.name, settings.redis_url)
    while not consumer.stopping.is_set():
        try:
            return consumer.run(max_jobs)
        except redis.RedisError as exc:  # lost or restarted Redis: keep the worker alive and retry
            log.warning("Redis error (%s); retrying in 2 s", exc)
            consumer.stopping.wait(2)
    return 0


def _field(fields: dict, name: str) -> str | None:
    """A stream entry's field as text, whether the client decodes responses or not."""
    value = fields.get(name.encode(), fields.get(name))
    return value.decode() if isinstance(value, bytes) else value
