"""`cadpose bench pose`: the rotation network alone on the yardstick, in the paper's Table 1 /
Table 10 layout: Acc30 (share of objects whose rotation error is below 30 degrees) and MedErr
(median geodesic error, degrees) per category, "All Classes" (mean over categories) and
"All Samples" (over objects). Crops come from the ground-truth boxes, so the detector's errors
are not counted here; latency is per crop (crop + network), batch 1. Errors are reported as the
paper counts them and, with the models' symmetries, up to each model's symmetry. The network's
category head is scored too (share of crops whose most likely category is the object's): the
pipeline searches the categories it and the detector name, so a wrong one loses the model.
"""
from __future__ import annotations

import time
from pathlib import Path

import cv2
import numpy as np

from cad_store.frames import geodesic_deg, view_rotation
from cad_store.symmetry import NO_SYMMETRY, Symmetry, symmetric_geodesic_deg
from workers.bench.make import load_test_set


def _summary(errs: dict[str, list[float]]) -> dict:
    """category -> errors (deg) -> Acc30 / MedErr per category, All Classes, All Samples."""
    per = {c: (float(np.mean(np.array(v) < 30)), float(np.median(v)), len(v)) for c, v in sorted(errs.items())}
    every = np.concatenate([np.array(v) for v in errs.values()])
    return {
        "per_category": per,
        "all_classes": (float(np.mean([p[0] for p in per.values()])), float(np.mean([p[1] for p in per.values()]))),
        "all_samples": (float(np.mean(every < 30)), float(np.median(every))),
    }


def evaluate_pose(test_set_dir: Path, stages: dict, limit: int | None = None,
                  symmetries: dict[str, Symmetry] | None = None) -> dict:
    """stages: name -> PoseNetStage; symmetries: cad_id -> the model's rotational symmetry (from
    the render cache), to score each rotation also up to it (a bottle's azimuth is undefined: the
    paper's table counts it, a user cannot see it).
    -> {name: {"plain": summary, "symmetric": summary or None, "latency_ms_p50", "n",
    "category_acc": share of crops the category head names right, or None without one}}."""
    records = [r for r in load_test_set(Path(test_set_dir))[:limit] if r["objects"]]
    results = {}
    for name, stage in stages.items():
        plain: dict[str, list[float]] = {}
        sym: dict[str, list[float]] = {}
        lat, named = [], []
        for r in records:
            rgb = cv2.cvtColor(cv2.imread(str(r["path"])), cv2.COLOR_BGR2RGB)
            for o in r["objects"]:
                t = time.perf_counter()
                prior = stage.predict(rgb, o["bbox"])
                lat.append((time.perf_counter() - t) * 1000)
                R_est = view_rotation(*prior.angles)
                R_gt = view_rotation(o["azimuth"], o["elevation"], o["inplane"])
                plain.setdefault(o["category"], []).append(geodesic_deg(R_est, R_gt))
                if prior.category_probs:  # None: a network without a category head
                    named.append(max(prior.category_probs, key=prior.category_probs.get) == o["category"])
                if symmetries is not None:
                    s = symmetries.get(o["cad_id"], NO_SYMMETRY)
                    sym.setdefault(o["category"], []).append(symmetric_geodesic_deg(R_est, R_gt, s))
        results[name] = {
            "plain": _summary(plain), "symmetric": _summary(sym) if symmetries is not None else None,
            "latency_ms_p50": float(np.percentile(lat, 50)), "n": int(sum(len(v) for v in plain.values())),
            "category_acc": float(np.mean(named)) if named else None,
        }
    return results


def format_pose_table(results: dict) -> str:
    """Rows = networks, columns = categories + All Classes + All Samples; Acc30 then MedErr, as
    the paper counts them, then up to each model's symmetry when that was measured."""
    lines = []
    for kind, title in (("plain", ""), ("symmetric", ", up to the model's symmetry")):
        runs = {n: r[kind] | {"ms": r["latency_ms_p50"]} for n, r in results.items() if r.get(kind)}
        if not runs:
            continue
        cats = sorted({c for r in runs.values() for c in r["per_category"]})
        head = "| network | " + " | ".join(cats) + " | All Classes | All Samples | ms/crop |"
        sep = "|" + "---|" * (len(cats) + 4)
        for metric, k in (("Acc30 (%)", 0), ("MedErr (deg)", 1)):
            lines += [f"**{metric}{title}**", "", head, sep]
            scale = 100 if k == 0 else 1
            for name, r in runs.items():
                cells = [f"{r['per_category'][c][k] * scale:.1f}" if c in r["per_category"] else "-" for c in cats]
                lines.append(f"| {name} | " + " | ".join(cells) + f" | {r['all_classes'][k] * scale:.1f} | "
                             f"{r['all_samples'][k] * scale:.1f} | {r['ms']:.1f} |")
            lines.append("")
    heads = [f"{name} {r['category_acc'] * 100:.1f} %" for name, r in results.items() if r.get("category_acc") is not None]
    if heads:
        lines += ["category head right: " + ", ".join(heads), ""]
    n = next(iter(results.values()))["n"] if results else 0
    return "\n".join(lines) + f"objects: {n}"
