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
