"""Pipeline stage "decode": uploaded bytes -> upright 8-bit RGB working image + EXIF camera.

Input: the raw upload (``bytes``) and ``app.settings.Settings``.
Output: ``DecodedImage``:

* ``rgb``: ``np.ndarray`` of shape (H_work, W_work, 3), dtype ``uint8``, C-contiguous, channel order
  R, G, B (not OpenCV's BGR), upright (EXIF orientation applied), alpha composited over white.
  Long side <= ``settings.work_max_side`` (larger photos are resized with ``cv2.INTER_AREA``, never
  refused, SPEC "Errors").
* ``scale``: working px per original px (<= 1), long side over long side. Because the working size
  is rounded to integers, the per-axis ratios (``scale_x``/``scale_y``) can differ from ``scale`` by
  under half a working pixel over the image; use them for exact mapping.
* ``original_width``/``original_height``: the upright original, the frame every pixel quantity of
  the API refers to (SPEC "Conventions"). A working pixel centre (u, v) maps to original
  ((u + 0.5) / scale_x - 0.5, (v + 0.5) / scale_y - 0.5).
* ``exif_intrinsics``: pinhole K from EXIF in pixels of the upright ORIGINAL image, OpenCV camera
  frame, pixel (0, 0) = centre of the top-left pixel, or None.

Every failure is a ``CadposeError`` (``probe_image``'s codes, plus ``image_undecodable`` for
truncated/corrupt pixel data or any decoder exception); no raw exception escapes.
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from PIL import ExifTags, Image, ImageFile, ImageOps

from app.errors import CadposeError, ErrorCode
from app.image_probe import ImageFormat, open_header, probe_image
from app.schemas import Intrinsics

log = logging.getLogger(__name__)

# Never let PIL pad a truncated file with grey: a truncated upload must be image_undecodable.
ImageFile.LOAD_TRUNCATED_IMAGES = False

#: Diagonal of the 36 x 24 mm "35 mm film" frame: 43.27 mm. EXIF FocalLengthIn35mmFilm is treated
#: as diagonal-equivalent (the CIPA/camera-maker convention): f_px = f35 / 43.27 * hypot(W, H).
FILM_35MM_DIAGONAL_MM = math.hypot(36.0, 24.0)

# Plausibility bounds; outside them the EXIF data is treated as absent (None).
_F35_RANGE_MM = (4.0, 2000.0)  # 35 mm-equivalent focal length (fisheye .. super-tele)
_FOCAL_RANGE_MM = (0.5, 2000.0)  # physical focal length
_SENSOR_RANGE_MM = (1.0, 100.0)  # physical sensor width/height
_MAX_PIXEL_ASPECT_MISMATCH = 0.10  # |fx/fy - 1| above this: the focal-plane tags disagree

# EXIF FocalPlaneResolutionUnit -> millimetres per unit (2 = inch is the EXIF default).
_MM_PER_UNIT = {2: 25.4, 3: 10.0, 4: 1.0, 5: 0.001}

_TAG_FOCAL_LENGTH = 0x920A
_TAG_FOCAL_35MM = 0xA405
_TAG_FP_XRES = 0xA20E
_TAG_FP_YRES = 0xA20F
_TAG_FP_UNIT = 0xA210
_TAG_PIXEL_X_DIM = 0xA002
_TAG_PIXEL_Y_DIM = 0xA003
_SWAPPING_ORIENTATIONS = frozenset({5, 6, 7, 8})


@dataclass(frozen=True, eq=False)
class DecodedImage:
    """Result of the decode stage; see the module docstring for frames and units."""

    rgb: np.ndarray  # (H_work, W_work, 3) uint8 RGB, upright
    scale: float  # working px per original px, <= 1
    original_width: int  # upright original
    original_height: int
    format: ImageFormat
    exif_intrinsics: Intrinsics | None  # at upright original resolution
    orientation: int = 1  # the EXIF orientation that was applied (1 = none)

    @property
    def width(self) -> int:
        return int(self.rgb.shape[1])

    @property
    def height(self) -> int:
        return int(self.rgb.shape[0])

    @property
    def scale_x(self) -> float:
        return self.width / self.original_width

    @property
    def scale_y(self) -> float:
        return self.height / self.original_height

    def box_to_work(self, bbox) -> tuple[float, float, float, float]:
        """[x0, y0, x1, y1] in the upright original's pixels -> the working image's
        (x' = (x + 0.5) * scale_x - 0.5, likewise y)."""
        x0, y0, x1, y1 = bbox
        sx, sy = self.scale_x, self.scale_y
        return (x0 + 0.5) * sx - 0.5, (y0 + 0.5) * sy - 0.5, (x1 + 0.5) * sx - 0.5, (y1 + 0.5) * sy - 0.5


def decode_image(data: bytes, settings: Any) -> DecodedImage:
    """Decode an upload into the upright RGB working image. Raises CadposeError only."""
    probe = probe_image(data, settings)  # format, limits, size: before any pixel is decoded
    if ImageFile.LOAD_TRUNCATED_IMAGES:  # someone flipped PIL's global: undo it
        log.warning("PIL ImageFile.LOAD_TRUNCATED_IMAGES was True; resetting it to False")
        ImageFile.LOAD_TRUNCATED_IMAGES = False

    img = open_header(data, probe.format)
    try:
        try:
            stored_size = img.size
            if probe.format == "jpeg":
                _jpeg_draft(img, stored_size, probe.width, probe.height, settings.work_max_side)
            img.load()
            intrinsics = exif_intrinsics_from(img, stored_size=stored_size)
            orientation = _orientation(img)
            ImageOps.exif_transpose(img, in_place=True)  # upright; drops the orientation tag
            rgb = to_rgb8(img)
        except CadposeError:
            raise
        except Exception as exc:  # noqa: BLE001 - truncated data, corrupt stream, codec errors...
            raise CadposeError(
                ErrorCode.image_undecodable,
                f"the {probe.format.upper()} image data is truncated or corrupt "
                f"({type(exc).__name__}: {str(exc)[:120]}); re-export the photo and upload it again",
            ) from None
    finally:
        img.close()

    if orientation in _SWAPPING_ORIENTATIONS:
        orig_w, orig_h = stored_size[1], stored_size[0]
    else:
        orig_w, orig_h = stored_size
    rgb, scale = _resize_to_work(rgb, orig_w, orig_h, settings.work_max_side)
    return DecodedImage(
        rgb=rgb,
        scale=scale,
        original_width=orig_w,
        original_height=orig_h,
        format=probe.format,
        exif_intrinsics=intrinsics,
        orientation=orientation,
    )


def to_rgb8(img: Image.Image) -> np.ndarray:
    """Any PIL mode -> (H, W, 3) uint8 RGB; alpha/transparency composited over white.

    16-bit grey (``I;16*``) and 32-bit ``I`` (PNG 16-bit range 0..65535) are scaled by ``>> 8``
    (proportional, not clipped). CMYK (including Adobe-inverted JPEGs, un-inverted by PIL's JPEG
    plugin) uses PIL's CMYK->RGB conversion. Embedded ICC profiles are not applied.
    """
    mode = img.mode
    if mode.startswith("I;16") or mode == "I":
        arr = np.asarray(img)
        if mode == "I":
            arr = np.clip(arr, 0, 65535)
        gray = (arr.astype(np.uint32) >> 8).astype(np.uint8)
        trans = img.info.get("transparency")
        if isinstance(trans, int):  # PNG tRNS: one fully transparent grey value
            gray[arr == trans] = 255
        return np.ascontiguousarray(np.repeat(gray[:, :, None], 3, axis=2))

    has_alpha = mode in ("LA", "La", "PA", "RGBA", "RGBa") or (
        "transparency" in img.info and mode in ("1", "L", "P", "RGB")
    )
    if has_alpha:
        rgba = np.asarray(img.convert("RGBA"))
        return _composite_over_white(rgba)
    if mode != "RGB":
        img = img.convert("RGB")
    arr = np.asarray(img)
    if arr.ndim != 3 or arr.shape[2] != 3 or arr.dtype != np.uint8:
        raise ValueError(f"unexpected array {arr.shape} {arr.dtype} from mode {mode}")
    return np.ascontiguousarray(arr)


def exif_intrinsics_from(
    img: Image.Image, stored_size: tuple[int, int] | None = None
) -> Intrinsics | None:
    """Pinhole intrinsics from EXIF at the upright ORIGINAL resolution, or None.

    ``img`` is the image as opened (before ``exif_transpose``); ``stored_size`` is its stored
    (pre-orientation) pixel size when ``img.size`` no longer is (e.g. after a JPEG ``draft``).

    1. FocalLengthIn35mmFilm (diagonal equivalent): f_px = f35 / 43.27 mm * hypot(W, H).
    2. Else FocalLength (mm) * FocalPlaneX/YResolution (px per FocalPlaneResolutionUnit, default
       inch), rescaled by stored width / PixelXDimension when the file was resized after capture.
       X/Y refer to the stored sensor axes and are swapped for orientations 5..8.
    cx = (W - 1) / 2, cy = (H - 1) / 2 (pixel (0, 0) = centre of the top-left pixel).
    Implausible values (zero, NaN, fisheye-or-wider, sensor < 1 mm or > 100 mm, fx/fy off by
    > 10 %) give None. Never raises.
    """
    try:
        return _exif_intrinsics(img, stored_size or img.size)
    except Exception:  # noqa: BLE001 - broken EXIF must not break decoding
        log.debug("unreadable EXIF intrinsics", exc_info=True)
        return None


# ----------------------------------------------------------------------------- internals


def _exif_intrinsics(img: Image.Image, stored_size: tuple[int, int]) -> Intrinsics | None:
    sw, sh = int(stored_size[0]), int(stored_size[1])
    if sw <= 0 or sh <= 0:
        return None
    exif = img.getexif()
    sub = exif.get_ifd(ExifTags.IFD.Exif)

    def tag(key: int) -> float | None:
        value = sub.get(key, exif.get(key))  # some writers put Exif tags in IFD0
        if isinstance(value, tuple):
            value = value[0] if value else None
        if value is None:
            return None
        try:
            out = float(value)
        except (TypeError, ValueError, ZeroDivisionError):
            return None
        return out if math.isfinite(out) else None

    pending = _orientation(img)  # still to apply to the stored pixels
    applied = img.info.get("original_orientation")  # pillow-heif: already applied by libheif
    swap_axes = pending in _SWAPPING_ORIENTATIONS or applied in _SWAPPING_ORIENTATIONS
    # Upright size: a pending swap rotates stored -> upright; an applied one already did.
    width, height = (sh, sw) if pending in _SWAPPING_ORIENTATIONS else (sw, sh)
    diag_px = math.hypot(width, height)

    def plausible_f35(f_px: float) -> bool:
        f35 = f_px / diag_px * FILM_35MM_DIAGONAL_MM
        return _F35_RANGE_MM[0] <= f35 <= _F35_RANGE_MM[1]

    fx = fy = None
    f35 = tag(_TAG_FOCAL_35MM)
    if f35 is not None and _F35_RANGE_MM[0] <= f35 <= _F35_RANGE_MM[1]:
        fx = fy = f35 / FILM_35MM_DIAGONAL_MM * diag_px
    else:
        fmm = tag(_TAG_FOCAL_LENGTH)
        xres, yres = tag(_TAG_FP_XRES), tag(_TAG_FP_YRES)
        unit = tag(_TAG_FP_UNIT)
        mm_per_unit = _MM_PER_UNIT.get(int(unit) if unit is not None else 2)
        if yres is None:
            yres = xres
        if (
            fmm is not None
            and _FOCAL_RANGE_MM[0] <= fmm <= _FOCAL_RANGE_MM[1]
            and xres is not None
            and yres is not None
            and xres > 0
            and yres > 0
            and mm_per_unit is not None
        ):
            px_per_mm_x, px_per_mm_y = xres / mm_per_unit, yres / mm_per_unit
            # FocalPlane*Resolution were written for PixelX/YDimension; rescale if resized since.
            dim_x, dim_y = tag(_TAG_PIXEL_X_DIM), tag(_TAG_PIXEL_Y_DIM)
            if dim_x and dim_y and dim_x > 0 and dim_y > 0 and abs(dim_x / dim_y - sw / sh) < 0.01 * sw / sh:
                px_per_mm_x *= sw / dim_x
                px_per_mm_y *= sh / dim_y
            sensor_w, sensor_h = sw / px_per_mm_x, sh / px_per_mm_y
            if all(_SENSOR_RANGE_MM[0] <= s <= _SENSOR_RANGE_MM[1] for s in (sensor_w, sensor_h)):
                fx_s, fy_s = fmm * px_per_mm_x, fmm * px_per_mm_y  # stored sensor axes
                fx, fy = (fy_s, fx_s) if swap_axes else (fx_s, fy_s)
    if fx is None or fy is None:
        return None
    if not (math.isfinite(fx) and math.isfinite(fy) and fx > 0 and fy > 0):
        return None
    if abs(fx / fy - 1.0) > _MAX_PIXEL_ASPECT_MISMATCH:
        return None
    if not (plausible_f35(fx) and plausible_f35(fy)):
        return None
    return Intrinsics(
        fx=fx, fy=fy, cx=(width - 1) / 2.0, cy=(height - 1) / 2.0, width=width, height=height
    )


def _orientation(img: Image.Image) -> int:
    """Same source as ImageOps.exif_transpose (EXIF tag, else XMP); 1 when absent or invalid."""
    try:
        value = int(img.getexif().get(ExifTags.Base.Orientation, 1))
    except Exception:  # noqa: BLE001
        return 1
    return value if 1 <= value <= 8 else 1


def _jpeg_draft(
    img: Image.Image, stored: tuple[int, int], up_w: int, up_h: int, work_max_side: int
) -> None:
    """Let libjpeg decode at 1/2, 1/4 or 1/8 (DCT scaling) when the working copy is that small.

    Only factors that divide both stored sides exactly are used, so the pixel grid maps exactly
    (draft pixel i covers original pixels [k*i, k*i + k)); the result is still >= the working size.
    """
    long_side = max(up_w, up_h)
    if long_side <= work_max_side:
        return
    ratio = long_side / work_max_side  # original px per working px
    sw, sh = stored
    for k in (8, 4, 2):
        if k <= ratio and sw % k == 0 and sh % k == 0:
            img.draft(None, (sw // k, sh // k))
            return


def _composite_over_white(rgba: np.ndarray) -> np.ndarray:
    rgb = rgba[:, :, :3].astype(np.uint16)
    alpha = rgba[:, :, 3:4].astype(np.uint16)
    out = (rgb * alpha + 255 * (255 - alpha) + 127) // 255
    return np.ascontiguousarray(out.astype(np.uint8))


def _resize_to_work(
    rgb: np.ndarray, orig_w: int, orig_h: int, work_max_side: int
) -> tuple[np.ndarray, float]:
    long_side = max(orig_w, orig_h)
    if long_side <= work_max_side:
        target_w, target_h, scale = orig_w, orig_h, 1.0
    else:
        scale = work_max_side / long_side
        target_w = max(1, round(orig_w * scale))
        target_h = max(1, round(orig_h * scale))
    if (rgb.shape[1], rgb.shape[0]) != (target_w, target_h):
        rgb = cv2.resize(rgb, (target_w, target_h), interpolation=cv2.INTER_AREA)
    return np.ascontiguousarray(rgb), scale
