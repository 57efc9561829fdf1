"""Refit the classical detector's learned numbers on a synthetic test set (workers/bench/make.py).

``DetectConfig`` (workers/stages/detect.py) holds two small fitted models; this module recomputes
both from a set written by ``make_test_set`` (the shipped numbers: seed 3, 300 images):

1. The candidate ranker, ``rank_weights`` = (feature, mean, std, weight) per box feature and
   ``rank_bias``. For every image, every box of ``candidate_boxes`` gets its ``box_features`` and its
   IoU with the GT box. Features are standardised with the mean / std over all candidates of all
   images; the weights minimise, over the images whose best candidate reaches IoU 0.5, the mean
   cross-entropy between the per-image softmax of the scores and the target IoU^4 / sum(IoU^4),
   plus ``rank_l2`` * |w|^2 (L-BFGS from zero). The softmax ignores a constant, so the bias is 0.
2. The objectness calibration ``score_a, score_b, score_c`` of
   ``sigmoid(score_a * rank + score_b * mask_contrast + score_c)``. With the refitted ranker,
   ``detect(..., max_objects=1)`` (at ``min_score`` 0) is run on every image of the set plus
   ``n_empty`` object-free images (``make_sample([], empty_seed, i)``, seed 4 as shipped); each
   returned instance gives x = (rank score of the top candidate, ``mask_contrast`` of its mask) and
   y = 1 when its box has IoU >= 0.5 with the GT box, else 0 (an image without an object is 0).
   A logistic regression on the raw x with ``score_l2`` * (a^2 + b^2) gives (a, b, c).

On seed 3 (/tmp/detbench_k93/ts3 at the time of writing) the ranker comes out identical to the
shipped one at 4 decimals. The shipped calibration (0.948, 2.018, -3.855) was fitted on masks of an
earlier GrabCut / clean_mask (crop side 128); refitted with today's code it is about
(0.887, 2.122, -3.647), which leaves detection recall on seed 1 unchanged (0.739).

Usage::

    python -m workers.bench.detect_fit /path/to/test_set     # prints the numbers to paste

or ``fit_detector(path) -> (DetectConfig, report)`` and ``format_weights(cfg) -> str``.
The returned config holds the numbers rounded as ``format_weights`` prints them (4 decimals for
the ranker, 3 for the calibration), and the calibration is fitted on the rounded ranker, so the
pasted source reproduces the returned config exactly.
"""
from __future__ import annotations

import argparse
import json
from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np
from scipy.optimize import minimize

from workers.bench.detect_eval import box_iou
from workers.bench.make import load_test_set, make_sample
from workers.stages.detect_classical import (DEFAULT_CONFIG, DetectConfig, Proposals, box_features, candidate_boxes, detect,
                                   mask_contrast, proposal_maps, ranked_candidates)

RANK_L2 = 3e-3  # the shipped ranker's regularisation
RANK_POWER = 4.0  # target ~ IoU ** RANK_POWER
SCORE_L2 = 1e-3  # the calibration's regularisation
HIT_IOU = 0.5  # a box "finds" the object at this IoU with the GT box


@dataclass
class CandidateTable:
    """Every candidate box of a test set. N candidates, F features, n images."""

    names: list[str]  # (F,) feature names, sorted
    X: np.ndarray  # (N, F) float64 box features
    iou: np.ndarray  # (N,) float64 IoU of the box (work px) with the image's first GT box, 0 without one
    image: np.ndarray  # (N,) int index into the set's records
    has_object: np.ndarray  # (n,) bool: the image has a GT object
    proposals: list[Proposals]  # (n,) proposal maps, reused by the calibration pass


def _read_rgb(path: Path) -> np.ndarray:
    """(H, W, 3) uint8 RGB of an image file."""
    return cv2.cvtColor(cv2.imread(str(path)), cv2.COLOR_BGR2RGB)


def _gt_box(record: dict):
    """[x0, y0, x1, y1] pixel-edge box of the record's first object, or None."""
    return record["objects"][0]["bbox"] if record["objects"] else None


def candidate_table(records: list[dict], cfg: DetectConfig = DEFAULT_CONFIG, progress: bool = True) -> CandidateTable:
    """proposal_maps -> candidate_boxes -> box_features (+ IoU with the GT box) for every record."""
    from tqdm import tqdm

    rows, ious, image, props = [], [], [], []
    for k, r in enumerate(tqdm(records, desc="candidates", unit="img", disable=not progress)):
        p = proposal_maps(_read_rgb(r["path"]), cfg)
        gt = _gt_box(r)
        for b in candidate_boxes(p.maps, cfg):
            rows.append(box_features(p, b))
            work = tuple(v / p.scale - 0.5 for v in b)  # proposal px [x0, x1) -> work-image pixel edges
            ious.append(box_iou(work, gt) if gt is not None else 0.0)
            image.append(k)
        props.append(p)
    names = sorted(rows[0]) if rows else [n for n, *_ in cfg.rank_weights]
    X = np.array([[f[n] for n in names] for f in rows], np.float64).reshape(len(rows), len(names))
    return CandidateTable(names, X, np.asarray(ious, np.float64), np.asarray(image, int),
                          np.array([bool(r["objects"]) for r in records]), props)


def fit_ranker(t: CandidateTable, l2: float = RANK_L2, power: float = RANK_POWER):
    """Per-image softmax ranker -> (mu (F,), sd (F,), w (F,), final loss, images used)."""
    mu, sd = t.X.mean(0), t.X.std(0) + 1e-9
    Z = (t.X - mu) / sd
    groups = [np.flatnonzero(t.image == k) for k in np.unique(t.image)]
    groups = [g for g in groups if t.iou[g].max() >= HIT_IOU]  # images where some box finds the object
    if not groups:
        raise ValueError("no image has a candidate box with IoU >= 0.5: nothing to fit the ranker on")
    targets = [t.iou[g] ** power / (t.iou[g] ** power).sum() for g in groups]

    def loss(w):
        val, grad = 0.0, np.zeros_like(w)
        for g, tg in zip(groups, targets):
            z = Z[g] @ w
            z -= z.max()
            q = np.exp(z)
            q /= q.sum()
            val -= (tg * np.log(q + 1e-12)).sum()
            grad += Z[g].T @ (q - tg)
        n = len(groups)
        return val / n + l2 * (w ** 2).sum(), grad / n + 2 * l2 * w

    res = minimize(loss, np.zeros(Z.shape[1]), jac=True, method="L-BFGS-B")
    return mu, sd, res.x, float(res.fun), len(groups)


def top_k_hits(t: CandidateTable, cfg: DetectConfig, k: int = 1) -> float:
    """Fraction of the object images where one of the k best-ranked candidates has IoU >= 0.5."""
    col = {n: i for i, n in enumerate(t.names)}
    s = np.full(len(t.iou), cfg.rank_bias)
    for name, m, sd, w in cfg.rank_weights:
        s += w * (t.X[:, col[name]] - m) / sd
    hits = []
    for img in np.flatnonzero(t.has_object):
        g = np.flatnonzero(t.image == img)
        hits.append(bool(len(g)) and t.iou[g[np.argsort(-s[g])[:k]]].max() >= HIT_IOU)
    return float(np.mean(hits)) if hits else 0.0


def score_samples(images, cfg: DetectConfig, progress: bool = True, total: int | None = None
                  ) -> tuple[np.ndarray, np.ndarray]:
    """images: iterable of (rgb (H, W, 3) uint8, GT box or None, Proposals or None).
    -> x (M, 2) float64 (top rank score, mask contrast), y (M,) float64 in {0, 1}: one row per image
    where detect(max_objects=1) returns an instance."""
    from tqdm import tqdm

    loose = replace(cfg, min_score=0.0)
    xs, ys = [], []
    for rgb, gt, p in tqdm(images, "calibration", total, unit="img", disable=not progress):
        found = detect(rgb, max_objects=1, config=loose)
        if not found:
            continue
        p = p if p is not None else proposal_maps(rgb, cfg)
        rank = ranked_candidates(p, cfg)[0][0]  # the box detect() segmented
        xs.append((rank, mask_contrast(found[0].mask, p)))
        ys.append(float(gt is not None and box_iou(found[0].bbox, gt) >= HIT_IOU))
    return np.asarray(xs, np.float64).reshape(-1, 2), np.asarray(ys, np.float64)


def fit_score(x: np.ndarray, y: np.ndarray, l2: float = SCORE_L2) -> tuple[float, float, float]:
    """Logistic regression y ~ sigmoid(a * x[:, 0] + b * x[:, 1] + c) with l2 * (a^2 + b^2) -> (a, b, c)."""
    if len(np.unique(y)) < 2:
        raise ValueError("the calibration needs both correct and wrong detections")
    Z = np.hstack([x, np.ones((len(x), 1))])

    def loss(w):
        q = 1.0 / (1.0 + np.exp(-(Z @ w)))
        val = -np.mean(y * np.log(q + 1e-9) + (1 - y) * np.log(1 - q + 1e-9)) + l2 * np.sum(w[:-1] ** 2)
        return val, Z.T @ (q - y) / len(y) + np.r_[2 * l2 * w[:-1], 0.0]

    a, b, c = minimize(loss, np.zeros(3), jac=True, method="L-BFGS-B").x
    return float(a), float(b), float(c)


def _empty_images(n: int, seed: int):
    """(rgb, None, None) for n object-free images of make_sample([], seed, i)."""
    for i in range(n):
        jpg, _, _ = make_sample([], seed, i)
        yield cv2.cvtColor(cv2.imdecode(np.frombuffer(jpg, np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB), None, None


def fit_detector(test_set_dir: Path, base: DetectConfig = DEFAULT_CONFIG, progress: bool = True,
                 n_empty: int = 80, empty_seed: int = 4, rank_l2: float = RANK_L2,
                 score_l2: float = SCORE_L2) -> tuple[DetectConfig, dict]:
    """Refit rank_weights / rank_bias and score_a / score_b / score_c of `base` on a test set.

    Every other field of `base` (proposal maps, candidate boxes, GrabCut) is used as is.
    Returns (the refitted config, a report dict of counts and training-set accuracies). When the
    calibration samples hold only one class (tiny sets), base's score_a/b/c are kept and
    report["score_fitted"] is False."""
    records = load_test_set(Path(test_set_dir))
    if not records:
        raise ValueError(f"{test_set_dir}: empty test set")
    t = candidate_table(records, base, progress)
    mu, sd, w, loss, n_groups = fit_ranker(t, rank_l2)
    weights = tuple((n, round(float(m), 4), round(float(s), 4), round(float(v), 4))
                    for n, m, s, v in zip(t.names, mu, sd, w))
    cfg = replace(base, rank_weights=weights, rank_bias=0.0)

    images = ((_read_rgb(r["path"]), _gt_box(r), p) for r, p in zip(records, t.proposals))
    x, y = score_samples(images, cfg, progress, len(records))
    if n_empty > 0:
        xe, ye = score_samples(_empty_images(n_empty, empty_seed), cfg, progress, n_empty)
        x, y = np.vstack([x, xe]), np.concatenate([y, ye])
    score_fitted = len(np.unique(y)) == 2  # a tiny set may have no wrong detection: keep base's calibration
    if score_fitted:
        a, b, c = fit_score(x, y, score_l2)
        cfg = replace(cfg, score_a=round(a, 3), score_b=round(b, 3), score_c=round(c, 3))
    prob = 1.0 / (1.0 + np.exp(-(cfg.score_a * x[:, 0] + cfg.score_b * x[:, 1] + cfg.score_c)))
    report = {
        "images": len(records), "object_images": int(t.has_object.sum()), "candidates": int(len(t.iou)),
        "rank_images_used": n_groups, "rank_loss": loss,
        "oracle@0.5": top_k_hits(t, cfg, len(t.iou)),  # some candidate finds the object
        "top1@0.5": top_k_hits(t, cfg, 1), "top3@0.5": top_k_hits(t, cfg, 3),
        "score_fitted": score_fitted, "score_samples": int(len(y)), "score_positives": int(y.sum()),
        "score_accuracy@0.5": float(np.mean((prob >= 0.5) == (y > 0.5))) if len(y) else 0.0,
        "positives_kept@min_score": float(np.mean(prob[y > 0.5] >= cfg.min_score)) if y.any() else 0.0,
    }
    return cfg, report


def format_weights(cfg: DetectConfig) -> str:
    """The fitted DetectConfig fields as Python source, to paste into the dataclass body."""
    lines = ["    rank_weights: tuple[tuple[str, float, float, float], ...] = ("]
    items = [f'("{n}", {m:.4f}, {s:.4f}, {w:.4f})' for n, m, s, w in cfg.rank_weights]
    for i in range(0, len(items), 2):
        lines.append("        " + ", ".join(items[i:i + 2]) + ",")
    lines += ["    )", f"    rank_bias: float = {cfg.rank_bias!r}", f"    score_a: float = {cfg.score_a:.3f}",
              f"    score_b: float = {cfg.score_b:.3f}", f"    score_c: float = {cfg.score_c:.3f}"]
    return "\n".join(lines)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description="Refit the classical detector's ranker and score calibration.")
    ap.add_argument("test_set", type=Path, help="directory written by workers.bench.make.make_test_set")
    ap.add_argument("--n-empty", type=int, default=80, help="object-free calibration images (make_sample([], seed, i))")
    ap.add_argument("--empty-seed", type=int, default=4)
    args = ap.parse_args(argv)
    cfg, report = fit_detector(args.test_set, n_empty=args.n_empty, empty_seed=args.empty_seed)
    print(json.dumps({k: round(v, 4) if isinstance(v, float) else v for k, v in report.items()}, indent=1))
    print(format_weights(cfg))


if __name__ == "__main__":
    main()
