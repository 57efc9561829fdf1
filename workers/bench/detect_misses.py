"""Why a true object was missed (no prediction at box IoU >= 0.5 matched to it), from the boxes.

The prediction overlapping the object most decides the kind:

* "not proposed": nothing overlaps it (box IoU < 0.1);
* "merged with a neighbour (same / other category)": the prediction holds most of the object's box
  and most of another true object's box: two objects came out as one instance;
* "too large": it holds the object and more, but no other true object (background, an occluder);
* "part of it": it lies mostly inside the object's box, which it covers less than 2/3 of by area;
* "shifted": the rest (overlapping, offset or of another shape).

And which objects are missed, by how much of them is visible and by how large they are
(recall_splits): where to look before what to change.
"""
from __future__ import annotations

from collections import Counter

from workers.stages.detect import box_area, box_intersection, box_iou

KINDS = ("not proposed", "merged with a neighbour (same category)", "merged with a neighbour (other category)",
         "too large", "part of it", "shifted")


def miss_kind(pred_boxes: list, objects: list[dict], g: int) -> str:
    """Kind of miss of objects[g] (dicts with "bbox", "category") among the predicted boxes."""
    box = objects[g]["bbox"]
    ious = [box_iou(p, box) for p in pred_boxes]
    if not ious or max(ious) < 0.1:
        return "not proposed"
    p = pred_boxes[max(range(len(ious)), key=ious.__getitem__)]
    cover = box_intersection(p, box) / max(box_area(box), 1e-9)  # share of the object's box inside the prediction
    inside = box_intersection(p, box) / max(box_area(p), 1e-9)  # share of the prediction inside the object's box
    if cover >= 0.7 and box_area(p) >= 1.5 * box_area(box):
        held = [o for k, o in enumerate(objects) if k != g and box_intersection(p, o["bbox"]) >= 0.5 * box_area(o["bbox"])]
        if not held:
            return "too large"
        same = any(o.get("category") == objects[g].get("category") for o in held)
        return f"merged with a neighbour ({'same' if same else 'other'} category)"
    if inside >= 0.7 and box_area(p) < 2 / 3 * box_area(box):
        return "part of it"
    return "shifted"


def count_misses(kinds: list[str]) -> dict[str, int]:
    """Counts in KINDS order (zeros kept, so two runs line up)."""
    c = Counter(kinds)
    return {k: c.get(k, 0) for k in KINDS}


VISIBLE_BINS = (0.0, 0.3, 0.5, 0.7)  # 0.3: objects less visible than this are 'ignore' pixels in SegNet's training
SIZE_BINS = (0.0, 0.01, 0.03, 0.08)  # the object's box, as a share of the photo's area


def _bin_label(edges: tuple, k: int, percent: bool) -> str:
    """'0.3-0.5' / '>= 0.7', or '1-3 %' / '>= 8 %' for shares given as percentages."""
    scale, unit = (100, " %") if percent else (1, "")
    if k == len(edges) - 1:
        return f">= {edges[k] * scale:g}{unit}"
    return f"{edges[k] * scale:g}-{edges[k + 1] * scale:g}{unit}"


def _split(values: list[float], found: list[bool], edges: tuple, percent: bool) -> dict[str, str]:
    counts = [[0, 0] for _ in edges]
    for v, f in zip(values, found):
        k = max([i for i, e in enumerate(edges) if v >= e], default=0)
        counts[k][0] += bool(f)
        counts[k][1] += 1
    return {_bin_label(edges, k, percent): f"{a}/{n}" for k, (a, n) in enumerate(counts)}


def recall_splits(objects: list[tuple[dict, float, bool]]) -> dict[str, dict[str, str]]:
    """objects: (object record with "bbox" and, in sets that have it, "visible_fraction"; the
    photo's area in pixels; found) for every true object. -> found/all per visible share and per
    box size (share of the photo), bins in VISIBLE_BINS / SIZE_BINS order, empty ones kept."""
    found = [f for _, _, f in objects]
    sizes = [box_area(o["bbox"]) / max(area, 1e-9) for o, area, _ in objects]
    out = {"recall_by_size": _split(sizes, found, SIZE_BINS, percent=True)}
    if all("visible_fraction" in o for o, _, _ in objects):
        out["recall_by_visible"] = _split([o["visible_fraction"] for o, _, _ in objects], found, VISIBLE_BINS, percent=False)
    return out
