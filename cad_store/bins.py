"""The paper's 15-degree viewpoint grid (Eq. 4) and the 288 cached views.

Convention (PoseContrast reference): labels are azimuth a in [0, 360), elevation e + 90 in
[0, 180], in-plane (i + 180) % 360; bin = floor(label / 15); the offset is the fraction in [0, 1)
of the bin, so angle label = 15 * (bin + offset) (Eq. 4). Cached views sit at bin centres
(offset 0.5). A view index is az_bin * EL_BINS + el_bin.
"""
from __future__ import annotations

import numpy as np

BIN_DEG = 15.0
AZ_BINS = 24
EL_BINS = 12
IP_BINS = 24
N_VIEWS = AZ_BINS * EL_BINS


def angle_from_bin(bin_index: int | np.ndarray, offset: float | np.ndarray) -> float | np.ndarray:
    """Eq. 4: label angle = 15 * (bin + offset), degrees."""
    return BIN_DEG * (np.asarray(bin_index, dtype=np.float64) + offset)


def azimuth_label(a: float) -> float:
    return float(a % 360.0)


def elevation_label(e: float) -> float:
    return float(np.clip(e + 90.0, 0.0, 180.0 - 1e-9))


def inplane_label(i: float) -> float:
    return float((i + 180.0) % 360.0)


def bins_of(a: float, e: float, i: float) -> tuple[tuple[int, float], tuple[int, float], tuple[int, float]]:
    """(a, e, i) degrees -> ((bin, offset) for azimuth, elevation, in-plane)."""
    out = []
    for label in (azimuth_label(a), elevation_label(e), inplane_label(i)):
        b = int(label // BIN_DEG)
        out.append((b, label / BIN_DEG - b))
    return out[0], out[1], out[2]


def angles_from_bins(az_bin: int, el_bin: int, ip_bin: int, offsets=(0.5, 0.5, 0.5)) -> tuple[float, float, float]:
    """Inverse of bins_of: back from labels to (a, e, i) degrees."""
    a = float(angle_from_bin(az_bin, offsets[0]))
    e = float(angle_from_bin(el_bin, offsets[1])) - 90.0
    i = float(angle_from_bin(ip_bin, offsets[2])) - 180.0
    return a, e, i


def view_index(az_bin: int, el_bin: int) -> int:
    return int(az_bin) * EL_BINS + int(el_bin)


def view_bins(view: int) -> tuple[int, int]:
    return int(view) // EL_BINS, int(view) % EL_BINS


def view_angles(view: int) -> tuple[float, float]:
    """Bin-centre (azimuth, elevation) in degrees of a cached view."""
    az_bin, el_bin = view_bins(view)
    a, e, _ = angles_from_bins(az_bin, el_bin, 0)
    return a, e


def view_of(a: float, e: float) -> int:
    (ab, _), (eb, _), _ = bins_of(a, e, 0.0)
    return view_index(ab, eb)


def neighbours(view: int, radius: int = 1) -> list[int]:
    """The view and its neighbours within `radius` bins (azimuth wraps, elevation clamps)."""
    az_bin, el_bin = view_bins(view)
    out = []
    for de in range(-radius, radius + 1):
        eb = el_bin + de
        if not 0 <= eb < EL_BINS:
            continue
        for da in range(-radius, radius + 1):
            out.append(view_index((az_bin + da) % AZ_BINS, eb))
    return out
