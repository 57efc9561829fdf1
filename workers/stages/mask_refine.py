"""GrabCut seeded by a network's mask: the detector's masks, tightened on the photo's colours.

SegNet's masks come from a 1/4-resolution map of a 384 px image, so thin parts and outlines are
coarse (median mask IoU 0.83 on the yardstick). GrabCut on the photo itself follows the real
edges, but started from a bare box it must guess which box pixels are background, and it may
not grow past the box. Seeded from the network's mask instead:

* the crop around the mask's box, enlarged by ``enlarge``, is GrabCut's working area;
* inside the enlarged box, pixels on the (blurred) network mask start as probable foreground,
  the others as probable background (``fg_level`` of the blurred mask splits them);
* a band of ``slack`` x the box size beyond it is probable background, the rest background.

Measured on the yardstick (docs/BENCHMARKS.md, "GrabCut seeded by SegNet's mask"): median mask
IoU 0.896 (box-started GrabCut) -> 0.913, at 2 iterations instead of 3 (1 since session 17) and
without the classical detector's proposal maps, which the box-started path computed and did not use.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import cv2
import numpy as np

from cad_store.views import mask_bbox
from workers.stages.detect_classical import DEFAULT_CONFIG, clean_mask, grabcut_in_box


@dataclass(frozen=True)
class SeededGrabCut:
    enlarge: float = 0.15  # the mask's box grows by this fraction of its size (half per side)
    slack: float = 0.1  # probable-background band beyond the enlarged box, x its size
    fg_level: float = 0.5  # blurred mask below this inside the box: starts probable background
    blur_px: float = 2.0  # Gaussian sigma (work px) of the mask before the split: a soft edge band
    iters: int = 1  # 1 and 2 measured: the same masks, 1 is 10 ms faster (docs/BENCHMARKS.md, session 17)
    side: int = 160  # long side of the crop GrabCut works on (never at full size)
    min_seed_iou: float = 0.3  # a result overlapping the seed less than this is GrabCut lost: keep the seed


def refine_mask(rgb: np.ndarray, mask: np.ndarray | None, params: SeededGrabCut = SeededGrabCut(),
                box=None) -> np.ndarray:
    """mask (H, W) bool of one object in rgb (H, W, 3) uint8 -> its GrabCut-tightened (H, W) bool
    mask. box: [x0, y0, x1, y1] pixel-edge work px to work in instead of the mask's own box,
    enlarged the same way (the client's box, already clipped). mask None: GrabCut starts from the
    box alone (every box pixel probable foreground). Nothing to work on, or nothing left after
    GrabCut: the mask as given."""
    H, W = rgb.shape[:2]
    bb = box if box is not None else (mask_bbox(mask) if mask is not None else None)
    if bb is None:
        return mask if mask is not None else np.zeros((H, W), bool)
    x0, y0, x1, y1 = bb
    dx, dy = (x1 - x0) * params.enlarge / 2, (y1 - y0) * params.enlarge / 2
    x0, y0, x1, y1 = max(-0.5, x0 - dx), max(-0.5, y0 - dy), min(W - 0.5, x1 + dx), min(H - 0.5, y1 + dy)
    prior = None
    if mask is not None:
        # The blurred mask is only read near the box: blur that window, not the whole photo.
        mx, my, r = (x1 - x0) * DEFAULT_CONFIG.crop_margin, (y1 - y0) * DEFAULT_CONFIG.crop_margin, 3 * params.blur_px + 2
        wx0, wy0 = int(max(0, np.floor(x0 - mx - r))), int(max(0, np.floor(y0 - my - r)))
        wx1, wy1 = int(min(W, np.ceil(x1 + mx + r) + 1)), int(min(H, np.ceil(y1 + my + r) + 1))
        prior = np.zeros((H, W), np.float32)
        prior[wy0:wy1, wx0:wx1] = cv2.GaussianBlur(mask[wy0:wy1, wx0:wx1].astype(np.float32), (0, 0), params.blur_px)
    cfg = replace(DEFAULT_CONFIG, grabcut_side=params.side, grabcut_iters=params.iters, fg_level=params.fg_level)
    # grabcut_in_box takes boxes with pixel i spanning [i, i + 1); ours are pixel-centred
    out = grabcut_in_box(rgb, (x0 + 0.5, y0 + 0.5, x1 + 0.5, y1 + 0.5), prior, 1.0, cfg, params.slack)
    # GrabCut's low-resolution labels may bleed a pixel past the band it was allowed: clip to it
    sx, sy = params.slack * (x1 - x0), params.slack * (y1 - y0)
    keep = np.zeros_like(out)
    keep[max(0, int(np.ceil(y0 - sy))):int(np.floor(y1 + sy)) + 1, max(0, int(np.ceil(x0 - sx))):int(np.floor(x1 + sx)) + 1] = True
    out = clean_mask(out & keep, cfg)
    if mask is None:
        return out
    # GrabCut may take the object for background (colours like the floor's): keep the seed then
    inter, union = np.count_nonzero(out & mask), np.count_nonzero(out | mask)
    return out if union and inter / union >= params.min_seed_iou and out.any() else mask
