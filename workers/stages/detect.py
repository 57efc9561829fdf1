"""Pipeline stage "detect": working RGB image -> object instances (box, mask, category, score).

Detectors share one interface (``Detector``) and are chosen by ``CADPOSE_DETECTOR``:

* ``net`` (default): SegNet, a compact instance-segmentation network trained here on scenes
  rendered from the catalog (workers/stages/detect_net.py, weights shipped in workers/weights/);
* ``maskrcnn``: torchvision Mask R-CNN v2 from a COCO weights file, for GPU deployments
  (workers/stages/detect_maskrcnn.py);
* ``classical``: saliency + GrabCut, no weights (workers/stages/detect_classical.py), the
  measured fallback.

Conventions for every detector. Input ``rgb`` (H, W, 3) uint8 RGB, the decode stage's work
image. bboxes are [x0, y0, x1, y1] float in work-image pixels, pixel-edge coordinates (pixel
(0, 0) is centred on (0, 0), so the top-left pixel spans [-0.5, 0.5]); masks are (H, W) bool.
``hint_bbox`` is the client's box (same coordinates): segment inside it and skip detection.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Protocol

import numpy as np


@dataclass(frozen=True)
class Instance:
    bbox: tuple[float, float, float, float]  # [x0, y0, x1, y1] work-image pixels, pixel-edge coords
    mask: np.ndarray  # (H, W) bool, work image
    score: float  # 0..1 objectness
    category: str | None = None  # None: decided later by the pose stage
    category_probs: dict[str, float] | None = None  # the detector's belief over catalog categories


class Detector(Protocol):
    version: str

    def detect(self, rgb: np.ndarray, max_objects: int = 1, hint_bbox=None, wanted: int | None = None) -> list[Instance]:
        """Up to max_objects instances, best score first; [] when nothing object-like is found.
        wanted: how many objects the caller will keep in the end (the request's max_objects;
        None: max_objects); a detector may split touching objects only when it is above 1."""
        ...


def check_rgb(rgb) -> None:
    """Every detector's input check: an (H, W, 3) uint8 RGB image, else invalid_request."""
    from app.errors import CadposeError, ErrorCode

    if not isinstance(rgb, np.ndarray) or rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
        raise CadposeError(ErrorCode.invalid_request, "detect needs an (H, W, 3) uint8 RGB image")


def clip_hint(hint_bbox, W: int, H: int) -> tuple[float, float, float, float]:
    """The client's box clipped to the image; invalid_request when less than 2 px remain."""
    from app.errors import CadposeError, ErrorCode

    x0, y0, x1, y1 = (float(v) for v in hint_bbox)
    x0, y0, x1, y1 = max(-0.5, x0), max(-0.5, y0), min(W - 0.5, x1), min(H - 0.5, y1)
    if x1 - x0 < 2 or y1 - y0 < 2:
        raise CadposeError(ErrorCode.invalid_request,
                           "bbox must be [x0, y0, x1, y1] with x1 > x0 and y1 > y0, inside the image")
    return x0, y0, x1, y1


def mask_iou(a: np.ndarray, b: np.ndarray) -> float:
    """IoU of two boolean masks of one shape (0 when both are empty)."""
    union = np.count_nonzero(a | b)
    return float(np.count_nonzero(a & b) / union) if union else 0.0


def box_area(b) -> float:
    """Area of an [x0, y0, x1, y1] box (0 when it is empty)."""
    return max(0.0, b[2] - b[0]) * max(0.0, b[3] - b[1])


def box_intersection(a, b) -> float:
    """Area two [x0, y0, x1, y1] boxes share."""
    return box_area((max(a[0], b[0]), max(a[1], b[1]), min(a[2], b[2]), min(a[3], b[3])))


def box_iou(a, b) -> float:
    """IoU of two [x0, y0, x1, y1] boxes (pixel-edge coordinates)."""
    inter = box_intersection(a, b)
    u = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return float(inter / u) if u > 0 else 0.0


def make_detector(settings) -> Detector:
    """The detector named by settings.detector (loaded once per worker)."""
    kind = settings.detector
    if kind == "classical":
        from workers.stages.detect_classical import ClassicalDetector

        return ClassicalDetector()
    if kind == "net":
        from workers.stages.detect_net import NetDetector, default_several_weights, default_weights

        method = settings.mask_refiner
        if method not in ("grabcut", "net", "net+grabcut", "union"):
            raise ValueError(f"unknown CADPOSE_MASK_REFINER {method!r}: grabcut, net, net+grabcut or union")
        refiner = None
        if settings.detector_refine and method != "grabcut":
            from workers.stages.mask_refine_net import NetMaskRefiner

            refiner = NetMaskRefiner(settings.mask_refiner_weights, device=settings.device, runtime=settings.net_runtime)
        from workers.nets.segnet_codec import DecodeParams
        from workers.stages.mask_edges import EdgeSnap

        params = DecodeParams(vote_radius=settings.detector_vote_radius,  # both applied when several objects are wanted
                              cut_threshold=settings.detector_cut_threshold,
                              cut_min_frac=settings.detector_cut_min_frac,
                              cut_other_category=settings.detector_cut_other_category)
        return NetDetector(settings.detector_weights or default_weights(), device=settings.device, params=params,
                           refine_grabcut=settings.detector_refine and method != "net", refiner=refiner,
                           union=method == "union", edge_snap=EdgeSnap() if settings.mask_edge_snap else None,
                           flip=settings.detector_flip, runtime=settings.net_runtime,
                           several_weights=(settings.detector_several_weights or default_several_weights())
                           if settings.detector_several else None,
                           refine_threads=settings.worker_threads or os.cpu_count() or 1,
                           several_grabcut=settings.detector_several_grabcut,
                           hint_refiner=settings.detector_hint_masknet)
    if kind == "maskrcnn":
        from workers.stages.detect_maskrcnn import MaskRCNNConfig, MaskRCNNDetector

        if not settings.detector_weights:
            raise ValueError("CADPOSE_DETECTOR=maskrcnn needs CADPOSE_DETECTOR_WEIGHTS (a COCO Mask R-CNN v2 state dict)")
        return MaskRCNNDetector(MaskRCNNConfig(weights_path=str(settings.detector_weights), device=settings.device))
    raise ValueError(f"unknown CADPOSE_DETECTOR {kind!r}: net, maskrcnn or classical")

