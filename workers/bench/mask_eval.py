"""`cadpose bench masks`: every mask refiner on the same SegNet masks of a test set.

For each photo with an object, SegNet's first detection, when its box overlaps the object's
(IoU >= 0.5, as bench detect matches), is re-segmented by each refiner from the same coarse mask:
GrabCut seeded by it, MaskNet, their union, and each of those with its outline snapped to the
photo's edges (workers/stages/mask_edges.py). Printed: mask IoU against the true visible mask
(median, mean, share >= 0.9) and each refiner's own time per object. Detection, recall and the
rest of the pipeline are bench detect's and bench run's business.

several (`--several`, for the multi-object sets): the coarse masks are the several-object path's
(a detector without refinement, asked for 3 objects) and every detection matched to an object is
measured, not the first alone.
"""
from __future__ import annotations

import time
from pathlib import Path

import cv2
import numpy as np


def evaluate_masks(test_set_dir, refiner_weights=None, limit: int | None = None, progress: bool = True,
                   detector_weights=None, segnet=None, several: bool = False) -> str:
    """segnet: the detector whose unrefined masks are the refiners' start (default: SegNet
    detector_weights or the shipped one alone); several: ask it for 3 objects, measure each match."""
    from tqdm import tqdm

    from workers.bench.detect_eval import gt_instances, match_detections
    from workers.bench.make import load_test_set
    from workers.stages.detect import mask_iou
    from workers.stages.detect_net import NetDetector, default_weights
    from workers.stages.mask_edges import snap_to_edges
    from workers.stages.mask_refine import SeededGrabCut, refine_mask
    from workers.stages.mask_refine_net import NetMaskRefiner

    segnet = segnet or NetDetector(detector_weights or default_weights())
    net = NetMaskRefiner(refiner_weights)
    ious: dict[str, list[float]] = {}
    ms: dict[str, list[float]] = {}

    def timed(name, fn):
        t = time.perf_counter()
        out = fn()
        ms.setdefault(name, []).append((time.perf_counter() - t) * 1000)
        return out

    records = [r for r in load_test_set(Path(test_set_dir))[:limit] if r["objects"]]
    for r in tqdm(records, desc="masks", unit="img", disable=not progress):
        rgb = cv2.cvtColor(cv2.imread(str(r["path"])), cv2.COLOR_BGR2RGB)
        preds = segnet.detect(rgb, max_objects=3 if several else 1)
        match = match_detections(preds, r["objects"])
        instances = gt_instances(r)
        for g, k, _ in match if several else match[:1]:
            truth, coarse = instances == g + 1, preds[k].mask
            grabcut = timed("GrabCut", lambda: refine_mask(rgb, coarse, SeededGrabCut()))
            masknet = timed("MaskNet", lambda: net.refine(rgb, coarse))
            union = grabcut | masknet
            masks = {"SegNet": coarse, "GrabCut": grabcut, "MaskNet": masknet, "union": union}
            for name in ("GrabCut", "MaskNet", "union"):
                masks[f"{name} + edges"] = timed("edges", lambda: snap_to_edges(rgb, masks[name]))
            for name, m in masks.items():
                ious.setdefault(name, []).append(mask_iou(m, truth))
    n = len(ious.get("SegNet", []))
    lines = [f"set: {test_set_dir}, SegNet: {segnet.version}, MaskNet: {net.version}, {n} detections matched to "
             "their object", "",
             "| mask | median IoU | mean IoU | IoU >= 0.9 |", "|---|---|---|---|"]
    for name, v in ious.items():
        v = np.asarray(v)
        lines.append(f"| {name} | {np.median(v):.3f} | {v.mean():.3f} | {100 * np.mean(v >= 0.9):.1f} % |")
    lines += ["", "| refiner | ms per object p50 |", "|---|---|"]
    lines += [f"| {name} | {np.median(v):.1f} |" for name, v in ms.items()]
    return "\n".join(lines)
