"""`cadpose bench pose`: the rotation network alone on the yardstick, in the paper's Table 1 /
Table 10 layout: Acc30 (share of objects whose rotation error is below 30 degrees) and MedErr
(median geodesic error, degrees) per category, "All Classes" (mean over categories) and
"All Samples" (over objects). Crops come from the ground-truth boxes, so the detector's errors
are not counted here; latency is per crop (crop + network), batch 1.
"""
from __future__ import annotations

import time
from pathlib import Path

import cv2
import numpy as np

from cad_store.frames import geodesic_deg, view_rotation
from workers.bench.make import load_test_set


def evaluate_pose(test_set_dir: Path, stages: dict, limit: int | None = None) -> dict:
    """stages: name -> PoseNetStage. -> {name: {"per_category": {c: (acc30, mederr, n)}, ...}}."""
    records = [r for r in load_test_set(Path(test_set_dir))[:limit] if r["objects"]]
    results = {}
    for name, stage in stages.items():
        errs: dict[str, list[float]] = {}
        lat = []
        for r in records:
            rgb = cv2.cvtColor(cv2.imread(str(r["path"])), cv2.COLOR_BGR2RGB)
            for o in r["objects"]:
                t = time.perf_counter()
                prior = stage.predict(rgb, o["bbox"])
                lat.append((time.perf_counter() - t) * 1000)
                a, e, i = prior.angles
                err = geodesic_deg(view_rotation(a, e, i), view_rotation(o["azimuth"], o["elevation"], o["inplane"]))
                errs.setdefault(o["category"], []).append(err)
        per = {c: (float(np.mean(np.array(v) < 30)), float(np.median(v)), len(v)) for c, v in sorted(errs.items())}
        every = np.concatenate([np.array(v) for v in errs.values()])
        results[name] = {
            "per_category": per,
            "all_classes": (float(np.mean([p[0] for p in per.values()])), float(np.mean([p[1] for p in per.values()]))),
            "all_samples": (float(np.mean(every < 30)), float(np.median(every))),
            "latency_ms_p50": float(np.percentile(lat, 50)), "n": int(len(every)),
        }
    return results


def format_pose_table(results: dict) -> str:
    """Rows = networks, columns = categories + All Classes + All Samples; Acc30 then MedErr."""
    cats = sorted({c for r in results.values() for c in r["per_category"]})
    head = "| network | " + " | ".join(cats) + " | All Classes | All Samples | ms/crop |"
    sep = "|" + "---|" * (len(cats) + 4)
    lines = []
    for metric, k, fmt in (("Acc30 (%)", 0, "{:.1f}"), ("MedErr (deg)", 1, "{:.1f}")):
        lines += [f"**{metric}**", "", head, sep]
        for name, r in results.items():
            scale = 100 if k == 0 else 1
            cells = [fmt.format(r["per_category"][c][k] * scale) if c in r["per_category"] else "-" for c in cats]
            lines.append(f"| {name} | " + " | ".join(cells) + f" | {fmt.format(r['all_classes'][k] * scale)} | "
                         f"{fmt.format(r['all_samples'][k] * scale)} | {r['latency_ms_p50']:.1f} |")
        lines.append("")
    n = next(iter(results.values()))["n"] if results else 0
    return "\n".join(lines) + f"objects: {n}"
