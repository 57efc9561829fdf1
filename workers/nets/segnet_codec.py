"""SegNet's output encoding: labels -> training targets (encode) and outputs -> instances (decode).

Output grid: cell (i, j) of the 1/STRIDE map sits at input pixel ((STRIDE*j + (STRIDE-1)/2),
(STRIDE*i + (STRIDE-1)/2)), the centre of its STRIDE x STRIDE block. Offsets are (dy, dx) from a
cell to its instance's centroid, in cells, divided by the map's short side.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import cv2
import numpy as np

STRIDE = 4
IGNORE = 255


def encode(instances: np.ndarray, semantic: np.ndarray, sigma: float = 2.0) -> dict[str, np.ndarray]:
    """instances (H, W) int (0 = none), semantic (H, W) uint8 -> float32/int64 targets at 1/STRIDE:
    semantic (h, w), center (1, h, w), offset (2, h, w), offset_weight (1, h, w), boundary
    (1, h, w): 1 on an object's cells next to (3 x 3) another object's (contact_cells)."""
    H, W = instances.shape
    h, w = H // STRIDE, W // STRIDE
    c = (STRIDE - 1) // 2 + 1  # sample the block's centre pixel (1.5 -> 2 for stride 4)
    inst = instances[c::STRIDE, c::STRIDE][:h, :w]
    sem = semantic[c::STRIDE, c::STRIDE][:h, :w].astype(np.int64)
    center = np.zeros((h, w), np.float32)
    offset = np.zeros((2, h, w), np.float32)
    weight = np.zeros((h, w), np.float32)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    norm = float(min(h, w))
    for k in np.unique(instances):
        if k == 0:
            continue
        ys, xs = np.nonzero(instances == k)
        cy, cx = (ys.mean() - (STRIDE - 1) / 2) / STRIDE, (xs.mean() - (STRIDE - 1) / 2) / STRIDE
        center = np.maximum(center, np.exp(-((yy - cy) ** 2 + (xx - cx) ** 2) / (2 * sigma**2)))
        m = inst == k
        offset[0][m] = (cy - yy[m]) / norm
        offset[1][m] = (cx - xx[m]) / norm
        weight[m] = 1.0
    return {"semantic": sem, "center": center[None], "offset": offset, "offset_weight": weight[None],
            "boundary": contact_cells(inst).astype(np.float32)[None]}


def contact_cells(inst: np.ndarray) -> np.ndarray:
    """(h, w) instance ids (0 = background) -> bool: the object cells with a cell of another
    object among their 8 neighbours (both sides of where two objects touch; the background's
    edge is not one: the semantic map has it)."""
    ids = inst.astype(np.float32)
    kernel = np.ones((3, 3), np.uint8)
    larger = cv2.dilate(ids, kernel, borderType=cv2.BORDER_CONSTANT, borderValue=0) > ids
    fg_ids = np.where(inst > 0, ids, np.float32(1e9))
    smaller = cv2.erode(fg_ids, kernel, borderType=cv2.BORDER_CONSTANT, borderValue=1e9) < ids
    return (inst > 0) & (larger | smaller)


@dataclass
class DecodedInstance:
    mask: np.ndarray  # (H, W) bool at the requested output size
    score: float  # 0..1
    category_probs: np.ndarray  # (C,) over the catalog categories (sums to 1)
    center: tuple[float, float]  # (x, y) output-size pixels


@dataclass(frozen=True)
class DecodeParams:
    center_threshold: float = 0.15
    nms_kernel: int = 7
    max_centers: int = 8
    fg_threshold: float = 0.5
    min_area_cells: int = 6
    min_part_frac: float = 0.2  # an instance's connected parts smaller than this x its largest are dropped
    merge_contact: float = 0.0  # > 0: merge same-category instances whose shared border is this share of the smaller one's outline
    vote_radius: float = 0.0  # > 0 (cells): foreground whose offsets point this far from every peak votes for a centre the heatmap missed
    vote_min_cells: int = 40  # ... which is added when at least this many cells vote within vote_radius of it
    vote_other_category: bool = True  # ... and when its voters' category is not that of the instance they would join
    cut_threshold: float = 0.0  # > 0: an instance is cut along its cells of at least this contact probability ...
    cut_min_frac: float = 0.2  # ... into the parts left that hold at least this share of it ...
    cut_min_cells: int = 20  # ... and this many cells
    cut_other_category: bool = False  # ... only when two of those parts are named different categories

    def at_scale(self, s: float) -> "DecodeParams":
        """These parameters for an input s times the long side they are given for (TUNED_SIDE): the
        lengths in cells scale by s, the counts of cells by s squared, so a network run at 512 px
        decodes as one at 384 does (measured: unscaled, its votes add false instances)."""
        if s == 1.0:
            return self
        odd = 2 * int(self.nms_kernel * s / 2) + 1  # the odd window nearest k * s, ties up (7 -> 9 at 4/3, 15 at 2)

        def count(n: int) -> int:  # at least one cell: a zero would let every speck through
            return max(1, int(round(n * s * s)))

        return replace(self, nms_kernel=odd, vote_radius=self.vote_radius * s, min_area_cells=count(self.min_area_cells),
                       vote_min_cells=count(self.vote_min_cells), cut_min_cells=count(self.cut_min_cells))


TUNED_SIDE = 384  # the input long side DecodeParams' defaults were chosen at (SegNet v4-v9x's)


def _main_parts(cells: np.ndarray, min_frac: float) -> np.ndarray:
    """The connected parts (8-connected) of an instance at least min_frac of its largest part: a
    stray foreground blob across the image that happens to be nearest this centre is not part of
    the object, while an object cut in two by an occluder keeps both halves."""
    n, lab, stats, _ = cv2.connectedComponentsWithStats(cells.astype(np.uint8), connectivity=8)
    if n <= 2:
        return cells
    areas = stats[1:, cv2.CC_STAT_AREA]
    keep = np.flatnonzero(areas >= min_frac * areas.max()) + 1
    return np.isin(lab, keep)


def _merge_split_objects(labels: np.ndarray, centers: list, prob: np.ndarray, contact: float) -> list:
    """One object whose centre came out twice is two instances of one category with a long shared
    border; merge those (in place in labels) and keep the stronger centre. Returns the centres,
    index k - 1 still meaning label k (a merged label is left empty)."""
    n = len(centers)
    if n < 2:
        return centers
    cats = [int(prob[1:, labels == k].mean(1).argmax()) if (labels == k).any() else -1 for k in range(1, n + 1)]
    kernel = np.ones((3, 3), np.uint8)
    for a in range(1, n + 1):
        for b in range(a + 1, n + 1):
            A, B = labels == a, labels == b
            if not A.any() or not B.any() or cats[a - 1] != cats[b - 1]:
                continue
            border = (cv2.dilate(A.astype(np.uint8), kernel) > 0) & B
            outline = min(int((A & ~cv2.erode(A.astype(np.uint8), kernel).astype(bool)).sum()),
                          int((B & ~cv2.erode(B.astype(np.uint8), kernel).astype(bool)).sum()))
            if border.sum() >= contact * max(1, outline):
                keep, drop = (a, b) if centers[a - 1][0] >= centers[b - 1][0] else (b, a)
                labels[labels == drop] = keep
    return centers


def _voted_centres(fg: np.ndarray, ty: np.ndarray, tx: np.ndarray, peaks: list, params: DecodeParams,
                   prob: np.ndarray) -> list:
    """Centres the heatmap missed, found by the offsets (a Hough vote): two neighbours often show
    one heatmap peak, yet each one's cells still point at its own centroid. Cells whose voted
    centre lies farther than vote_radius from every centre so far vote; the place with most votes
    within vote_radius becomes a centre while it has at least vote_min_cells, up to max_centers.
    With vote_other_category, only when the voters' mean category differs from that of the
    instance they would otherwise join: a part of one object (a chair's legs whose offsets stray)
    has the object's category, a neighbour often another."""
    h, w = fg.shape
    r = params.vote_radius
    k = 2 * int(np.ceil(r)) + 1
    found: list = []
    cen = [tuple(q) for q in peaks]
    stray = fg.copy()
    while len(cen) < params.max_centers:
        c = np.asarray(cen, np.float32)
        d2 = (ty[..., None] - c[:, 0]) ** 2 + (tx[..., None] - c[:, 1]) ** 2
        nearest = d2.argmin(-1)
        stray &= d2.min(-1) > r * r  # a voted place that was refused keeps its voters out of later rounds
        if stray.sum() < params.vote_min_cells:
            break
        votes = np.zeros((h, w), np.float32)
        iy = np.clip(np.rint(ty[stray]).astype(int), 0, h - 1)
        ix = np.clip(np.rint(tx[stray]).astype(int), 0, w - 1)
        np.add.at(votes, (iy, ix), 1.0)
        support = cv2.boxFilter(votes, -1, (k, k), normalize=False, borderType=cv2.BORDER_CONSTANT)
        y, x = np.unravel_index(int(support.argmax()), support.shape)
        if support[y, x] < params.vote_min_cells:
            break
        voters = np.zeros_like(stray)
        voters[stray] = (np.abs(iy - y) <= k // 2) & (np.abs(ix - x) <= k // 2)
        if params.vote_other_category:
            host = fg & ~voters & (nearest == int(np.bincount(nearest[voters]).argmax()))
            if host.any() and prob[1:, voters].mean(1).argmax() == prob[1:, host].mean(1).argmax():
                stray &= ~voters  # a part of the instance they join: refused
                continue
        found.append([int(y), int(x)])
        cen.append((int(y), int(x)))
    return found


def _cut_at_contacts(labels: np.ndarray, centers: list, heat: np.ndarray, prob: np.ndarray, contact: np.ndarray,
                     params: DecodeParams) -> list:
    """Two neighbours decoded as one instance (one centre for both) parted where the contact head
    says they touch: the instance's cells below cut_threshold fall into 4-connected parts; when
    two or more hold cut_min_frac of it (and cut_min_cells), every cell of the instance goes to
    the nearest such part. The part nearest the instance's centre keeps its label; each other
    becomes a new instance (labels in place) centred on its heatmap maximum. Returns the centres."""
    out = list(centers)
    for k in range(1, len(centers) + 1):
        cells = labels == k
        n = int(cells.sum())
        if n < 2 * params.cut_min_cells:
            continue
        inner = (cells & (contact < params.cut_threshold)).astype(np.uint8)
        m, lab = cv2.connectedComponents(inner, connectivity=4)
        sizes = np.bincount(lab[inner > 0], minlength=m)
        big = [c for c in range(1, m) if sizes[c] >= max(params.cut_min_cells, params.cut_min_frac * n)]
        if len(big) < 2:
            continue
        if params.cut_other_category and len({int(prob[1:, lab == c].mean(1).argmax()) for c in big}) < 2:
            continue
        seeds = np.isin(lab, big)
        # each cell's nearest seed pixel (distance labels index the zero pixels of the input)
        _, near = cv2.distanceTransformWithLabels((~seeds).astype(np.uint8), cv2.DIST_L2, 3,
                                                  labelType=cv2.DIST_LABEL_PIXEL)
        part_of = np.zeros(int(near.max()) + 1, np.int32)
        part_of[near[seeds]] = lab[seeds]
        part = np.where(cells, part_of[near], 0)
        cy, cx = centers[k - 1][1]
        keep = min(big, key=lambda c: float(np.min((np.argwhere(lab == c) - (cy, cx)) ** 2 @ np.ones(2))))
        for c in big:
            if c == keep:
                continue
            where = part == c
            y, x = np.unravel_index(int(np.argmax(np.where(where, heat, -1.0))), heat.shape)
            labels[where] = len(out) + 1
            out.append((float(heat[y, x]), [int(y), int(x)]))
    return out


def decode(semantic_logits: np.ndarray, center_logits: np.ndarray, offset: np.ndarray, out_hw: tuple[int, int],
           valid_hw: tuple[int, int] | None = None, params: DecodeParams = DecodeParams(),
           boundary_logits: np.ndarray | None = None) -> list[DecodedInstance]:
    """Group foreground cells to the nearest predicted centre (Panoptic-DeepLab).

    semantic_logits (C+1, h, w), center_logits (1, h, w), offset (2, h, w) for one image;
    boundary_logits (1, h, w): the contact head's, where the network has one (used with
    params.cut_threshold > 0);
    valid_hw: the part of the map that covers the image (the rest is padding); out_hw: (H, W) of
    the masks returned, which cover exactly the valid part. Best score first.
    """
    h, w = valid_hw or semantic_logits.shape[-2:]
    sem = semantic_logits[:, :h, :w].astype(np.float32)
    sem = np.exp(sem - sem.max(0, keepdims=True))
    prob = sem / sem.sum(0, keepdims=True)
    p_fg = 1.0 - prob[0]
    heat = 1.0 / (1.0 + np.exp(-center_logits[0, :h, :w].astype(np.float32)))
    pooled = cv2.dilate(heat, np.ones((params.nms_kernel, params.nms_kernel), np.uint8))
    peaks = np.argwhere((heat >= pooled) & (heat > params.center_threshold))
    peaks = sorted(peaks.tolist(), key=lambda q: -heat[q[0], q[1]])[: params.max_centers]
    fg = p_fg > params.fg_threshold
    if not fg.any():
        return []
    norm = float(min(semantic_logits.shape[-2:]))
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    labels = np.zeros((h, w), np.int32)
    if peaks:
        ty = yy + offset[0, :h, :w] * norm  # where each cell says its centre is
        tx = xx + offset[1, :h, :w] * norm
        if params.vote_radius > 0:
            peaks = peaks + _voted_centres(fg, ty, tx, peaks, params, prob)
        cen = np.asarray(peaks, np.float32)
        d2 = (ty[..., None] - cen[:, 0]) ** 2 + (tx[..., None] - cen[:, 1]) ** 2
        labels = np.where(fg, d2.argmin(-1) + 1, 0).astype(np.int32)
        centers = [(float(heat[q[0], q[1]]), q) for q in peaks]
    else:  # foreground without a confident centre: its connected components
        n, labels = cv2.connectedComponents(fg.astype(np.uint8))
        centers = []
        for k in range(1, n):
            ys, xs = np.nonzero(labels == k)
            centers.append((float(heat[ys, xs].max()), (int(ys.mean()), int(xs.mean()))))
    for k in range(1, len(centers) + 1):  # stray parts far from the object go to the background
        part = labels == k
        labels[part & ~_main_parts(part, params.min_part_frac)] = 0
    if params.merge_contact > 0:
        centers = _merge_split_objects(labels, centers, prob, params.merge_contact)
    if params.cut_threshold > 0 and boundary_logits is not None:
        contact = 1.0 / (1.0 + np.exp(-boundary_logits[0, :h, :w].astype(np.float32)))
        centers = _cut_at_contacts(labels, centers, heat, prob, contact, params)
    H, W = out_hw
    fg_full = cv2.resize(p_fg, (W, H), interpolation=cv2.INTER_LINEAR) > params.fg_threshold
    lab_full = cv2.resize(labels.astype(np.uint8 if labels.max() < 255 else np.float32), (W, H), interpolation=cv2.INTER_NEAREST)
    out = []
    for k, (peak, (cy, cx)) in enumerate(centers, start=1):
        cells = labels == k
        if cells.sum() < params.min_area_cells:
            continue
        mask = fg_full & (lab_full == k)
        if not mask.any():
            continue
        cat = prob[1:, cells].mean(1)
        cat = cat / max(float(cat.sum()), 1e-9)
        score = float(np.sqrt(peak * p_fg[cells].mean()))
        out.append(DecodedInstance(mask, score, cat, ((cx + 0.5) * W / w - 0.5, (cy + 0.5) * H / h - 0.5)))
    return sorted(out, key=lambda d: -d.score)
