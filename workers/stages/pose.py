"""Rotation stage: the object's viewpoint (azimuth, elevation bin + in-plane angle).

The object's mask, normalised in a rotation-covariant frame (cad_store/views.py), is compared by
IoU against the cached silhouettes of the candidate models' views, with the query rotated over
in-plane angles. With the rotation network's prior (workers/stages/pose_net.py) only its views,
near its in-plane angle, are compared (about 1/8 of the views at 5 of 24 angles);
without it, all 288 at every angle. Returns ranked hypotheses; the
retrieve stage disambiguates them with local features.
"""
from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from cad_store import bins
from cad_store.cache import RenderCache
from cad_store.views import SilhouetteQuery
from workers.config import PipelineConfig


@dataclass(frozen=True)
class RotationHypothesis:
    cad_id: str
    category: str
    view: int  # cached view index (bin-centre azimuth, elevation)
    inplane: float  # degrees, R_virtual = Rz(inplane) @ view_rotation(a, e, 0)
    iou: float

    @property
    def azimuth(self) -> float:
        return bins.view_angles(self.view)[0]

    @property
    def elevation(self) -> float:
        return bins.view_angles(self.view)[1]


class SilhouetteIndex:
    """Stacked silhouettes of a set of models: T (N_models * 288, S*S) float32."""

    def __init__(self, cache: RenderCache, categories: list[str]):
        self.models = [m for c in categories for m in cache.category_models(c)]
        self.size = cache.params.sil_size
        if self.models:
            self.T = np.concatenate([m.sil for m in self.models]).astype(np.float32)
        else:
            self.T = np.zeros((0, self.size * self.size), np.float32)
        self.area = self.T.sum(axis=1)

    def iou(self, Q: np.ndarray, cols: np.ndarray | None = None) -> np.ndarray:
        """Q (A, S*S) query descriptors -> (A, N) soft IoU with every template, or (A, len(cols))
        with the templates cols only."""
        T, area = (self.T, self.area) if cols is None else (self.T[cols], self.area[cols])
        inter = Q @ T.T
        union = Q.sum(axis=1, keepdims=True) + area[None, :] - inter
        return inter / np.maximum(union, 1e-6)

    def split(self, flat: int) -> tuple[int, int]:
        return flat // bins.N_VIEWS, flat % bins.N_VIEWS


# Each category set searched gets its index (float32 silhouettes: 26 MB for 10 models, 53 MB for a
# pair of categories, built in ~40 ms). Single categories are most of the calls; pairs are rare
# but many (21 distinct sets in 150 yardstick photos), so a long-running worker keeps only the
# most recently used: ~0.5-0.85 GB at most for the default catalog instead of ~2.6 GB.
MAX_INDICES = 16
_INDEX: OrderedDict[tuple, tuple[tuple, SilhouetteIndex]] = OrderedDict()


def silhouette_index(cache: RenderCache, categories: list[str]) -> SilhouetteIndex:
    """Built once per (cache, category set) and reused by every job; rebuilt (replacing the old
    one) when that category set's models change; the least recently used of more than
    MAX_INDICES are dropped, so memory stays bounded."""
    cats = tuple(sorted(categories))
    models = tuple(m.cad_id for c in cats for m in cache.category_models(c))
    key = (id(cache), cats)
    if key not in _INDEX or _INDEX[key][0] != models:
        _INDEX[key] = (models, SilhouetteIndex(cache, list(cats)))
    _INDEX.move_to_end(key)
    while len(_INDEX) > MAX_INDICES:
        _INDEX.popitem(last=False)
    return _INDEX[key][1]


def estimate_rotation(
    mask: np.ndarray, cache: RenderCache, categories: list[str], config: PipelineConfig, prior=None
) -> list[RotationHypothesis]:
    """mask (H, W) bool of one object -> hypotheses sorted by silhouette IoU (best first).

    The query is de-rotated by -inplane, so a template matching it at angle i means the object
    is that view rotated by Rz(i) about the optical axis. prior (workers.stages.pose_net.ViewPrior):
    search only its views, and in-plane angles within config.prior_inplane_range of its angle.
    """
    index = silhouette_index(cache, categories)
    if not index.models or not mask.any():
        return []
    step, rng = config.coarse_inplane_step, config.inplane_range
    coarse = np.arange(-180.0, 180.0, step)
    if prior is not None:
        centre = round(prior.angles[2] / step) * step
        coarse = centre + np.arange(-config.prior_inplane_range, config.prior_inplane_range + 1e-9, step)
        coarse = coarse[np.abs(coarse) <= rng + 1e-9]
        if not len(coarse):
            coarse = np.array([centre])
    else:
        coarse = coarse[np.abs(coarse) <= rng + 1e-9]
    query = SilhouetteQuery(mask, index.size)
    Q = query.at(-coarse)
    if prior is None:
        ious = index.iou(Q)  # (A, N)
        best_angle, best = ious.argmax(axis=0), ious.max(axis=0)
    else:  # only the prior's views are compared; the others never win (-1)
        cols = (np.arange(len(index.models))[:, None] * bins.N_VIEWS + np.asarray(prior.views)[None, :]).ravel()
        ious = index.iou(Q, cols)
        best_angle, best = np.zeros(len(index.area), np.int64), np.full(len(index.area), -1.0, np.float32)
        best_angle[cols], best[cols] = ious.argmax(axis=0), ious.max(axis=0)
    # refine the in-plane angle of the top (model, view) pairs: every fine angle any of them
    # needs is warped once, and all are scored in one product
    top = [int(f) for f in np.argsort(-best)[: config.refine_top] if best[f] >= 0]
    fine_offsets = np.arange(-step / 2, step / 2 + 1e-9, config.fine_inplane_step)
    out: dict[int, RotationHypothesis] = {}
    if top:
        angles = coarse[best_angle[top]][:, None] + fine_offsets[None, :]  # (k, F)
        uniq, inv = np.unique(angles, return_inverse=True)
        fine = index.iou(query.at(-uniq), np.asarray(top))  # (U, k)
        scores = fine[inv.reshape(angles.shape), np.arange(len(top))[:, None]]  # (k, F)
        for t, flat in enumerate(top):
            j = int(scores[t].argmax())
            mi, view = index.split(flat)
            m = index.models[mi]
            out[flat] = RotationHypothesis(m.cad_id, m.category, view, float(_wrap(angles[t, j])), float(scores[t, j]))
    # the rest at coarse resolution: the next best overall, and every model's own best views
    # (the retrieve stage checks those with local features to decide the category)
    # (as arrays, then plain lists: this loop makes ~170 hypotheses an object)
    n_models = len(index.models)
    own = np.argsort(-best.reshape(n_models, bins.N_VIEWS), axis=1)[:, : config.own_views]
    rest = np.concatenate([np.argsort(-best)[config.refine_top : config.refine_top * 20],
                           (np.arange(n_models)[:, None] * bins.N_VIEWS + own).ravel()])
    rest = rest[best[rest] >= 0]  # < 0: outside the prior's views
    for flat, a, score in zip(rest.tolist(), _wrap(coarse[best_angle[rest]]).tolist(), best[rest].tolist()):
        if flat in out:
            continue
        mi, view = index.split(flat)
        m = index.models[mi]
        out[flat] = RotationHypothesis(m.cad_id, m.category, view, a, score)
    return sorted(out.values(), key=lambda h: -h.iou)


def _wrap(angle):
    """Degrees (a float or an array) -> [-180, 180)."""
    return (angle + 180.0) % 360.0 - 180.0


def distinct_views(hyps: list[RotationHypothesis], k: int, min_bins: int = 2) -> list[RotationHypothesis]:
    """The k best hypotheses whose views are at least `min_bins` apart (azimuth or elevation)."""
    chosen: list[RotationHypothesis] = []
    for h in hyps:
        ab, eb = bins.view_bins(h.view)
        far = True
        for c in chosen:
            cb, ce = bins.view_bins(c.view)
            da = min((ab - cb) % bins.AZ_BINS, (cb - ab) % bins.AZ_BINS)
            if da < min_bins and abs(eb - ce) < min_bins:
                far = False
                break
        if far:
            chosen.append(h)
        if len(chosen) == k:
            break
    return chosen
