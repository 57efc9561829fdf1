"""`cadpose bench search`: the rotation search (workers/stages/pose.py) alone, full vs the
rotation network's prior, on the yardstick's true masks and categories.

[pose-network] asks the prior to match fewer cached renderings than the full search at no loss.
The network runs in both settings (it also names the category and gives the identity cue), so
what the prior changes is the search: all 288 views of every candidate model at every in-plane
angle, or the prior's views near its in-plane angle. Each object's search is timed both ways
(best of `repeats`, so the machine's hiccups do not count) on the work image's true mask, and its
best hypothesis scored: rotation error up to the model's symmetry (Acc30 / MedErr) and whether
its model is the true one. Retrieval top-1 end to end is `bench run` with and without
`--no-prior`.
"""
from __future__ import annotations

import time
from pathlib import Path

import cv2
import numpy as np

from cad_store.frames import view_rotation
from cad_store.symmetry import NO_SYMMETRY, symmetric_geodesic_deg
from workers.bench.make import load_test_set
from workers.stages.decode import decode_image
from workers.stages.pose import estimate_rotation


def _timed(fn, repeats: int):
    best, out = float("inf"), None
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        best = min(best, (time.perf_counter() - t) * 1000)
    return out, best


def evaluate_search(set_dir: Path, pipeline, limit: int | None = None, repeats: int = 3) -> dict:
    """-> {"full": rows, "prior": rows, "gated": share of objects whose prior was confident}; a row
    per object: ms, rotation error (deg, up to symmetry), right model, prior used."""
    from tqdm import tqdm

    cfg, net, cache = pipeline.config, pipeline.pose_net, pipeline.cache
    if net is None:
        raise RuntimeError("bench search compares the rotation network's prior with the full search: it needs the network")
    rows = {"full": [], "prior": []}
    for sample in tqdm(load_test_set(set_dir)[:limit], desc="bench search", unit="img"):
        if not sample["objects"]:
            continue
        gt = sample["objects"][0]
        img = decode_image(Path(sample["path"]).read_bytes(), pipeline.settings)
        h, w = img.rgb.shape[:2]
        mask = cv2.resize((cv2.imread(str(sample["mask_path"]), 0) > 127).astype(np.uint8), (w, h),
                          interpolation=cv2.INTER_NEAREST) > 0
        pred = net.predict(img.rgb, img.box_to_work(gt["bbox"]), cfg.prior_top_bins, cfg.prior_radius, mirror=cfg.pose_net_mirror)
        confident = pred.mass >= cfg.prior_min_mass
        R_gt = view_rotation(gt["azimuth"], gt["elevation"], gt["inplane"])
        sym = cache.models[gt["cad_id"]].symmetry if gt["cad_id"] in cache.models else NO_SYMMETRY
        for name, prior in (("full", None), ("prior", pred if confident else None)):
            hyps, ms = _timed(lambda: estimate_rotation(mask, cache, [gt["category"]], cfg, prior), repeats)
            top = hyps[0] if hyps else None
            err = symmetric_geodesic_deg(view_rotation(top.azimuth, top.elevation, top.inplane), R_gt, sym) if top else 180.0
            rows[name].append({"ms": ms, "err": err, "model": bool(top and top.cad_id == gt["cad_id"]),
                               "prior": prior is not None})
    return {**rows, "gated": float(np.mean([r["prior"] for r in rows["prior"]])) if rows["prior"] else 0.0}


def search_table(res: dict) -> str:
    lines = ["| search | objects | ms p50 / p95 (best of repeats) | Acc30 of its best hypothesis | MedErr (deg) "
             "| best hypothesis' model right |", "|---|---|---|---|---|---|"]
    p50 = {}
    for name in ("full", "prior"):
        r = res[name]
        ms, err = np.array([x["ms"] for x in r]), np.array([x["err"] for x in r])
        p50[name] = float(np.median(ms))
        label = "full (all 288 views, every angle)" if name == "full" else "network prior (default)"
        lines.append(f"| {label} | {len(r)} | {np.median(ms):.2f} / {np.percentile(ms, 95):.2f} | "
                     f"{100 * np.mean(err < 30):.1f} % | {np.median(err):.1f} | "
                     f"{100 * np.mean([x['model'] for x in r]):.1f} % |")
    lines += ["", f"prior confident (used) for {100 * res['gated']:.1f} % of the objects; "
                  f"search p50 with the prior / full: {p50['prior'] / p50['full']:.2f}"]
    return "\n".join(lines)
