"""SPEC error codes. Stages raise CadposeError; one handler (API) or the CLI renders it.

Every error becomes {"error": {"code": ..., "message": ...}} with the status below.
"""
from __future__ import annotations

from enum import Enum


class ErrorCode(str, Enum):
    unsupported_media_type = "unsupported_media_type"
    image_undecodable = "image_undecodable"
    image_too_small = "image_too_small"
    image_too_large = "image_too_large"
    invalid_intrinsics = "invalid_intrinsics"
    invalid_request = "invalid_request"
    unknown_category = "unknown_category"
    mesh_invalid = "mesh_invalid"
    catalog_empty = "catalog_empty"
    cache_missing = "cache_missing"
    not_found = "not_found"
    unauthorized = "unauthorized"
    forbidden = "forbidden"
    rate_limited = "rate_limited"
    queue_unavailable = "queue_unavailable"
    internal = "internal"


HTTP_STATUS: dict[ErrorCode, int] = {
    ErrorCode.unsupported_media_type: 415,
    ErrorCode.image_undecodable: 422,
    ErrorCode.image_too_small: 422,
    ErrorCode.image_too_large: 413,
    ErrorCode.invalid_intrinsics: 422,
    ErrorCode.invalid_request: 422,
    ErrorCode.unknown_category: 422,
    ErrorCode.mesh_invalid: 422,
    ErrorCode.catalog_empty: 503,
    ErrorCode.cache_missing: 503,
    ErrorCode.not_found: 404,
    ErrorCode.unauthorized: 401,
    ErrorCode.forbidden: 403,
    ErrorCode.rate_limited: 429,
    ErrorCode.queue_unavailable: 503,
    ErrorCode.internal: 500,
}


class CadposeError(Exception):
    """An error a client can act on; `message` says what to change."""

    def __init__(self, code: ErrorCode, message: str) -> None:
        super().__init__(f"{code.value}: {message}")
        self.code = code
        self.message = message

    @property
    def http_status(self) -> int:
        return HTTP_STATUS[self.code]

    def to_body(self) -> dict:
        return {"error": {"code": self.code.value, "message": self.message}}
