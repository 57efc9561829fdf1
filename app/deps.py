"""Dependencies shared by the routes: settings, the queue, auth and "job or 404"."""
from __future__ import annotations

from typing import Annotated

import redis
from fastapi import Depends, Request

from app.errors import CadposeError, ErrorCode
from app.queue import JobQueue
from app.settings import Settings, get_settings

# The settings JobQueue.from_settings reads (plus the URL): one queue per distinct combination.
_QUEUE_FIELDS = ("redis_url", "job_ttl_s", "image_ttl_s", "max_queue_depth", "overlay_window_s")
_queues: dict[tuple, JobQueue] = {}


def queue_of(request: Request) -> JobQueue:
    settings: Settings = request.app.state.settings
    if not settings.redis_url:
        raise CadposeError(ErrorCode.queue_unavailable, "no Redis is configured (REDIS_URL)")
    key = tuple(getattr(settings, f) for f in _QUEUE_FIELDS)
    queue = _queues.get(key)
    if queue is None:  # one connection pool per process and settings, not per request
        client = redis.Redis.from_url(settings.redis_url, socket_timeout=5, socket_connect_timeout=2,
                                      health_check_interval=10)
        queue = _queues[key] = JobQueue.from_settings(client, settings)
    return queue


async def get_queue(request: Request) -> JobQueue:
    """The dependency form (async: a sync dependency costs a threadpool hop per request)."""
    return queue_of(request)


async def require_api_key(request: Request) -> None:
    keys = {k.strip() for k in request.app.state.settings.api_keys.split(",") if k.strip()}
    if not keys:
        return
    auth = request.headers.get("authorization", "")
    if not auth.lower().startswith("bearer "):
        raise CadposeError(ErrorCode.unauthorized, "send 'Authorization: Bearer <API key>'")
    if auth[7:].strip() not in keys:
        raise CadposeError(ErrorCode.forbidden, "this API key is not allowed to use this service")


async def app_settings(request: Request) -> Settings:
    return request.app.state.settings


QueueDep = Annotated[JobQueue, Depends(get_queue)]
SettingsDep = Annotated[Settings, Depends(app_settings)]
__all__ = ["QueueDep", "SettingsDep", "require_api_key", "get_settings"]
