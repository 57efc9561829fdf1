"""Eq. 32: does a better pose estimate rank the true CAD model higher? (Section 4.4, Tables 7-8)."""
from __future__ import annotations

from collections import defaultdict

import numpy as np

QUALITY_CLASSES = ("Better", "Same or similar", "Worse")
BAD_POSE_DEG = 45.0  # pose differences above this count as "Bad" and are excluded


def rank_difference(rank_conventional: int, rank_proposed: int) -> int:
    """s_corr,i = r_i,conventional - r_i,proposed (positive: the proposed pose ranks the true model higher)."""
    return int(rank_conventional) - int(rank_proposed)


def quality_class(err_conventional: float, err_proposed: float, same_within: float = 5.0) -> str | None:
    """Qualitative class of the proposed pose vs the conventional one; None = "Bad" (excluded)."""
    if min(err_conventional, err_proposed) > BAD_POSE_DEG:
        return None
    d = err_conventional - err_proposed
    return "Same or similar" if abs(d) <= same_within else ("Better" if d > 0 else "Worse")


def correlation_table(rows) -> dict[str, dict]:
    """rows: (class, rank_conventional, rank_proposed) -> {class: {n, mean_s_corr}}."""
    groups: dict[str, list[int]] = defaultdict(list)
    for cls, rc, rp in rows:
        groups[cls].append(rank_difference(rc, rp))
    return {c: {"n": len(v), "mean_s_corr": float(np.mean(v))} for c, v in groups.items()}
