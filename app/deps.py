"""Dependencies shared by the routes: settings, the queue, auth and "job or 404"."""
from __future__ import annotations

from functools import lru_cache
from typing import Annotated

import redis
from fastapi import Depends, Request

from app.errors import CadposeError, ErrorCode
from app.queue import JobQueue
from app.settings import Settings, get_settings


@lru_cache(maxsize=4)
def _queue_for(url: str, job_ttl_s: int, image_ttl_s: int, max_depth: int) -> JobQueue:
    client = redis.Redis.from_url(url, socket_timeout=5, socket_connect_timeout=2, health_check_interval=10)
    return JobQueue(client, job_ttl_s, image_ttl_s, max_depth)


def get_queue(request: Request) -> JobQueue:
    settings: Settings = request.app.state.settings
    if not settings.redis_url:
        raise CadposeError(ErrorCode.queue_unavailable, "no Redis is configured (REDIS_URL)")
    return _queue_for(settings.redis_url, settings.job_ttl_s, settings.image_ttl_s, settings.max_queue_depth)


def require_api_key(request: Request) -> None:
    keys = {k.strip() for k in request.app.state.settings.api_keys.split(",") if k.strip()}
    if not keys:
        return
    auth = request.headers.get("authorization", "")
    if not auth.lower().startswith("bearer "):
        raise CadposeError(ErrorCode.unauthorized, "send 'Authorization: Bearer <API key>'")
    if auth[7:].strip() not in keys:
        raise CadposeError(ErrorCode.forbidden, "this API key is not allowed to use this service")


def app_settings(request: Request) -> Settings:
    return request.app.state.settings


QueueDep = Annotated[JobQueue, Depends(get_queue)]
SettingsDep = Annotated[Settings, Depends(app_settings)]
__all__ = ["QueueDep", "SettingsDep", "require_api_key", "get_settings"]
