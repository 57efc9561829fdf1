"""`cadpose bench fit-scorer`: fit the fused scorer's weights on a tuning set.

Every image of the set (render it with another seed than the yardstick's) is run end to end with
every candidate placed and refined, so each candidate of the retrieved categories has all the
features of workers/stages/rerank.py. A logistic regression (Newton / IRLS, small L2) predicts
"this candidate is the object's model"; its weights go into PipelineConfig.fused_weights. A
second, one-dimensional logistic (Platt scaling) maps the chosen candidate's logit to the
probability that the answer is right: PipelineConfig.confidence_calibration. The report also
simulates rerank_top = 1..5 (how many candidates the worker places) on the same rows, so the
cost / accuracy trade-off is measured, not guessed. The rows are saved next to the set
(fit-scorer-rows.json); `--rows` refits from them without running the pipeline again.
"""
from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np

from app.schemas import EstimateOptions, Intrinsics, Scorer
from workers.bench.make import load_test_set
from workers.config import DEFAULT_CONFIG
from workers.stages.rerank import FEATURES, feature_vector, logit, probability, rerank
from workers.stages.retrieve import CandidateScore

ROWS_FILE = "fit-scorer-rows.json"


def collect(set_dir: Path, pipeline, limit: int | None = None) -> list[dict]:
    """Per image with a detection: its candidates' features (every one placed) and the truth."""
    from tqdm import tqdm

    pipeline.rank_all_scorers = True
    images = []
    for sample in tqdm(load_test_set(set_dir)[:limit], desc="fit-scorer", unit="img"):
        if not sample["objects"]:
            continue
        gt = sample["objects"][0]
        K = np.asarray(sample["K"], float)
        est = pipeline.estimate_detailed(Path(sample["path"]).read_bytes(), EstimateOptions(
            intrinsics=Intrinsics(fx=K[0, 0], fy=K[1, 1], cx=K[0, 2], cy=K[1, 2])))
        if not est.objects:
            continue
        images.append({"truth": gt["cad_id"], "candidates": [
            {k: getattr(c, k) for k in ROW_FIELDS} for c in est.objects[0].rankings[Scorer.fused]]})
    return images


# what a row keeps of a candidate: the inputs of rerank.feature_vector, unplaced and placed
ROW_FIELDS = ("cad_id", "inliers", "s_at", "rank_at", "sil_iou", "refined_iou", "ncc", "colour")
_PLACED = ("refined_iou", "ncc", "colour")


def _candidates(im: dict) -> tuple[list[CandidateScore], dict]:
    """A row's candidates as the worker holds them before placing, and what placing gives each."""
    unplaced = [CandidateScore(c["cad_id"], "", c["cad_id"], 0, 0.0, c["inliers"], c["s_at"], c["rank_at"], None,
                               sil_iou=c["sil_iou"]) for c in im["candidates"]]
    placed = {c["cad_id"]: {k: c[k] for k in _PLACED} for c in im["candidates"]}
    return unplaced, placed


def fit_logistic(X: np.ndarray, y: np.ndarray, l2: float = 1e-2, iters: int = 50) -> np.ndarray:
    """Newton / IRLS for p = sigmoid(X w); the bias column (0) is not penalised."""
    w = np.zeros(X.shape[1])
    P = np.eye(X.shape[1]) * l2
    P[0, 0] = 0.0
    for _ in range(iters):
        p = 1 / (1 + np.exp(-X @ w))
        g = X.T @ (p - y) + P @ w
        H = (X * (p * (1 - p))[:, None]).T @ X + P
        step = np.linalg.solve(H, g)
        w -= step
        if np.abs(step).max() < 1e-8:
            break
    return w


def choose(im: dict, w, top: int) -> tuple[CandidateScore, float]:
    """The worker's procedure (rerank: the `top` best by the cheap logit placed, the best placed
    one by the full logit) on a row -> (chosen candidate, its logit)."""
    unplaced, placed = _candidates(im)
    best = rerank(unplaced, lambda c: replace(c, **placed[c.cad_id]), w, top)[0]
    return best, logit(best, w)


def top1(images: list[dict], w, top: int) -> float:
    return float(np.mean([choose(im, np.asarray(w, float), top)[0].cad_id == im["truth"] for im in images]))


def fit(images: list[dict], top: int) -> tuple[np.ndarray, np.ndarray]:
    """-> (fused weights (b, w...), confidence calibration (a, c): p = sigmoid(a * logit + c))."""
    X, y = [], []
    for im in images:
        unplaced, placed = _candidates(im)
        X += [[1.0, *feature_vector(replace(c, **placed[c.cad_id]))] for c in unplaced]
        y += [c.cad_id == im["truth"] for c in unplaced]
    w = fit_logistic(np.array(X), np.array(y, float))
    chosen = [choose(im, w, top) for im in images]
    Z = np.array([[1.0, z] for _, z in chosen])
    ok = np.array([c.cad_id == im["truth"] for (c, _), im in zip(chosen, images)], float)
    c, a = fit_logistic(Z, ok)
    return w, np.array([a, c])


def report(images: list[dict], top: int) -> str:
    w, cal = fit(images, top)
    reach = sum(any(c["cad_id"] == im["truth"] for c in im["candidates"]) for im in images)
    lines = [f"images with a detection: {len(images)}; true model among the candidates: {reach}",
             f"candidate rows: {sum(len(im['candidates']) for im in images)}", "",
             f"fused_weights (b, {', '.join(FEATURES)}) = {tuple(round(float(v), 3) for v in w)}",
             f"confidence_calibration (a, c) = {tuple(round(float(v), 3) for v in cal)}", "",
             "| ranking on the tuning set | top-1 (of images with a detection) |", "|---|---|"]
    hit = np.mean([max(im["candidates"], key=lambda c: c["rank_at"])["cad_id"] == im["truth"] for im in images])
    lines.append(f"| SM-AT (s_AT * inliers) | {100 * hit:.1f} % |")
    for k, name in enumerate(FEATURES):
        one = np.zeros(len(FEATURES) + 1)
        one[k + 1] = 1.0
        lines.append(f"| {name} alone (every candidate placed) | {100 * top1(images, one, 99):.1f} % |")
    for k in (1, 2, 3, 4, 5, 99):
        lines.append(f"| fused, rerank_top = {k if k < 99 else 'all'} | {100 * top1(images, w, k):.1f} % |")
    # calibration of the answer's confidence at the chosen rerank_top
    lines += ["", f"| confidence (rerank_top = {top}) | images | right |", "|---|---|---|"]
    chosen = [choose(im, w, top) for im in images]
    p = np.array([probability(c, w, cal) for c, _ in chosen])
    ok = np.array([c.cad_id == im["truth"] for (c, _), im in zip(chosen, images)])
    for lo, hi in ((0, 0.25), (0.25, 0.5), (0.5, 0.75), (0.75, 1.01)):
        sel = (p >= lo) & (p < hi)
        if sel.any():
            lines.append(f"| {lo:.2f}-{min(hi, 1):.2f} | {sel.sum()} | {100 * ok[sel].mean():.0f} % |")
    return "\n".join(lines)


def run_fit_scorer(set_dir: Path, limit: int | None = None, from_rows: bool = False,
                   top: int = DEFAULT_CONFIG.rerank_top, rerank_renders: int = DEFAULT_CONFIG.rerank_renders,
                   overrides: dict | None = None) -> str:
    """rerank_renders: the candidates' refinement budget the weights are fitted for (the
    features depend on it, as on `overrides` of the retrieval settings); rows are kept per setting."""
    tag = "".join(f"-{k}{v}" for k, v in sorted((overrides or {}).items()))
    rows = Path(set_dir) / ROWS_FILE.replace(".json", f"-r{rerank_renders}{tag}.json")
    if from_rows:
        images = json.loads(rows.read_text())
    else:
        from workers.pipeline import Pipeline

        config = replace(DEFAULT_CONFIG, rerank_top=99, rerank_renders=rerank_renders, **(overrides or {}))
        images = collect(Path(set_dir), Pipeline(config=config), limit)
        rows.write_text(json.dumps(images))
    return f"rerank_renders = {rerank_renders}, config: {overrides or {}}\n" + report(images, top)
