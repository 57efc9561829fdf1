"""Eq. 32: does a better pose estimate rank the true CAD model higher? (Section 4.4, Tables 7-8)."""
from __future__ import annotations

from collections import defaultdict

import numpy as np

QUALITY_CLASSES = ("Better", "Same or similar", "Worse")
BAD_POSE_DEG = 45.0  # pose differences above this count as "Bad" and are excluded


def rank_difference(rank_conventional: int, rank_proposed: int) -> int:
    """s_corr,i = r_i,conventional - r_i,proposed (positive: the proposed pose ranks the true model higher)."""
    return int(rank_conventional) - int(rank_proposed)


def quality_class(err_conventional: float, err_proposed: float, same_within: float = 5.0) -> str | None:
    """Qualitative class of the proposed pose vs the conventional one; None = "Bad" (excluded)."""
    if min(err_conventional, err_proposed) > BAD_POSE_DEG:
        return None
    d = err_conventional - err_proposed
    return "Same or similar" if abs(d) <= same_within else ("Better" if d > 0 else "Worse")


def correlation_table(rows) -> dict[str, dict]:
    """rows: (class, rank_conventional, rank_proposed) -> {class: {n, mean_s_corr}}."""
    groups: dict[str, list[int]] = defaultdict(list)
    for cls, rc, rp in rows:
        groups[cls].append(rank_difference(rc, rp))
    return {c: {"n": len(v), "mean_s_corr": float(np.mean(v))} for c, v in groups.items()}


def correlate_estimators(set_dir, limit: int | None = None, scorer: str = "sm-at",
                         weights: tuple[str, str] | None = None) -> str:
    """Table 7 layout for two rotation estimators of this pipeline, end to end on the same images
    (images where either misses the object are left out). Without weights: the silhouette search
    alone ("conventional") vs the search guided by the rotation network's prior ("proposed").
    With weights (A, B): the prior of PoseNet A (e.g. the baseline variant) vs that of B (e.g. the
    proposed one), as the paper compares PoseContrast with its network."""
    from dataclasses import replace
    from pathlib import Path

    from workers.bench.run import evaluate
    from workers.config import DEFAULT_CONFIG
    from workers.pipeline import Pipeline
    from workers.stages.pose_net import PoseNetStage

    if weights is None:
        pipeline = Pipeline(config=replace(DEFAULT_CONFIG, pose_prior=False))
        conventional = {r["file"]: r for r in evaluate(Path(set_dir), pipeline, limit)["records"]}
        pipeline.config = replace(DEFAULT_CONFIG, pose_prior=True)
        names = ("silhouette search", "with the rotation network's prior")
    else:
        pipeline = Pipeline(config=replace(DEFAULT_CONFIG, pose_prior=True))
        pipeline.pose_net = PoseNetStage(weights[0], device=pipeline.settings.device)
        conventional = {r["file"]: r for r in evaluate(Path(set_dir), pipeline, limit)["records"]}
        pipeline.pose_net = PoseNetStage(weights[1], device=pipeline.settings.device)
        names = tuple(f"the prior of {Path(w).name}" for w in weights)
    proposed = {r["file"]: r for r in evaluate(Path(set_dir), pipeline, limit)["records"]}
    rows, bad, missing = [], 0, 0
    for f, rc in conventional.items():
        rp = proposed.get(f)
        if rp is None or "rot_err" not in rc or "rot_err" not in rp:
            missing += rc["gt"] is not None
            continue
        if rc["rank"][scorer] is None or rp["rank"][scorer] is None:
            missing += 1
            continue
        cls = quality_class(rc["rot_err"], rp["rot_err"])
        if cls is None:
            bad += 1
            continue
        rows.append((cls, rc["rank"][scorer], rp["rank"][scorer]))
    table = correlation_table(rows)
    lines = [f"conventional: {names[0]}; proposed: {names[1]}; ranks under {scorer}",
             "", "| pose quality (proposed vs conventional) | images | mean s_corr (Eq. 32) |", "|---|---|---|"]
    for c in QUALITY_CLASSES:
        if c in table:
            lines.append(f"| {c} | {table[c]['n']} | {table[c]['mean_s_corr']:+.2f} |")
    lines.append(f"\nexcluded: {bad} with both poses over {BAD_POSE_DEG:.0f} deg (\"Bad\"), "
                 f"{missing} where a run missed the object or its category")
    return "\n".join(lines)
