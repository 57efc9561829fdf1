"""Detector benchmark on a test set written by workers.bench.make (images + masks + gt.jsonl).

Metrics: recall and precision at bbox IoU >= 0.5 (greedy one-to-one matching, highest IoU
first), median mask IoU over GT objects (0 for a missed object) and over detected ones, category
accuracy of the matched detections (detectors that name one),
false positives on the object-free images, detect() latency p50/p95 (ms, full image as given),
and the hint_bbox path: median mask IoU when the GT bbox, enlarged by 5 % about its centre, is
given as the hint. With misses=True, why each missed object was missed, and the recall by the objects'
visible share and size (workers.bench.detect_misses).
"""
from __future__ import annotations

import json
import time
from pathlib import Path

import cv2
import numpy as np

from workers.bench.detect_misses import count_misses, miss_kind, recall_splits
from workers.bench.make import load_test_set
from workers.stages.detect import box_iou, mask_iou  # noqa: F401  (re-exported: tests and detect_fit use them from here)


def enlarge(box, frac: float = 0.05):
    """Box scaled by (1 + frac) in width and height about its centre."""
    cx, cy = (box[0] + box[2]) / 2, (box[1] + box[3]) / 2
    hw, hh = (box[2] - box[0]) * (1 + frac) / 2, (box[3] - box[1]) * (1 + frac) / 2
    return [cx - hw, cy - hh, cx + hw, cy + hh]


def gt_instances(r: dict) -> np.ndarray:
    """(H, W) int: 0 = background, k = the record's k-th object (instances/ when the set has it,
    else the single-object mask)."""
    inst_path = Path(r["path"]).parents[1] / "instances" / Path(r["mask_path"]).name
    if inst_path.is_file():
        return cv2.imread(str(inst_path), cv2.IMREAD_GRAYSCALE).astype(np.int32)
    return (cv2.imread(str(r["mask_path"]), cv2.IMREAD_GRAYSCALE) > 127).astype(np.int32)


def match_detections(preds, objects) -> list[tuple[int, int, float]]:
    """Greedy one-to-one matching by bbox IoU (>= 0.5), highest first: (gt index, pred index, IoU)."""
    pairs = sorted(((box_iou(p.bbox, o["bbox"]), g, k) for g, o in enumerate(objects) for k, p in enumerate(preds)),
                   reverse=True)
    used_g, used_p, out = set(), set(), []
    for iou, g, k in pairs:
        if iou < 0.5 or g in used_g or k in used_p:
            continue
        used_g.add(g)
        used_p.add(k)
        out.append((g, k, iou))
    return out


def evaluate_detector(test_set_dir, detector=None, limit: int | None = None, max_objects: int | None = None,
                      hint: bool = True, verbose: bool = True, per_image: bool = False, misses: bool = False) -> dict:
    """Run detector.detect() over the set; print and return the metrics (see module docstring).
    detector: anything with the Detector interface (default: the classical one); max_objects
    defaults to the number of GT objects the set can hold (3 for multi-object sets, else 1)."""
    from workers.stages.detect_classical import ClassicalDetector

    detector = detector or ClassicalDetector()
    records = load_test_set(Path(test_set_dir))[:limit]
    if max_objects is None:
        max_objects = max([len(r["objects"]) for r in records] + [1])
    tp = n_pred = n_gt = fp_empty = n_empty = cat_ok = cat_n = 0
    ious, ious_det, hint_ious, lat, hint_lat, rows, kinds, seen = [], [], [], [], [], [], [], []
    detector.detect(np.zeros((240, 320, 3), np.uint8) + 128)  # warm-up (lazy init)
    for r in records:
        rgb = cv2.cvtColor(cv2.imread(str(r["path"])), cv2.COLOR_BGR2RGB)
        gt = gt_instances(r)
        t = time.perf_counter()
        preds = detector.detect(rgb, max_objects=max_objects)
        lat.append((time.perf_counter() - t) * 1000)
        n_pred += len(preds)
        row = {"file": r["file"], "n_pred": len(preds), "n_gt": len(r["objects"]),
               "scores": [round(p.score, 3) for p in preds]}
        if not r["objects"]:
            n_empty += 1
            fp_empty += len(preds)
        matched = {g: (k, iou) for g, k, iou in match_detections(preds, r["objects"])}
        for g, o in enumerate(r["objects"]):
            n_gt += 1
            gt_mask = gt == g + 1
            seen.append((o, float(r["width"] * r["height"]), g in matched))
            if g in matched:
                k, biou = matched[g]
                miou = mask_iou(preds[k].mask, gt_mask)
                tp += 1
                ious.append(miou)
                ious_det.append(miou)
                if preds[k].category is not None:
                    cat_n += 1
                    cat_ok += preds[k].category == o["category"]
            else:
                ious.append(0.0)
                if misses:
                    kinds.append(miss_kind([p.bbox for p in preds], r["objects"], g))
            if hint:
                t = time.perf_counter()
                hp = detector.detect(rgb, hint_bbox=enlarge(o["bbox"]))
                hint_lat.append((time.perf_counter() - t) * 1000)
                hint_ious.append(mask_iou(hp[0].mask, gt_mask) if hp else 0.0)
        row["matched"] = len(matched)
        rows.append(row)
    res = {
        "images": len(records), "gt_objects": n_gt, "predictions": n_pred, "true_positives": int(tp),
        "recall@0.5": tp / max(1, n_gt), "precision@0.5": tp / max(1, n_pred),
        "mask_iou_median": float(np.median(ious)) if ious else 0.0,
        "mask_iou_median_detected": float(np.median(ious_det)) if ious_det else 0.0,
        "category_accuracy_detected": cat_ok / cat_n if cat_n else None,
        "empty_images": n_empty, "false_positives_on_empty": fp_empty,
        "latency_ms_p50": float(np.percentile(lat, 50)), "latency_ms_p95": float(np.percentile(lat, 95)),
        "detector": detector.version, "max_objects": max_objects,
    }
    if hint:
        res.update(hint_mask_iou_median=float(np.median(hint_ious)) if hint_ious else 0.0,
                   hint_mask_iou_mean=float(np.mean(hint_ious)) if hint_ious else 0.0,
                   hint_latency_ms_p50=float(np.percentile(hint_lat, 50)) if hint_lat else 0.0)
    if misses:
        res["misses"] = count_misses(kinds)
        res.update(recall_splits(seen))
    if verbose:
        print(json.dumps({k: round(v, 4) if isinstance(v, float) else v for k, v in res.items()}, indent=1))
    if per_image:
        res["per_image"] = rows
    return res
