"""Builds the FastAPI app: settings, the SPEC error envelope, one router per resource.

Imports no torch, pyrender or cv2: the front end only validates, stores and enqueues.
"""
from __future__ import annotations

import logging

import redis
from fastapi import Depends, FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

from app.deps import require_api_key
from app.errors import CadposeError, ErrorCode
from app.routes import cad_models, estimate, health, jobs
from app.settings import Settings, get_settings

log = logging.getLogger("cadpose.api")


def _envelope(code: str, message: str, status: int, headers: dict | None = None) -> JSONResponse:
    return JSONResponse({"error": {"code": code, "message": message}}, status_code=status, headers=headers)


def create_app(settings: Settings | None = None) -> FastAPI:
    app = FastAPI(title="cadpose", version="1", description="Photo -> catalog CAD model + 6-DoF pose + intrinsics.",
                  generate_unique_id_function=lambda route: f"{route.tags[0]}-{route.name}" if route.tags else route.name)
    app.state.settings = settings or get_settings()

    @app.exception_handler(CadposeError)
    async def _cadpose_error(request: Request, err: CadposeError):
        headers = {"Retry-After": "5"} if err.code == ErrorCode.queue_unavailable else None
        return _envelope(err.code.value, err.message, err.http_status, headers)

    @app.exception_handler(redis.RedisError)
    async def _redis_error(request: Request, err: redis.RedisError):
        return _envelope("queue_unavailable", "the job queue is unreachable; retry shortly", 503, {"Retry-After": "5"})

    @app.exception_handler(RequestValidationError)
    async def _validation(request: Request, err: RequestValidationError):
        msg = "; ".join(f"{'.'.join(str(x) for x in e['loc'])}: {e['msg']}" for e in err.errors())[:500]
        return _envelope("invalid_request", msg, 422)

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, err: StarletteHTTPException):
        code = {404: "not_found", 405: "method_not_allowed", 401: "unauthorized"}.get(err.status_code, "http_error")
        return _envelope(code, str(err.detail), err.status_code)

    @app.exception_handler(Exception)
    async def _unexpected(request: Request, err: Exception):
        log.exception("unhandled error on %s", request.url.path)
        return _envelope("internal", "an internal error occurred; it has been logged", 500)

    auth = [Depends(require_api_key)]
    app.include_router(jobs.router, dependencies=auth)
    app.include_router(estimate.router, dependencies=auth)
    app.include_router(cad_models.router, dependencies=auth)
    app.include_router(health.router)
    return app
