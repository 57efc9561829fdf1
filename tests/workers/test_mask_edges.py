"""Outlines snapped to the photo's edges (workers/stages/mask_edges.py): a hand-checked square,
the degenerate inputs, a real render, and the detector option."""
from __future__ import annotations

import cv2
import numpy as np

from workers.stages.mask_edges import EdgeSnap, snap_to_edges


def _iou(a, b):
    return (a & b).sum() / max(1, (a | b).sum())


def test_a_shifted_mask_snaps_back_onto_the_square():
    rgb = np.zeros((120, 160, 3), np.uint8)
    rgb[40:80, 50:110] = 255  # the object: 40 x 60 px
    truth = rgb[..., 0] > 0
    shifted = np.zeros_like(truth)
    shifted[42:82, 53:113] = True  # 2 px down, 3 px right
    # hand-checked: overlap 38 x 57 = 2166 px of 2 x 2400 - 2166 = 2634 -> IoU 0.822
    assert abs(_iou(shifted, truth) - 2166 / 2634) < 1e-9
    out = snap_to_edges(rgb, shifted, EdgeSnap(radius_frac=0.1))  # radius 6 px > the shift
    assert _iou(out, truth) > 0.95  # measured 0.965: the corners round off


def test_nothing_to_snap_to_keeps_the_mask():
    flat = np.full((60, 80, 3), 128, np.uint8)
    mask = np.zeros((60, 80), bool)
    assert snap_to_edges(flat, mask) is mask  # empty: as given
    mask[20:40, 20:60] = True
    out = snap_to_edges(flat, mask)
    assert out.dtype == bool and out.shape == mask.shape
    assert _iou(out, mask) > 0.9  # no edges in the photo: the outline stays about where it was


def test_a_render_s_dilated_and_eroded_masks_snap_closer_to_its_outline(small_settings):
    from cad_store.catalog import Catalog
    from tests.scenes import render_scene

    catalog = Catalog.from_settings(small_settings)
    cad = {m.name: m.cad_id for m in catalog.list()}["car-kit/sedan"]
    scene = render_scene(catalog, cad, 130, 10, -6, seed=1)
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (9, 9))
    for wrong in (cv2.dilate(scene.mask.astype(np.uint8), kernel) > 0, cv2.erode(scene.mask.astype(np.uint8), kernel) > 0):
        before, after = _iou(wrong, scene.mask), _iou(snap_to_edges(scene.rgb, wrong), scene.mask)
        assert after > before + 0.02, (before, after)


def test_the_detector_snaps_when_the_settings_say_so(small_settings):
    from app.settings import Settings
    from workers.stages.detect import make_detector

    base = {"detector": "net", "data_dir": small_settings.data_dir}
    assert make_detector(Settings(**base, mask_edge_snap=False)).edge_snap is None
    det = make_detector(Settings(**base, mask_edge_snap=True))
    assert det.edge_snap == EdgeSnap() and "+edges(" in det.version
