"""`cadpose bench run`: estimate() on the seeded test set, tables in the paper's layouts.

Every image is run end to end (no category hint, no bbox) with the client K, so translation
errors are metric. Retrieval ranks (Table 4) count the true model's rank among its category's
candidates; a wrong category or a missed detection counts as "not found".
"""
from __future__ import annotations

import time
from collections import defaultdict
from pathlib import Path

import cv2
import numpy as np

from app.schemas import EstimateOptions, Intrinsics, Scorer
from cad_store.frames import geodesic_deg
from cad_store.symmetry import NO_SYMMETRY, add_s, symmetric_geodesic_deg
from workers.bench.make import load_test_set
from workers.overlay import write_overlay
from workers.pipeline import Pipeline
from workers.stages.detect import box_iou


_POINTS: dict[str, np.ndarray] = {}


def _points(pipeline, cad_id: str, n: int = 2000) -> np.ndarray:
    """Up to n vertices of the model's mesh (canonical frame), for ADD-S."""
    if cad_id not in _POINTS:
        parts = pipeline.catalog.load_prepared(pipeline.catalog.get(cad_id)).parts
        v = np.concatenate([np.asarray(p.vertices) for p in parts])
        _POINTS[cad_id] = v[np.random.default_rng(0).permutation(len(v))[:n]]
    return _POINTS[cad_id]


def _diameter(pts: np.ndarray) -> float:
    return float(np.linalg.norm(pts.max(axis=0) - pts.min(axis=0)))


def pose_errors(pipeline, gt: dict, T_est: np.ndarray) -> dict:
    """An estimated pose (canonical frame) against a true object of a test set: rotation error up
    to the true model's symmetry and plain, ADD-S of its points over its diameter, translation
    error in metres and over the distance."""
    T_gt = np.asarray(gt["T_cam_from_canon"], float)
    model = pipeline.cache.models.get(gt["cad_id"])
    sym = model.symmetry if model is not None else NO_SYMMETRY
    pts = _points(pipeline, gt["cad_id"])
    dt = float(np.linalg.norm(T_est[:3, 3] - T_gt[:3, 3]))
    return {
        # the true model's symmetry decides which rotations are the same pose
        "rot_err": symmetric_geodesic_deg(T_est[:3, :3], T_gt[:3, :3], sym),
        "rot_err_plain": geodesic_deg(T_est[:3, :3], T_gt[:3, :3]),
        # ADD-S of the true model's points moved by the estimated vs the true pose, / diameter
        "add_s": add_s(pts, T_est, T_gt) / _diameter(pts),
        "t_err": dt,
        "t_rel": dt / float(np.linalg.norm(T_gt[:3, 3])),
    }


def _rank(ranked, cad_id: str) -> int | None:
    for k, c in enumerate(ranked):
        if c.cad_id == cad_id:
            return k + 1
    return None


HINTS = ("none", "bbox", "bbox+category")


def evaluate(set_dir: Path, pipeline: Pipeline | None = None, limit: int | None = None, overlays: int = 0,
             hints: str = "none") -> dict:
    """Run the pipeline on every image; returns per-image records and the run's wall time.

    hints: "none" (end to end), "bbox" (the ground-truth box is sent as the client's bbox) or
    "bbox+category" (also the category hint) -- to tell detection errors from the later stages'.
    """
    pipeline = pipeline or Pipeline()
    pipeline.rank_all_scorers = True  # Table 4 for every scorer
    records = []
    samples = load_test_set(set_dir)[:limit]
    overlay_dir = set_dir / "overlays"
    t0 = time.perf_counter()
    from tqdm import tqdm

    for k, sample in enumerate(tqdm(samples, desc="bench", unit="img")):
        data = Path(sample["path"]).read_bytes()
        K = np.asarray(sample["K"], float)
        gt = sample["objects"][0] if sample["objects"] else None
        if hints != "none" and gt is None:
            continue  # hints need an object
        options = EstimateOptions(
            intrinsics=Intrinsics(fx=K[0, 0], fy=K[1, 1], cx=K[0, 2], cy=K[1, 2]),
            bbox=[float(x) for x in gt["bbox"]] if hints != "none" else None,
            category=gt["category"] if hints == "bbox+category" else None,
        )
        est = pipeline.estimate_detailed(data, options)
        rec = {"file": sample["file"], "timings": est.result.timings_ms, "n_pred": len(est.objects)}
        rec["gt"] = gt
        if gt is not None and est.objects:
            o = est.objects[0]
            T_est = o.fit.T_cam_from_canon
            gt_mask = cv2.imread(str(sample["mask_path"]), 0) > 0
            rec.update(
                category_ok=o.best.category == gt["category"],
                cad_ok=o.best.cad_id == gt["cad_id"],
                rank={s.value: _rank(o.rankings.get(s, []), gt["cad_id"]) for s in Scorer},
                confidence=est.result.objects[0].confidence,
                box_iou=box_iou(est.result.objects[0].bbox, gt["bbox"]),
                mask_iou=pipeline.rendered_iou(o.model.cad_id, T_est, o.fit.K, gt_mask,
                                               (gt_mask.shape[1], gt_mask.shape[0]), max_side=480),
                **pose_errors(pipeline, gt, T_est),
            )
            if k < overlays:
                write_overlay(pipeline, data, est, overlay_dir / f"{Path(sample['file']).stem}.png")
        records.append(rec)
    return {"records": records, "seconds": time.perf_counter() - t0}


def write_records(records: list[dict], path: Path) -> None:
    """One JSON object per photo (numpy numbers as plain ones)."""
    import json

    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w") as f:
        for r in records:
            f.write(json.dumps(r, default=lambda v: v.tolist() if hasattr(v, "tolist") else str(v)) + "\n")


def _pct(x: float) -> str:
    return f"{100 * x:.1f} %"


def tables(records: list[dict]) -> str:
    pos = [r for r in records if r["gt"] is not None]
    neg = [r for r in records if r["gt"] is None]
    det = [r for r in pos if "rot_err" in r]
    on_object = sum(r["box_iou"] >= 0.5 for r in det)
    lines = [f"images: {len(records)} ({len(pos)} with an object, {len(neg)} without)", ""]
    lines += [
        f"- object found: {len(det)}/{len(pos)} ({_pct(len(det) / max(1, len(pos)))}); "
        f"false objects on empty images: {sum(r['n_pred'] > 0 for r in neg)}/{len(neg)}",
        f"- answer on the object (its box IoU >= 0.5 with the true box): {on_object}/{len(pos)} "
        f"({_pct(on_object / max(1, len(pos)))})",
        f"- category correct: {sum(r['category_ok'] for r in det)}/{len(pos)} "
        f"({_pct(sum(r['category_ok'] for r in det) / max(1, len(pos)))})",
        "",
        "Retrieval (Table 4 layout: images whose true model ranks k-th; over all images with an object)",
        "",
        "| scorer | rank 1 | rank 2 | rank 3 | rank 4 | rank 5 | top-1 | top-3 | top-5 |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for s in Scorer:
        ranks = [r["rank"][s.value] for r in det if r["rank"][s.value] is not None]
        counts = [sum(1 for x in ranks if x == k) for k in range(1, 6)]
        cum = np.cumsum(counts)
        n = max(1, len(pos))
        lines.append(f"| {s.value.upper()} | " + " | ".join(str(c) for c in counts)
                     + f" | {_pct(cum[0] / n)} | {_pct(cum[2] / n)} | {_pct(cum[4] / n)} |")
    lines += ["", "Rotation (Table 1 layout; error = geodesic distance, canonical frame, up to the true model's "
              "symmetry; a miss counts as 180)", "",
              "| category | n | Acc30 | MedErr (deg) |", "|---|---|---|---|"]
    by_cat = defaultdict(list)
    for r in pos:
        by_cat[r["gt"]["category"]].append(r.get("rot_err", 180.0))  # a miss counts as 180 deg
    accs, meds = [], []
    for c in sorted(by_cat):
        e = np.array(by_cat[c])
        accs.append(np.mean(e < 30))
        meds.append(np.median(e))
        lines.append(f"| {c} | {len(e)} | {_pct(accs[-1])} | {meds[-1]:.2f} |")
    all_e = np.array([x for v in by_cat.values() for x in v]) if by_cat else np.zeros(1)
    lines.append(f"| All Classes | {len(all_e)} | {_pct(np.mean(accs) if accs else 0)} | {np.mean(meds) if meds else 0:.2f} |")
    lines.append(f"| All Samples | {len(all_e)} | {_pct(np.mean(all_e < 30))} | {np.median(all_e):.2f} |")
    if det:
        iou = np.array([r["mask_iou"] for r in det])
        trel = np.array([r["t_rel"] for r in det])
        tabs = np.array([r["t_err"] for r in det])
        adds = np.array([r["add_s"] for r in det])
        plain = np.array([r["rot_err_plain"] for r in det])
        lines += ["", "Alignment (detected objects, client K)", "",
                  f"- projected-mask IoU vs ground-truth mask: median {np.median(iou):.3f}, "
                  f"> 0.7 for {_pct(np.mean(iou > 0.7))}, >= 0.85 for {_pct(np.mean(iou >= 0.85))}",
                  f"- ADD-S < 10 % of the diameter: {_pct(np.mean(adds < 0.1))} (median ADD-S {np.median(adds):.3f} "
                  f"diameters); of images with an object: {_pct(np.sum(adds < 0.1) / max(1, len(pos)))}",
                  f"- rotation error ignoring symmetry: median {np.median(plain):.1f} deg "
                  f"(with it: {np.median([r['rot_err'] for r in det]):.1f})",
                  f"- translation error: median {np.median(tabs):.3f} m, median {_pct(np.median(trel))} of the "
                  f"distance, p90 {_pct(np.quantile(trel, 0.9))}"]
    if det:
        conf = np.array([r["confidence"] for r in det])
        ok = np.array([r["cad_ok"] for r in det])
        lines += ["", "Calibration: the answer's `confidence` vs how often its model is right", "",
                  "| confidence | objects | right model |", "|---|---|---|"]
        for lo, hi in ((0.0, 0.25), (0.25, 0.5), (0.5, 0.75), (0.75, 1.01)):
            sel = (conf >= lo) & (conf < hi)
            if sel.any():
                lines.append(f"| {lo:.2f}-{min(hi, 1.0):.2f} | {sel.sum()} | {_pct(ok[sel].mean())} |")
    lines += ["", "Latency per image (ms)", "", "| stage | p50 | p95 |", "|---|---|---|"]
    for stage in ["decode", "detect", "pose", "retrieve", "fit", "total"]:
        v = np.array([r["timings"].get(stage, 0.0) for r in records])
        lines.append(f"| {stage} | {np.percentile(v, 50):.1f} | {np.percentile(v, 95):.1f} |")
    return "\n".join(lines)


def run_bench(set_dir: Path, limit: int | None = None, overlays: int = 8, hints: str = "none",
              feature_kind: str | None = None, detector: str | None = None, prior: bool = True,
              overrides: dict | None = None, records_path: Path | None = None) -> str:
    """feature_kind: run with the render cache of another local feature (built first if missing);
    detector: net / maskrcnn / classical instead of CADPOSE_DETECTOR; prior=False: full rotation
    search even when the rotation network is there; records_path: also write each photo's record
    there (JSON lines: ranks, category, box IoU, errors, timings), to compare two runs photo by photo."""
    from dataclasses import replace

    from app.settings import get_settings
    from cad_store.cache import CacheParams, RenderCache
    from workers.config import DEFAULT_CONFIG

    s = get_settings()
    if detector is not None:
        s = s.model_copy(update={"detector": detector})
    cache = None
    if feature_kind is not None:
        from cad_store.cache_build import build_missing
        from cad_store.catalog import Catalog

        params = CacheParams(feature_kind=feature_kind)
        build_missing(Catalog.from_settings(s), s.cache_dir, params=params)
        cache = RenderCache(s.cache_dir, params)
    config = replace(DEFAULT_CONFIG, pose_prior=prior, **(overrides or {}))
    pipeline = Pipeline(settings=s, cache=cache, config=config)
    out = evaluate(Path(set_dir), pipeline=pipeline, limit=limit, overlays=overlays, hints=hints)
    if records_path is not None:
        write_records(out["records"], Path(records_path))
    head = (f"hints: {hints}, detector: {pipeline.detector.version}, rotation: {pipeline.model_versions()['pose']}"
            + (f", features: {feature_kind}" if feature_kind else "")
            + (f", config: {overrides}" if overrides else ""))
    return head + "\n" + tables(out["records"]) + f"\n\nwall time: {out['seconds']:.0f} s"
