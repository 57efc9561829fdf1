"""Photo uploads: multipart fields -> (image bytes, EstimateOptions), checked before enqueue."""
from __future__ import annotations

import json

from fastapi import UploadFile
from pydantic import ValidationError

from app.errors import CadposeError, ErrorCode
from app.image_probe import probe_image
from app.schemas import EstimateOptions, Intrinsics
from app.settings import Settings


async def read_limited(file: UploadFile, limit: int) -> bytes:
    data = await file.read(limit + 1)
    if len(data) > limit:
        raise CadposeError(ErrorCode.image_too_large, f"the upload exceeds {limit} bytes; send a smaller photo")
    return data


def parse_options(intrinsics: str | None, category: str | None, max_objects: int | None, bbox: str | None) -> EstimateOptions:
    k = None
    if intrinsics:
        try:
            k = Intrinsics.model_validate(json.loads(intrinsics))
        except (ValueError, ValidationError) as exc:
            raise CadposeError(ErrorCode.invalid_intrinsics,
                               f"intrinsics must be a JSON object {{fx, fy, cx, cy}} of positive pixels: {_short(exc)}") from None
    box = None
    if bbox:
        try:
            box = [float(x) for x in json.loads(bbox)]
        except (ValueError, TypeError):
            raise CadposeError(ErrorCode.invalid_request, "bbox must be a JSON list [x0, y0, x1, y1]") from None
    try:
        return EstimateOptions(intrinsics=k, category=category or None, max_objects=max_objects or 1, bbox=box)
    except ValidationError as exc:
        raise CadposeError(ErrorCode.invalid_request, _short(exc)) from None


async def read_photo(image: UploadFile, settings: Settings) -> bytes:
    data = await read_limited(image, settings.max_upload_bytes)
    probe_image(data, settings)  # type, header size, pixel limit: a bad photo gets its 4xx now
    return data


def _short(exc: Exception) -> str:
    if isinstance(exc, ValidationError):
        return "; ".join(f"{'.'.join(str(x) for x in e['loc'])}: {e['msg']}" for e in exc.errors())[:300]
    return str(exc)[:300]
