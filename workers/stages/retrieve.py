"""Retrieve stage: rank the category's CAD models by SM-AT or SM-NI (PAPER.md, Eqs. 16-24).

The background-removed object crop (bbox-normalised to F x F, like the templates) is matched
against each candidate's cached rendering at the chosen views; local features + RANSAC give the
affine A = [[a1, a2, tx], [a3, a4, ty]] (Eq. 16) and its inlier count.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from app.schemas import PAPER_SCORERS, Scorer
from cad_store import bins
from cad_store.cache import RenderCache
from cad_store.features import Features, extract, match
from cad_store.views import bbox_crop_affine, warp
from workers.config import PipelineConfig
from workers.stages.pose import RotationHypothesis, distinct_views


# --- the paper's formulas (pure) -------------------------------------------------------------
def affine_scale(A: np.ndarray) -> float:
    """Eq. 19: S = sqrt((a1^2 + a4^2) / 2) of the 2x2 part A_sim (Eq. 17)."""
    return math.sqrt((A[0, 0] ** 2 + A[1, 1] ** 2) / 2.0)


def rotation_error(A: np.ndarray) -> float:
    """Eqs. 20-22: e_rot = sum |A_sim / S - I| over the four entries (reading: L1 of E)."""
    A_sim = np.asarray(A, dtype=np.float64)[:2, :2]
    S = affine_scale(A_sim)
    if S <= 0:
        return math.inf
    E = A_sim / S - np.eye(2)
    return float(np.abs(E).sum())


def s_at(e_rot: float) -> float:
    """Eq. 23: s_AT = 1 - 2 (sigmoid(e_rot) - 1/2); 1 at e_rot = 0, tends to 0 (reading)."""
    if not math.isfinite(e_rot):
        return 0.0
    return 1.0 - 2.0 * (1.0 / (1.0 + math.exp(-e_rot)) - 0.5)


def rank_at(A: np.ndarray, n_inliers: int) -> float:
    """Eq. 24: Rank_AT = s_AT * N_inlier (higher is better)."""
    return s_at(rotation_error(A)) * n_inliers


# --- the stage -----------------------------------------------------------------------------------
@dataclass(frozen=True)
class Query:
    """The photo's object as the retrieve stage sees it (F x F bbox-normalised crop)."""

    gray: np.ndarray  # (F, F) uint8, background set to 0
    mask: np.ndarray  # (F, F) bool
    features: Features


@dataclass(frozen=True)
class CandidateScore:
    cad_id: str
    category: str
    name: str
    view: int
    inplane: float
    inliers: int
    s_at: float
    rank_at: float
    affine: np.ndarray | None  # (2, 3) query crop -> rotated template crop
    sil_iou: float = 0.0  # the model's best silhouette IoU in the rotation search
    identity: float = 0.0  # log p(this model | the crop), the identity cue (workers/stages/identify.py); 0: unknown
    refined_iou: float | None = None  # silhouette IoU after fit + refine (fused scorer's top candidates)
    ncc: float = 0.0  # ... gray-level correlation of its colour render with the photo
    colour: float = 0.0  # ... per-pixel chromaticity agreement in (0, 1]
    lab: float = 0.0  # ... per-pixel Lab (a, b) agreement in (0, 1]
    hog: float = 0.0  # ... cosine of the gradient-orientation histograms
    hist: float = 0.0  # ... hue / saturation histogram intersection
    fused: float = 0.0  # fused scorer: probability that this is the object's model
    start: str = "feature"  # which rotation its placement started from (config.place_starts)

    def score(self, scorer: Scorer) -> float:
        if scorer == Scorer.fused:
            return self.fused
        return self.rank_at if scorer == Scorer.sm_at else float(self.inliers)


def make_query(rgb: np.ndarray, mask: np.ndarray, bbox, size: int, feature_kind: str) -> Query:
    """rgb (H, W, 3) uint8 work image, mask (H, W) bool, bbox in work pixels -> Query."""
    M = bbox_crop_affine(bbox, size)
    gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    g = warp(gray, M, size, cv2.INTER_AREA)
    m = warp(mask.astype(np.uint8), M, size, cv2.INTER_NEAREST) > 0
    g = np.where(m, g, 0).astype(np.uint8)
    return Query(g, m, extract(g, m, feature_kind))


def _rotate_points(xy: np.ndarray, angle_deg: float, size: int) -> np.ndarray:
    """Apply Rz(angle) (image coords, y down) about the crop centre to (N, 2) points."""
    t = np.deg2rad(angle_deg)
    c, s = np.cos(t), np.sin(t)
    centre = (size - 1) / 2.0
    p = xy - centre
    return np.stack([c * p[:, 0] - s * p[:, 1], s * p[:, 0] + c * p[:, 1]], axis=1) + centre


def score_pair(
    query: Features, template: Features, inplane: float, size: int, config: PipelineConfig
) -> tuple[int, np.ndarray | None]:
    """Match and fit A (Eq. 16) from query crop points to template points rotated by in-plane."""
    qi, ti = match(query, template, config.ratio_test)
    if len(qi) < max(3, config.min_inliers):
        return 0, None
    src = query.xy[qi].astype(np.float32)
    dst = _rotate_points(template.xy[ti].astype(np.float64), inplane, size).astype(np.float32)
    A, inl = cv2.estimateAffine2D(
        src, dst, method=cv2.RANSAC, ransacReprojThreshold=config.ransac_threshold_frac * size,
        maxIters=config.ransac_iters, confidence=0.99, refineIters=config.ransac_refine_iters,
    )
    if A is None or inl is None:
        return 0, None
    n = int(inl.sum())
    return (n, A) if n >= config.min_inliers else (0, None)


def retrieve(
    query: Query,
    hypotheses: list[RotationHypothesis],
    cache: RenderCache,
    categories: list[str],
    config: PipelineConfig,
) -> dict[Scorer, list[CandidateScore]]:
    """Every model of `categories`, scored at the chosen views and their neighbours.

    Returns, for each of the paper's scorers, one entry per model (its best view under that
    scorer), best first.
    """
    size = cache.params.crop_size
    chosen = distinct_views([h for h in hypotheses if h.category in categories], config.hypotheses)
    views: dict[int, float] = {}
    for h in chosen:  # view -> in-plane angle of the hypothesis it came from
        for v in bins.neighbours(h.view, config.neighbour_radius):
            views.setdefault(v, h.inplane)
    ranked: dict[Scorer, list[CandidateScore]] = {s: [] for s in PAPER_SCORERS}
    for category in categories:
        for model in cache.category_models(category):
            best: dict[Scorer, CandidateScore] = {}
            for v, inplane in views.items():
                n, A = score_pair(query.features, model.features(v), inplane, size, config)
                sat = s_at(rotation_error(A)) if A is not None else 0.0
                cand = CandidateScore(model.cad_id, category, model.name, v, inplane, n, sat, sat * n, A)
                for s in PAPER_SCORERS:
                    if s not in best or cand.score(s) > best[s].score(s):
                        best[s] = cand
            for s, c in best.items():
                ranked[s].append(c)
    for s in PAPER_SCORERS:
        ranked[s].sort(key=lambda c: (-c.score(s), -c.inliers))
    return ranked


def category_evidence(
    query: Query, hypotheses: list[RotationHypothesis], cache: RenderCache, config: PipelineConfig
) -> list[tuple[str, float]]:
    """Categories ranked by their best SM-AT score over every model at its own best silhouette
    views (no neighbours: a cheap check, about two feature matches per model)."""
    best: dict[str, float] = {}
    for c in own_view_candidates(query, hypotheses, cache, sorted({h.category for h in hypotheses}), config):
        best[c.category] = max(best.get(c.category, 0.0), c.rank_at)
    return sorted(best.items(), key=lambda kv: -kv[1])


def own_view_candidates(
    query: Query, hypotheses: list[RotationHypothesis], cache: RenderCache, categories: list[str],
    config: PipelineConfig,
) -> list[CandidateScore]:
    """One candidate per model of `categories`, scored by SM-AT at its own best silhouette views
    only (config.own_views, no neighbours)."""
    size = cache.params.crop_size
    per_model: dict[str, list[RotationHypothesis]] = {}
    for h in hypotheses:
        if h.category in categories and len(per_model.setdefault(h.cad_id, [])) < config.own_views:
            per_model[h.cad_id].append(h)
    out = []
    for cad_id, hs in per_model.items():
        model = cache.models[cad_id]
        best = None
        for h in hs:
            n, A = score_pair(query.features, model.features(h.view), h.inplane, size, config)
            sat = s_at(rotation_error(A)) if A is not None else 0.0
            cand = CandidateScore(cad_id, model.category, model.name, h.view, h.inplane, n, sat, sat * n, A)
            if best is None or cand.rank_at > best.rank_at:
                best = cand
        out.append(best)
    return out
