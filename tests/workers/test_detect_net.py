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


def test_client_box_mask_refined_by_masknet_stays_inside_the_box_and_is_no_worse_than_grabcuts(env):
    from workers.stages.mask_edges import EdgeSnap
    from workers.stages.mask_refine_net import NetMaskRefiner

    catalog, names, _ = env
    refiner = NetMaskRefiner(None, device="cpu")
    kw = dict(device="cpu", refiner=refiner, refine_grabcut=True, union=True, edge_snap=EdgeSnap())
    refined, grabcut = NetDetector(default_weights(), **kw), NetDetector(default_weights(), hint_refiner=False, **kw)
    assert refined.version.endswith("+hint-refined") and "hint-refined" not in grabcut.version
    ious = {"refined": [], "grabcut": []}
    for seed, (name, a, e, i, _) in enumerate(CASES):
        scene = render_scene(catalog, names[name], a, e, i, seed=seed + 20)
        ys, xs = np.nonzero(scene.mask)
        box = (xs.min() - 6.0, ys.min() - 6.0, xs.max() + 6.0, ys.max() + 6.0)
        for key, det in (("refined", refined), ("grabcut", grabcut)):
            (inst,) = det.detect(scene.rgb, hint_bbox=box)
            ys2, xs2 = np.nonzero(inst.mask)
            assert xs2.min() >= box[0] and xs2.max() <= box[2] and ys2.min() >= box[1] and ys2.max() <= box[3]
            ious[key].append(_iou(inst.mask, scene.mask))
    # measured here: 0.955 / 0.923 / 0.782 / 0.948 against GrabCut's 0.935 / 0.928 / 0.755 / 0.858;
    # on the yardstick median 0.921 -> 0.943 (docs/BENCHMARKS.md)
    assert np.mean(ious["refined"]) > np.mean(ious["grabcut"]) and min(ious["refined"]) > 0.75, ious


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
    empty mask stays empty; no mask means GrabCut starts from the box alone and stays inside it.
    The seeds are SegNet v4's, the coarser masks this test was written on (v6's are already
    within ~0.02 of what GrabCut makes of them on these four scenes)."""
    from workers.nets.weights import SHIPPED_DIR
    from workers.stages.mask_refine import SeededGrabCut, refine_mask

    catalog, names, _ = env
    det = NetDetector(SHIPPED_DIR / "segnet-v4.safetensors", device="cpu")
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


def test_mirror_average_puts_the_mirrored_maps_back_and_flips_dx():
    """mirror_average by hand: a 1 x 3 valid map (width 4 with a padding column) of the image
    [1, 2, 3] and of its mirror image [6, 5, 4] average to [(1+4)/2, (2+5)/2, (3+6)/2]; the dx
    channel of the mirror's offsets changes sign, dy does not; padding keeps the image's value."""
    from workers.stages.detect_net import mirror_average

    img = np.array([[[1.0, 2.0, 3.0, 9.0]], [[10.0, 20.0, 30.0, 9.0]]])  # (C=2, H=1, W=4), column 3 is padding
    mir = np.array([[[6.0, 5.0, 4.0, 7.0]], [[60.0, 50.0, 40.0, 7.0]]])
    avg = mirror_average(np.stack([img, mir]), h=1, w=3)
    assert np.allclose(avg[0, 0], [2.5, 3.5, 4.5, 8.0]) and np.allclose(avg[1, 0], [25.0, 35.0, 45.0, 8.0])
    off = mirror_average(np.stack([img, mir]), h=1, w=3, negate=1)
    assert np.allclose(off[0, 0], [2.5, 3.5, 4.5, 8.0])  # dy: as it is
    assert np.allclose(off[1, 0], [(10 - 40) / 2, (20 - 50) / 2, (30 - 60) / 2, 1.0])  # dx: sign flipped


def test_flip_averaged_detection_finds_the_object_and_mirrors_with_the_photo(env):
    """CADPOSE_DETECTOR_FLIP: the photo's and its mirror image's maps averaged. On real renders the
    masks are as good as without it (measured better on all four: IoU 0.32 -> 0.44 for the desk
    chair), and the mirrored photo gives the mirrored mask (IoU >= 0.99 measured; the plain
    network's are 0.50-0.95 apart), which a wrong cell mapping would break."""
    catalog, names, plain = env
    det = NetDetector(default_weights(), device="cpu", flip=True)
    assert det.version.endswith("+flip") and not plain.version.endswith("+flip")
    for seed, (name, a, e, i, cat) in enumerate(CASES):
        scene = render_scene(catalog, names[name], a, e, i, seed=seed)
        best = det.detect(scene.rgb, max_objects=1)[0]
        assert _iou(best.mask, scene.mask) >= _iou(plain.detect(scene.rgb, max_objects=1)[0].mask, scene.mask) - 0.05, name
        mirrored = det.detect(np.ascontiguousarray(scene.rgb[:, ::-1]), max_objects=1)[0]
        assert _iou(mirrored.mask[:, ::-1], best.mask) > 0.98, name


def test_votes_separate_neighbours_when_several_objects_are_wanted(env, small_settings):
    """Photos of 2-3 touching catalog objects (the multi-object yardstick's generator): asked for
    several objects, the offsets' votes add the centres SegNet's heatmap missed, so more of the
    true objects come out as their own instance, and no photo loses one. Measured on scenes 0-11
    (seed 11, this catalog): 12 -> 15 of 30 objects found at box IoU 0.5."""
    import cv2

    from app.settings import Settings
    from workers.bench.detect_eval import match_detections
    from workers.bench.make import sample_models
    from workers.bench.make_multi import make_multi_sample
    from workers.nets.segnet_codec import DecodeParams

    catalog, _, _ = env
    radius = Settings().detector_vote_radius
    assert radius > 0  # the default
    det = NetDetector(default_weights(), device="cpu", params=DecodeParams(vote_radius=radius))
    assert "+votes(" in det.version
    models = sample_models(catalog)
    alone = several = 0
    for index in range(12):
        jpg, _, _, rec = make_multi_sample(models, seed=11, index=index)
        rgb = cv2.cvtColor(cv2.imdecode(np.frombuffer(jpg, np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
        one = len(match_detections(det.detect(rgb, max_objects=3, wanted=1), rec["objects"]))
        many = len(match_detections(det.detect(rgb, max_objects=3), rec["objects"]))  # wanted defaults to max_objects
        assert many >= one, index
        alone, several = alone + one, several + many
    assert several >= alone + 2, (alone, several)


def test_several_object_requests_run_the_several_network_and_one_object_requests_the_first(env):
    """NetDetector(several_weights=): a request that wants several objects is decoded from the
    second network's maps, one that wants one (or gives a box) from the first's, each exactly as
    that network alone would (same masks, scores, categories); the version names both."""
    from workers.nets.segnet_codec import DecodeParams
    from workers.stages.detect_net import default_several_weights

    catalog, names, _ = env
    params = DecodeParams(vote_radius=4.0, cut_threshold=0.9)
    both = NetDetector(default_weights(), device="cpu", params=params, several_weights=default_several_weights())
    first = NetDetector(default_weights(), device="cpu", params=params)
    second = NetDetector(default_several_weights(), device="cpu", params=params)
    assert "+several(segnet-v15a)" in both.version and "+cuts(t0.9" in both.version
    assert "+several" not in first.version and "+cuts" not in first.version  # v6 has no contact head
    same = NetDetector(default_weights(), device="cpu", several_weights=default_weights())
    assert same.several_model is None  # the same file twice: one network

    def key(found):
        return [(f.bbox, f.score, f.category, f.mask.tobytes()) for f in found]

    differ = 0
    for seed, (name, a, e, i, _) in enumerate(CASES):
        scene = render_scene(catalog, names[name], a, e, i, seed=seed)
        rgb = scene.rgb
        assert key(both.detect(rgb, max_objects=3, wanted=1)) == key(first.detect(rgb, max_objects=3, wanted=1))
        many = both.detect(rgb, max_objects=3)
        assert key(many) == key(second.detect(rgb, max_objects=3))
        differ += key(many) != key(first.detect(rgb, max_objects=3))
        ys, xs = np.nonzero(scene.mask)
        box = (xs.min() - 8.0, ys.min() - 8.0, xs.max() + 8.0, ys.max() + 8.0)
        assert key(both.detect(rgb, hint_bbox=box)) == key(first.detect(rgb, hint_bbox=box))
    assert differ >= 2, differ  # the two networks really differ on these photos (measured: 4 of 4)


def test_a_several_network_with_other_categories_is_refused(tmp_path):
    from workers.nets.segnet import SegNet, SegNetConfig
    from workers.nets.weights import save_checkpoint

    cfg = SegNetConfig(categories=("chair", "car"), backbone="mobilenet_v3_small", width=16)
    path = save_checkpoint(tmp_path / "other.safetensors", SegNet(cfg).state_dict(),
                           {"kind": "segnet", "config": cfg.to_dict()})
    with pytest.raises(ValueError, match="other categories"):
        NetDetector(default_weights(), device="cpu", several_weights=path)


def test_the_default_detector_parts_neighbours_with_the_several_network(env, small_settings):
    """The default settings (make_detector): on photos of 2-3 touching catalog objects (the
    multi-object yardstick's generator, seed 11, scenes 0-29), asked for several objects, the
    several-object network (v15a, votes and cuts) finds more of the true objects than the same
    detector with CADPOSE_DETECTOR_SEVERAL off (v6 with votes). Measured: 50 -> 53 of 75 with v15a
    (v14b: 57, v9x: 53; on the three 759-object multi sets v15a finds 624 and v14b 615, docs/BENCHMARKS.md)."""
    import cv2

    from workers.bench.detect_eval import match_detections
    from workers.bench.make import sample_models
    from workers.bench.make_multi import make_multi_sample
    from workers.stages.detect import make_detector

    catalog, _, _ = env
    assert small_settings.detector_several and small_settings.detector_several_weights is None
    det = make_detector(small_settings)
    v6 = make_detector(small_settings.model_copy(update={"detector_several": False}))
    assert "+several(segnet-v15a)" in det.version and "+several" not in v6.version
    models = sample_models(catalog)
    old = new = n_gt = 0
    for index in range(30):
        jpg, _, _, rec = make_multi_sample(models, seed=11, index=index)
        rgb = cv2.cvtColor(cv2.imdecode(np.frombuffer(jpg, np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
        n_gt += len(rec["objects"])
        old += len(match_detections(v6.detect(rgb, max_objects=3), rec["objects"]))
        new += len(match_detections(det.detect(rgb, max_objects=3), rec["objects"]))
    assert new >= old + 2, (old, new, n_gt)


def _multi_photos(catalog, n: int, seed: int = 11):
    """(rgb, record) of the multi-object yardstick's generator: 2-3 touching catalog objects."""
    import cv2

    from workers.bench.make import sample_models
    from workers.bench.make_multi import make_multi_sample

    models = sample_models(catalog)
    for index in range(n):
        jpg, _, _, rec = make_multi_sample(models, seed=seed, index=index)
        yield cv2.cvtColor(cv2.imdecode(np.frombuffer(jpg, np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB), rec


def test_several_objects_refined_on_threads_get_the_masks_one_thread_gives(env, small_settings):
    """The default detector refines several objects at once (GrabCut and the edge snap on
    threads, MaskNet on all crops in one batch): every mask, box, score and category is the one
    the single-threaded detector gives."""
    from workers.stages.detect import make_detector

    catalog, _, _ = env
    one = make_detector(small_settings.model_copy(update={"worker_threads": 1}))
    two = make_detector(small_settings.model_copy(update={"worker_threads": 2}))
    assert (one.refine_threads, two.refine_threads) == (1, 2) and two.union and two.edge_snap is not None
    busy_photos = 0
    for rgb, _ in _multi_photos(catalog, 6):
        a, b = one.detect(rgb, max_objects=3), two.detect(rgb, max_objects=3)
        assert [(i.bbox, i.score, i.category, i.mask.tobytes()) for i in a] == \
            [(i.bbox, i.score, i.category, i.mask.tobytes()) for i in b]
        if len(a) >= 2:
            busy_photos += 1
            busy, busy_masks = rgb, [i.mask.tobytes() for i in a]
    assert busy_photos >= 3 and two._pool is not None  # several objects a photo: the threads were used
    parent = two._pool
    two._pool_pid = -1  # as in a forked child, which has none of the parent's threads: a pool of its own
    assert [i.mask.tobytes() for i in two.detect(busy, max_objects=3)] == busy_masks
    assert two._pool is not parent


def test_several_objects_without_grabcut_get_masknets_masks_and_one_object_requests_keep_it(env, small_settings):
    """CADPOSE_DETECTOR_SEVERAL_GRABCUT=false: a request that wants several objects gets MaskNet's
    masks alone (as CADPOSE_MASK_REFINER=net gives), one that wants one still the union with GrabCut's."""
    from workers.stages.detect import make_detector

    catalog, _, _ = env
    default = make_detector(small_settings)
    fast = make_detector(small_settings.model_copy(update={"detector_several_grabcut": False}))
    net = make_detector(small_settings.model_copy(update={"mask_refiner": "net"}))
    assert "+no-grabcut(several)" in fast.version and "no-grabcut" not in default.version + net.version

    def key(found):
        return [(i.bbox, i.category, i.mask.tobytes()) for i in found]

    changed = 0
    for rgb, _ in _multi_photos(catalog, 4):
        several = fast.detect(rgb, max_objects=3)
        assert key(several) == key(net.detect(rgb, max_objects=3))
        changed += key(several) != key(default.detect(rgb, max_objects=3))
        assert key(fast.detect(rgb, max_objects=3, wanted=1)) == key(default.detect(rgb, max_objects=3, wanted=1))
    assert changed >= 2, changed  # GrabCut's part of the union is really left out
