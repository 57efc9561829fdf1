"""The shipped SegNet detector (workers/stages/detect_net.py) on real renders of catalog models."""
from __future__ import annotations

import numpy as np
import pytest

from app.errors import CadposeError, ErrorCode
from cad_store.catalog import Catalog
from tests.scenes import render_scene
from workers.stages.detect import Instance, box_iou
from workers.stages.detect_net import NetDetector, default_weights

CASES = [("furniture-kit/chairDesk", 40, 20, 4, "chair"), ("car-kit/sedan", 130, 10, -6, "car"),
         ("house_interior_pack/Chair_2", 300, 25, 0, "chair"), ("car-kit/van", 210, 30, 3, "car")]


@pytest.fixture(scope="module")
def env(small_settings):
    catalog = Catalog.from_settings(small_settings)
    return catalog, {m.name: m.cad_id for m in catalog.list()}, NetDetector(default_weights(), device="cpu")


def _iou(a, b):
    return (a & b).sum() / max(1, (a | b).sum())


def test_shipped_weights_are_small_and_name_the_catalog_categories(env):
    assert default_weights().stat().st_size <= 25 * 1024 * 1024
    det = env[2]
    assert {"chair", "car", "bottle", "bed", "clock", "motorcycle"} <= set(det.categories)


def test_finds_segments_and_names_the_object(env):
    catalog, names, det = env
    good = right_category = 0
    for seed, (name, a, e, i, cat) in enumerate(CASES):
        scene = render_scene(catalog, names[name], a, e, i, seed=seed)
        found = det.detect(scene.rgb, max_objects=3)
        assert found and all(isinstance(f, Instance) for f in found)
        assert [f.score for f in found] == sorted((f.score for f in found), reverse=True)
        best = max(found, key=lambda f: _iou(f.mask, scene.mask))
        ys, xs = np.nonzero(scene.mask)
        gt_box = (xs.min() - 0.5, ys.min() - 0.5, xs.max() + 0.5, ys.max() + 0.5)
        assert box_iou(best.bbox, gt_box) > 0.4, name  # every object is found, at least in part
        good += box_iou(best.bbox, gt_box) > 0.7 and _iou(best.mask, scene.mask) > 0.75
        assert abs(sum(best.category_probs.values()) - 1) < 1e-4
        right_category += best.category == cat
    # measured: 2 of these 4 large renders get a tight mask (thin chair parts are cut off), all 4 are
    # found and 3 named right; the yardstick numbers are in docs/BENCHMARKS.md
    assert good >= 2 and right_category >= 3, (good, right_category)


def test_client_box_segments_inside_it(env):
    catalog, names, det = env
    name, a, e, i, _ = CASES[1]
    scene = render_scene(catalog, names[name], a, e, i, seed=5)
    ys, xs = np.nonzero(scene.mask)
    box = (xs.min() - 8.0, ys.min() - 8.0, xs.max() + 8.0, ys.max() + 8.0)
    (inst,) = det.detect(scene.rgb, hint_bbox=box)
    assert _iou(inst.mask, scene.mask) > 0.75
    ys2, xs2 = np.nonzero(inst.mask)
    assert xs2.min() >= box[0] and xs2.max() <= box[2] and ys2.min() >= box[1] and ys2.max() <= box[3]


def test_flat_image_has_no_confident_object_and_bad_input_is_refused(env):
    det = env[2]
    flat = np.full((480, 640, 3), 128, np.uint8)
    assert all(f.score < 0.5 for f in det.detect(flat, max_objects=3))
    with pytest.raises(CadposeError) as err:
        det.detect(np.zeros((10, 10), np.uint8))
    assert err.value.code == ErrorCode.invalid_request
    with pytest.raises(CadposeError):
        det.detect(flat, hint_bbox=(10, 10, 11, 11))


def test_wrong_weights_file_is_refused(tmp_path):
    import torch

    from workers.nets.weights import save_checkpoint

    path = save_checkpoint(tmp_path / "x.safetensors", {"w": torch.zeros(2)}, {"kind": "posenet"})
    with pytest.raises(ValueError, match="not a segnet"):
        NetDetector(path)
    with pytest.raises(FileNotFoundError):
        NetDetector(tmp_path / "missing.safetensors")


def test_seeded_grabcut_tightens_segnets_masks(env):
    """mask_refine on real renders: SegNet's own masks get closer to the true silhouette; an
    empty mask stays empty; no mask means GrabCut starts from the box alone and stays inside it."""
    from workers.stages.mask_refine import SeededGrabCut, refine_mask

    catalog, names, det = env
    before, after = [], []
    for seed, (name, a, e, i, _) in enumerate(CASES):
        scene = render_scene(catalog, names[name], a, e, i, seed=seed)
        best = max(det.detect(scene.rgb, max_objects=3), key=lambda f: _iou(f.mask, scene.mask))
        refined = refine_mask(scene.rgb, best.mask)
        assert refined.shape == scene.mask.shape and refined.dtype == bool
        before.append(_iou(best.mask, scene.mask))
        after.append(_iou(refined, scene.mask))
    assert np.mean(after) > np.mean(before) + 0.03, (before, after)
    scene = render_scene(catalog, names[CASES[1][0]], *CASES[1][1:4], seed=1)
    assert not refine_mask(scene.rgb, np.zeros(scene.mask.shape, bool)).any()
    ys, xs = np.nonzero(scene.mask)
    box = (xs.min() + 10.0, ys.min() + 10.0, xs.max() - 10.0, ys.max() - 10.0)  # cuts the object
    box_only = refine_mask(scene.rgb, None, SeededGrabCut(enlarge=0, slack=0), box=box)
    ys, xs = np.nonzero(box_only)
    assert len(xs) > 0.5 * (box[2] - box[0]) * (box[3] - box[1])
    assert xs.min() >= box[0] and xs.max() <= box[2] and ys.min() >= box[1] and ys.max() <= box[3]
