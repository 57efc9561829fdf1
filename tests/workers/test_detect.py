"""Classical detector (workers/stages/detect.py) on seeded synthetic composites (workers/bench/make.py)."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from app.errors import CadposeError
from workers.bench.detect_eval import box_iou, enlarge, mask_iou
from workers.bench.make import load_test_set, make_test_set
from workers.stages.detect import Instance
from workers.stages.detect_classical import DEFAULT_CONFIG, detect

CATEGORIES = {"chair", "car", "bottle"}
SEED, N = 5, 8


@pytest.fixture(scope="module")
def samples(tmp_path_factory):
    """[(rgb (H, W, 3) uint8, gt mask (H, W) bool or None, gt bbox or None)] for the seeded images."""
    from cad_store.catalog import Catalog
    from cad_store.default_catalog import seed

    root = tmp_path_factory.mktemp("detect-set")
    catalog = Catalog(root / "catalog.sqlite", root / "meshes")
    seed(catalog, only_categories=CATEGORIES)
    out = make_test_set(catalog, root / "set", N, SEED, progress=False)
    items = []
    for r in load_test_set(out):
        rgb = cv2.cvtColor(cv2.imread(str(r["path"])), cv2.COLOR_BGR2RGB)
        gt = cv2.imread(str(r["mask_path"]), cv2.IMREAD_GRAYSCALE) > 127
        items.append((rgb, gt if r["objects"] else None, r["objects"][0]["bbox"] if r["objects"] else None))
    assert sum(b is not None for _, _, b in items) >= 5
    return items


def test_finds_the_object_on_most_images(samples):
    hits, total = 0, 0
    for rgb, gt, box in samples:
        found = detect(rgb)
        assert len(found) <= 1
        for inst in found:
            assert isinstance(inst, Instance) and 0.0 <= inst.score <= 1.0
            assert inst.mask.shape == rgb.shape[:2] and inst.mask.dtype == bool and inst.mask.any()
            ys, xs = np.nonzero(inst.mask)  # the bbox is the mask's, pixel-edge coordinates
            assert inst.bbox == (xs.min() - 0.5, ys.min() - 0.5, xs.max() + 0.5, ys.max() + 0.5)
        if box is None:
            continue
        total += 1
        hits += bool(found) and box_iou(found[0].bbox, box) > 0.5
    assert hits >= 0.7 * total, f"{hits}/{total} objects found at bbox IoU > 0.5"


def test_hint_bbox_segments_the_object(samples):
    ious = []
    for rgb, gt, box in samples:
        if box is None:
            continue
        found = detect(rgb, hint_bbox=enlarge(box, 0.05))
        assert len(found) == 1
        ious.append(mask_iou(found[0].mask, gt))
    assert np.median(ious) > 0.7 and np.mean(np.array(ious) > 0.7) >= 0.75, ious


def test_flat_images_give_nothing():
    grey = np.full((480, 640, 3), 128, np.uint8)
    assert detect(grey) == []
    noisy = np.clip(128 + np.random.default_rng(0).normal(0, 3, grey.shape), 0, 255).astype(np.uint8)
    assert detect(noisy) == []


def test_several_objects_do_not_overlap(samples):
    rgb = samples[0][0]
    found = detect(rgb, max_objects=3)
    assert 1 <= len(found) <= 3
    assert [i.score for i in found] == sorted((i.score for i in found), reverse=True)
    for a in range(len(found)):
        for b in range(a + 1, len(found)):
            assert not (found[a].mask & found[b].mask).any()


def test_bad_input_and_bad_hint_are_refused():
    with pytest.raises(CadposeError):
        detect(np.zeros((100, 100), np.uint8))
    with pytest.raises(CadposeError):
        detect(np.zeros((100, 100, 3), np.float32))
    with pytest.raises(CadposeError):
        detect(np.zeros((100, 100, 3), np.uint8), hint_bbox=[50, 50, 50.5, 80])


def test_config_is_frozen_and_versioned():
    assert DEFAULT_CONFIG.version
    with pytest.raises(Exception):
        DEFAULT_CONFIG.min_score = 0.5  # type: ignore[misc]
    assert {n for n, *_ in DEFAULT_CONFIG.rank_weights} >= {"ss", "cc", "log_area", "touch"}


def test_clean_mask_in_a_window_equals_the_whole_photo():
    """clean_mask works in the mask's box plus a margin; the result must be what the same steps
    give on the whole photo, also for masks touching the photo's edges, with holes and specks."""
    import cv2

    from workers.stages.detect_classical import DEFAULT_CONFIG, _clean_window, clean_mask

    rng = np.random.default_rng(0)
    for k in range(40):
        H, W = int(rng.integers(60, 300)), int(rng.integers(60, 300))
        m = np.zeros((H, W), np.uint8)
        for _ in range(int(rng.integers(1, 5))):
            c = (int(rng.integers(-20, W + 20)), int(rng.integers(-20, H + 20)))
            cv2.ellipse(m, c, (int(rng.integers(3, 80)), int(rng.integers(3, 80))), float(rng.uniform(0, 180)), 0, 360, 1, -1)
        m[rng.random((H, W)) < 0.01] ^= 1  # specks and pinholes
        mask = m.astype(bool)
        if not mask.any():
            continue
        r = max(1, int(round(0.004 * np.sqrt(mask.sum()) * 2)))
        want = _clean_window(m.copy(), r, DEFAULT_CONFIG)
        np.testing.assert_array_equal(clean_mask(mask), want, err_msg=f"case {k}")
