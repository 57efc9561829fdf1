"""`cadpose bench identity`: the identity cue alone (workers/stages/identify.py) on a test set.

For every image with an object, the detection is embedded as the pipeline embeds it (masked crop,
mirror-averaged) twice: from the ground-truth box and mask, and from the detector's first
detection (its box and mask). Each is ranked over every model of the bank. The report gives
top-1 / top-5 over all models, top-1 among the true category's models (the near-twin question),
and the category with the most probability summed over its models.
"""
from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import cv2
import numpy as np

from workers.bench.make import load_test_set
from workers.stages.decode import decode_image
from workers.stages.identify import summed_by_category


def _scores(lp: dict[str, float], truth: str, category_of: dict[str, str]) -> dict:
    ranked = sorted(lp, key=lambda c: -lp[c])
    cat = category_of[truth]
    per_cat = summed_by_category(lp, category_of)
    return {"top1": ranked[0] == truth, "top5": truth in ranked[:5],
            "in_category": max((c for c in lp if category_of[c] == cat), key=lp.get) == truth,
            "category": max(per_cat, key=per_cat.get) == cat}


def evaluate_identity(set_dir: Path, pipeline, limit: int | None = None) -> dict:
    """-> {"gt": [per-image scores], "detected": [...], "category": [true category, ...], "missed": n}."""
    from tqdm import tqdm

    if pipeline.identity is None or pipeline.identity.identifier is None:
        raise RuntimeError("the identity cue is off (no rotation network, or PipelineConfig.identity false)")
    ident, net = pipeline.identity.identifier, pipeline.pose_net
    category_of = {c: m.category for c, m in pipeline.cache.models.items()}
    out = {"gt": [], "detected": [], "category": [], "missed": 0}
    for sample in tqdm(load_test_set(set_dir)[:limit], desc="bench identity", unit="img"):
        if not sample["objects"] or sample["objects"][0]["cad_id"] not in ident.cad_ids:
            continue
        gt = sample["objects"][0]
        data = Path(sample["path"]).read_bytes()
        img = decode_image(data, pipeline.settings)
        rgb = cv2.cvtColor(cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
        mask = cv2.imread(str(sample["mask_path"]), 0) > 0
        out["gt"].append(_scores(ident.log_probs(net.embed_detection(rgb, gt["bbox"], mask)), gt["cad_id"], category_of))
        out["category"].append(gt["category"])
        found = pipeline.detector.detect(img.rgb, max_objects=1)
        if found:
            e = net.embed_detection(img.rgb, found[0].bbox, found[0].mask)
            out["detected"].append(_scores(ident.log_probs(e), gt["cad_id"], category_of))
        else:
            out["detected"].append(None)
            out["missed"] += 1
    return out


def _pct(rows: list, key: str) -> str:
    rows = [r for r in rows if r is not None]
    return f"{100 * np.mean([r[key] for r in rows]):.1f} %" if rows else "-"


def identity_table(res: dict, n_models: int) -> str:
    lines = [f"images with an object: {len(res['gt'])}; models in the bank: {n_models}; "
             f"detector found nothing in {res['missed']}", "",
             "| crop | top-1 of all models | top-5 | top-1 in the true category | category |",
             "|---|---|---|---|---|"]
    for name, key in (("ground-truth box and mask", "gt"), ("detector's box and mask", "detected")):
        rows = res[key]
        lines.append(f"| {name} | {_pct(rows, 'top1')} | {_pct(rows, 'top5')} | {_pct(rows, 'in_category')} "
                     f"| {_pct(rows, 'category')} |")
    lines += ["", "| category | n | top-1, ground truth | top-1, detected | in category, detected |", "|---|---|---|---|---|"]
    by_cat = defaultdict(list)
    for k, c in enumerate(res["category"]):
        by_cat[c].append(k)
    for c in sorted(by_cat):
        gt = [res["gt"][k] for k in by_cat[c]]
        det = [res["detected"][k] for k in by_cat[c]]
        lines.append(f"| {c} | {len(gt)} | {_pct(gt, 'top1')} | {_pct(det, 'top1')} | {_pct(det, 'in_category')} |")
    return "\n".join(lines)
