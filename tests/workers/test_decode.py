"""Decode stage and upload probe: every input is generated here, in memory."""
from __future__ import annotations

import io
import math
import struct
import time
import zlib

import numpy as np
import pytest
from PIL import Image, ImageFile, TiffImagePlugin

from app.errors import CadposeError, ErrorCode
from app.image_probe import ImageProbe, ensure_heif_opener, probe_image, sniff_format
from app.settings import Settings
from workers.stages.decode import DecodedImage, decode_image, exif_intrinsics_from

SETTINGS = Settings()
R = TiffImagePlugin.IFDRational
EXIF_IFD = 0x8769


# ----------------------------------------------------------------------------- builders


def encode(img: Image.Image, fmt: str, **kw) -> bytes:
    buf = io.BytesIO()
    img.save(buf, fmt, **kw)
    return buf.getvalue()


def quadrant_image(w: int, h: int) -> Image.Image:
    """Grey image whose top-left quadrant is red: asymmetric under every orientation."""
    arr = np.full((h, w, 3), 128, np.uint8)
    arr[: h // 2, : w // 2] = (255, 0, 0)
    return Image.fromarray(arr, "RGB")


def exif_with(orientation: int | None = None, **sub: object) -> Image.Exif:
    exif = Image.Exif()
    if orientation is not None:
        exif[0x0112] = orientation
    ifd = exif.get_ifd(EXIF_IFD)
    tags = {"f35": 0xA405, "f": 0x920A, "xres": 0xA20E, "yres": 0xA20F, "unit": 0xA210,
            "dimx": 0xA002, "dimy": 0xA003}
    for key, value in sub.items():
        ifd[tags[key]] = value
    return exif


def png_chunk(kind: bytes, payload: bytes) -> bytes:
    return (struct.pack(">I", len(payload)) + kind + payload
            + struct.pack(">I", zlib.crc32(kind + payload) & 0xFFFFFFFF))


def png_header_only(width: int, height: int) -> bytes:
    """PNG signature + IHDR (8-bit RGB) with a correct CRC, no pixel data."""
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + png_chunk(b"IHDR", ihdr)


def code_of(data: bytes, settings: Settings = SETTINGS) -> ErrorCode:
    with pytest.raises(CadposeError) as info:
        decode_image(data, settings)
    return info.value.code


def red_fraction(rgb: np.ndarray) -> np.ndarray:
    """Boolean mask of clearly red pixels."""
    r, g, b = (rgb[..., i].astype(int) for i in range(3))
    return (r > 200) & (g < 60) & (b < 60)


# ----------------------------------------------------------------------------- refusals


@pytest.mark.parametrize("data", [b"", b"hello", b"hello world, not a photo\n" * 20,
                                  b"<svg xmlns='http://www.w3.org/2000/svg'/>"])
def test_non_image_is_unsupported(data: bytes) -> None:
    assert code_of(data) is ErrorCode.unsupported_media_type


@pytest.mark.parametrize("fmt", ["GIF", "BMP", "TIFF"])
def test_other_image_formats_are_unsupported(fmt: str) -> None:
    data = encode(quadrant_image(300, 300), fmt)
    assert code_of(data) is ErrorCode.unsupported_media_type
    with pytest.raises(CadposeError) as info:
        sniff_format(data)
    assert info.value.code is ErrorCode.unsupported_media_type


def test_truncated_jpeg_is_undecodable() -> None:
    rng = np.random.default_rng(0)
    data = encode(Image.fromarray(rng.integers(0, 255, (400, 400, 3), np.uint8)), "JPEG")
    assert ImageFile.LOAD_TRUNCATED_IMAGES is False
    assert code_of(data[: len(data) // 2]) is ErrorCode.image_undecodable


def test_truncated_png_is_undecodable() -> None:
    rng = np.random.default_rng(1)
    data = encode(Image.fromarray(rng.integers(0, 255, (300, 300, 3), np.uint8)), "PNG")
    assert code_of(data[: len(data) // 2]) is ErrorCode.image_undecodable


def test_png_with_broken_header_is_undecodable() -> None:
    data = b"\x89PNG\r\n\x1a\n" + b"\x00" * 40
    assert code_of(data) is ErrorCode.image_undecodable


def test_loading_truncated_is_forced_off() -> None:
    data = encode(quadrant_image(300, 300), "JPEG")
    ImageFile.LOAD_TRUNCATED_IMAGES = True
    try:
        assert code_of(data[: len(data) // 2]) is ErrorCode.image_undecodable
    finally:
        ImageFile.LOAD_TRUNCATED_IMAGES = False


def test_tiny_png_is_too_small() -> None:
    data = encode(Image.new("RGB", (1, 1)), "PNG")
    assert code_of(data) is ErrorCode.image_too_small
    # 300x100: the short side decides
    assert code_of(encode(Image.new("RGB", (300, 100)), "PNG")) is ErrorCode.image_too_small


def test_huge_png_header_is_refused_quickly() -> None:
    data = png_header_only(30000, 30000)
    t0 = time.perf_counter()
    with pytest.raises(CadposeError) as info:
        probe_image(data, SETTINGS)
    assert info.value.code is ErrorCode.image_too_large
    assert code_of(data) is ErrorCode.image_too_large
    assert time.perf_counter() - t0 < 1.0


def test_huge_png_with_iend_is_refused() -> None:
    data = png_header_only(30000, 30000) + png_chunk(b"IEND", b"")
    assert code_of(data) is ErrorCode.image_too_large


def test_pixel_limit_from_settings() -> None:
    data = encode(Image.new("RGB", (600, 500)), "JPEG")
    assert code_of(data, Settings(max_image_pixels=250_000)) is ErrorCode.image_too_large
    decode_image(data, Settings(max_image_pixels=300_000))


def test_over_byte_limit_upload() -> None:
    data = encode(quadrant_image(300, 300), "PNG")
    assert code_of(data, Settings(max_upload_bytes=len(data) - 1)) is ErrorCode.image_too_large
    assert decode_image(data, Settings(max_upload_bytes=len(data))).original_width == 300


def test_pil_decompression_bomb_is_too_large(monkeypatch: pytest.MonkeyPatch) -> None:
    # PIL's own guard (error above 2 * MAX_IMAGE_PIXELS) must map to image_too_large, not a 500.
    monkeypatch.setattr(Image, "MAX_IMAGE_PIXELS", 10_000)
    data = encode(quadrant_image(300, 300), "JPEG")
    assert code_of(data) is ErrorCode.image_too_large


def test_pil_decompression_warning_as_error_is_too_large(monkeypatch: pytest.MonkeyPatch) -> None:
    import warnings

    monkeypatch.setattr(Image, "MAX_IMAGE_PIXELS", 60_000)  # 90_000 px: warning, not error
    data = encode(quadrant_image(300, 300), "JPEG")
    with warnings.catch_warnings():
        warnings.simplefilter("error", Image.DecompressionBombWarning)
        assert code_of(data) is ErrorCode.image_too_large


def test_probe_reports_upright_size() -> None:
    data = encode(quadrant_image(400, 300), "JPEG", exif=exif_with(6))
    assert probe_image(data, SETTINGS) == ImageProbe(format="jpeg", width=300, height=400,
                                                     orientation=6)


# ----------------------------------------------------------------------------- colour modes


def test_cmyk_jpeg_to_rgb() -> None:
    # CMYK (0, 255, 255, 0) = pure red; (255, 0, 255, 0) = green; K=255 = black.
    arr = np.zeros((300, 300, 4), np.uint8)
    arr[:100] = (0, 255, 255, 0)
    arr[100:200] = (255, 0, 255, 0)
    arr[200:] = (0, 0, 0, 255)
    data = encode(Image.fromarray(arr, "CMYK"), "JPEG", quality=95)
    out = decode_image(data, SETTINGS)
    assert out.rgb.shape == (300, 300, 3) and out.rgb.dtype == np.uint8
    for row, expected in ((50, (255, 0, 0)), (150, (0, 255, 0)), (250, (0, 0, 0))):
        assert np.abs(out.rgb[row, 150].astype(int) - expected).max() < 20, (row, out.rgb[row, 150])


def test_adobe_inverted_cmyk_jpeg_to_rgb() -> None:
    # Photoshop writes inverted CMYK with an Adobe APP14 marker; PIL un-inverts it on decode.
    from PIL import JpegImagePlugin

    arr = np.zeros((300, 300, 4), np.uint8)
    arr[:] = (0, 255, 255, 0)  # red
    data = encode(Image.fromarray(arr, "CMYK"), "JPEG", quality=95)
    img = Image.open(io.BytesIO(data))
    assert isinstance(img, JpegImagePlugin.JpegImageFile) and "adobe" in img.info
    out = decode_image(data, SETTINGS)
    assert np.abs(out.rgb[150, 150].astype(int) - (255, 0, 0)).max() < 20


def test_16bit_png_is_scaled_not_clipped() -> None:
    ramp = np.linspace(0, 65535, 256).round().astype(np.uint16)
    arr = np.tile(ramp, (240, 1))
    img = Image.fromarray(arr)
    assert img.mode == "I;16"
    out = decode_image(encode(img, "PNG"), SETTINGS)
    assert out.rgb.shape == (240, 256, 3)
    expected = (ramp >> 8).astype(np.uint8)
    np.testing.assert_array_equal(out.rgb[120, :, 0], expected)
    assert out.rgb[0, 0, 0] == 0 and out.rgb[0, -1, 0] == 255 and out.rgb[0, 128, 0] in (127, 128)
    assert (out.rgb[..., 0] == out.rgb[..., 2]).all()


def test_16bit_rgb_png() -> None:
    arr = np.zeros((240, 240, 3), np.uint16)
    arr[..., 0] = 65535
    arr[..., 1] = 32768
    # PIL cannot write 16-bit RGB; use OpenCV's encoder (BGR order).
    import cv2

    ok, enc = cv2.imencode(".png", np.ascontiguousarray(arr[..., ::-1]))
    assert ok
    out = decode_image(enc.tobytes(), SETTINGS)
    assert tuple(out.rgb[10, 10]) == (255, 128, 0)


def test_grayscale_png() -> None:
    arr = np.full((240, 300), 77, np.uint8)
    out = decode_image(encode(Image.fromarray(arr, "L"), "PNG"), SETTINGS)
    assert out.rgb.shape == (240, 300, 3) and (out.rgb == 77).all()


def test_rgba_png_composited_over_white() -> None:
    arr = np.zeros((240, 240, 4), np.uint8)
    arr[..., 0] = 255  # red ...
    arr[:120, :, 3] = 255  # ... opaque on top
    arr[120:, :, 3] = 0  # ... fully transparent below
    arr[200:, :, 3] = 128  # ... half transparent at the very bottom
    out = decode_image(encode(Image.fromarray(arr, "RGBA"), "PNG"), SETTINGS)
    assert tuple(out.rgb[10, 10]) == (255, 0, 0)
    assert tuple(out.rgb[150, 10]) == (255, 255, 255)
    assert tuple(out.rgb[220, 10]) == (255, 127, 127)


def test_la_png_composited_over_white() -> None:
    arr = np.zeros((240, 240, 2), np.uint8)
    arr[:120, :, 1] = 255
    out = decode_image(encode(Image.fromarray(arr, "LA"), "PNG"), SETTINGS)
    assert tuple(out.rgb[10, 10]) == (0, 0, 0)
    assert tuple(out.rgb[200, 10]) == (255, 255, 255)


def test_palette_png() -> None:
    img = quadrant_image(300, 240).convert("P", palette=Image.Palette.ADAPTIVE, colors=4)
    assert img.mode == "P"
    out = decode_image(encode(img, "PNG"), SETTINGS)
    assert out.rgb.shape == (240, 300, 3)
    assert red_fraction(out.rgb[:120, :150]).all()
    assert np.abs(out.rgb[200, 250].astype(int) - 128).max() <= 2


def test_palette_png_with_transparency() -> None:
    img = quadrant_image(300, 240).convert("P", palette=Image.Palette.ADAPTIVE, colors=4)
    red_index = img.getpixel((0, 0))
    out = decode_image(encode(img, "PNG", transparency=red_index), SETTINGS)
    assert tuple(out.rgb[10, 10]) == (255, 255, 255)  # the red (transparent) index -> white


def test_webp() -> None:
    out = decode_image(encode(quadrant_image(400, 300), "WEBP", quality=95), SETTINGS)
    assert out.format == "webp" and out.rgb.shape == (300, 400, 3)
    assert red_fraction(out.rgb[:140, :190]).mean() > 0.98
    assert not red_fraction(out.rgb[160:, 210:]).any()


def test_heic() -> None:
    if not ensure_heif_opener():
        pytest.skip("pillow-heif is not installed")
    try:
        data = encode(quadrant_image(400, 300), "HEIF", quality=90)
    except Exception as exc:  # noqa: BLE001
        pytest.skip(f"pillow-heif cannot encode HEIC here: {exc}")
    assert probe_image(data, SETTINGS).format == "heic"
    out = decode_image(data, SETTINGS)
    assert out.format == "heic" and out.rgb.shape == (300, 400, 3)
    assert red_fraction(out.rgb[:140, :190]).mean() > 0.95
    assert not red_fraction(out.rgb[160:, 210:]).any()


# ----------------------------------------------------------------------------- orientation, size


def test_exif_orientation_6_is_rotated_upright() -> None:
    # Orientation 6: stored pixels must be rotated 90 deg clockwise to be upright, so the stored
    # top-left quadrant ends up top-right, and 400x300 stored -> 300x400 upright.
    data = encode(quadrant_image(400, 300), "JPEG", quality=95, exif=exif_with(6))
    out = decode_image(data, SETTINGS)
    assert (out.original_width, out.original_height) == (300, 400)
    assert out.rgb.shape == (400, 300, 3) and out.orientation == 6
    assert red_fraction(out.rgb[:190, 160:]).mean() > 0.98  # top-right
    assert not red_fraction(out.rgb[:, :140]).any()  # left half
    assert not red_fraction(out.rgb[210:, :]).any()  # bottom half


def test_exif_orientation_3_is_rotated_upright() -> None:
    # Orientation 3: rotate 180 deg; stored top-left -> upright bottom-right; size unchanged.
    data = encode(quadrant_image(400, 300), "JPEG", quality=95, exif=exif_with(3))
    out = decode_image(data, SETTINGS)
    assert (out.original_width, out.original_height) == (400, 300)
    assert red_fraction(out.rgb[160:, 210:]).mean() > 0.98
    assert not red_fraction(out.rgb[:140, :]).any()


def test_large_image_is_resized_not_refused() -> None:
    data = encode(quadrant_image(3000, 2000), "PNG", compress_level=1)
    out = decode_image(data, SETTINGS)
    assert (out.original_width, out.original_height) == (3000, 2000)
    assert out.rgb.shape == (1067, 1600, 3)  # 2000 * 1600 / 3000 = 1066.67 -> 1067
    assert out.scale == pytest.approx(1600 / 3000) and round(out.scale, 4) == 0.5333
    assert red_fraction(out.rgb[:530, :798]).all()
    assert not red_fraction(out.rgb[536:, :]).any()


def test_large_jpeg_uses_draft_and_keeps_original_frame() -> None:
    # 3200x2400 JPEG with orientation 6: decoded at 1/2 by libjpeg, upright 2400x3200 -> 1200x1600.
    data = encode(quadrant_image(3200, 2400), "JPEG", quality=90, exif=exif_with(6, f35=R(26, 1)))
    out = decode_image(data, SETTINGS)
    assert (out.original_width, out.original_height) == (2400, 3200)
    assert out.rgb.shape == (1600, 1200, 3) and out.scale == pytest.approx(0.5)
    assert red_fraction(out.rgb[:790, 610:]).mean() > 0.98
    k = out.exif_intrinsics
    assert k is not None and (k.width, k.height) == (2400, 3200)
    assert k.fx == pytest.approx(26 / math.hypot(36, 24) * 4000)


def test_small_image_not_upscaled() -> None:
    out = decode_image(encode(quadrant_image(640, 480), "JPEG"), SETTINGS)
    assert out.rgb.shape == (480, 640, 3) and out.scale == 1.0
    assert isinstance(out, DecodedImage) and out.rgb.flags["C_CONTIGUOUS"]


# ----------------------------------------------------------------------------- EXIF intrinsics


def test_exif_f35_intrinsics() -> None:
    data = encode(Image.new("RGB", (4000, 3000)), "JPEG", exif=exif_with(f35=26))
    out = decode_image(data, SETTINGS)
    k = out.exif_intrinsics
    assert k is not None
    # Hand check: diagonal = hypot(4000, 3000) = 5000 px; 35 mm diagonal = hypot(36, 24) = 43.27 mm;
    # f = 26 / 43.27 * 5000 = 130000 / 43.27 = 3004.4 px (3004.6 with the exact 43.2666 mm).
    assert k.fx == pytest.approx(26 / 43.27 * 5000, rel=1e-3)
    assert k.fx == pytest.approx(3004.6, abs=0.1) and k.fy == k.fx
    assert (k.cx, k.cy) == (1999.5, 1499.5)
    assert (k.width, k.height) == (4000, 3000)
    # The working image is resized, the intrinsics are not (original upright frame).
    assert out.rgb.shape == (1200, 1600, 3)


def test_exif_focal_plane_intrinsics_and_rotation() -> None:
    # 4000x3000 stored, f = 4.0 mm, sensor 6.4 x 4.8 mm -> 625 px/mm -> f = 2500 px.
    # Expressed per cm (unit 3): 6250 px/cm. Y resolution 2 % lower (612.5 px/mm, still
    # plausible) so fx != fy and the X/Y swap under orientation 6 is visible.
    exif = exif_with(6, f=R(4, 1), xres=R(6250, 1), yres=R(6125, 1), unit=3)
    img = Image.open(io.BytesIO(encode(Image.new("RGB", (4000, 3000)), "JPEG", exif=exif)))
    k = exif_intrinsics_from(img)
    assert k is not None
    # Orientation 6: upright is 3000x4000 and the sensor's X axis is the upright Y axis.
    assert (k.width, k.height) == (3000, 4000)
    assert k.fy == pytest.approx(4 * 625.0)  # stored X
    assert k.fx == pytest.approx(4 * 612.5)  # stored Y
    assert (k.cx, k.cy) == (1499.5, 1999.5)


def test_exif_focal_plane_default_inch_unit_and_resized_file() -> None:
    # Unit absent -> inch. 625 px/mm = 15875 px/inch at PixelXDimension 4000; the file was
    # downscaled to 2000x1500 afterwards, so f = 4 mm * 625 px/mm * (2000 / 4000) = 1250 px.
    exif = exif_with(f=R(4, 1), xres=R(15875, 1), yres=R(15875, 1), dimx=4000, dimy=3000)
    img = Image.open(io.BytesIO(encode(Image.new("RGB", (2000, 1500)), "JPEG", exif=exif)))
    k = exif_intrinsics_from(img)
    assert k is not None and k.fx == pytest.approx(1250.0) and k.fy == pytest.approx(1250.0)


def test_f35_preferred_over_focal_plane() -> None:
    exif = exif_with(f35=R(26, 1), f=R(4, 1), xres=R(625, 1), yres=R(625, 1), unit=4)
    img = Image.open(io.BytesIO(encode(Image.new("RGB", (4000, 3000)), "JPEG", exif=exif)))
    k = exif_intrinsics_from(img)
    assert k is not None and k.fx == pytest.approx(26 / math.hypot(36, 24) * 5000)


@pytest.mark.parametrize("sub", [
    {},  # no EXIF focal data at all
    {"f35": 0},  # "unknown"
    {"f35": R(26, 0)},  # NaN rational
    {"f": R(4, 1)},  # focal length but no sensor size
    {"f": R(4, 1), "xres": R(625, 1), "unit": 1},  # unit "no absolute unit"
    {"f": R(4, 1), "xres": R(1, 1000), "unit": 4},  # absurd 4-metre sensor
    {"f": R(4, 1), "xres": R(625, 1), "yres": R(300, 1), "unit": 4},  # fx/fy disagree 2x
])
def test_exif_intrinsics_absent_or_nonsensical(sub: dict) -> None:
    img = Image.open(io.BytesIO(encode(Image.new("RGB", (400, 300)), "JPEG",
                                       exif=exif_with(**sub))))
    assert exif_intrinsics_from(img) is None


def test_no_exif_png_has_no_intrinsics() -> None:
    out = decode_image(encode(quadrant_image(300, 240), "PNG"), SETTINGS)
    assert out.exif_intrinsics is None and out.format == "png"
