"""Crop normalisation shared by templates (cache build) and photo crops (pose, retrieve stages).

Two normalisations, both 2x3 affine maps from source pixels to a size x size crop:
- bbox crop (features): square around the mask's bbox centre, side = longest side * (1 + 2 margin).
- silhouette crop (rotation search): centred on the mask centroid, scaled by the enclosing radius
  about it, so rotating the object about the crop centre commutes with the normalisation.
Pixel convention: OpenCV (pixel (0, 0) = centre of the top-left pixel).
"""
from __future__ import annotations

import math

import cv2
import numpy as np

BBOX_MARGIN = 0.05
SIL_FILL = 0.47  # enclosing radius -> this fraction of the crop side


def mask_bbox(mask: np.ndarray) -> tuple[float, float, float, float] | None:
    """(H, W) bool -> [x0, y0, x1, y1] in continuous pixel-edge coordinates, or None if empty."""
    # rows and columns that hold the mask, not every pixel's index: ~10x cheaper on a photo-sized mask
    cols, rows = np.flatnonzero(mask.any(0)), np.flatnonzero(mask.any(1))
    if len(cols) == 0:
        return None
    return float(cols[0]) - 0.5, float(rows[0]) - 0.5, float(cols[-1]) + 0.5, float(rows[-1]) + 0.5


def bbox_crop_affine(bbox, size: int, margin: float = BBOX_MARGIN) -> np.ndarray:
    """(2, 3) affine: source pixels -> size x size crop around bbox (x0, y0, x1, y1)."""
    x0, y0, x1, y1 = bbox
    side = max(x1 - x0, y1 - y0) * (1 + 2 * margin)
    s = size / side
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    return np.array([[s, 0, -(cx - side / 2) * s - 0.5], [0, s, -(cy - side / 2) * s - 0.5]], dtype=np.float64)


def bbox_crop(img: np.ndarray, bbox, size: int, margin: float = BBOX_MARGIN) -> np.ndarray:
    """The size x size bbox crop of img (the rotation network's input for a detection)."""
    return warp(img, bbox_crop_affine(bbox, size, margin), size)


def silhouette_frame(mask: np.ndarray) -> tuple[np.ndarray, float]:
    """(H, W) bool -> (centroid (2,) pixels, enclosing radius about it in pixels)."""
    # The farthest pixel from any point is a vertex of the pixels' convex hull, and the outer
    # contours' points span that hull: the same radius as over every pixel, at half the cost.
    m = np.ascontiguousarray(mask, dtype=np.uint8)
    mo = cv2.moments(m, binaryImage=True)
    c = np.array([mo["m10"] / mo["m00"], mo["m01"] / mo["m00"]])
    contours, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    hull = cv2.convexHull(np.concatenate(contours)).reshape(-1, 2)
    r = float(np.sqrt(((hull - c) ** 2).sum(axis=1).max())) + 0.7
    return c, r


def silhouette_affine(centroid, radius: float, size: int, angle_deg: float = 0.0) -> np.ndarray:
    """(2, 3) affine: source pixels -> size x size crop; the crop is the source rotated by
    Rz(angle) about the centroid (image x right, y down: positive = clockwise on screen)."""
    # written out in scalars: the search builds dozens of these per object
    s = SIL_FILL * size / radius
    t = math.radians(angle_deg)
    c, sn = s * math.cos(t), s * math.sin(t)
    h, (x, y) = (size - 1) / 2.0, (float(centroid[0]), float(centroid[1]))
    return np.array([[c, -sn, h - (c * x - sn * y)], [sn, c, h - (sn * x + c * y)]])


def warp(img: np.ndarray, M: np.ndarray, size: int, interp=cv2.INTER_LINEAR) -> np.ndarray:
    return cv2.warpAffine(img, M, (size, size), flags=interp, borderMode=cv2.BORDER_CONSTANT, borderValue=0)


def silhouette_descriptor(mask: np.ndarray, size: int, angle_deg: float = 0.0) -> np.ndarray:
    """(H, W) bool mask -> (size*size,) float32 soft silhouette in the rotation-covariant frame."""
    return SilhouetteQuery(mask, size).at([angle_deg])[0]


def silhouette_descriptors(mask: np.ndarray, size: int, angles_deg) -> np.ndarray:
    """Descriptors of one mask at several in-plane angles -> (len(angles), size*size) float32."""
    return SilhouetteQuery(mask, size).at(angles_deg)


class SilhouetteQuery:
    """One mask prepared once (cropped, area-downsampled) for descriptors at many angles."""

    def __init__(self, mask: np.ndarray, size: int):
        box = mask_bbox(mask)
        if box is None:
            raise ValueError("empty mask")
        x0, y0 = int(box[0] + 0.5), int(box[1] + 0.5)
        m = mask[y0 : int(box[3] + 0.5), x0 : int(box[2] + 0.5)].astype(np.float32)
        c, r = silhouette_frame(m > 0)
        if r > size:  # area-downsample first so the warp does not alias
            k = size / r
            m = cv2.resize(m, None, fx=k, fy=k, interpolation=cv2.INTER_AREA)
            c, r = (c + 0.5) * k - 0.5, r * k
        self.small, self.centroid, self.radius, self.size = m, c, r, size
        self._done: dict[float, np.ndarray] = {}  # angle -> descriptor: searches ask for the same angles again

    def at(self, angles_deg) -> np.ndarray:
        rows = []
        for a in angles_deg:
            key = round(float(a), 6)
            if key not in self._done:
                M = silhouette_affine(self.centroid, self.radius, self.size, key)
                self._done[key] = warp(self.small, M, self.size).reshape(-1)
            rows.append(self._done[key])
        return np.stack(rows)
