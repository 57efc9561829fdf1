"""`cadpose bench fit-scorer`: fit the fused scorer's weights on a tuning set.

Every image of the set (render it with another seed than the yardstick's) is run end to end with
every candidate placed and refined, so each candidate of the retrieved categories has all the
features of workers/stages/rerank.py. A conditional logit (softmax over each image's candidates,
Newton, small L2) is fitted to pick the image's true model; its weights go into
PipelineConfig.fused_weights. A second logistic (Platt scaling) maps the chosen candidate's logit
and its softmax share among the placed candidates to the probability that the answer is right:
PipelineConfig.confidence_calibration. Rows from several tuning sets can be pooled (`--rows`
with more than one set). The report also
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
from workers.stages.rerank import APPEARANCE, FEATURES, feature_vector, log_shares, logit, rerank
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
_PLACED = ("refined_iou", *APPEARANCE)
ROW_FIELDS = ("cad_id", "inliers", "s_at", "rank_at", "sil_iou", "identity", *_PLACED)


def _candidates(im: dict) -> tuple[list[CandidateScore], dict]:
    """A row's candidates as the worker holds them before placing, and what placing gives each."""
    unplaced = [CandidateScore(c["cad_id"], "", c["cad_id"], 0, 0.0, c["inliers"], c["s_at"], c["rank_at"], None,
                               sil_iou=c["sil_iou"], identity=c["identity"]) for c in im["candidates"]]
    missing = set(ROW_FIELDS) - set(im["candidates"][0]) if im["candidates"] else set()
    if missing:  # rows saved by an older scorer: refitting on them would treat the new features as 0
        raise ValueError(f"fit-scorer rows lack {sorted(missing)}: collect them again (without --rows)")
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


def fit_conditional_logit(groups: list[tuple[np.ndarray, np.ndarray]], l2: float = 1e-2,
                          iters: int = 100) -> np.ndarray:
    """Newton for p(j | group) = softmax_j(X w) over each group's rows X (n_j, d), y (n_j,) 1 at
    the true row(s); groups without one carry no information and are skipped. Maximises the
    log-likelihood of the true row less l2 / 2 |w|^2; each Newton step is halved until the
    objective improves (a near-separating feature otherwise overshoots without end)."""
    groups = [(X, y) for X, y in groups if y.any()]
    d = groups[0][0].shape[1]

    def loss(w):
        return 0.5 * l2 * w @ w - sum(y @ log_shares(X @ w) / y.sum() for X, y in groups)

    w = np.zeros(d)
    f = loss(w)
    for _ in range(iters):
        g, H = l2 * w, l2 * np.eye(d)
        for X, y in groups:
            p = np.exp(log_shares(X @ w))
            m = p @ X
            g += m - y @ X / y.sum()
            H += (X * p[:, None]).T @ X - np.outer(m, m)
        step = np.linalg.solve(H, g)
        t = 1.0
        while t > 1e-6 and (f_new := loss(w - t * step)) > f:
            t /= 2
        if t <= 1e-6:
            break
        w, f = w - t * step, f_new
        if np.abs(t * step).max() < 1e-9:
            break
    return w


def choose(im: dict, w, top: int, calibration=None, extend_top: int = 0,
           extend_below: float = 0.0) -> tuple[CandidateScore, float, float, int]:
    """The worker's procedure (rerank: the `top` best by the cheap logit placed, more when the best
    placed one's calibrated probability is below extend_below, the best placed one by the full
    logit) on a row -> (chosen candidate, its logit, its log share among the placed, how many
    were placed)."""
    unplaced, placed = _candidates(im)
    cal = calibration if calibration is not None else (1.0, 0.0, 0.0, 0.0)
    ranked = rerank(unplaced, lambda c: replace(c, **placed[c.cad_id]), w, top, cal, extend_top, extend_below)
    n = sum(c.refined_iou is not None for c in ranked)
    z = np.array([logit(c, w) for c in ranked[:n]])
    return ranked[0], float(z[0]), float(log_shares(z)[0]), n


def top1(images: list[dict], w, top: int) -> float:
    return float(np.mean([choose(im, np.asarray(w, float), top)[0].cad_id == im["truth"] for im in images]))


def groups(images: list[dict]) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per image: every candidate's feature_vector (placed) and 1 for the true model."""
    out = []
    for im in images:
        unplaced, placed = _candidates(im)
        X = np.array([feature_vector(replace(c, **placed[c.cad_id])) for c in unplaced])
        out.append((X, np.array([c.cad_id == im["truth"] for c in unplaced], float)))
    return out


def fit(images: list[dict], top: int, extend_top: int = DEFAULT_CONFIG.rerank_extend_top,
        extend_below: float = DEFAULT_CONFIG.rerank_extend_below) -> tuple[np.ndarray, np.ndarray]:
    """-> (fused weights, one per FEATURES; confidence calibration (a, b, c, d):
    p = sigmoid(a * logit + b * log share + c + d * log n_placed)), the calibration fitted on the
    answers of the worker's procedure (top placed, extended while unsure). The extension's gate
    uses the calibration itself, so it is refitted a few times from no gate (top only)."""
    w = fit_conditional_logit(groups(images))
    cal = np.zeros(4)
    for k in range(3):
        chosen = [choose(im, w, top, cal, extend_top, extend_below if k else 0.0) for im in images]
        Z = np.array([[1.0, z, q, np.log(n)] for _, z, q, n in chosen])
        ok = np.array([c.cad_id == im["truth"] for (c, *_), im in zip(chosen, images)], float)
        c, a, b, d = fit_logistic(Z, ok)
        cal = np.array([a, b, c, d])
    return w, cal


def cross_validated_top1(images: list[dict], top: int, folds: int = 5, seed: int = 0,
                         extend_top: int = 0, extend_below: float = 0.0) -> float:
    """Top-1 with each image ranked by weights (and calibration, which the extension's gate
    uses) fitted on the other folds (held-out estimate)."""
    idx = np.random.default_rng(seed).permutation(len(images))
    hits = 0
    for part in np.array_split(idx, folds):
        held = set(part.tolist())
        w, cal = fit([images[i] for i in idx if i not in held], top)
        hits += sum(choose(images[i], w, top, cal, extend_top, extend_below)[0].cad_id == images[i]["truth"] for i in part)
    return hits / max(len(images), 1)


def report(images: list[dict], top: int) -> str:
    w, cal = fit(images, top)
    reach = sum(any(c["cad_id"] == im["truth"] for c in im["candidates"]) for im in images)
    lines = [f"images with a detection: {len(images)}; true model among the candidates: {reach}",
             f"candidate rows: {sum(len(im['candidates']) for im in images)}", "",
             f"fused_weights ({', '.join(FEATURES)}) = {tuple(round(float(v), 3) for v in w)}",
             f"confidence_calibration (a, b, c, d) = {tuple(round(float(v), 3) for v in cal)}", "",
             "| ranking on the tuning set | top-1 (of images with a detection) |", "|---|---|"]
    hit = np.mean([max(im["candidates"], key=lambda c: c["rank_at"])["cad_id"] == im["truth"] for im in images])
    lines.append(f"| SM-AT (s_AT * inliers) | {100 * hit:.1f} % |")
    for k, name in enumerate(FEATURES):
        one = np.zeros(len(FEATURES))
        one[k] = 1.0
        lines.append(f"| {name} alone (every candidate placed) | {100 * top1(images, one, 99):.1f} % |")
    for k in (1, 2, 3, 4, 5, 99):
        lines.append(f"| fused, rerank_top = {k if k < 99 else 'all'} | {100 * top1(images, w, k):.1f} % |")
    lines.append(f"| fused, rerank_top = {top}, 5-fold cross-validated | {100 * cross_validated_top1(images, top):.1f} % |")
    cv = cross_validated_top1(images, top, extend_top=DEFAULT_CONFIG.rerank_extend_top,
                              extend_below=DEFAULT_CONFIG.rerank_extend_below)
    lines.append(f"| fused, rerank_top = {top}, up to {DEFAULT_CONFIG.rerank_extend_top} below confidence "
                 f"{DEFAULT_CONFIG.rerank_extend_below}, 5-fold cross-validated | {100 * cv:.1f} % |")
    for below in (0.5, 0.8, 0.9):  # the worker's extension: more candidates placed while unsure
        ext = [choose(im, w, top, cal, DEFAULT_CONFIG.rerank_extend_top, below) for im in images]
        hit = np.mean([c.cad_id == im["truth"] for (c, *_), im in zip(ext, images)])
        more = np.mean([choose(im, w, top, cal)[0].fused < below for im in images])
        lines.append(f"| fused, rerank_top = {top}, up to {DEFAULT_CONFIG.rerank_extend_top} below confidence {below}"
                     f" ({100 * more:.0f} % of photos) | {100 * hit:.1f} % |")
    # calibration of the answer's confidence under the worker's procedure
    ext_top, ext_below = DEFAULT_CONFIG.rerank_extend_top, DEFAULT_CONFIG.rerank_extend_below
    lines += ["", f"| confidence (rerank_top = {top}, up to {ext_top} below {ext_below}) | images | right |", "|---|---|---|"]
    chosen = [choose(im, w, top, cal, ext_top, ext_below) for im in images]
    p = np.array([c.fused for c, *_ in chosen])
    ok = np.array([c.cad_id == im["truth"] for (c, *_), im in zip(chosen, images)])
    for lo, hi in ((0, 0.25), (0.25, 0.5), (0.5, 0.75), (0.75, 1.01)):
        sel = (p >= lo) & (p < hi)
        if sel.any():
            lines.append(f"| {lo:.2f}-{min(hi, 1):.2f} | {sel.sum()} | {100 * ok[sel].mean():.0f} % |")
    return "\n".join(lines)


def run_fit_scorer(set_dirs: list[Path], limit: int | None = None, from_rows: bool = False,
                   top: int = DEFAULT_CONFIG.rerank_top, rerank_renders: int = DEFAULT_CONFIG.rerank_renders,
                   overrides: dict | None = None) -> str:
    """Fit on the rows of every set in set_dirs, pooled (each set's rows are collected unless
    from_rows). rerank_renders: the candidates' refinement budget the weights are fitted for (the
    features depend on it, as on `overrides` of the retrieval settings); rows are kept per setting."""
    tag = "".join(f"-{k}{v}" for k, v in sorted((overrides or {}).items()))
    images: list[dict] = []
    pipeline = None
    for set_dir in map(Path, set_dirs):
        rows = set_dir / ROWS_FILE.replace(".json", f"-r{rerank_renders}{tag}.json")
        if from_rows:
            images += json.loads(rows.read_text())
            continue
        if pipeline is None:
            from workers.pipeline import Pipeline

            config = replace(DEFAULT_CONFIG, rerank_top=99, rerank_renders=rerank_renders, **(overrides or {}))
            pipeline = Pipeline(config=config)
        got = collect(set_dir, pipeline, limit)
        rows.write_text(json.dumps(got))
        images += got
    sets = ", ".join(str(d) for d in set_dirs)
    return f"sets: {sets}; rerank_renders = {rerank_renders}, config: {overrides or {}}\n" + report(images, top)
