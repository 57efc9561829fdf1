"""The fused scorer: candidates re-ranked by render-and-compare, fused with the feature evidence.

SM-AT / SM-NI judge a candidate by the local features of one cached view. The fused scorer also
asks how well the candidate explains the photo once placed in 6-DoF (workers/stages/place.py):
its silhouette IoU with the detected mask, and how its colour render compares with the photo
inside the mask (workers/stages/refine.py appearance_scores). Each candidate gets a linear score

    z = w . (refined_iou, sil_iou, log(1 + inliers), s_at, identity, ncc, colour, lab, hog, hist)

and the object's model is the candidate with the highest z. The weights are those of a
conditional logit, p(candidate j | image) = softmax_j(z), fitted on a tuning set rendered with
another seed (`cadpose bench fit-scorer`, docs/BENCHMARKS.md): it is fitted to pick the right one
among an image's candidates, which is the decision made here (an independent per-candidate
logistic came 1-3 points lower). The answer's confidence is calibrated by a second logistic
(PipelineConfig.confidence_calibration, Platt scaling): sigmoid(a z + b log q + c + d log n), q
the candidate's softmax share among the n placed ones -- how well it explains the photo, and how
far ahead of the others it is. Placing every candidate would cost ~10 renders and comparisons,
so only the `rerank_top` best by the cheap score (no render terms, the silhouette IoU standing in
for the refined one) are placed, and more of them only when the best placed one is not yet
confident (`rerank_extend_below`); the rest rank below them.
"""
from __future__ import annotations

import math
from dataclasses import replace
from typing import Callable

import numpy as np

from workers.stages.retrieve import CandidateScore

FEATURES = ("refined_iou", "sil_iou", "log_inliers", "s_at", "identity", "ncc", "colour", "lab", "hog", "hist")
APPEARANCE = FEATURES[5:]  # known only once placed and rendered


def feature_vector(c: CandidateScore, placed: bool = True) -> np.ndarray:
    """The fused scorer's inputs; unplaced: the silhouette IoU for the refined one, no appearance."""
    refined = c.refined_iou if placed and c.refined_iou is not None else c.sil_iou
    looks = [getattr(c, k) if placed else 0.0 for k in APPEARANCE]
    return np.array([refined, c.sil_iou, math.log1p(c.inliers), c.s_at, c.identity, *looks])


def logit(c: CandidateScore, weights, placed: bool = True) -> float:
    """z = weights . feature_vector (weights: one per FEATURES)."""
    return float(np.dot(weights, feature_vector(c, placed)))


def log_shares(z: np.ndarray) -> np.ndarray:
    """log softmax of the logits z (each one's share log q)."""
    z = np.asarray(z, np.float64)
    m = z.max()
    return z - (m + math.log(np.exp(z - m).sum()))


def sigmoid(x: float) -> float:
    return 1.0 / (1.0 + math.exp(-x)) if x > -60 else 0.0


def calibrated(z: float, log_share: float, calibration, n_placed: int = 1) -> float:
    """The probability that a candidate with logit z, softmax share exp(log_share) among the
    n_placed candidates placed is right: sigmoid(a z + b log q + c + d log n), calibration =
    (a, b, c, d) (Platt scaling on three inputs; a share among ten placed means more than the
    same share among four)."""
    a, b, c, d = calibration
    return sigmoid(a * z + b * log_share + c + d * math.log(max(n_placed, 1)))


def probability(c: CandidateScore, weights, calibration, placed: bool = True) -> float:
    """The calibrated probability that c is right when it is the only candidate placed (outside
    rerank, which knows each one's share)."""
    return calibrated(logit(c, weights, placed), 0.0, calibration)


def _scored(placed: list[CandidateScore], weights, calibration) -> tuple[list[CandidateScore], np.ndarray]:
    """Placed candidates best first, each with its calibrated probability; and their logits."""
    z = np.array([logit(c, weights) for c in placed])
    order = np.argsort(-z, kind="stable")
    z = z[order]
    shares = log_shares(z) if len(z) else z
    return [replace(placed[j], fused=calibrated(zc, q, calibration, len(z)))
            for j, zc, q in zip(order, z, shares)], z


def rerank(
    candidates: list[CandidateScore],
    place: Callable[[CandidateScore], CandidateScore],
    weights,
    top: int,
    calibration=(1.0, 0.0, 0.0, 0.0),
    extend_top: int = 0,
    extend_below: float = 0.0,
) -> list[CandidateScore]:
    """candidates: one per model (sil_iou, inliers, s_at set); place(c) fits and refines c and
    returns it with refined_iou and the appearance scores filled in. The `top` best by the cheap
    score are placed; when the best placed one's calibrated probability is below extend_below,
    the next ones up to extend_top in all are placed too (hard photos get more renders, easy ones
    do not). Returns the candidates ranked by logit (`fused`: the calibrated probability; the
    unplaced keep refined_iou None and rank below the placed, each with its share as if it had
    joined them)."""
    order = sorted(candidates, key=lambda c: -logit(c, weights, placed=False))
    placed = [place(c) for c in order[:top]]
    ranked, z = _scored(placed, weights, calibration)
    if ranked and ranked[0].fused < extend_below and extend_top > top:
        placed += [place(c) for c in order[top:extend_top]]
        top = max(top, extend_top)
        ranked, z = _scored(placed, weights, calibration)
    floor = min((c.fused for c in ranked), default=1.0)
    rest = []
    for c in order[top:]:
        zu = logit(c, weights, placed=False)
        q = float(log_shares(np.append(z, zu))[-1])
        rest.append(replace(c, fused=min(calibrated(zu, q, calibration, len(z) + 1), floor)))
    return ranked + rest
