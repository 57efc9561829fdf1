"""A mask's outline moved onto the photo's edges by a guided filter, at the photo's full size.

The refiners work on small crops (MaskNet 128 px, GrabCut 160 px), so an object 400 px wide gets
an outline traced at a third of its resolution. The guided filter (He et al. 2010,
``cv2.ximgproc.guidedFilter``) takes the mask as a 0/1 map and, within a radius, makes it a
local linear function of the photo's colours: where the photo has an edge near the outline,
the filtered map steps there, and its 0.5 level is the new outline. The radius grows with the
object (``radius_frac`` of its box's long side) so that it spans the refiners' error at any size.

Measured on 262 yardstick detections (`cadpose bench masks`; docs/BENCHMARKS.md, "MaskNet v2 on
3D-rendered scenes, and outlines snapped to the photo's edges"): the union of MaskNet v1's and
GrabCut's masks, median IoU 0.919 -> 0.935, mean 0.868 -> 0.881; ~4 ms per object.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from cad_store.views import mask_bbox


@dataclass(frozen=True)
class EdgeSnap:
    radius_frac: float = 0.05  # filter radius, x the mask box's long side
    min_radius: int = 2
    eps: float = 1e-3  # regularisation, in (0..1 colour)^2: smaller follows weaker edges
    level: float = 0.5
    margin: float = 0.15  # the window filtered: the box grown by this x its size (+ 2 radii) per side


def snap_to_edges(rgb: np.ndarray, mask: np.ndarray, params: EdgeSnap = EdgeSnap()) -> np.ndarray:
    """(H, W) bool mask of one object in rgb (H, W, 3) uint8 -> (H, W) bool mask whose outline
    follows the photo's edges. An empty mask, or an empty result, gives the mask as it was."""
    bb = mask_bbox(mask)
    if bb is None:
        return mask
    H, W = mask.shape
    x0, y0, x1, y1 = bb
    r = max(params.min_radius, int(round(params.radius_frac * max(x1 - x0, y1 - y0))))
    m = int(params.margin * max(x1 - x0, y1 - y0)) + 2 * r
    a, b = max(0, int(np.floor(x0)) - m), max(0, int(np.floor(y0)) - m)
    c, d = min(W, int(np.ceil(x1)) + m + 1), min(H, int(np.ceil(y1)) + m + 1)
    soft = cv2.ximgproc.guidedFilter(np.ascontiguousarray(rgb[b:d, a:c]), mask[b:d, a:c].astype(np.float32), r,
                                     params.eps * 255.0 ** 2)
    out = np.zeros_like(mask)
    out[b:d, a:c] = soft >= params.level
    return out if out.any() else mask
