"""`cadpose bench multi`: estimate() end to end on photos with several objects (workers/bench/make_multi.py).

Each photo is sent as an AR app would send it: no hint, the client's K, `max_objects` 3. The
answer's objects are matched one-to-one to the true ones by box IoU >= 0.5 (as `bench detect`
matches detections); a true object with no match counts as missed. Per true object: whether it
was found, its category and model, the rotation error up to its model's symmetry (a miss counts
180 deg), the translation error and ADD-S.
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from app.schemas import EstimateOptions, Intrinsics
from workers.bench.detect_eval import match_detections
from workers.bench.make import load_test_set
from workers.bench.run import _pct, pose_errors


def evaluate_multi(set_dir: Path, pipeline, limit: int | None = None, max_objects: int = 3) -> dict:
    """-> {"objects": one record per true object, "photos": one per photo, "seconds"}."""
    from tqdm import tqdm

    objects, photos = [], []
    samples = load_test_set(Path(set_dir))[:limit]
    t0 = time.perf_counter()
    for sample in tqdm(samples, desc="bench multi", unit="img"):
        K = np.asarray(sample["K"], float)
        options = EstimateOptions(max_objects=max_objects,
                                  intrinsics=Intrinsics(fx=K[0, 0], fy=K[1, 1], cx=K[0, 2], cy=K[1, 2]))
        est = pipeline.estimate_detailed(Path(sample["path"]).read_bytes(), options)
        answers = est.result.objects  # aligned with est.objects (the stages' view of each)
        matched = {g: k for g, k, _ in match_detections(answers, sample["objects"])}
        hit = set(matched.values())
        photos.append({"file": sample["file"], "n_gt": len(sample["objects"]), "n_pred": len(answers),
                       "matched": len(matched), "total_ms": est.result.timings_ms["total"],
                       "answers": [(float(a.confidence), k in hit) for k, a in enumerate(answers)]})
        for g, gt in enumerate(sample["objects"]):
            rec = {"file": sample["file"], "category": gt["category"], "found": g in matched}
            if g in matched:
                k = matched[g]
                rec.update(category_ok=answers[k].category == gt["category"], cad_ok=answers[k].cad_id == gt["cad_id"],
                           **pose_errors(pipeline, gt, est.objects[k].fit.T_cam_from_canon))
            objects.append(rec)
    return {"objects": objects, "photos": photos, "seconds": time.perf_counter() - t0}


def multi_tables(res: dict) -> str:
    objs, photos = res["objects"], res["photos"]
    n = max(1, len(objs))
    found = [o for o in objs if o["found"]]
    n_pred = sum(p["n_pred"] for p in photos)
    rot = np.array([o.get("rot_err", 180.0) for o in objs])
    lat = np.array([p["total_ms"] for p in photos])
    lines = [f"photos: {len(photos)}, true objects: {len(objs)}, objects answered: {n_pred}", "",
             "| | of true objects |", "|---|---|",
             f"| found (box IoU >= 0.5) | {_pct(len(found) / n)} |",
             f"| right category | {_pct(sum(o['category_ok'] for o in found) / n)} |",
             f"| right model | {_pct(sum(o['cad_ok'] for o in found) / n)} |",
             f"| rotation within 30 deg (up to symmetry) | {_pct(np.mean(rot < 30))} |",
             f"| ADD-S < 10 % of the diameter | {_pct(sum(o['add_s'] < 0.1 for o in found) / n)} |", "",
             f"- precision of the answered objects: {_pct(sum(p['matched'] for p in photos) / max(1, n_pred))}"]
    sure = [ok for p in photos for c, ok in p["answers"] if c >= 0.5]
    if sure:  # what a client that keeps only confident objects gets
        lines.append(f"- of those with confidence >= 0.5 ({len(sure)}): {_pct(np.mean(sure))} on a true object")
    if found:
        lines.append(f"- of the found ones: right model {_pct(np.mean([o['cad_ok'] for o in found]))}, rotation "
                     f"median {np.median([o['rot_err'] for o in found]):.1f} deg, translation median "
                     f"{_pct(np.median([o['t_rel'] for o in found]))} of the distance")
    by_n = {}
    for p in photos:
        by_n.setdefault(p["n_gt"], []).append(p)
    for k in sorted(by_n):
        ps = by_n[k]
        lines.append(f"- photos with {k} objects: {len(ps)}, {_pct(sum(p['matched'] for p in ps) / max(1, k * len(ps)))} "
                     "of their objects found")
    lines.append(f"- total ms per photo: p50 {np.percentile(lat, 50):.1f}, p95 {np.percentile(lat, 95):.1f}")
    return "\n".join(lines)
