"""Rotational symmetry of a CAD model about its canonical up axis (+z), found from its cached renders.

Why the cache is enough: the camera of cached view (az, el) is view_rotation(az, el, 0) and
view_rotation(a + t, e, i) = view_rotation(a, e, i) @ Rz(t) (cad_store/frames.py, checked in the
tests). So the camera at azimuth a + t sees the model exactly as the camera at azimuth a sees the
model rotated by Rz(t). If Rz(t) maps the model onto itself, the views (az, el) and (az + k, el),
t = 15 k degrees, are the same image (the bbox-normalised crop, built from the model's convex hull,
is the same too). detect_symmetry compares the depth maps of every such pair of cached views,
for every shift k in 1..23 bins.

Limits:
- Only symmetries whose angle is a multiple of the 15-degree azimuth bin can be seen: orders
  2, 3, 4, 6, 8 and 12. An object symmetric under every 15-degree shift is reported continuous
  (order 0; a true 24-fold object is reported so too, and so is a fine polygon, about 20 sides
  or more, see order_from_scores). 5-fold, 7-fold, ... objects come out 1 (or 2 when also 2-fold,
  like a 10-gon).
- The axis is canonical +z through the origin, i.e. the bounding-box centre. An odd-order object
  whose bbox centre is off its axis (a triangular prism) is not symmetric about it and comes out 1.
- Geometry only (depth and silhouette): a texture or print that breaks the symmetry is ignored,
  and so is relief below about DEPTH_TOL of the model's size (a clock dial on a flat front).
- Mirror symmetry is not rotational symmetry: a chair or car (left/right mirror-symmetric) seen
  from the front and from the back has the same silhouette but not the same depth, so it is 1.

Symmetry.rotations() are canonical-frame rotations S with model o S = model (S maps the model
onto itself); a pose R_cam_from_canon is then equivalent to every R @ S. Pure numpy (scipy's
cKDTree is used for ADD-S when installed).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cad_store import bins
from cad_store.frames import geodesic_deg, rot_z, rotation_to_angles

CONTINUOUS = 0
CONTINUOUS_STEP_DEG = 15.0  # sampling of Symmetry.rotations() for continuous symmetry

# Detection thresholds, measured on primitives and the 87 default-catalog models (crop 160, depth
# 80 x 80; see shift_scores). With them, true symmetries score <= 0.005 (tessellation of cylinders,
# irregularly meshed round table tops, float16 depth) and the nearest misses 0.011-0.04 (a 10-gon
# turned by 90 degrees; a grandfather clock, front relief ~1% of its size: 0.014; a mantel clock's
# dial bezel: 0.020; a 12-gon turned by 15 degrees: 0.035; a drawer unit with a flat back: 0.12).
DEPTH_TOL = 0.02  # depths agree within this fraction of the bounding radius (float16 step <= 0.0044)
SCORE_PERCENTILE = 95.0  # a shift's score: this percentile of its per-view mismatches
MATCH_SCORE = 0.008  # a shift is a symmetry when its score is at most this


@dataclass(frozen=True)
class Symmetry:
    """Rotational symmetry about canonical +z: order n (Rz(360/n) maps the model onto itself),
    1 = none, 0 = continuous (a body of revolution). `scores` is the detector's evidence: the
    mismatch score of each azimuth shift k = 1..23 bins (empty when not detected from renders)."""

    order: int = 1
    scores: tuple[float, ...] = ()

    def __post_init__(self):
        if self.order < 0:
            raise ValueError("order must be >= 0 (0 = continuous)")

    @property
    def is_symmetric(self) -> bool:
        return self.order != 1

    @property
    def is_continuous(self) -> bool:
        return self.order == CONTINUOUS

    def angles_deg(self) -> list[float]:
        """The symmetry angles t (S = Rz(t)), identity first; continuous: every CONTINUOUS_STEP_DEG."""
        if self.order == CONTINUOUS:
            return [float(t) for t in np.arange(0.0, 360.0, CONTINUOUS_STEP_DEG)]
        return [360.0 * j / self.order for j in range(self.order)]

    def rotations(self) -> list[np.ndarray]:
        """(3, 3) canonical-frame rotations S with model o S = model, identity first."""
        return [rot_z(t) for t in self.angles_deg()]


NO_SYMMETRY = Symmetry(1)


# --- detection ---------------------------------------------------------------------------------


def _filter3(x: np.ndarray, op, fill) -> np.ndarray:
    """3 x 3 min / max (op = np.minimum / np.maximum) over the last two axes, `fill` outside."""
    pad = np.pad(x, [(0, 0)] * (x.ndim - 2) + [(1, 1), (1, 1)], constant_values=fill)
    rows = op(op(pad[..., :-2, :], pad[..., 1:-1, :]), pad[..., 2:, :])  # separable: rows, then columns
    return op(op(rows[..., :-2], rows[..., 1:-1]), rows[..., 2:])


def _neighbourhood(d: np.ndarray, fg: np.ndarray, tol: float) -> tuple[np.ndarray, ...]:
    """3 x 3 neighbourhood summaries of view stacks d (..., h, w; foreground fg): the lowest
    foreground depth - tol and the highest + tol (+inf / -inf where there is none), and whether
    any neighbour is background (outside the image counts as background)."""
    lo = _filter3(np.where(fg, d, np.inf).astype(np.float32), np.minimum, np.inf)
    hi = _filter3(np.where(fg, d, -np.inf).astype(np.float32), np.maximum, -np.inf)
    any_bg = _filter3(~fg, np.maximum, True)
    return lo - tol, hi + tol, any_bg


def _unmatched_count(a: np.ndarray, fg: np.ndarray, nb: tuple[np.ndarray, ...]) -> np.ndarray:
    """Per view, the pixels of `a` (foreground `fg`) that no pixel of the other view's 3 x 3
    neighbourhood `nb` (_neighbourhood) agrees with: a background pixel needs a background
    neighbour, a foreground pixel a depth within [lowest - tol, highest + tol] of the foreground
    neighbours. The one-pixel slack absorbs rasterisation and the sub-pixel crop differences that
    tessellation makes. (A background pixel, 0, is never within a foreground range: tol < depth.)"""
    lo, hi, any_bg = nb
    ok = a >= lo
    ok &= a <= hi
    ok |= any_bg & ~fg
    return ok[0, 0].size - ok.sum(axis=(-2, -1))


def _stack_scores(d: np.ndarray, tol: float) -> np.ndarray:
    """(24, 12, h, w) views -> (24 shifts, 24 az, 12 el) mismatch in [0, 1] of the views (az, el)
    and (az + k, el): unmatched pixels of both directions over twice the foreground union
    (0 = identical, 1 = disjoint). Shifts k and 24 - k compare the same pairs: k <= 12 computed."""
    N = bins.AZ_BINS
    twice = lambda x: np.concatenate([x, x])  # twice(x)[k : k + N][az] = view (az + k) % N
    fg = d > 0
    nb = _neighbourhood(d, fg, tol)
    d2, fg2, nb2 = twice(d), twice(fg), tuple(twice(x) for x in nb)
    out = np.zeros((N,) + d.shape[:2])
    for k in range(1, N // 2 + 1):
        dk, fgk, nbk = d2[k : k + N], fg2[k : k + N], tuple(x[k : k + N] for x in nb2)
        bad = _unmatched_count(d, fg, nbk) + _unmatched_count(dk, fgk, nb)
        union = (fg | fgk).sum(axis=(-2, -1))
        out[k] = bad / np.maximum(2 * union, 1)
        if k < N - k:  # pair (az, az - k) is pair (az - k, az) of shift k
            out[N - k] = np.roll(out[k], k, axis=0)
    return out


def shift_scores(
    depth: np.ndarray,
    masks: np.ndarray | None = None,
    radius: float | None = None,
    depth_tol: float = DEPTH_TOL,
) -> np.ndarray:
    """Mismatch score of every azimuth shift k = 0..23 bins (index k; score[0] = 0).

    Per pair of views (az, el), (az + k, el): the fraction of pixels that have no agreeing pixel
    nearby in the other view (_unmatched_count; depths agree within depth_tol * radius; with masks,
    the silhouettes are also compared at the masks' resolution and the worse of the two counts).
    The shift's score is the SCORE_PERCENTILE percentile over the 288 pairs (pairs with an empty
    view skipped): a high percentile, not the mean, so that a feature seen from only some views
    (a dial on the front) still counts, and not the max, which one bad view would decide.
    """
    depth = np.asarray(depth, dtype=np.float32)
    n, h, w = depth.shape
    if n != bins.N_VIEWS:
        raise ValueError(f"expected {bins.N_VIEWS} views, got {n}")
    fg = depth > 0
    if radius is None:  # the camera is 3.5 radii from the centre: visible depths are about that
        radius = float(np.median(depth[fg])) / 3.5 if fg.any() else 1.0
    grid = (bins.AZ_BINS, bins.EL_BINS)
    s = _stack_scores(depth.reshape(grid + (h, w)), depth_tol * radius)
    if masks is not None:
        masks = np.asarray(masks, dtype=bool)
        s = np.maximum(s, _stack_scores(masks.reshape(grid + masks.shape[-2:]).astype(np.float32), 0.5))
    valid = fg.reshape(grid + (-1,)).any(-1)
    out = np.zeros(bins.AZ_BINS)
    for k in range(1, bins.AZ_BINS):
        ok = valid & np.roll(valid, -k, axis=0)
        out[k] = float(np.percentile(s[k][ok], SCORE_PERCENTILE)) if ok.any() else 1.0
    return out


def order_from_scores(scores: np.ndarray, threshold: float = MATCH_SCORE) -> int:
    """Symmetry order from per-shift scores (index k = 0..23, score <= threshold = a match).

    Continuous (0) when the mean score over all 23 shifts matches: a fine polygon (a 20-gon, off
    a symmetry by at most 9 degrees at every shift) scores just around the threshold at every
    shift, and "every shift matches" would then make it 12-fold or 0 by chance. Otherwise the
    smallest k dividing 24 all of whose multiples match gives n = 24 / k (the matching shifts of a
    true symmetry form a group; a lone match, e.g. 90 without 180 degrees, is not taken).
    """
    scores = np.asarray(scores, dtype=np.float64)
    N = bins.AZ_BINS
    if scores[1:N].mean() <= threshold:
        return CONTINUOUS
    for k in range(2, N):
        if N % k == 0 and all(scores[j] <= threshold for j in range(k, N, k)):
            return N // k
    return 1


def detect_symmetry(
    depth: np.ndarray,
    masks: np.ndarray | None = None,
    radius: float | None = None,
    depth_tol: float = DEPTH_TOL,
    threshold: float = MATCH_SCORE,
) -> Symmetry:
    """Rotational symmetry about +z from the (288, h, w) cached depth maps (metres, 0 = background;
    view index az_bin * 12 + el_bin) and optionally the (288, H, W) silhouette masks.

    radius: the model's bounding radius in metres (estimated from the depths when None).
    """
    scores = shift_scores(depth, masks, radius, depth_tol)
    return Symmetry(order_from_scores(scores, threshold), tuple(float(s) for s in scores[1:]))


# --- symmetry-aware pose tools ------------------------------------------------------------------


def _wrap180(deg):
    return (np.asarray(deg, dtype=np.float64) + 180.0) % 360.0 - 180.0


def canonical_equivalent(R_cam_from_canon: np.ndarray, sym: Symmetry) -> np.ndarray:
    """The representative R @ S (S in sym's group) "nearest the canonical one": the one whose
    azimuth (frames.rotation_to_angles) is closest to 0 degrees, i.e. the model's front faces the
    camera as much as possible. R @ Rz(t) has azimuth a + t and the same elevation and in-plane
    angle, so: continuous -> exactly azimuth 0 (R @ Rz(-a)); order n -> the t = 360 j / n with
    |wrap(a + t)| smallest (a tie, e.g. a = 90 for n = 2, goes to the azimuth in [0, 180)). A view
    straight down/up has azimuth 0 by rotation_to_angles' convention and is returned unchanged.
    Maps every member of an equivalence class to the same rotation (up to those ties)."""
    R = np.asarray(R_cam_from_canon, dtype=np.float64)
    if sym.order == 1:
        return R.copy()
    a = rotation_to_angles(R)[0]
    if sym.order == CONTINUOUS:
        return R @ rot_z(-a)
    ts = 360.0 * np.arange(sym.order) / sym.order
    az = _wrap180(a + ts)
    # smallest |azimuth| (rounded so that ties are ties), then the non-negative one
    j = min(range(sym.order), key=lambda j: (round(abs(az[j]), 6), az[j] < 0))
    return R @ rot_z(ts[j])


def symmetric_geodesic_deg(R_a: np.ndarray, R_b: np.ndarray, sym: Symmetry) -> float:
    """min over S of geodesic_deg(R_a @ S, R_b). Continuous symmetry, exactly: {R_a Rz(t)} are all
    the rotations taking +z to u = R_a[:, 2], and the smallest rotation taking u to v = R_b[:, 2]
    turns by the angle between them, so the minimum is angle(R_a[:, 2], R_b[:, 2])."""
    R_a, R_b = np.asarray(R_a, dtype=np.float64), np.asarray(R_b, dtype=np.float64)
    if sym.order == CONTINUOUS:
        c = float(R_a[:, 2] @ R_b[:, 2]) / (np.linalg.norm(R_a[:, 2]) * np.linalg.norm(R_b[:, 2]))
        return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))
    return min(geodesic_deg(R_a @ S, R_b) for S in sym.rotations())


# --- ADD / ADD-S ----------------------------------------------------------------------------------


def _apply(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    T = np.asarray(T, dtype=np.float64)
    return points @ T[:3, :3].T + T[:3, 3]


def add(points: np.ndarray, T_est: np.ndarray, T_gt: np.ndarray) -> float:
    """ADD (Hinterstoisser et al. 2012): mean over model points of |T_est p - T_gt p| (units of points)."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    return float(np.linalg.norm(_apply(T_est, p) - _apply(T_gt, p), axis=1).mean())


def add_s(points: np.ndarray, T_est: np.ndarray, T_gt: np.ndarray) -> float:
    """ADD-S / ADI (Hinterstoisser et al. 2012; BOP e_ADI): mean over model points x1 of
    min over model points x2 of |T_est x1 - T_gt x2|. T_* are (4, 4) or (3, 4) model -> camera."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    est, gt = _apply(T_est, p), _apply(T_gt, p)
    try:
        from scipy.spatial import cKDTree
    except ImportError:  # chunked brute force
        best = np.empty(len(est))
        for i in range(0, len(est), 1024):
            d2 = ((est[i : i + 1024, None, :] - gt[None, :, :]) ** 2).sum(-1)
            best[i : i + 1024] = np.sqrt(d2.min(axis=1))
        return float(best.mean())
    return float(cKDTree(gt).query(est, k=1)[0].mean())
