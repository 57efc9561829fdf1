"""Local features shared by the cache build (templates) and the retrieve stage (photo crops).

Features.xy: (N, 2) float32 pixel coordinates (OpenCV convention) in the image they came from;
Features.desc: (N, D) uint8 (SIFT stored as rounded uint8; binary descriptors packed).
DELF (the paper's choice) is not available in OpenCV; docs/BENCHMARKS.md compares the options
below (AKAZE won: best retrieval and half SIFT's matching time) and CacheParams picks it.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

FEATURE_KINDS = ("sift", "akaze", "orb_teblid")
DESCRIPTOR_BYTES = {"sift": 128, "akaze": 61, "orb_teblid": 32}
FEATURE_VERSION = "1"
MAX_FEATURES = 400


@dataclass(frozen=True)
class Features:
    xy: np.ndarray  # (N, 2) float32
    desc: np.ndarray  # (N, D) uint8
    binary: bool

    def __len__(self) -> int:
        return len(self.xy)


def _empty(binary: bool, dim: int) -> Features:
    return Features(np.zeros((0, 2), np.float32), np.zeros((0, dim), np.uint8), binary)


_EXTRACTORS: dict[str, object] = {}


def _extractor(kind: str):
    if kind not in _EXTRACTORS:
        if kind == "sift":
            _EXTRACTORS[kind] = cv2.SIFT_create(nfeatures=MAX_FEATURES, contrastThreshold=0.02)
        elif kind == "akaze":
            _EXTRACTORS[kind] = cv2.xfeatures2d.AKAZE_create(threshold=0.0005) if hasattr(
                cv2.xfeatures2d, "AKAZE_create"
            ) else cv2.AKAZE_create(threshold=0.0005)
        elif kind == "orb_teblid":
            _EXTRACTORS[kind] = (
                cv2.ORB_create(nfeatures=MAX_FEATURES, scaleFactor=1.2, nlevels=4, edgeThreshold=15, patchSize=15),
                cv2.xfeatures2d.TEBLID_create(0.75),
            )
        else:
            raise ValueError(f"unknown feature kind {kind!r}; choose from {FEATURE_KINDS}")
    return _EXTRACTORS[kind]


def extract(gray: np.ndarray, mask: np.ndarray | None = None, kind: str = "sift") -> Features:
    """gray (H, W) uint8; mask (H, W) bool/uint8 or None -> Features."""
    m = None if mask is None else (mask > 0).astype(np.uint8) * 255
    if m is not None:
        m = cv2.dilate(m, np.ones((5, 5), np.uint8))  # keep keypoints on the silhouette edge
    ex = _extractor(kind)
    if kind == "orb_teblid":
        det, desc_ex = ex
        kps = det.detect(gray, m)
        kps, desc = desc_ex.compute(gray, kps) if kps else ((), None)
    else:
        kps, desc = ex.detectAndCompute(gray, m)
    binary = kind != "sift"
    if desc is None or len(kps) == 0:
        return _empty(binary, DESCRIPTOR_BYTES[kind])
    xy = np.array([k.pt for k in kps], dtype=np.float32)
    if not binary:
        desc = np.clip(np.rint(desc), 0, 255).astype(np.uint8)
    return Features(xy, np.ascontiguousarray(desc, dtype=np.uint8), binary)


_MATCHERS: dict[bool, cv2.BFMatcher] = {}


def match(query: Features, template: Features, ratio: float = 0.85) -> tuple[np.ndarray, np.ndarray]:
    """Lowe ratio-test matches -> (query_idx, template_idx) int arrays."""
    if len(query) < 2 or len(template) < 2:
        return np.zeros(0, int), np.zeros(0, int)
    binary = query.binary
    if binary not in _MATCHERS:
        _MATCHERS[binary] = cv2.BFMatcher(cv2.NORM_HAMMING if binary else cv2.NORM_L2)
    qd = query.desc if binary else query.desc.astype(np.float32)
    td = template.desc if binary else template.desc.astype(np.float32)
    pairs = _MATCHERS[binary].knnMatch(qd, td, k=2)
    qi, ti = [], []
    for p in pairs:
        if len(p) == 2 and p[0].distance < ratio * p[1].distance:
            qi.append(p[0].queryIdx)
            ti.append(p[0].trainIdx)
    return np.asarray(qi, int), np.asarray(ti, int)
