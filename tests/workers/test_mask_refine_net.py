"""MaskNet, the mask refiner: crop geometry, simulated coarse masks, the network, its training
data and loading path, and the shipped weights on real renders."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from workers.nets.masknet import MaskNet, MaskNetConfig, masknet_loss
from workers.stages.mask_refine_net import crop_input, crop_window, cut_crop, paste_crop
from workers.training.coarse_masks import simulate_coarse


def _iou(a, b):
    return (a & b).sum() / max(1, (a | b).sum())


def _disc(hw=(120, 160), centre=(60, 50), r=30):
    yy, xx = np.mgrid[:hw[0], :hw[1]]
    return (xx - centre[0]) ** 2 + (yy - centre[1]) ** 2 <= r ** 2


def test_crop_window_is_the_box_long_side_plus_context_centred_on_the_box():
    # box 20..60 x 10..30 (pixel edges): long side 40, x 1.5 = 60; centre (40, 20) -> left 10, top -10
    assert crop_window((20.0, 10.0, 60.0, 30.0), 0.5) == (10, -10, 60)
    # tiny boxes get a 16 px window at least
    assert crop_window((5.0, 5.0, 7.0, 7.0), 0.4)[2] == 16


def test_cut_then_paste_gives_the_mask_back_also_past_the_border():
    for centre in ((60, 50), (10, 8), (150, 110)):  # inside, past the top-left, past the bottom-right
        m = _disc(centre=centre, r=25)
        from cad_store.views import mask_bbox

        window = crop_window(mask_bbox(m), 0.4)
        c = cut_crop(m, window, 64)
        assert c.shape == (64, 64) and c.dtype == np.float32 and 0 <= c.min() and c.max() <= 1
        back = paste_crop(c, window, m.shape) >= 0.5
        assert _iou(back, m) > 0.95, centre
    rgb = np.full((120, 160, 3), 200, np.uint8)
    x = crop_input(rgb, _disc(centre=(10, 8)), crop_window((-0.5, -0.5, 30.5, 30.5), 0.4), 32)
    assert x.shape == (4, 32, 32)
    assert x[:3, 0, 0].max() == 0 and x[:3, -1, -1].min() == 200  # past the border: black


def test_simulated_coarse_masks_err_like_segnets_and_are_reproducible():
    m = _disc(hw=(288, 384), centre=(190, 140), r=70)
    ious = [_iou(simulate_coarse(m, np.random.default_rng(s)), m) for s in range(60)]
    again = simulate_coarse(m, np.random.default_rng(3))
    assert np.array_equal(again, simulate_coarse(m, np.random.default_rng(3)))
    # SegNet alone measured 0.83 median mask IoU on the yardstick: errors of that order, never empty
    assert 0.7 < np.median(ious) < 0.97 and min(ious) > 0.3, (np.median(ious), min(ious))
    assert len({round(i, 3) for i in ious}) > 30  # varied
    assert not simulate_coarse(np.zeros((20, 20), bool), np.random.default_rng(0)).any()


def test_masknet_shapes_and_loss():
    net = MaskNet(MaskNetConfig(size=64, width=8)).eval()
    x = torch.rand(2, 4, 64, 64) * 255
    assert net(x).shape == (2, 1, 64, 64)
    with pytest.raises(ValueError):
        MaskNet(MaskNetConfig(size=60))
    t = torch.zeros(1, 1, 8, 8)
    t[..., 2:6, 2:6] = 1
    right = masknet_loss(torch.where(t > 0, 20.0, -20.0), t)
    wrong = masknet_loss(torch.where(t > 0, -20.0, 20.0), t)
    assert right["total"] < 1e-3 and right["dice"] < 1e-3
    # all wrong: no overlap, |P| = the 48 background px, |T| = 16: Dice 1 - 1 / (48 + 16 + 1) with
    # the +1 smoothing; BCE ~ 20 per pixel
    assert wrong["dice"].item() == pytest.approx(1 - 1 / 65, abs=1e-5) and wrong["bce"] > 19


def test_training_samples_then_weights_load_through_the_refiner(small_settings, tmp_path):
    from cad_store.catalog import Catalog
    from workers.stages.mask_refine_net import NetMaskRefiner
    from workers.training.loop import TrainParams
    from workers.training.sprites import SpriteParams
    from workers.training.train_mask_refiner import MaskCropDataset, RefinerData, train_mask_refiner

    net = MaskNetConfig(size=64, width=8)
    out = train_mask_refiner(Catalog.from_settings(small_settings), tmp_path / "m.safetensors",
                             small_settings.data_dir / "sprites", TrainParams(steps=2, batch=2, workers=0, warmup=1),
                             sprite_params=SpriteParams(per_model=4, size=96), net=net, progress=False)
    from workers.training.sprites import build_sprite_bank

    sprites = build_sprite_bank(Catalog.from_settings(small_settings), small_settings.data_dir / "sprites",
                                SpriteParams(per_model=4, size=96), progress=False)
    ds = MaskCropDataset(sprites, sorted({s.category for s in sprites}), (RefinerData(), net), 0, 4)
    x, y = ds[0]
    assert x.shape == (4, 64, 64) and y.shape == (1, 64, 64)
    assert torch.equal(ds[0][0], x)  # sample i is reproducible
    assert 0 < float(y.mean()) < 1  # the object and some background
    coarse = x[3] > 0.5
    assert 0.3 < _iou(coarse.numpy(), (y[0] > 0.5).numpy()) < 1.0  # the input errs; the target is exact

    # a warm start records where it started from in the new checkpoint's meta
    from workers.nets.weights import load_checkpoint

    again = train_mask_refiner(Catalog.from_settings(small_settings), tmp_path / "m2.safetensors",
                               small_settings.data_dir / "sprites", TrainParams(steps=1, batch=2, workers=0, warmup=1, seed=1),
                               sprite_params=SpriteParams(per_model=4, size=96), net=net, init_weights=str(out),
                               progress=False)
    init = load_checkpoint(again)[1]["init"]
    assert init["file"] == "m.safetensors" and init["steps_done"] == 2 and init["seed"] == 0
    # ... and so does a widened one (--widen-from), which trains at its own width
    wide = train_mask_refiner(Catalog.from_settings(small_settings), tmp_path / "m3.safetensors",
                              small_settings.data_dir / "sprites", TrainParams(steps=1, batch=2, workers=0, warmup=1, seed=2),
                              sprite_params=SpriteParams(per_model=4, size=96), net=MaskNetConfig(size=64, width=12),
                              widen_from=str(out), progress=False)
    sd, meta = load_checkpoint(wide)
    assert meta["init"]["widened_from"] == 8 and meta["config"]["width"] == 12 and sd["stem.0.0.weight"].shape[0] == 12
    with pytest.raises(ValueError, match="not both"):
        train_mask_refiner(Catalog.from_settings(small_settings), tmp_path / "m4.safetensors",
                           small_settings.data_dir / "sprites", TrainParams(steps=1, batch=2, workers=0),
                           net=MaskNetConfig(size=64, width=12), widen_from=str(out), init_weights=str(out), progress=False)

    refiner = NetMaskRefiner(out)
    assert refiner.config == net and refiner.version.startswith("masknet-1")
    rgb = np.random.default_rng(0).integers(0, 255, (120, 160, 3)).astype(np.uint8)
    m = refiner.refine(rgb, _disc())
    assert m.shape == (120, 160) and m.dtype == bool
    assert refiner.refine(rgb, np.zeros((120, 160), bool)).sum() == 0  # nothing to refine: as given


def test_wrong_weights_file_is_refused(tmp_path):
    from workers.nets.weights import save_checkpoint
    from workers.stages.mask_refine_net import NetMaskRefiner

    path = save_checkpoint(tmp_path / "segnet.safetensors", {"w": torch.zeros(1)}, {"kind": "segnet", "config": {}})
    with pytest.raises(ValueError):
        NetMaskRefiner(path)
    with pytest.raises(FileNotFoundError):
        NetMaskRefiner(tmp_path / "missing.safetensors")


def test_detector_factory_chains_the_refiners_the_settings_name(small_settings, tmp_path):
    from app.settings import Settings
    from cad_store.catalog import Catalog
    from tests.scenes import render_scene
    from workers.nets.weights import save_checkpoint
    from workers.stages.detect import make_detector

    torch.manual_seed(0)
    path = save_checkpoint(tmp_path / "m.safetensors", MaskNet(MaskNetConfig(size=64, width=8)).state_dict(),
                           {"kind": "masknet", "config": MaskNetConfig(size=64, width=8).to_dict()})
    # outlines not snapped to edges (tests/workers/test_mask_edges.py): the refiners' own masks compared
    base = {"detector": "net", "data_dir": small_settings.data_dir, "mask_refiner_weights": path, "mask_edge_snap": False}
    net = make_detector(Settings(**base, mask_refiner="net"))
    both = make_detector(Settings(**base, mask_refiner="net+grabcut"))
    plain = make_detector(Settings(**base, mask_refiner="grabcut"))
    union = make_detector(Settings(**base))  # the default: GrabCut's and MaskNet's masks united
    off = make_detector(Settings(**base, mask_refiner="net", detector_refine=False))
    assert "masknet" in net.version and "grabcut" not in net.version and not net.union
    assert "masknet" in both.version and "grabcut" in both.version and not both.union
    assert "masknet" not in plain.version and "grabcut" in plain.version and plain.refiner is None
    assert union.union and "union(masknet" in union.version
    assert off.refiner is None and not off.refine_grabcut and not off.union
    with pytest.raises(ValueError):
        make_detector(Settings(**base, mask_refiner="magic"))
    catalog = Catalog.from_settings(small_settings)
    cad = {m.name: m.cad_id for m in catalog.list()}["car-kit/sedan"]
    scene = render_scene(catalog, cad, 130, 10, -6, seed=1)
    (raw,) = off.detect(scene.rgb)
    (refined,) = net.detect(scene.rgb)
    # the (untrained) network changes the mask, SegNet's category and score stay
    assert refined.category == raw.category and refined.score == raw.score
    assert refined.mask.shape == raw.mask.shape and not np.array_equal(refined.mask, raw.mask)
    # united: every pixel either refiner keeps
    (u,) = union.detect(scene.rgb)
    (g,) = plain.detect(scene.rgb)
    assert np.array_equal(u.mask, g.mask | refined.mask) and u.category == raw.category


def test_rendered_scenes_carry_segnets_masks_into_training_samples(small_settings, tmp_path):
    from cad_store.catalog import Catalog
    from workers.stages.detect_net import NetDetector, default_weights
    from workers.training.rendered_scenes import RenderedBank, build_rendered_bank
    from workers.training.train_mask_refiner import MaskCropDataset, RefinerData

    root = build_rendered_bank(Catalog.from_settings(small_settings), tmp_path / "bank", 6, NetDetector(default_weights()),
                               progress=False)
    bank = RenderedBank(root)
    assert 1 <= len(bank) <= 6  # scenes SegNet found the object in
    rgb, coarse, exact = bank[0]
    assert rgb.shape[:2] == coarse.shape == exact.shape and rgb.shape[0] in (480, 600, 640, 768, 800)
    assert 0.3 < _iou(coarse, exact) < 1.0  # SegNet's own mask: close, not exact
    net = MaskNetConfig(size=64, width=8)
    ds = MaskCropDataset([], [], (RefinerData(rendered_p=1.0, rendered_dir=str(root), rendered_simulated_p=0.0), net), 0, 4)
    x, y = ds[0]
    assert x.shape == (4, 64, 64) and y.shape == (1, 64, 64) and 0 < float(y.mean()) < 1
    assert torch.equal(ds[0][1], y)  # reproducible
    with pytest.raises(ValueError):
        RenderedBank(tmp_path)  # no bank there
    # SegNet's masks are redone when the detector is another one, kept when it is the same
    from workers.stages.mask_edges import EdgeSnap

    stamp = root / "coarse" / "detector.txt"
    first = stamp.read_text()
    build_rendered_bank(Catalog.from_settings(small_settings), root, 6, NetDetector(default_weights()), progress=False)
    assert stamp.read_text() == first and len(RenderedBank(root)) == len(bank)
    other = NetDetector(default_weights(), edge_snap=EdgeSnap())
    build_rendered_bank(Catalog.from_settings(small_settings), root, 6, other, progress=False)
    assert stamp.read_text() == other.version != first


def test_multi_object_banks_give_each_found_object_its_own_coarse_and_visible_mask(small_settings, tmp_path):
    """A bank of 2-3 overlapping objects a scene (build_rendered_bank multi): one coarse mask per
    object the several-object network found, its target that object's visible pixels alone; a
    RenderedBank over a single- and a multi-object bank draws from both."""
    from cad_store.catalog import Catalog
    from workers.stages.detect_net import NetDetector, default_several_weights, default_weights
    from workers.training.rendered_scenes import RenderedBank, build_rendered_bank
    from workers.training.train_mask_refiner import MaskCropDataset, RefinerData

    catalog = Catalog.from_settings(small_settings)
    several = NetDetector(default_weights(), several_weights=default_several_weights())
    root = build_rendered_bank(catalog, tmp_path / "multi", 4, several, progress=False, multi=True)
    names = sorted(p.stem for p in (root / "coarse").glob("*.png"))
    assert len(names) >= 4 and len({n.split("_")[0] for n in names}) >= 2  # several objects of several scenes
    assert sorted(p.stem for p in (root / "coarse").glob("*.done")) == [f"{k:06d}" for k in range(4)]
    bank = RenderedBank(root)
    assert len(bank) == len(names)
    by_scene = {}
    for k, (_, name) in enumerate(bank.items):
        rgb, coarse, exact = bank[k]
        assert rgb.shape[:2] == coarse.shape == exact.shape
        assert 0.3 < _iou(coarse, exact) < 1.0
        by_scene.setdefault(name.split("_")[0], []).append(exact)
    for masks in by_scene.values():  # each target is one object's pixels, none shared
        assert sum(m.astype(int) for m in masks).max() == 1
    # found objects are not detected again; both banks in one
    build_rendered_bank(catalog, root, 4, several, progress=False, multi=True)
    assert sorted(p.stem for p in (root / "coarse").glob("*.png")) == names
    single = build_rendered_bank(catalog, tmp_path / "single", 3, NetDetector(default_weights()), progress=False)
    both = RenderedBank([single, root])
    assert len(both) == len(RenderedBank(single)) + len(bank)
    net = MaskNetConfig(size=64, width=8)
    data = RefinerData(rendered_p=1.0, rendered_dir=str(single), rendered_multi_dir=str(root), rendered_simulated_p=0.0)
    x, y = MaskCropDataset([], [], (data, net), 0, 4)[1]
    assert x.shape == (4, 64, 64) and 0 < float(y.mean()) < 1


def test_refining_several_masks_in_one_batch_gives_each_mask_alone(small_settings):
    """NetMaskRefiner.refine_many (the detector's path for several objects): the shipped MaskNet on
    all crops in one batch gives the masks refine() gives one at a time; an empty coarse mask is
    given back as it is."""
    from cad_store.catalog import Catalog
    from tests.scenes import render_scene
    from workers.stages.mask_refine_net import NetMaskRefiner

    catalog = Catalog.from_settings(small_settings)
    cad = {m.name: m.cad_id for m in catalog.list()}["car-kit/sedan"]
    scene = render_scene(catalog, cad, 130, 10, -6, seed=1)
    coarse = [simulate_coarse(scene.mask, np.random.default_rng(k)) for k in range(3)]
    coarse.append(np.zeros_like(scene.mask))
    refiner = NetMaskRefiner(device="cpu")
    alone = [refiner.refine(scene.rgb, c) for c in coarse]
    batch = refiner.refine_many(scene.rgb, coarse)
    assert len(batch) == 4 and not batch[3].any()
    for a, b in zip(alone[:3], batch[:3]):
        assert _iou(a, b) > 0.999, _iou(a, b)  # the same network on the same crops (batched kernels may round apart)
    assert all(_iou(b, scene.mask) > 0.8 for b in batch[:3])
