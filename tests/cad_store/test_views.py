"""cad_store.views helpers shared by every stage."""
from __future__ import annotations

import numpy as np
import pytest

from cad_store.views import mask_bbox


def test_mask_bbox_is_in_pixel_edge_coordinates():
    m = np.zeros((10, 12), bool)
    m[2, 3] = m[6, 9] = True  # two pixels: columns 3..9, rows 2..6
    assert mask_bbox(m) == (2.5, 1.5, 9.5, 6.5)
    m[:] = False
    m[0, 0] = True  # one pixel spans [-0.5, 0.5] in both axes
    assert mask_bbox(m) == (-0.5, -0.5, 0.5, 0.5)
    assert mask_bbox(np.zeros((4, 4), bool)) is None


def test_silhouette_frame_by_hull_equals_the_farthest_pixel():
    """The radius comes from the outer contours' hull; it must equal the brute-force maximum over
    every pixel, for holes, concave shapes and several pieces alike."""
    import cv2

    from cad_store.views import silhouette_frame

    rng = np.random.default_rng(0)
    for _ in range(30):
        m = np.zeros((90, 120), np.uint8)
        for _ in range(rng.integers(1, 4)):  # one to three ellipses, some apart
            centre = (int(rng.integers(10, 110)), int(rng.integers(10, 80)))
            axes = (int(rng.integers(2, 30)), int(rng.integers(2, 30)))
            cv2.ellipse(m, centre, axes, float(rng.uniform(0, 180)), 0, 360, 1, -1)
        m[rng.random(m.shape) < 0.02] = 0  # pinholes
        ys, xs = np.nonzero(m)
        c_ref = np.array([xs.mean(), ys.mean()])
        r_ref = float(np.sqrt(((xs - c_ref[0]) ** 2 + (ys - c_ref[1]) ** 2).max())) + 0.7
        c, r = silhouette_frame(m > 0)
        assert np.allclose(c, c_ref, atol=1e-9) and r == pytest.approx(r_ref, abs=1e-9)
    one = np.zeros((5, 5), bool)
    one[2, 3] = True  # a single pixel: centroid on it, radius the 0.7 pad
    c, r = silhouette_frame(one)
    assert tuple(c) == (3.0, 2.0) and r == pytest.approx(0.7)
