"""Cheap upload checks for the web front end: format, upright size, EXIF orientation.

Imports only PIL and the standard library (no cv2/torch/numpy work) so the API process can refuse
bad uploads before queueing them. Nothing here decodes pixels:

* the format is sniffed from magic bytes (file names and Content-Type are never trusted);
* sizes come from the header (PNG: our own IHDR parse; others: PIL's lazy ``Image.open``);
* the byte and pixel limits are decided before any pixel is decoded, so a PNG whose IHDR
  claims 30000x30000 is refused in microseconds without allocating.

Errors (SPEC "Errors"), all ``CadposeError``:
``unsupported_media_type`` (not JPEG/PNG/WebP/HEIC, or HEIC support missing),
``image_too_large`` (over ``settings.max_upload_bytes`` or ``settings.max_image_pixels``, including
PIL's own DecompressionBombError/Warning), ``image_undecodable`` (header unreadable),
``image_too_small`` (upright short side < ``settings.min_image_side``).

Width/height in ``ImageProbe`` are of the *upright* image (after EXIF orientation; SPEC
"Conventions"), at original resolution.
"""
from __future__ import annotations

import io
import struct
import threading
from dataclasses import dataclass
from typing import Any, Literal

from PIL import ExifTags, Image

from app.errors import CadposeError, ErrorCode

ImageFormat = Literal["jpeg", "png", "webp", "heic"]

#: our format name -> PIL plugin name (``Image.open(..., formats=[...])``)
PIL_FORMATS: dict[str, str] = {"jpeg": "JPEG", "png": "PNG", "webp": "WEBP", "heic": "HEIF"}

_ACCEPTED = "JPEG, PNG, WebP or HEIC"
_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
# ISO-BMFF ftyp brands of HEVC-coded HEIF ("HEIC"); mif1/msf1 are generic HEIF (could be AVIF).
_HEVC_BRANDS = {b"heic", b"heix", b"heim", b"heis", b"hevc", b"hevx", b"hevm", b"hevs"}
_GENERIC_HEIF_BRANDS = {b"mif1", b"msf1", b"mif2"}
_AVIF_BRANDS = {b"avif", b"avis"}
# Orientations 5..8 swap width and height (EXIF 2.3, tag 0x0112).
_SWAPPING_ORIENTATIONS = frozenset({5, 6, 7, 8})


@dataclass(frozen=True)
class ImageProbe:
    """What the header says. ``width``/``height``: upright (EXIF orientation applied) pixels."""

    format: ImageFormat
    width: int
    height: int
    orientation: int  # EXIF Orientation 1..8 still to be applied to the stored pixels; 1 if none


def sniff_format(data: bytes) -> ImageFormat:
    """Format from magic bytes only; raises ``unsupported_media_type`` for anything else."""
    if data[:3] == b"\xff\xd8\xff":
        return "jpeg"
    if data[:8] == _PNG_SIGNATURE:
        return "png"
    if len(data) >= 12 and data[:4] == b"RIFF" and data[8:12] == b"WEBP":
        return "webp"
    if len(data) >= 12 and data[4:8] == b"ftyp":
        brands = _ftyp_brands(data)
        if brands & _HEVC_BRANDS:
            return "heic"
        if brands & _AVIF_BRANDS:
            raise CadposeError(
                ErrorCode.unsupported_media_type,
                f"AVIF images are not supported; upload {_ACCEPTED} instead",
            )
        if brands & _GENERIC_HEIF_BRANDS:
            return "heic"  # generic HEIF container; the HEIF decoder decides
    raise CadposeError(
        ErrorCode.unsupported_media_type,
        f"upload is not a supported image ({_describe(data)}); upload {_ACCEPTED}",
    )


def probe_image(data: bytes, settings: Any) -> ImageProbe:
    """Check an upload from its header alone. See the module docstring for the errors raised.

    ``settings`` needs ``max_upload_bytes``, ``max_image_pixels`` and ``min_image_side``
    (``app.settings.Settings``).
    """
    n_bytes = len(data)
    if n_bytes > settings.max_upload_bytes:
        raise CadposeError(
            ErrorCode.image_too_large,
            f"upload is {n_bytes} bytes; the limit is {settings.max_upload_bytes} bytes "
            "- upload a smaller or more compressed image",
        )
    fmt = sniff_format(data)

    if fmt == "png":  # exact size from IHDR before PIL touches the file
        w, h = _png_ihdr_size(data)
        _check_pixels(w, h, settings)

    with open_header(data, fmt) as img:
        stored_w, stored_h = img.size
        _check_pixels(stored_w, stored_h, settings)
        orientation = read_orientation(img, fmt)

    if orientation in _SWAPPING_ORIENTATIONS:
        width, height = stored_h, stored_w
    else:
        width, height = stored_w, stored_h
    if min(width, height) < settings.min_image_side:
        raise CadposeError(
            ErrorCode.image_too_small,
            f"image is {width}x{height} px; the short side must be at least "
            f"{settings.min_image_side} px - upload a larger photo",
        )
    return ImageProbe(format=fmt, width=width, height=height, orientation=orientation)


def open_header(data: bytes, fmt: ImageFormat) -> Image.Image:
    """PIL's lazy open (header only, no pixels) restricted to the sniffed format's plugin.

    Maps every failure to a CadposeError: PIL's decompression-bomb guard -> ``image_too_large``,
    missing HEIC support -> ``unsupported_media_type``, anything else -> ``image_undecodable``.
    """
    if fmt == "heic" and not ensure_heif_opener():
        raise CadposeError(
            ErrorCode.unsupported_media_type,
            "HEIC images are not supported by this server (pillow-heif is not installed); "
            "upload JPEG or PNG instead",
        )
    try:
        return Image.open(io.BytesIO(data), formats=[PIL_FORMATS[fmt]])
    except (Image.DecompressionBombError, Image.DecompressionBombWarning) as exc:
        # The Warning only arrives here as an exception when warnings are configured as errors.
        raise CadposeError(
            ErrorCode.image_too_large,
            f"image has too many pixels to decode safely ({exc}); downscale it before uploading",
        ) from None
    except Exception as exc:  # noqa: BLE001 - UnidentifiedImageError, SyntaxError, struct.error, ...
        raise CadposeError(
            ErrorCode.image_undecodable,
            f"the file looks like {fmt.upper()} but its header could not be read "
            f"({type(exc).__name__}); re-export the photo and upload it again",
        ) from None


def read_orientation(img: Image.Image, fmt: ImageFormat) -> int:
    """EXIF Orientation (1..8) still to be applied to ``img``'s stored pixels, 1 if none/invalid.

    Never decodes pixels: for PNG, PIL's ``getexif`` would ``load()`` when the eXIf chunk comes
    after IDAT, so we read only what the header part put in ``img.info`` (base-class getexif).
    Same source as ``ImageOps.exif_transpose`` (EXIF tag, else XMP tiff:Orientation). For HEIC,
    pillow-heif already applies the container's rotation and resets the tag to 1.
    """
    try:
        exif = Image.Image.getexif(img) if fmt == "png" else img.getexif()
        value = int(exif.get(ExifTags.Base.Orientation, 1))
    except Exception:  # noqa: BLE001 - a broken EXIF block is not a broken image
        return 1
    return value if 1 <= value <= 8 else 1


_heif_lock = threading.Lock()
_heif_state: bool | None = None  # None: not tried yet


def ensure_heif_opener() -> bool:
    """Register pillow-heif's PIL opener on first use; False when HEIC support is unavailable."""
    global _heif_state
    if _heif_state is not None:
        return _heif_state
    with _heif_lock:
        if _heif_state is None:
            try:
                import pillow_heif  # noqa: PLC0415 - lazy on purpose (heavy native library)

                pillow_heif.register_heif_opener()
                _heif_state = True
            except Exception:  # noqa: BLE001 - ImportError or a broken native build
                _heif_state = False
    return _heif_state


# ----------------------------------------------------------------------------- helpers


def _check_pixels(width: int, height: int, settings: Any) -> None:
    if width <= 0 or height <= 0:
        raise CadposeError(
            ErrorCode.image_undecodable,
            f"image header claims {width}x{height} px; re-export the photo and upload it again",
        )
    if width * height > settings.max_image_pixels:
        raise CadposeError(
            ErrorCode.image_too_large,
            f"image is {width}x{height} px ({width * height} pixels); the limit is "
            f"{settings.max_image_pixels} pixels - downscale it before uploading",
        )


def _png_ihdr_size(data: bytes) -> tuple[int, int]:
    # signature (8) | length (4) | b"IHDR" | width (4, BE) | height (4, BE) | ...
    if len(data) < 24 or data[12:16] != b"IHDR":
        raise CadposeError(
            ErrorCode.image_undecodable,
            "the PNG header (IHDR) is missing or truncated; re-export the image and upload it again",
        )
    width, height = struct.unpack(">II", data[16:24])
    return width, height


def _ftyp_brands(data: bytes) -> set[bytes]:
    (box_size,) = struct.unpack(">I", data[:4])
    end = min(len(data), box_size if 16 <= box_size <= 4096 else 16)
    brands = {data[8:12]}
    brands.update(data[i : i + 4] for i in range(16, end - 3, 4))
    return brands


_KNOWN_UNSUPPORTED: tuple[tuple[bytes, str], ...] = (
    (b"GIF87a", "GIF"),
    (b"GIF89a", "GIF"),
    (b"BM", "BMP"),
    (b"II*\x00", "TIFF"),
    (b"MM\x00*", "TIFF"),
    (b"\x00\x00\x01\x00", "ICO"),
    (b"8BPS", "PSD"),
    (b"%PDF", "PDF"),
    (b"\xff\x0a", "JPEG XL"),
    (b"\x00\x00\x00\x0cJXL ", "JPEG XL"),
    (b"<svg", "SVG"),
    (b"<?xml", "XML/SVG"),
)


def _describe(data: bytes) -> str:
    if not data:
        return "the upload is empty"
    for magic, name in _KNOWN_UNSUPPORTED:
        if data.startswith(magic):
            return f"it is {name}"
    return "unrecognised content"
