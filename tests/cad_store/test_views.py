"""cad_store.views helpers shared by every stage."""
from __future__ import annotations

import numpy as np

from cad_store.views import mask_bbox


def test_mask_bbox_is_in_pixel_edge_coordinates():
    m = np.zeros((10, 12), bool)
    m[2, 3] = m[6, 9] = True  # two pixels: columns 3..9, rows 2..6
    assert mask_bbox(m) == (2.5, 1.5, 9.5, 6.5)
    m[:] = False
    m[0, 0] = True  # one pixel spans [-0.5, 0.5] in both axes
    assert mask_bbox(m) == (-0.5, -0.5, 0.5, 0.5)
    assert mask_bbox(np.zeros((4, 4), bool)) is None
