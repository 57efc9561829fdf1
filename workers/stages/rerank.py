"""The fused scorer: candidates re-ranked by render-and-compare, fused with the feature evidence.

SM-AT / SM-NI judge a candidate by the local features of one cached view. The fused scorer also
asks how well the candidate explains the photo once placed and refined in 6-DoF
(workers/stages/refine.py): its silhouette IoU with the detected mask, and how its colour render
compares with the photo inside the mask. Each candidate gets a logistic score

    p = sigmoid(b + w . (refined_iou, sil_iou, log(1 + inliers), s_at, ncc, colour))

(the probability that it is the object's model; the weights are fitted on a tuning set rendered
with another seed: `cadpose bench fit-scorer`, docs/BENCHMARKS.md), reported after Platt scaling
(PipelineConfig.confidence_calibration) so that the answer's score is its calibrated confidence. Placing every candidate
would cost ~10 refinements, so only the `rerank_top` best by the cheap score (no render terms,
the silhouette IoU standing in for the refined one) are placed; the rest rank below them.
"""
from __future__ import annotations

import math
from dataclasses import replace
from typing import Callable

import numpy as np

from workers.stages.retrieve import CandidateScore

FEATURES = ("refined_iou", "sil_iou", "log_inliers", "s_at", "ncc", "colour")


def feature_vector(c: CandidateScore, placed: bool = True) -> np.ndarray:
    """The fused scorer's inputs; unplaced: the silhouette IoU for the refined one, no appearance."""
    refined = c.refined_iou if placed and c.refined_iou is not None else c.sil_iou
    ncc, colour = (c.ncc, c.colour) if placed else (0.0, 0.0)
    return np.array([refined, c.sil_iou, math.log1p(c.inliers), c.s_at, ncc, colour])


def logit(c: CandidateScore, weights, placed: bool = True) -> float:
    return float(weights[0] + np.dot(weights[1:], feature_vector(c, placed)))


def sigmoid(x: float) -> float:
    return 1.0 / (1.0 + math.exp(-x)) if x > -60 else 0.0


def probability(c: CandidateScore, weights, calibration=(1.0, 0.0), placed: bool = True) -> float:
    """The calibrated probability that c is right: sigmoid(a * logit + c) (Platt scaling)."""
    a, b = calibration
    return sigmoid(a * logit(c, weights, placed) + b)


def rerank(
    candidates: list[CandidateScore],
    place: Callable[[CandidateScore], CandidateScore],
    weights,
    top: int,
    calibration=(1.0, 0.0),
) -> list[CandidateScore]:
    """candidates: one per model (sil_iou, inliers, s_at set); place(c) fits and refines c and
    returns it with refined_iou, ncc and colour filled in. Returns the candidates ranked by the
    fused score (`fused`: the calibrated probability; the unplaced keep refined_iou None and rank
    below the placed)."""
    order = sorted(candidates, key=lambda c: -logit(c, weights, placed=False))
    placed = [place(c) for c in order[:top]]
    placed = sorted((replace(c, fused=probability(c, weights, calibration)) for c in placed), key=lambda c: -c.fused)
    floor = placed[-1].fused if placed else 1.0
    rest = [replace(c, fused=min(probability(c, weights, calibration, placed=False), floor)) for c in order[top:]]
    return placed + rest
