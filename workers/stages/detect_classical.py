"""The classical detector (measured fallback of the "detect" stage): no weights at all.

The trained SegNet (workers/stages/detect_net.py) is the default; this one needs nothing but
OpenCV. All thresholds live in ``DetectConfig``; its version goes into
``model_versions.detector``.

1. Proposal maps at low resolution (long side ``proposal_side``, ~96 px): "C", colour contrast to
   the image border (Lab distance to each border side's k-means colours, second-smallest of the
   four sides, so an object may touch one side); "G", geodesic distance to the border (Wei et al.
   2012); "avg", their mean. Plus Felzenszwalb superpixels and a quantised Lab image.
2. Candidate boxes: max-sum windows of each map at several thresholds (on a ~48 px grid) and the
   largest connected components of each map at several levels (~20-30 boxes).
3. Ranking: a linear score of ~25 box features (map contrast to a ring, map on the box edge, fill,
   peak, area, aspect, border contact, superpixel straddling, colour-histogram contrast). Its
   weights were fitted on a synthetic set (workers/bench/make.py, seed 3) and are numbers in the
   config, not a downloaded model.
4. Mask: GrabCut on a crop around the best box resized to long side ``grabcut_side`` (never at
   full size), initialised from the box (probable fg; low-map pixels probable bg; a slack band
   probable bg; beyond it bg); upsampled, then cleaned (open/close, main components, small holes
   filled) at work resolution. The returned bbox is the mask's.
5. Score: sigmoid of (rank score, map contrast of mask vs ring); below ``min_score``, or when
   nothing stands out at all (``min_map_peak``), nothing is returned. ``max_objects`` > 1 takes
   the next candidates that overlap no kept box by more than ``overlap_max`` IoU.

With ``hint_bbox`` (the client's box) steps 2-3 are skipped and GrabCut runs inside that box.

Input: ``rgb`` (H, W, 3) uint8 RGB, the decode stage's working image. Output: bboxes are
[x0, y0, x1, y1] float in work-image pixels, pixel-edge coordinates (pixel (0, 0) is centred on
(0, 0), so the top-left pixel spans [-0.5, 0.5]; a mask's box is xs.min() - 0.5 ... xs.max() + 0.5);
masks are (H, W) bool in the same image.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from cad_store.views import mask_bbox
from workers.stages.detect import Instance, clip_hint, box_iou, check_rgb


@dataclass(frozen=True)
class DetectConfig:
    """Every threshold of the classical detector (reported as model_versions.detector)."""

    version: str = "classical-2"
    # Proposal maps (long side proposal_side px).
    proposal_side: int = 96
    border_frac: float = 0.06  # border strip width, fraction of the short side
    border_clusters: int = 6  # k-means colours per border side
    contrast_scale: float = 18.0  # Lab distance d -> 1 - exp(-d / scale)
    geodesic_clip: float = 2.0  # Lab step below which a grid edge costs nothing (texture)
    geodesic_scale: float = 30.0  # geodesic distance g -> 1 - exp(-g / scale)
    seg_sigma: float = 0.5  # Felzenszwalb segments for the straddling feature
    seg_k: float = 100.0
    seg_min_size: int = 20
    colour_bins: int = 8  # per Lab channel, colour-contrast histograms
    # Candidate boxes.
    window_grid_side: int = 48  # the max-sum window search runs on the map resized to this long side
    window_taus: tuple[float, ...] = (0.0, 0.25, 0.5, 0.75, 1.0, 1.5, 2.0)  # max-sum windows at mean + k std
    component_levels: tuple[float, ...] = (0.3, 0.4, 0.5, 0.6, 0.7)  # components of map > level * max
    components_per_level: int = 5
    min_component_px: int = 6
    # Linear ranking of candidates: (feature, mean, std, weight), fitted with a per-image softmax
    # (target ~ IoU^4 with the GT box) on synthetic set seed 3 (workers/bench/make.py), disjoint
    # from the evaluation seeds.
    rank_weights: tuple[tuple[str, float, float, float], ...] = (
        ("C_contrast", 0.1412, 0.1132, 0.1474), ("C_edge", 0.3689, 0.1261, -0.7527),
        ("C_fill", 0.5194, 0.3032, 0.8311), ("C_inner", 0.4240, 0.1379, -0.0997),
        ("C_peak", 0.8461, 0.1873, -0.2476), ("C_ring", 0.2828, 0.1058, -0.2877),
        ("G_contrast", 0.1209, 0.1175, 0.0534), ("G_edge", 0.1438, 0.1431, 0.1430),
        ("G_fill", 0.2719, 0.3005, -0.3560), ("G_inner", 0.1976, 0.1656, 0.1953),
        ("G_peak", 0.7340, 0.3295, 0.2888), ("G_ring", 0.0766, 0.0952, 0.2739),
        ("avg_contrast", 0.1311, 0.0925, 0.1241), ("avg_edge", 0.2563, 0.1169, -0.3183),
        ("avg_fill", 0.4479, 0.3330, 0.3135), ("avg_inner", 0.3108, 0.1299, 0.0716),
        ("avg_peak", 0.8057, 0.2352, 0.2674), ("avg_ring", 0.1797, 0.0879, -0.0248),
        ("cc", 0.3748, 0.1947, 0.3791), ("log_area", -3.4207, 1.7998, -1.0670),
        ("log_area2", 14.9405, 13.1388, -2.6507), ("log_aspect", 0.6467, 0.5283, -0.4540),
        ("ss", 0.3928, 0.3178, 0.5294), ("touch", 0.4010, 0.7226, -0.9499),
        ("touches", 0.2937, 0.4554, 0.0269),
    )
    rank_bias: float = 0.0
    # Segmentation (GrabCut on a reduced crop, never at full size).
    grabcut_side: int = 160  # long side of the crop given to GrabCut
    grabcut_iters: int = 3
    crop_margin: float = 0.35  # crop = box grown by this fraction of its size per side
    box_slack: float = 0.2  # probable background up to this fraction of box size outside the box
    fg_level: float = 0.15  # map level (x max in the box) below which the box interior starts as probable bg
    hint_slack: float = 0.0  # with a client box: outside it is definite background
    hint_use_prior: bool = False  # with a client box: also start low-map pixels inside it as probable bg
    min_area_frac: float = 0.002  # masks smaller than this fraction of the image are dropped
    keep_component_frac: float = 0.15  # keep mask components at least this fraction of the largest
    hole_frac: float = 0.02  # fill holes smaller than this fraction of the mask area
    # Objectness score in 0..1: sigmoid(score_a * rank + score_b * mask contrast + score_c).
    # Logistic fit on seed 3 (+ 80 object-free images, seed 4): correct box vs wrong box / no object.
    score_a: float = 0.948
    score_b: float = 2.018
    score_c: float = -3.855
    min_score: float = 0.2  # below it, nothing is returned (keeps ~96 % of correct boxes, see report)
    min_map_peak: float = 0.15  # "avg" map maximum below this: nothing stands out, return []
    overlap_max: float = 0.3  # further objects: candidate boxes overlapping a kept one by more IoU are skipped


DEFAULT_CONFIG = DetectConfig()


# ----------------------------------------------------------------------------- proposal maps


def _resize_long(img: np.ndarray, side: int, interp=cv2.INTER_AREA) -> tuple[np.ndarray, float]:
    """Resize so the long side is <= side; returns (image, scale = new px per old px)."""
    h, w = img.shape[:2]
    s = min(1.0, side / max(h, w))
    if s >= 1.0:
        return img, 1.0
    return cv2.resize(img, (max(1, round(w * s)), max(1, round(h * s))), interpolation=interp), s


def _lab(rgb_u8: np.ndarray) -> np.ndarray:
    """(h, w, 3) uint8 RGB -> (h, w, 3) float32 CIE Lab (L 0..100)."""
    return cv2.cvtColor(rgb_u8.astype(np.float32) / 255.0, cv2.COLOR_RGB2Lab)


def border_contrast(lab: np.ndarray, cfg: DetectConfig = DEFAULT_CONFIG) -> np.ndarray:
    """(h, w) float32: Lab distance to the border colours (k-means per side), second-smallest over
    the four sides so that an object may touch one side."""
    h, w = lab.shape[:2]
    b = max(2, int(round(cfg.border_frac * min(h, w))))
    sides = [lab[:b].reshape(-1, 3), lab[-b:].reshape(-1, 3), lab[:, :b].reshape(-1, 3), lab[:, -b:].reshape(-1, 3)]
    flat = lab.reshape(-1, 3)
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 10, 0.5)
    dists = []
    for px in sides:
        cv2.setRNGSeed(0)
        _, _, centres = cv2.kmeans(np.ascontiguousarray(px, np.float32), min(cfg.border_clusters, len(px)), None,
                                   crit, 1, cv2.KMEANS_PP_CENTERS)
        dists.append(np.sqrt(((flat[:, None, :] - centres[None, :, :]) ** 2).sum(-1)).min(axis=1))
    return np.sort(np.stack(dists), axis=0)[1].reshape(h, w).astype(np.float32)


def geodesic_to_border(lab: np.ndarray, clip: float) -> np.ndarray:
    """(h, w) float32: geodesic distance to the image border on the 4-connected pixel grid, edge
    weight max(0, |Lab difference| - clip) (Wei et al. 2012, geodesic saliency)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra

    h, w = lab.shape[:2]
    idx = np.arange(h * w).reshape(h, w)
    dx = np.sqrt(((lab[:, 1:] - lab[:, :-1]) ** 2).sum(-1))
    dy = np.sqrt(((lab[1:] - lab[:-1]) ** 2).sum(-1))
    rows = np.concatenate([idx[:, :-1].ravel(), idx[:-1].ravel()])
    cols = np.concatenate([idx[:, 1:].ravel(), idx[1:].ravel()])
    wts = np.maximum(np.concatenate([dx.ravel(), dy.ravel()]) - clip, 0) + 1e-3
    graph = coo_matrix((wts, (rows, cols)), shape=(h * w, h * w)).tocsr()
    border = np.unique(np.concatenate([idx[0], idx[-1], idx[:, 0], idx[:, -1]]))
    return dijkstra(graph, directed=False, indices=border, min_only=True).reshape(h, w).astype(np.float32)


@dataclass
class Proposals:
    """Low-resolution analysis of one image (long side cfg.proposal_side)."""

    scale: float  # proposal px per work px
    small: np.ndarray  # (h, w, 3) uint8 RGB
    maps: dict  # name -> (h, w) float32 in 0..1: "C" border contrast, "G" geodesic, "avg" their mean
    segments: np.ndarray  # (h, w) int32 Felzenszwalb segment ids
    colour_bins: np.ndarray  # (h, w) int quantised Lab colour


def proposal_maps(rgb: np.ndarray, cfg: DetectConfig = DEFAULT_CONFIG) -> Proposals:
    small, s = _resize_long(rgb, cfg.proposal_side)
    small = cv2.GaussianBlur(small, (3, 3), 0)
    lab = _lab(small)
    c = 1.0 - np.exp(-border_contrast(lab, cfg) / cfg.contrast_scale)
    g = 1.0 - np.exp(-geodesic_to_border(lab, cfg.geodesic_clip) / cfg.geodesic_scale)
    seg = cv2.ximgproc.segmentation.createGraphSegmentation(cfg.seg_sigma, cfg.seg_k, cfg.seg_min_size)
    segments = seg.processImage(cv2.cvtColor(small, cv2.COLOR_RGB2BGR))
    nb = cfg.colour_bins
    q = (np.clip(lab[..., 0] / 100 * nb, 0, nb - 1).astype(int) * nb
         + np.clip((lab[..., 1] + 100) / 200 * nb, 0, nb - 1).astype(int)) * nb \
        + np.clip((lab[..., 2] + 100) / 200 * nb, 0, nb - 1).astype(int)
    return Proposals(s, small, {"C": c.astype(np.float32), "G": g.astype(np.float32),
                                "avg": (0.5 * (c + g)).astype(np.float32)}, segments, q)


# ----------------------------------------------------------------------------- candidate boxes


def best_box(m: np.ndarray, tau: float) -> tuple[tuple[int, int, int, int], float]:
    """Window [x0, x1) x [y0, y1) of m (h, w) maximising sum(m - tau), and that sum."""
    h, w = m.shape
    cs = np.vstack([np.zeros((1, w), np.float32), np.cumsum(m.astype(np.float32) - np.float32(tau), axis=0)])
    y0, y1 = np.triu_indices(h + 1, 1)
    cols = cs[y1] - cs[y0]  # (pairs, w): column sums of each row band
    pre = np.hstack([np.zeros((len(cols), 1), np.float32), np.cumsum(cols, axis=1)])  # (pairs, w+1)
    run_min = np.minimum.accumulate(pre, axis=1)
    idx = np.broadcast_to(np.arange(pre.shape[1]), pre.shape)
    arg_min = np.maximum.accumulate(np.where(pre <= run_min, idx, 0), axis=1)
    gain = pre[:, 1:] - run_min[:, :-1]
    p, x1 = np.unravel_index(int(np.argmax(gain)), gain.shape)
    return (int(arg_min[p, x1]), int(y0[p]), int(x1) + 1, int(y1[p])), float(gain[p, x1])


def candidate_boxes(maps: dict, cfg: DetectConfig = DEFAULT_CONFIG) -> list[tuple[int, int, int, int]]:
    """Boxes [x0, y0, x1, y1) in proposal px: max-sum windows at several thresholds and the largest
    connected components at several levels, for each map."""
    out: set = set()
    for name in ("C", "G", "avg"):
        m = maps[name]
        h, w = m.shape
        coarse, _ = _resize_long(m, cfg.window_grid_side)
        fx, fy = w / coarse.shape[1], h / coarse.shape[0]
        mu, sd = float(coarse.mean()), float(coarse.std())
        for k in cfg.window_taus:
            (x0, y0, x1, y1), gain = best_box(coarse, mu + k * sd)
            if gain > 0:
                out.add((int(x0 * fx), int(y0 * fy), min(w, int(np.ceil(x1 * fx))), min(h, int(np.ceil(y1 * fy)))))
        for q in cfg.component_levels:
            bm = cv2.morphologyEx((m > q * m.max()).astype(np.uint8), cv2.MORPH_CLOSE, np.ones((3, 3), np.uint8))
            n, _, st, _ = cv2.connectedComponentsWithStats(bm, connectivity=8)
            for i in np.argsort(-st[1:, cv2.CC_STAT_AREA])[: cfg.components_per_level] + 1:
                x, y, w, h, a = (int(v) for v in st[i])
                if a >= cfg.min_component_px:
                    out.add((x, y, x + w, y + h))
    return sorted(out)


def box_features(p: Proposals, b: tuple[int, int, int, int]) -> dict[str, float]:
    """Objectness features of one box (proposal px): map contrast to a ring, map on the box edge,
    fill, peak; area, aspect, border contact; superpixel straddling; colour-histogram contrast."""
    x0, y0, x1, y1 = b
    h, w = p.segments.shape
    bw, bh = x1 - x0, y1 - y0
    f: dict[str, float] = {}
    r = max(1, int(round(0.2 * max(bw, bh))))
    X0, Y0, X1, Y1 = max(0, x0 - r), max(0, y0 - r), min(w, x1 + r), min(h, y1 + r)
    for name, m in p.maps.items():
        inside, outer = m[y0:y1, x0:x1], m[Y0:Y1, X0:X1]
        ring_n = outer.size - inside.size
        ring = float(outer.sum() - inside.sum()) / ring_n if ring_n > 0 else 0.0
        edge = np.concatenate([m[y0, x0:x1], m[y1 - 1, x0:x1], m[y0:y1, x0], m[y0:y1, x1 - 1]])
        mmax = max(1e-6, float(m.max()))
        f.update({f"{name}_inner": float(inside.mean()), f"{name}_ring": ring, f"{name}_contrast": float(inside.mean()) - ring,
                  f"{name}_edge": float(edge.mean()), f"{name}_fill": float((inside > 0.5 * mmax).mean()),
                  f"{name}_peak": float(inside.max()) / mmax})
    f["log_area"] = float(np.log(bw * bh / (h * w) + 1e-4))
    f["log_area2"] = f["log_area"] ** 2
    f["log_aspect"] = float(np.log(max(bw / bh, bh / bw)))
    touch = int(x0 == 0) + int(y0 == 0) + int(x1 == w) + int(y1 == h)
    f["touch"], f["touches"] = float(touch), float(touch > 0)
    # Superpixel straddling (Alexe et al. 2012) and colour-histogram contrast to a ring.
    inside = np.zeros((h, w), bool)
    inside[y0:y1, x0:x1] = True
    ids, n = p.segments.ravel(), int(p.segments.max()) + 1
    tot, inn = np.bincount(ids, minlength=n), np.bincount(ids[inside.ravel()], minlength=n)
    f["ss"] = 1.0 - float(np.minimum(inn, tot - inn).sum()) / max(1, bw * bh)
    r = max(1, int(round(0.25 * max(bw, bh))))
    ring = np.zeros((h, w), bool)
    ring[max(0, y0 - r):min(h, y1 + r), max(0, x0 - r):min(w, x1 + r)] = True
    ring &= ~inside
    nb = int(p.colour_bins.max()) + 1
    if ring.any():
        hi = np.bincount(p.colour_bins[inside], minlength=nb) / float(inside.sum())
        hr = np.bincount(p.colour_bins[ring], minlength=nb) / float(ring.sum())
        f["cc"] = float(0.5 * ((hi - hr) ** 2 / (hi + hr + 1e-9)).sum())
    else:
        f["cc"] = 0.0
    return f


def rank_score(f: dict[str, float], cfg: DetectConfig = DEFAULT_CONFIG) -> float:
    """Linear objectness score of box features (weights fitted on synthetic data, see DetectConfig)."""
    return cfg.rank_bias + sum(w * (f[name] - mu) / sd for name, mu, sd, w in cfg.rank_weights)


# ----------------------------------------------------------------------------- segmentation


def grabcut_in_box(rgb, box, prior, prior_scale, cfg: DetectConfig, slack: float) -> np.ndarray:
    """GrabCut around box (x0, y0, x1, y1 float, work px with pixel i spanning [i, i + 1)) on a crop
    resized to long side cfg.grabcut_side. Inside the box: probable foreground (probable background
    where the prior map, (h, w) float32 at prior_scale of the work image, is low); within `slack` x box
    size outside it: probable background; beyond: background. Returns (H, W) bool, work image."""
    H, W = rgb.shape[:2]
    x0, y0, x1, y1 = box
    bw, bh = max(2.0, x1 - x0), max(2.0, y1 - y0)
    cx0, cy0 = int(max(0, np.floor(x0 - cfg.crop_margin * bw))), int(max(0, np.floor(y0 - cfg.crop_margin * bh)))
    cx1, cy1 = int(min(W, np.ceil(x1 + cfg.crop_margin * bw))), int(min(H, np.ceil(y1 + cfg.crop_margin * bh)))
    crop = rgb[cy0:cy1, cx0:cx1]
    small, s = _resize_long(crop, cfg.grabcut_side)
    h, w = small.shape[:2]
    # Box in crop-small coordinates (pixel edges), and a slack band around it.
    bx0, by0, bx1, by1 = (x0 - cx0) * s, (y0 - cy0) * s, (x1 - cx0) * s, (y1 - cy0) * s
    sl_x, sl_y = slack * bw * s, slack * bh * s
    gc = np.full((h, w), cv2.GC_BGD, np.uint8)
    ys, xs = np.mgrid[0:h, 0:w]
    near = (xs + 0.5 >= bx0 - sl_x) & (xs + 0.5 <= bx1 + sl_x) & (ys + 0.5 >= by0 - sl_y) & (ys + 0.5 <= by1 + sl_y)
    inside = (xs + 0.5 >= bx0) & (xs + 0.5 <= bx1) & (ys + 0.5 >= by0) & (ys + 0.5 <= by1)
    gc[near] = cv2.GC_PR_BGD
    gc[inside] = cv2.GC_PR_FGD
    if prior is not None:
        # Prior map resampled onto the crop: low values inside the box start as probable background.
        mx = ((xs + 0.5) / s + cx0) * prior_scale - 0.5
        my = ((ys + 0.5) / s + cy0) * prior_scale - 0.5
        p = cv2.remap(prior, mx.astype(np.float32), my.astype(np.float32), cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        gc[inside & (p < cfg.fg_level * float(p[inside].max() if inside.any() else 1.0))] = cv2.GC_PR_BGD
    if not (gc == cv2.GC_PR_FGD).any():
        gc[inside] = cv2.GC_PR_FGD
    if not ((gc == cv2.GC_BGD) | (gc == cv2.GC_PR_BGD)).any():  # box = whole crop: frame as background
        gc[[0, -1], :] = cv2.GC_PR_BGD
        gc[:, [0, -1]] = cv2.GC_PR_BGD
    bgm, fgm = np.zeros((1, 65), np.float64), np.zeros((1, 65), np.float64)
    try:
        cv2.setRNGSeed(0)  # its k-means start draws from OpenCV's thread RNG: one photo, one mask
        cv2.grabCut(small, gc, None, bgm, fgm, cfg.grabcut_iters, cv2.GC_INIT_WITH_MASK)
    except cv2.error:
        gc = np.where(inside, cv2.GC_PR_FGD, cv2.GC_BGD).astype(np.uint8)
    fg = ((gc == cv2.GC_FGD) | (gc == cv2.GC_PR_FGD)).astype(np.float32)
    up = cv2.resize(fg, (cx1 - cx0, cy1 - cy0), interpolation=cv2.INTER_LINEAR) > 0.5
    mask = np.zeros((H, W), bool)
    mask[cy0:cy1, cx0:cx1] = up
    return mask


def clean_mask(mask: np.ndarray, cfg: DetectConfig = DEFAULT_CONFIG) -> np.ndarray:
    """Open/close, keep the main components, fill small holes; (H, W) bool -> (H, W) bool."""
    area = int(np.count_nonzero(mask))
    if area == 0:
        return mask
    r = max(1, int(round(0.004 * np.sqrt(area) * 2)))
    # Work in the mask's box plus a margin of background wider than the closing reaches: the
    # same result as on the whole photo, at a fraction of its cost.
    ys, xs = np.nonzero(mask.any(1))[0], np.nonzero(mask.any(0))[0]
    pad = 2 * r + 3
    y0, y1 = max(0, ys[0] - pad), min(mask.shape[0], ys[-1] + pad + 1)
    x0, x1 = max(0, xs[0] - pad), min(mask.shape[1], xs[-1] + pad + 1)
    out = np.zeros(mask.shape, bool)
    out[y0:y1, x0:x1] = _clean_window(mask[y0:y1, x0:x1].astype(np.uint8), r, cfg)
    return out


def _clean_window(m: np.ndarray, r: int, cfg: DetectConfig) -> np.ndarray:
    """clean_mask's work on a uint8 window whose edges are background (or the photo's edges)."""
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
    m = cv2.morphologyEx(cv2.morphologyEx(m, cv2.MORPH_OPEN, k), cv2.MORPH_CLOSE, k)
    n, lab, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
    if n <= 1:
        return m.astype(bool)
    areas = stats[1:, cv2.CC_STAT_AREA]
    keep = np.flatnonzero(areas >= cfg.keep_component_frac * areas.max()) + 1
    m = np.isin(lab, keep).astype(np.uint8)
    inv = 1 - m
    n, lab, stats, _ = cv2.connectedComponentsWithStats(inv, connectivity=4)
    small_holes = [i for i in range(1, n) if stats[i, cv2.CC_STAT_AREA] < cfg.hole_frac * m.sum()
                   and stats[i, cv2.CC_STAT_LEFT] > 0 and stats[i, cv2.CC_STAT_TOP] > 0
                   and stats[i, cv2.CC_STAT_LEFT] + stats[i, cv2.CC_STAT_WIDTH] < m.shape[1]
                   and stats[i, cv2.CC_STAT_TOP] + stats[i, cv2.CC_STAT_HEIGHT] < m.shape[0]]
    if small_holes:
        m[np.isin(lab, small_holes)] = 1
    return m.astype(bool)


def mask_contrast(mask: np.ndarray, p: Proposals) -> float:
    """Mean of the "avg" map inside the mask minus its mean in a ring around the mask (-1..1)."""
    m = p.maps["avg"]
    small = cv2.resize(mask.astype(np.uint8), (m.shape[1], m.shape[0]), interpolation=cv2.INTER_AREA) > 0
    if not small.any():
        return 0.0
    r = max(2, int(round(0.15 * np.sqrt(small.sum()))))
    ring = cv2.dilate(small.astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1,) * 2)) > 0
    ring &= ~small
    return float(m[small].mean() - m[ring].mean()) if ring.any() else 0.0


def _to_proposal_px(bb, p: Proposals) -> tuple[int, int, int, int]:
    """Pixel-edge work box -> integer box [x0, x1) x [y0, y1) in proposal px (at least 1 px)."""
    h, w = p.segments.shape
    x0, y0 = int(np.floor((bb[0] + 0.5) * p.scale)), int(np.floor((bb[1] + 0.5) * p.scale))
    x1, y1 = int(np.ceil((bb[2] + 0.5) * p.scale)), int(np.ceil((bb[3] + 0.5) * p.scale))
    x0, y0 = min(max(0, x0), w - 1), min(max(0, y0), h - 1)
    return x0, y0, min(w, max(x0 + 1, x1)), min(h, max(y0 + 1, y1))


def _sigmoid(x: float) -> float:
    return float(1.0 / (1.0 + np.exp(-x)))


# ----------------------------------------------------------------------------- entry point


def segment_in_box(rgb: np.ndarray, box, p: Proposals, cfg: DetectConfig = DEFAULT_CONFIG) -> np.ndarray:
    """GrabCut inside a client-style box (work px, pixel-edge, already clipped) -> (H, W) bool mask.
    p: this image's proposal maps (compute them once per image when segmenting several boxes)."""
    x0, y0, x1, y1 = box
    prior = p.maps["avg"] if cfg.hint_use_prior else None
    return clean_mask(grabcut_in_box(rgb, (x0 + 0.5, y0 + 0.5, x1 + 0.5, y1 + 0.5), prior, p.scale, cfg,
                                      cfg.hint_slack), cfg)


def ranked_candidates(p: Proposals, cfg: DetectConfig = DEFAULT_CONFIG) -> list[tuple[float, tuple[int, int, int, int]]]:
    """(rank score, box in proposal px) for every candidate, best first."""
    scored = [(rank_score(box_features(p, b), cfg), b) for b in candidate_boxes(p.maps, cfg)]
    return sorted(scored, key=lambda t: -t[0])


def detect(rgb: np.ndarray, max_objects: int = 1, hint_bbox=None, config: DetectConfig = DEFAULT_CONFIG) -> list[Instance]:
    """Find up to max_objects object instances in rgb (H, W, 3) uint8 RGB (work image).

    hint_bbox: optional [x0, y0, x1, y1] (work px, pixel-edge) from the client: segment inside it,
    no proposals; the instance keeps that box when the mask comes out empty.
    Returns instances sorted by score, best first; [] when nothing object-like is found.
    """
    check_rgb(rgb)
    cfg = config
    H, W = rgb.shape[:2]
    p = proposal_maps(rgb, cfg)
    if hint_bbox is not None:
        x0, y0, x1, y1 = clip_hint(hint_bbox, W, H)
        mask = segment_in_box(rgb, (x0, y0, x1, y1), p, cfg)
        bb = mask_bbox(mask) or (x0, y0, x1, y1)
        rank = rank_score(box_features(p, _to_proposal_px(bb, p)), cfg)
        score = _sigmoid(cfg.score_a * rank + cfg.score_b * mask_contrast(mask, p) + cfg.score_c)
        return [Instance(bbox=bb, mask=mask, score=score)]
    if float(p.maps["avg"].max()) < cfg.min_map_peak:  # flat image: nothing stands out
        return []
    out: list[Instance] = []
    kept_boxes: list = []  # one GrabCut per tried box: at most max_objects tries
    for rank, b in ranked_candidates(p, cfg):
        if len(kept_boxes) >= max(1, int(max_objects)):
            break
        if any(box_iou(b, k) > cfg.overlap_max for k in kept_boxes):
            continue
        kept_boxes.append(b)
        box = tuple(v / p.scale for v in b)  # work px, pixel i spanning [i, i + 1)
        mask = clean_mask(grabcut_in_box(rgb, box, p.maps["avg"], p.scale, cfg, cfg.box_slack), cfg)
        for other in out:
            mask &= ~other.mask
        bb = mask_bbox(mask)
        if bb is None or mask.sum() < cfg.min_area_frac * H * W:
            continue
        score = _sigmoid(cfg.score_a * rank + cfg.score_b * mask_contrast(mask, p) + cfg.score_c)
        if score < cfg.min_score:
            continue
        out.append(Instance(bbox=bb, mask=mask, score=score))
    return sorted(out, key=lambda i: -i.score)


class ClassicalDetector:
    """The Detector interface over detect() (workers.stages.detect)."""

    def __init__(self, config: DetectConfig = DEFAULT_CONFIG):
        self.config = config
        self.version = config.version

    def detect(self, rgb: np.ndarray, max_objects: int = 1, hint_bbox=None, wanted: int | None = None) -> list[Instance]:
        return detect(rgb, max_objects=max_objects, hint_bbox=hint_bbox, config=self.config)
