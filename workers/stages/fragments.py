"""Touching proposals united: one more proposal for an object the detector cut in two.

SegNet groups foreground cells by their nearest predicted centre; a thin or many-part object
(a chair's back and seat, a tall clock's head and case, a bench's two ends) sometimes gets two
centres and comes out as two touching instances, neither shaped like any catalog model. The
union of two touching proposals is offered as one more proposal, and the catalog decides
(``Pipeline._with_unions``): asked for one object, the union competes with its parts through
verification, the runner-up contest and the fused score; asked for several, it is kept only where
its silhouette looks more like a catalog model than either part's does, so two real neighbours,
each a whole model, stay apart (docs/BENCHMARKS.md, "Touching proposals verified united").
SegNet's own decode-time merge (segnet_codec ``merge_contact``) decides without the catalog and
was measured to merge real neighbours (multi-object recall 55.6 -> 53.6 %); it stays off.
"""
from __future__ import annotations

import cv2
import numpy as np

from cad_store.views import mask_bbox
from workers.stages.detect import Instance


def touching(a: np.ndarray, b: np.ndarray, gap_px: int, ba=None, bb=None) -> bool:
    """Whether masks a and b (H, W) bool are 8-neighbours with at most gap_px pixels between them
    (ba, bb: their boxes when known, e.g. an Instance's, so the whole masks are not scanned again)."""
    ba = mask_bbox(a) if ba is None else ba
    bb = mask_bbox(b) if bb is None else bb
    if ba is None or bb is None:
        return False
    if ba[0] - gap_px > bb[2] or bb[0] - gap_px > ba[2] or ba[1] - gap_px > bb[3] or bb[1] - gap_px > ba[3]:
        return False  # boxes too far apart: no pixel can be near
    H, W = a.shape
    x0, y0 = int(max(0, np.floor(min(ba[0], bb[0])) - gap_px)), int(max(0, np.floor(min(ba[1], bb[1])) - gap_px))
    x1, y1 = int(min(W, np.ceil(max(ba[2], bb[2])) + gap_px + 1)), int(min(H, np.ceil(max(ba[3], bb[3])) + gap_px + 1))
    wa, wb = a[y0:y1, x0:x1].astype(np.uint8), b[y0:y1, x0:x1]
    r = gap_px + 1  # a pixel beside the other mask is 1 away
    wa = cv2.dilate(wa, cv2.getStructuringElement(cv2.MORPH_RECT if r == 1 else cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1)))
    return bool(np.any(wa.astype(bool) & wb))


def united(a: Instance, b: Instance) -> Instance:
    """One instance of both: masks united, the stronger score, category beliefs averaged by area."""
    mask = a.mask | b.mask
    probs = None
    if a.category_probs and b.category_probs:
        na, nb = float(np.count_nonzero(a.mask)), float(np.count_nonzero(b.mask))
        w = na / max(na + nb, 1.0)
        probs = {c: w * a.category_probs.get(c, 0.0) + (1 - w) * b.category_probs.get(c, 0.0)
                 for c in set(a.category_probs) | set(b.category_probs)}
    category = max(probs, key=probs.get) if probs else (a.category if a.score >= b.score else b.category)
    return Instance(bbox=mask_bbox(mask), mask=mask, score=max(a.score, b.score), category=category,
                    category_probs=probs)


def touching_pairs(instances: list[Instance], gap_frac: float, first: int = 3) -> list[tuple[int, int]]:
    """The index pairs (i < j) among the first `first` instances whose masks come within
    gap_frac x the image's long side of each other; none when gap_frac < 0 (off)."""
    if gap_frac < 0 or len(instances) < 2:
        return []
    gap_px = int(round(gap_frac * max(instances[0].mask.shape)))
    head = instances[:first]
    return [(i, j) for i in range(len(head)) for j in range(i + 1, len(head))
            if touching(head[i].mask, head[j].mask, gap_px, head[i].bbox, head[j].bbox)]
