"""Pipeline stage "detect", GPU production detector: torchvision Mask R-CNN v2 (COCO, 91 labels).

Role: on GPU deployments this replaces SegNet behind the Detector interface (workers/stages/detect.py): ``MaskRCNNDetector(config).detect(rgb, max_objects, hint_bbox) -> list[Instance]``.
The network is ``torchvision.models.detection.maskrcnn_resnet50_fpn_v2`` (ResNet-50 FPN, v2 heads,
91 COCO labels incl. background and the "N/A" holes). Weights are never downloaded: the state dict
is read from ``MaskRCNNConfig.weights_path`` (torchvision's ``.pth``, read with
``torch.load(weights_only=True)``, or ``.safetensors``; see workers/nets/weights.py) and loaded
strictly. ``MaskRCNNConfig.version`` goes into ``model_versions.detector``.

Label map: only COCO labels that correspond to a catalog category are kept (``COCO_TO_CATALOG``,
torchvision label index -> COCO name -> catalog slug); every other detection (person, cup, ...) is
dropped. The indices are those of ``MaskRCNN_ResNet50_FPN_V2_Weights.DEFAULT.meta["categories"]``
(checked by tests/workers/test_detect_maskrcnn.py):

    3 car -> car            4 motorcycle -> motorcycle   15 bench -> bench
    27 backpack -> bag      31 handbag -> bag            33 suitcase -> bag
    44 bottle -> bottle     62 chair -> chair            65 bed -> bed
    67 dining table -> table  79 oven -> stove           85 clock -> clock

The label filter runs inside torchvision's RoI heads, before the top-``max_detections`` cut and
the mask head (``_catalog_only``), so other labels neither take detection slots nor cost masks.
Since torchvision's NMS is per label, one object can come out twice (e.g. chair and bench, or
handbag and backpack, both "bag"); kept detections that overlap a better one by more than
``overlap_max`` box IoU are dropped (class-agnostic).

Coordinates: input ``rgb`` is (H, W, 3) uint8 RGB, the decode stage's working image. torchvision
boxes are continuous coordinates where pixel i spans [i, i + 1]; ours (see detect.py) are pixel-edge
coordinates where pixel i spans [i - 0.5, i + 0.5], so 0.5 is subtracted; the top-left pixel spans
[-0.5, 0.5] and a box lies within [-0.5, W - 0.5] x [-0.5, H - 0.5]. The bbox is the box head's
(not the mask's). Masks are the mask head's probabilities pasted into the full image (torchvision
does that) and thresholded at ``mask_threshold``: (H, W) bool. A detection whose mask comes out
empty is dropped. Scores are the box head's softmax class probability (0..1).

``hint_bbox`` (the client's box, pixel-edge, work px): among the kept detections the one with the
highest box IoU with the hint is returned, its mask clipped to the hint box (pixels whose centre
lies inside it) and its box intersected with the hint; [] when no detection overlaps the hint.

``import torchvision`` stays at module top: importing torchvision after an EGL context exists
segfaults in this environment (the render stages create one).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torchvision  # noqa: F401  (module top on purpose: see the docstring)
from torchvision.models.detection import maskrcnn_resnet50_fpn_v2

from workers.nets.weights import load_state_dict, resolve_device
from workers.stages.detect import Instance, clip_hint, box_iou, check_rgb

NUM_CLASSES = 91  # torchvision's COCO label space: 0 background, 1..90 (with "N/A" holes)

# torchvision label index -> (COCO name, catalog slug).
COCO_LABELS: dict[int, tuple[str, str]] = {
    3: ("car", "car"),
    4: ("motorcycle", "motorcycle"),
    15: ("bench", "bench"),
    27: ("backpack", "bag"),
    31: ("handbag", "bag"),
    33: ("suitcase", "bag"),
    44: ("bottle", "bottle"),
    62: ("chair", "chair"),
    65: ("bed", "bed"),
    67: ("dining table", "table"),
    79: ("oven", "stove"),
    85: ("clock", "clock"),
}
# COCO category name -> catalog category slug.
COCO_TO_CATALOG: dict[str, str] = {name: slug for name, slug in COCO_LABELS.values()}
# COCO category name -> torchvision label index.
COCO_INDEX: dict[str, int] = {name: idx for idx, (name, _) in COCO_LABELS.items()}
# torchvision label index -> catalog category slug.
LABEL_TO_CATALOG: dict[int, str] = {idx: slug for idx, (_, slug) in COCO_LABELS.items()}


@dataclass(frozen=True)
class MaskRCNNConfig:
    """Mask R-CNN detector settings (``version`` is reported as model_versions.detector)."""

    weights_path: str
    score_threshold: float = 0.5  # detections below this box score are dropped
    mask_threshold: float = 0.5  # mask probability -> bool
    device: str = "auto"  # "cpu" | "cuda" | "auto" (cuda when torch.cuda.is_available())
    max_detections: int = 100  # catalog-label detections per image given to the mask head
    min_size: int = 800  # torchvision GeneralizedRCNNTransform: short side resized to this ...
    max_size: int = 1333  # ... unless the long side would exceed this
    rpn_pre_nms_top_n: int = 1000  # torchvision's test-time RPN limits (proposals per level / image)
    rpn_post_nms_top_n: int = 1000
    overlap_max: float = 0.7  # class-agnostic: drop a detection overlapping a better one by more box IoU
    version: str = "maskrcnn_resnet50_fpn_v2-coco-1"


def _catalog_only(roi_heads, labels: list[int], limit: int) -> None:
    """Make roi_heads keep only detections with one of ``labels`` (at most ``limit`` per image,
    best first) *before* the mask head runs: without this the top-``limit`` slots fill up with
    labels we drop anyway (people, cups, ...) and the mask head works for them. NMS is per label,
    so filtering after it equals filtering before it."""
    original = roi_heads.postprocess_detections  # bound method of this instance
    roi_heads.detections_per_img = 1 << 30  # truncation happens below, after the label filter

    def postprocess_detections(class_logits, box_regression, proposals, image_shapes):
        all_boxes, all_scores, all_labels = original(class_logits, box_regression, proposals, image_shapes)
        keep_labels = torch.as_tensor(labels, device=class_logits.device)
        out = ([], [], [])
        for boxes, scores, labs in zip(all_boxes, all_scores, all_labels):
            keep = torch.where(torch.isin(labs, keep_labels))[0][:limit]  # still sorted by score
            out[0].append(boxes[keep])
            out[1].append(scores[keep])
            out[2].append(labs[keep])
        return out

    roi_heads.postprocess_detections = postprocess_detections


def build_model(config: MaskRCNNConfig) -> torch.nn.Module:
    """An untrained maskrcnn_resnet50_fpn_v2 (91 labels) with the config's transform sizes and
    limits, keeping catalog labels only; nothing is downloaded. The state dict is torchvision's."""
    model = maskrcnn_resnet50_fpn_v2(
        weights=None, weights_backbone=None, num_classes=NUM_CLASSES,
        min_size=config.min_size, max_size=config.max_size,
        rpn_pre_nms_top_n_test=int(config.rpn_pre_nms_top_n),
        rpn_post_nms_top_n_test=int(config.rpn_post_nms_top_n),
        # Filtered inside torchvision already (it keeps score > threshold): fewer masks to predict.
        box_score_thresh=float(config.score_threshold),
        box_detections_per_img=int(config.max_detections),
    )
    _catalog_only(model.roi_heads, sorted(LABEL_TO_CATALOG), int(config.max_detections))
    return model


def _strip_prefix(sd: dict, prefix: str = "module.") -> dict:
    """A DataParallel/DDP state dict ('module.' on every key) -> plain keys."""
    if sd and all(isinstance(k, str) and k.startswith(prefix) for k in sd):
        return {k[len(prefix):]: v for k, v in sd.items()}
    return sd


def load_weights(model: torch.nn.Module, path: str | Path) -> None:
    """Load the state dict at path into model, strictly. FileNotFoundError when the file is
    missing; ValueError naming the file when it is unreadable or does not fit the model."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no Mask R-CNN weights file at {path}")
    try:
        sd = load_state_dict(path)
    except FileNotFoundError:
        raise
    except Exception as e:  # corrupt file, pickle objects refused by weights_only, ...
        raise ValueError(f"cannot read Mask R-CNN weights from {path}: {e}") from e
    sd = _strip_prefix(sd)
    own = model.state_dict()
    missing = sorted(set(own) - set(sd))
    unexpected = sorted(set(sd) - set(own))
    bad_shape = sorted(k for k in set(own) & set(sd)
                       if not isinstance(sd[k], torch.Tensor) or tuple(sd[k].shape) != tuple(own[k].shape))
    if missing or unexpected or bad_shape:
        def few(keys):
            return ", ".join(keys[:3]) + (", ..." if len(keys) > 3 else "")
        parts = [f"{len(missing)} missing keys ({few(missing)})" if missing else "",
                 f"{len(unexpected)} unexpected keys ({few(unexpected)})" if unexpected else "",
                 f"{len(bad_shape)} shape mismatches ({few(bad_shape)})" if bad_shape else ""]
        raise ValueError(f"{path} is not a maskrcnn_resnet50_fpn_v2 ({NUM_CLASSES} labels) state dict: "
                         + "; ".join(p for p in parts if p))
    try:
        model.load_state_dict(sd, strict=True)
    except RuntimeError as e:
        raise ValueError(f"{path} does not fit maskrcnn_resnet50_fpn_v2: {e}") from e


class MaskRCNNDetector:
    """torchvision Mask R-CNN v2 with weights from a file; see the module docstring."""

    def __init__(self, config: MaskRCNNConfig):
        self.config = config
        self.version = config.version
        self.categories = sorted(set(COCO_TO_CATALOG.values()))  # what it can name (the pipeline searches the rest)
        self.device = resolve_device(config.device)
        if not Path(config.weights_path).is_file():  # before building the network
            raise FileNotFoundError(f"no Mask R-CNN weights file at {config.weights_path}")
        model = build_model(config)
        load_weights(model, config.weights_path)
        self.model = model.eval().to(self.device)

    @torch.no_grad()
    def raw(self, rgb: np.ndarray) -> dict[str, np.ndarray]:
        """torchvision's output for one image, on CPU as numpy: boxes (N, 4) float32 in torchvision
        coords (pixel i spans [i, i + 1]), labels (N,) int64, scores (N,) float32, masks (N, H, W)
        float32 probabilities."""
        check_rgb(rgb)
        x = torch.from_numpy(np.ascontiguousarray(rgb)).to(self.device)
        x = x.permute(2, 0, 1).float().div_(255.0)
        self.model.eval()
        out = self.model([x])[0]
        return {"boxes": out["boxes"].float().cpu().numpy(), "labels": out["labels"].cpu().numpy(),
                "scores": out["scores"].float().cpu().numpy(), "masks": out["masks"][:, 0].float().cpu().numpy()}

    def detect(self, rgb: np.ndarray, max_objects: int = 1, hint_bbox=None, wanted: int | None = None) -> list[Instance]:
        """Up to max_objects catalog-category instances in rgb (H, W, 3) uint8 RGB (work image),
        sorted by score, best first. With hint_bbox ([x0, y0, x1, y1], pixel-edge work px): the
        detection best overlapping it (box IoU), clipped to it; [] when none overlaps."""
        check_rgb(rgb)
        cfg = self.config
        H, W = rgb.shape[:2]
        hint = None
        if hint_bbox is not None:
            x0, y0, x1, y1 = clip_hint(hint_bbox, W, H)
            hint = (x0, y0, x1, y1)
        r = self.raw(rgb)
        # Kept candidates: catalog label, score >= threshold, best first.
        order = np.argsort(-r["scores"], kind="stable")
        cands: list[tuple[float, str, tuple[float, float, float, float], int]] = []
        for i in order:
            slug = LABEL_TO_CATALOG.get(int(r["labels"][i]))
            score = float(r["scores"][i])
            if slug is None or score < cfg.score_threshold:
                continue
            bx0, by0, bx1, by1 = (float(v) - 0.5 for v in r["boxes"][i])  # torchvision -> pixel-edge
            box = (max(-0.5, bx0), max(-0.5, by0), min(W - 0.5, bx1), min(H - 0.5, by1))
            if box[2] <= box[0] or box[3] <= box[1]:
                continue
            cands.append((score, slug, box, int(i)))
        if hint is not None:
            return self._pick_for_hint(r, cands, hint, H, W)
        out: list[Instance] = []
        for score, slug, box, i in cands:
            if len(out) >= max(1, int(max_objects)):
                break
            if any(box_iou(box, k.bbox) > cfg.overlap_max for k in out):
                continue
            mask = r["masks"][i] > cfg.mask_threshold
            if not mask.any():
                continue
            out.append(Instance(bbox=box, mask=mask, score=min(1.0, max(0.0, score)), category=slug))
        return out

    def _pick_for_hint(self, r, cands, hint, H: int, W: int) -> list[Instance]:
        x0, y0, x1, y1 = hint
        ys, xs = np.arange(H)[:, None], np.arange(W)[None, :]
        inside = (xs >= x0) & (xs <= x1) & (ys >= y0) & (ys <= y1)  # pixel centres in the hint box
        ranked = sorted(((box_iou(box, hint), -score, score, slug, box, i) for score, slug, box, i in cands),
                        key=lambda t: (-t[0], t[1]))
        for iou, _, score, slug, box, i in ranked:
            if iou <= 0.0:
                break
            mask = (r["masks"][i] > self.config.mask_threshold) & inside
            if not mask.any():
                continue
            bb = (max(box[0], x0), max(box[1], y0), min(box[2], x1), min(box[3], y1))
            return [Instance(bbox=bb, mask=mask, score=min(1.0, max(0.0, score)), category=slug)]
        return []
