"""Training data: sprites rendered from real catalog models, scenes built from them, the
multi-object yardstick."""
from __future__ import annotations

import numpy as np
import pytest

from workers.nets.segnet_codec import encode


@pytest.fixture(scope="module")
def sprites(small_settings):
    from cad_store.catalog import Catalog
    from workers.training.sprites import SpriteParams, build_sprite_bank

    catalog = Catalog.from_settings(small_settings)
    return build_sprite_bank(catalog, small_settings.data_dir / "sprites", SpriteParams(per_model=4, size=96),
                             progress=False)


def test_sprites_are_tight_crops_with_labels(sprites, small_settings):
    from cad_store.catalog import Catalog
    from workers.training.sprites import SpriteParams, build_sprite_bank

    assert {s.category for s in sprites} == {"chair", "car"} and len(sprites) == 6
    for s in sprites:
        assert len(s.hw) == 4 and s.rgba.dtype == np.uint8
        for k in range(len(s.hw)):
            spr = s.sprite(k)
            alpha = spr[..., 3] > 0
            # tight: the object touches all four sides of its crop; its bounding sphere spans 96 px
            assert alpha[0].any() and alpha[-1].any() and alpha[:, 0].any() and alpha[:, -1].any()
            assert 48 <= max(spr.shape[:2]) <= 100
        assert np.all((0 <= s.azimuth) & (s.azimuth < 360)) and np.all((-30 <= s.elevation) & (s.elevation <= 80))
    again = build_sprite_bank(Catalog.from_settings(small_settings), small_settings.data_dir / "sprites",
                              SpriteParams(per_model=4, size=96), progress=False)  # read back from disk
    assert np.array_equal(again[0].rgba, sprites[0].rgba)


def test_scene_labels_agree_with_each_other(sprites):
    from workers.training.scenes import IGNORE, BackgroundBank, SceneParams, make_scene

    cats = ["car", "chair"]
    bank = BackgroundBank(np.random.default_rng(0), n=8)
    seen_multi = False
    for seed in range(12):
        img, inst, sem, recs = make_scene(sprites, cats, bank, np.random.default_rng(seed), SceneParams())
        assert img.shape == (192, 256, 3) and inst.shape == sem.shape == (192, 256)
        assert inst.max() == len(recs)
        seen_multi |= len(recs) >= 2
        for k, r in enumerate(recs, start=1):
            m = inst == k
            assert np.all(sem[m] == cats.index(r["category"]) + 1)
            ys, xs = np.nonzero(m)
            assert r["bbox"] == [xs.min() - 0.5, ys.min() - 0.5, xs.max() + 0.5, ys.max() + 0.5]
            assert 0.3 <= r["visible_fraction"] <= 1.0 + 1e-9
        assert np.all(np.isin(sem[inst == 0], [0, IGNORE]))  # outside counted objects: background or ignore
        t = encode(inst, sem)
        assert t["center"].max() <= 1.0 and (t["center"].max() > 0.5) == bool(recs)
    assert seen_multi
    a = make_scene(sprites, cats, bank, np.random.default_rng(3))
    b = make_scene(sprites, cats, bank, np.random.default_rng(3))
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])  # one seed, one scene


def test_multi_object_yardstick_sample(small_settings):
    from cad_store.catalog import Catalog
    from workers.bench.make import sample_models
    from workers.bench.make_multi import make_multi_sample

    models = sample_models(Catalog.from_settings(small_settings))
    overlapped = 0
    for i in range(3):
        jpg, union, inst, rec = make_multi_sample(models, seed=1, index=i)
        assert jpg[:2] == b"\xff\xd8" and inst.shape == (rec["height"], rec["width"])
        assert 1 <= len(rec["objects"]) <= 3 and inst.max() == len(rec["objects"])
        assert np.array_equal(union > 0, inst > 0)
        for k, o in enumerate(rec["objects"], start=1):
            ys, xs = np.nonzero(inst == k)
            assert o["bbox"] == [xs.min() - 0.5, ys.min() - 0.5, xs.max() + 0.5, ys.max() + 0.5]
            overlapped += o["visible_fraction"] < 0.98
    assert overlapped >= 1  # objects are placed next to each other: someone is hidden in part


def test_inplane_label_sign_matches_the_renderer(small_settings):
    """A sprite turned by cv2 angle -i must look like the model rendered at view_rotation(a, e, i)."""
    import cv2

    from cad_store.catalog import Catalog
    from cad_store.frames import make_transform, view_rotation
    from cad_store.render import get_renderer
    from workers.bench.make import sample_models
    from workers.training.scenes import _rotate_rgba

    m = next(x for x in sample_models(Catalog.from_settings(small_settings)) if x.category == "chair")
    K = np.array([[300.0, 0, 127.5], [0, 300.0, 127.5], [0, 0, 1]])
    d = 300.0 * 2 * np.linalg.norm(m.hull, axis=1).max() / 150

    def silhouette(a, e, i):
        _, depth = get_renderer().render(m.cad_id, make_transform(view_rotation(a, e, i), np.array([0, 0, d])), K, 256, 256,
                                         color=False)
        return depth > 0

    def centred(mask):  # crop to the mask's box, pad to a common square
        ys, xs = np.nonzero(mask)
        c = mask[ys.min():ys.max() + 1, xs.min():xs.max() + 1].astype(np.uint8)
        return cv2.resize(c, (64, 64), interpolation=cv2.INTER_NEAREST) > 0

    def iou(a, b):
        return (a & b).sum() / (a | b).sum()

    base = silhouette(40.0, 20.0, 0.0)
    rgba = np.dstack([np.zeros(base.shape + (3,), np.uint8), base.astype(np.uint8) * 255])
    truth = centred(silhouette(40.0, 20.0, 25.0))
    right = centred(_rotate_rgba(rgba, 1.0, -25.0)[..., 3] > 127)
    wrong = centred(_rotate_rgba(rgba, 1.0, 25.0)[..., 3] > 127)
    assert iou(right, truth) > 0.85 and iou(right, truth) > iou(wrong, truth) + 0.1


@pytest.fixture(scope="module")
def rendered_bank(small_settings, tmp_path_factory):
    from cad_store.catalog import Catalog
    from workers.training.rendered_scenes import render_scenes

    return render_scenes(Catalog.from_settings(small_settings), tmp_path_factory.mktemp("bank"), 4, progress=False)


def test_pose_crops_from_rendered_scenes_carry_their_objects_labels(rendered_bank, tmp_path):
    """A rendered scene's pose crop is the pipeline's crop of its object (before jitter) and is
    labelled with that object's viewpoint and category."""
    import cv2
    import torch

    from cad_store.views import bbox_crop
    from workers.bench.make import load_test_set
    from workers.training.pose_crops import PoseCropParams
    from workers.training.rendered_scenes import RenderedObjects
    from workers.training.train_pose import PoseCropDataset

    root = rendered_bank
    objects = RenderedObjects(root)
    records = [r for r in load_test_set(root) if r["objects"]]
    assert len(objects) == sum(len(r["objects"]) for r in records) >= 1
    p = PoseCropParams(rendered_p=1.0, rendered_dir=str(root), box_scale_jitter=0.0, box_shift_jitter=0.0)
    ds = PoseCropDataset([], ["car", "chair"], p, 0, 8)
    for i in range(4):
        img, target = ds[i]
        assert img.shape == (3, 128, 128)
        match = [(r, o) for r in records for o in r["objects"]
                 if np.isclose(o["azimuth"], float(target["azimuth"]), atol=1e-3)
                 and np.isclose(o["inplane"], float(target["inplane"]), atol=1e-3)]
        assert len(match) == 1
        r, o = match[0]
        assert np.isclose(o["elevation"], float(target["elevation"]), atol=1e-3)
        assert ["car", "chair"][int(target["category"])] == o["category"]
        plain = bbox_crop(cv2.cvtColor(cv2.imread(str(r["path"])), cv2.COLOR_BGR2RGB), o["bbox"], 128).astype(np.float32)
        got = img.permute(1, 2, 0).numpy()
        assert np.corrcoef(plain.ravel(), got.ravel())[0, 1] > 0.8  # the same pixels, photometric jitter apart
        assert torch.equal(ds[i][0], img)  # reproducible
    with pytest.raises(ValueError):
        RenderedObjects(tmp_path)  # nothing rendered there


def test_rendered_scenes_as_segnet_scenes_keep_the_object_and_its_category(rendered_bank, tmp_path):
    """A rendered scene cut to SegNet's training size holds its object (the box fits: all of it),
    labelled with its category, and its instance and semantic maps agree."""
    import cv2

    from workers.bench.make import load_test_set
    from workers.training.rendered_scenes import RenderedScenes, _window
    from workers.training.scenes import IGNORE, SceneParams
    from workers.training.train_detector import SceneDataset

    cats = ["car", "chair"]
    scenes = RenderedScenes([rendered_bank])
    records = load_test_set(rendered_bank)
    assert len(scenes) == len(records) == 4
    for k, r in enumerate(records):
        rgb, inst, sem = scenes.sample(k, cats, np.random.default_rng(k), 256, 192, max_zoom=1.0)
        assert rgb.shape == (192, 256, 3) and inst.shape == sem.shape == (192, 256)
        if not r["objects"]:
            assert not inst.any() and not sem.any()
            continue
        o = r["objects"][0]
        (x0, y0, x1, y1), (W, H) = o["bbox"], (r["width"], r["height"])
        # the scene scaled to cover 256 x 192: the object's area scales with it (all of it inside
        # when it fits the window)
        s = max(256 / W, 192 / H)
        if (x1 - x0) * s <= 256 and (y1 - y0) * s <= 192 and o["visible_fraction"] >= 0.3:
            full = (cv2.imread(str(r["mask_path"]), cv2.IMREAD_GRAYSCALE) > 127).sum() * s * s
            assert inst.sum() == pytest.approx(full, rel=0.1)
            assert set(np.unique(sem)) == {0, cats.index(o["category"]) + 1}
            assert np.array_equal(inst > 0, sem > 0)
        else:
            assert set(np.unique(sem)) <= {0, IGNORE, cats.index(o["category"]) + 1}
    # the window: anywhere holding [lo, hi) when it fits, else centred on it
    rng = np.random.default_rng(0)
    starts = {_window(50, 90, 100, 300, rng) for _ in range(200)}
    assert min(starts) == 0 and max(starts) == 50
    assert _window(0, 250, 100, 300, rng) == 75  # too long: centred, clipped to the image
    ds = SceneDataset([], cats, SceneParams(rendered_p=1.0, rendered_dirs=(str(rendered_bank),)), 0, 4)
    img, t = ds[0]
    assert img.shape == (3, 192, 256) and t["semantic"].shape == (48, 64)
    with pytest.raises(ValueError):
        RenderedScenes([tmp_path])


def test_rendered_multi_object_scenes_give_one_instance_per_object(small_settings, tmp_path):
    from cad_store.catalog import Catalog
    from workers.bench.make import load_test_set
    from workers.training.rendered_scenes import RenderedScenes, render_scenes

    cats = ["car", "chair"]
    root = render_scenes(Catalog.from_settings(small_settings), tmp_path / "multi", 2, multi=True, progress=False)
    scenes = RenderedScenes([root])
    most = 0
    for k, r in enumerate(load_test_set(root)):
        _, inst, sem = scenes.sample(k, cats, np.random.default_rng(k), 256, 192, max_zoom=1.0)
        ids = [i for i in np.unique(inst) if i]
        assert len(ids) <= len(r["objects"])
        for i in ids:  # each instance is one object, with one category
            assert len(np.unique(sem[inst == i])) == 1 and 1 <= int(sem[inst == i][0]) <= len(cats)
        most = max(most, len(ids))
    assert most >= 2
    # asked again for the same bank: kept, not rendered again
    stamp = (root / "gt.jsonl").stat().st_mtime_ns
    render_scenes(Catalog.from_settings(small_settings), root, 2, multi=True, progress=False)
    assert (root / "gt.jsonl").stat().st_mtime_ns == stamp
