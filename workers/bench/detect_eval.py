"""Detector benchmark on a test set written by workers.bench.make (images + masks + gt.jsonl).

Metrics: recall and precision at bbox IoU >= 0.5 (each GT object matched to at most one
prediction), median mask IoU over GT objects (0 for a missed object) and over detected ones,
false positives on the object-free images, detect() latency p50/p95 (ms, full image as given),
and the hint_bbox path: median mask IoU when the GT bbox, enlarged by 5 % about its centre, is
given as the hint.
"""
from __future__ import annotations

import json
import time
from pathlib import Path

import cv2
import numpy as np

from workers.bench.make import load_test_set
from workers.stages.detect import DEFAULT_CONFIG, DetectConfig, detect


def box_iou(a, b) -> float:
    """IoU of two [x0, y0, x1, y1] boxes (pixel-edge coordinates)."""
    iw = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    ih = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = iw * ih
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return float(inter / union) if union > 0 else 0.0


def mask_iou(a: np.ndarray, b: np.ndarray) -> float:
    union = np.count_nonzero(a | b)
    return float(np.count_nonzero(a & b) / union) if union else 0.0


def enlarge(box, frac: float = 0.05):
    """Box scaled by (1 + frac) in width and height about its centre."""
    cx, cy = (box[0] + box[2]) / 2, (box[1] + box[3]) / 2
    hw, hh = (box[2] - box[0]) * (1 + frac) / 2, (box[3] - box[1]) * (1 + frac) / 2
    return [cx - hw, cy - hh, cx + hw, cy + hh]


def evaluate_detector(test_set_dir, config: DetectConfig = DEFAULT_CONFIG, limit: int | None = None,
                      hint: bool = True, verbose: bool = True, per_image: bool = False) -> dict:
    """Run detect() over the set; print and return the metrics (see module docstring)."""
    records = load_test_set(Path(test_set_dir))[:limit]
    tp = n_pred = n_gt = fp_empty = n_empty = 0
    ious, ious_det, hint_ious, lat, hint_lat, rows = [], [], [], [], [], []
    detect(np.zeros((64, 64, 3), np.uint8) + 128, config=config)  # warm-up (lazy cv2 init)
    for r in records:
        rgb = cv2.cvtColor(cv2.imread(str(r["path"])), cv2.COLOR_BGR2RGB)
        gt_mask = cv2.imread(str(r["mask_path"]), cv2.IMREAD_GRAYSCALE) > 127
        t = time.perf_counter()
        preds = detect(rgb, max_objects=1, config=config)
        lat.append((time.perf_counter() - t) * 1000)
        n_pred += len(preds)
        row = {"file": r["file"], "n_pred": len(preds), "score": preds[0].score if preds else None}
        if not r["objects"]:
            n_empty += 1
            fp_empty += len(preds)
        for o in r["objects"]:
            n_gt += 1
            best = max(preds, key=lambda p: box_iou(p.bbox, o["bbox"]), default=None)
            biou = box_iou(best.bbox, o["bbox"]) if best is not None else 0.0
            miou = mask_iou(best.mask, gt_mask) if best is not None else 0.0
            tp += biou >= 0.5
            ious.append(miou if biou >= 0.5 else 0.0)
            if biou >= 0.5:
                ious_det.append(miou)
            row.update(box_iou=round(biou, 3), mask_iou=round(miou, 3), category=o["category"])
            if hint:
                t = time.perf_counter()
                hp = detect(rgb, hint_bbox=enlarge(o["bbox"]), config=config)
                hint_lat.append((time.perf_counter() - t) * 1000)
                hint_ious.append(mask_iou(hp[0].mask, gt_mask) if hp else 0.0)
                row["hint_mask_iou"] = round(hint_ious[-1], 3)
        rows.append(row)
    res = {
        "images": len(records), "gt_objects": n_gt, "predictions": n_pred, "true_positives": int(tp),
        "recall@0.5": tp / max(1, n_gt), "precision@0.5": tp / max(1, n_pred),
        "mask_iou_median": float(np.median(ious)) if ious else 0.0,
        "mask_iou_median_detected": float(np.median(ious_det)) if ious_det else 0.0,
        "empty_images": n_empty, "false_positives_on_empty": fp_empty,
        "latency_ms_p50": float(np.percentile(lat, 50)), "latency_ms_p95": float(np.percentile(lat, 95)),
        "detector": config.version,
    }
    if hint:
        res.update(hint_mask_iou_median=float(np.median(hint_ious)) if hint_ious else 0.0,
                   hint_mask_iou_mean=float(np.mean(hint_ious)) if hint_ious else 0.0,
                   hint_latency_ms_p50=float(np.percentile(hint_lat, 50)) if hint_lat else 0.0)
    if verbose:
        print(json.dumps({k: round(v, 4) if isinstance(v, float) else v for k, v in res.items()}, indent=1))
    if per_image:
        res["per_image"] = rows
    return res
