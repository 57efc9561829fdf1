"""SegNet: target encoding and instance decoding (hand-built maps), the network's shapes, weights."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from workers.nets.segnet import SegNet, SegNetConfig, SegNetLossWeights, segnet_loss
from workers.nets.segnet_codec import STRIDE, DecodeParams, decode, encode
from workers.nets.weights import load_checkpoint, load_state_dict, save_checkpoint


def _two_boxes(H=64, W=96):
    inst = np.zeros((H, W), np.int32)
    inst[8:40, 8:40] = 1  # 32 x 32 square, centroid (23.5, 23.5)
    inst[20:60, 50:90] = 2  # overlaps nothing; centroid (39.5, 69.5)
    sem = np.where(inst == 1, 1, np.where(inst == 2, 2, 0)).astype(np.uint8)
    return inst, sem


def test_encode_centres_and_offsets_by_hand():
    inst, sem = _two_boxes()
    t = encode(inst, sem, sigma=2.0)
    h, w = 64 // STRIDE, 96 // STRIDE
    assert t["semantic"].shape == (h, w) and t["center"].shape == (1, h, w) and t["offset"].shape == (2, h, w)
    # object 1's centroid in output cells: (23.5 - 1.5) / 4 = 5.5 on both axes -> the four cells
    # around (5.5, 5.5) share the peak value exp(-(0.25 + 0.25) / 8)
    c = t["center"][0]
    assert c[5, 5] == pytest.approx(np.exp(-0.5 / 8), abs=1e-6)
    assert c[6, 6] == pytest.approx(np.exp(-0.5 / 8), abs=1e-6)
    # offset of cell (2, 2) (inside object 1): (5.5 - 2) / min(h, w) = 3.5 / 16
    assert t["offset"][0, 2, 2] == pytest.approx(3.5 / 16)
    assert t["offset"][1, 2, 2] == pytest.approx(3.5 / 16)
    # semantic labels are sampled at each block's centre pixel, background cells weigh nothing
    assert t["semantic"][2, 2] == 1 and t["semantic"][10, 15] == 2 and t["semantic"][0, 0] == 0
    assert t["offset_weight"][0, 0, 0] == 0 and t["offset_weight"][0, 2, 2] == 1


def _perfect_logits(t, n_cls):
    sem = np.full((n_cls,) + t["semantic"].shape, -8.0, np.float32)
    for k in range(n_cls):
        sem[k][t["semantic"] == k] = 8.0
    center = np.log(np.clip(t["center"], 1e-6, 1 - 1e-6) / (1 - np.clip(t["center"], 1e-6, 1 - 1e-6)))
    return sem, center.astype(np.float32), t["offset"]


def test_decode_recovers_the_instances_from_perfect_outputs():
    inst, sem = _two_boxes()
    t = encode(inst, sem)
    out = decode(*_perfect_logits(t, 3), out_hw=inst.shape)
    assert len(out) == 2
    for d in out:
        k = 1 if d.mask[20, 20] else 2
        gt = inst == k
        iou = (d.mask & gt).sum() / (d.mask | gt).sum()
        assert iou > 0.85, iou
        assert int(np.argmax(d.category_probs)) == k - 1  # category k -> class index k - 1 (no background)
        assert 0 < d.score <= 1


def test_decode_params_at_another_input_size_by_hand():
    """Lengths in cells scale by s, counts of cells by s squared (the NMS window stays odd)."""
    p = DecodeParams(vote_radius=4.0).at_scale(512 / 384)
    assert (p.nms_kernel, p.min_area_cells, p.vote_min_cells, p.cut_min_cells) == (9, 11, 71, 36)  # 7*4/3=9.3; 6, 40, 20 x 16/9
    assert p.vote_radius == pytest.approx(16 / 3) and p.center_threshold == 0.15 and p.cut_min_frac == 0.2
    assert DecodeParams().at_scale(1.0) == DecodeParams() and DecodeParams().at_scale(2.0).nms_kernel == 15
    small = DecodeParams().at_scale(0.1)  # 40 x 0.01 rounds to 0: still one cell, a window of 1
    assert (small.nms_kernel, small.min_area_cells, small.vote_min_cells, small.cut_min_cells) == (1, 1, 1, 1)


def test_a_photo_decoded_at_twice_the_size_keeps_the_same_instances_with_scaled_params():
    """A 4-cell speck is below min_area_cells (6) at 1x; at 2x it holds 16 cells, so only the
    scaled parameters (24) still drop it."""
    def scene(k):
        inst = np.zeros((64 * k, 96 * k), np.int32)
        inst[8 * k:48 * k, 8 * k:48 * k] = 1
        inst[20 * k:28 * k, 72 * k:80 * k] = 2  # 8 x 8 px at 1x: 2 x 2 cells
        return inst, (inst > 0).astype(np.uint8)

    one = decode(*_perfect_logits(encode(*scene(1)), 2), out_hw=(64, 96))
    inst, sem = scene(2)
    logits = _perfect_logits(encode(inst, sem), 2)
    assert len(one) == 1
    assert len(decode(*logits, out_hw=inst.shape)) == 2
    assert len(decode(*logits, out_hw=inst.shape, params=DecodeParams().at_scale(2.0))) == 1


def test_decode_splits_touching_objects_of_one_category():
    inst = np.zeros((64, 128), np.int32)
    inst[10:54, 10:64] = 1
    inst[10:54, 64:118] = 2  # touching, same category: one connected blob in the semantic map
    sem = (inst > 0).astype(np.uint8)
    out = decode(*_perfect_logits(encode(inst, sem), 2), out_hw=inst.shape)
    assert len(out) == 2
    left = max(out, key=lambda d: d.mask[:, :40].sum())
    assert left.mask[:, :60].sum() > 0.9 * left.mask.sum()


def test_offset_votes_recover_a_centre_the_heatmap_missed():
    """Two touching objects of one category with the heatmap's second peak erased (what SegNet
    does with neighbours): without votes one instance holds both; with them the right object's
    cells, which still point at its own centroid, become an instance of their own."""
    inst = np.zeros((64, 128), np.int32)
    inst[10:54, 10:64] = 1
    inst[10:54, 64:118] = 2
    t = encode(inst, (inst > 0).astype(np.uint8))
    t["center"][0, :, 16:] = 0.0  # object 2's peak (cell column ~22) is gone
    logits = _perfect_logits(t, 2)
    (merged,) = decode(*logits, out_hw=inst.shape)
    assert merged.mask[:, 70:110].any() and merged.mask[:, 15:60].any()
    out = decode(*logits, out_hw=inst.shape, params=DecodeParams(vote_radius=2.0, vote_other_category=False))
    assert len(out) == 2
    right = max(out, key=lambda d: d.mask[:, 64:].sum())
    gt = inst == 2
    assert (right.mask & gt).sum() / (right.mask | gt).sum() > 0.85
    assert right.score < merged.score  # the missed centre's heat is low: it ranks after the one seen
    # with the category test (the default) neighbours of one category stay merged: the voters share
    # their host's category, as a stray part of one object does
    assert len(decode(*logits, out_hw=inst.shape, params=DecodeParams(vote_radius=2.0))) == 1
    # ... and neighbours of two categories are split
    t2 = encode(inst, inst.astype(np.uint8))
    t2["center"][0, :, 16:] = 0.0
    assert len(decode(*_perfect_logits(t2, 3), out_hw=inst.shape, params=DecodeParams(vote_radius=2.0))) == 2
    # a single object whose offsets all agree gets no second centre
    one = np.zeros((64, 128), np.int32)
    one[10:54, 10:64] = 1
    t1 = encode(one, (one > 0).astype(np.uint8))
    assert len(decode(*_perfect_logits(t1, 2), out_hw=one.shape, params=DecodeParams(vote_radius=2.0, vote_other_category=False))) == 1


def test_decode_nothing_on_background():
    t = encode(np.zeros((64, 64), np.int32), np.zeros((64, 64), np.uint8))
    assert decode(*_perfect_logits(t, 3), out_hw=(64, 64)) == []


@pytest.mark.parametrize("backbone", ["mobilenet_v3_small", "mobilenet_v3_large"])
def test_segnet_shapes_and_loss(backbone):
    net = SegNet(SegNetConfig(categories=("a", "b", "c"), backbone=backbone))
    x = torch.rand(2, 3, 96, 128) * 255
    out = net(x)
    assert out["semantic"].shape == (2, 4, 24, 32)
    assert out["center"].shape == (2, 1, 24, 32) and out["offset"].shape == (2, 2, 24, 32)
    inst, sem = _two_boxes(96, 128)
    t = {k: torch.from_numpy(np.stack([v, v])) for k, v in encode(inst, sem).items()}
    losses = segnet_loss(out, t)
    assert set(losses) == {"total", "semantic", "dice", "center", "offset"}
    assert torch.isfinite(losses["total"]) and losses["total"] > 0
    assert SegNetLossWeights().center == 200.0 and SegNetLossWeights(center_loss="focal").center == 1.0
    with pytest.raises(ValueError):
        SegNetLossWeights(center_loss="l1")
    focal = segnet_loss(out, t, SegNetLossWeights(center_loss="focal"))["center"]
    assert torch.isfinite(focal) and focal > losses["center"]  # a sum over cells per peak, MSE a mean
    losses["total"].backward()
    assert net.sem_head[-1].weight.grad is not None


def test_loss_under_bfloat16_autocast_sums_in_full_precision():
    # the training loop's --autocast on: the convolutions run in bfloat16; autocast upcasts the losses' ops, so the
    # totals stay in full precision and near float32's
    torch.manual_seed(0)
    net = SegNet(SegNetConfig(categories=("a", "b"), backbone="mobilenet_v3_small", boundary=True)).eval()
    x = torch.rand(2, 3, 96, 128) * 255
    inst, sem = _two_boxes(96, 128)
    t = {k: torch.from_numpy(np.stack([v, v])) for k, v in encode(inst, sem).items()}
    w = SegNetLossWeights(center_loss="focal")
    full = segnet_loss(net(x), t, w)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = net(x)
        half = segnet_loss(out, t, w)
    assert out["semantic"].dtype == torch.bfloat16
    for k, v in half.items():
        assert v.dtype == full[k].dtype != torch.bfloat16, k
        assert abs(float(v) - float(full[k])) <= 0.05 * abs(float(full[k])) + 1e-3, (k, float(v), float(full[k]))


def test_weights_round_trip(tmp_path):
    cfg = SegNetConfig(categories=("chair", "car"))
    net = SegNet(cfg)
    path = save_checkpoint(tmp_path / "w.safetensors", net.state_dict(), {"kind": "segnet", "config": cfg.to_dict()})
    sd, meta = load_checkpoint(path)
    assert SegNetConfig.from_dict(meta["config"]) == cfg
    twin = SegNet(SegNetConfig.from_dict(meta["config"]))
    twin.load_state_dict(sd)
    key = "sem_head.1.weight"
    assert torch.equal(twin.state_dict()[key], net.state_dict()[key])
    # a torchvision-format .pth goes through weights_only loading
    torch.save(net.backbone.state_dict(), tmp_path / "bb.pth")
    assert set(load_state_dict(tmp_path / "bb.pth")) == set(net.backbone.state_dict())


def test_decode_drops_a_stray_blob_far_from_the_object():
    inst = np.zeros((64, 128), np.int32)
    inst[10:54, 10:60] = 1
    t = encode(inst, (inst > 0).astype(np.uint8))
    sem, center, offset = _perfect_logits(t, 2)
    sem[1, 2:4, 28:31], sem[0, 2:4, 28:31] = 8.0, -8.0  # a small foreground blob at the far right
    (d,) = decode(sem, center, offset, out_hw=inst.shape)
    assert not d.mask[:, 100:].any() and d.mask[20, 20]


def test_warm_start_loads_the_same_kind_and_config_only(tmp_path):
    """`train --init`: a finished checkpoint continues only into a network of its kind and config."""
    from workers.nets.weights import SHIPPED_DIR
    from workers.training.loop import warm_start

    shipped = SHIPPED_DIR / "segnet-v1.safetensors"
    sd, meta = load_checkpoint(shipped)
    config = SegNetConfig.from_dict(meta["config"])
    model = SegNet(config)
    init = warm_start(model, shipped, "segnet", config)
    assert all(torch.equal(v, sd[k]) for k, v in model.state_dict().items())
    assert init["file"] == "segnet-v1.safetensors" and init["steps_done"] == meta.get("steps_done")
    with pytest.raises(ValueError):
        warm_start(model, shipped, "posenet", config)
    other = SegNetConfig.from_dict({**meta["config"], "width": 32})
    with pytest.raises(ValueError):
        warm_start(SegNet(other), shipped, "segnet", other)

    # a deeper centre head (dilated 1, 2, 4) starts afresh; everything else comes from the checkpoint
    deeper = SegNetConfig.from_dict({**meta["config"], "center_depth": 3})
    with pytest.raises(ValueError):
        warm_start(SegNet(deeper), shipped, "segnet", deeper)  # the config differs
    with pytest.raises(ValueError):  # the head's keys differ and are not declared fresh
        warm_start(SegNet(deeper), shipped, "segnet", deeper, may_differ=("center_depth",))
    model = SegNet(deeper)
    fresh = {k: v.clone() for k, v in model.state_dict().items() if k.startswith("center_head.")}
    init = warm_start(model, shipped, "segnet", deeper, may_differ=("center_depth",), reinit=("center_head.",))
    assert init["reinit"] == ["center_head."]
    assert load_checkpoint(shipped, tensors=False) == ({}, meta)  # the header alone, as train_detector reads it
    got = model.state_dict()
    assert all(torch.equal(got[k], v) for k, v in sd.items() if not k.startswith("center_head."))
    assert all(torch.equal(got[k], v) for k, v in fresh.items())
    assert [m.dilation[0] for m in model.center_head.modules() if isinstance(m, torch.nn.Conv2d) and m.groups > 1] == [1, 2, 4]
    assert model(torch.zeros(1, 3, 64, 96))["center"].shape == (1, 1, 16, 24)


def test_center_focal_loss_by_hand():
    """CenterNet's loss on a 3 x 3 target: one peak (1.0), four edge cells at 0.5, four corners at
    0. At p = 0.5 everywhere: the peak costs 0.25 ln 2, an edge cell 0.25 (1 - 0.5)^4 ln 2, a corner
    0.25 ln 2; over one peak: (0.25 + 4 x 0.015625 + 4 x 0.25) ln 2 = 1.3125 ln 2."""
    from workers.nets.segnet import center_focal_loss

    t = torch.tensor([[[[0, .5, 0], [.5, 1, .5], [0, .5, 0]]]])
    assert center_focal_loss(torch.zeros_like(t), t).item() == pytest.approx(1.3125 * np.log(2), rel=1e-6)
    # two objects' peaks count twice as much, and the mean is per peak: the same cost each
    two = torch.cat([t, t], dim=3)
    assert center_focal_loss(torch.zeros_like(two), two).item() == pytest.approx(1.3125 * np.log(2), rel=1e-6)
    # a confident, right heatmap costs next to nothing; one that misses the peak a lot
    right = torch.where(t == 1, torch.tensor(8.0), torch.tensor(-8.0))
    assert center_focal_loss(right, t).item() < 1e-3 < center_focal_loss(-right, t).item()
    # a plateau of a sub-cell centroid (its two top cells equal) has two peaks, each a positive
    flat = torch.tensor([[[[0.9, 0.9, 0.2]]]])
    assert center_focal_loss(torch.zeros_like(flat), flat).item() == pytest.approx(
        (2 * 0.25 + 0.25 * 0.8 ** 4) * np.log(2) / 2, rel=1e-6)


def test_training_only_the_centre_head_keeps_the_rest_of_the_network(tmp_path):
    """`train detector --train-only center_head`: a few steps change the centre head and leave every
    other weight and batch-norm statistic (so the masks and categories) as they started; a name the
    network does not have is refused."""
    from functools import partial

    from workers.training.loop import TrainParams, train
    from workers.training.train_detector import _loss

    torch.manual_seed(0)
    net = SegNet(SegNetConfig(categories=("a", "b", "c"), width=16))
    start = {k: v.clone() for k, v in net.state_dict().items()}
    inst, sem = _two_boxes(96, 128)
    image = torch.rand(3, 96, 128) * 255
    data = [(image, {k: torch.from_numpy(v) for k, v in encode(inst, sem).items()})] * 6
    params = TrainParams(steps=3, batch=2, lr=1e-2, warmup=0, workers=0)
    loss = partial(_loss, weights=SegNetLossWeights(center_loss="focal"))
    out = train(net, loss, data, params, tmp_path / "s.safetensors", {}, progress=False, train_only=("center_head",))
    after = net.state_dict()
    changed = {k for k in after if not torch.equal(after[k], start[k])}
    assert changed and all(k.startswith("center_head.") for k in changed)
    assert any("running_mean" in k for k in start if not k.startswith("center_head."))  # BN stats were checked too
    assert load_checkpoint(out)[1]["train_only"] == ["center_head"]
    with pytest.raises(ValueError, match="centre_head"):
        train(net, loss, data, params, tmp_path / "t.safetensors", {}, progress=False, train_only=("centre_head",))


def test_contact_cells_mark_both_sides_of_where_two_objects_touch():
    """The contact head's target: an object's cells with another object's cell among their eight
    neighbours; the background's edge is none, nor are two objects a cell apart."""
    from workers.nets.segnet_codec import contact_cells

    inst = np.zeros((6, 9), np.int32)
    inst[1:5, 1:4] = 1
    inst[1:5, 4:7] = 2
    got = contact_cells(inst)
    want = np.zeros((6, 9), bool)
    want[1:5, 3:5] = True  # column 3 (object 1) and column 4 (object 2)
    assert np.array_equal(got, want)
    inst[:, 4] = 0  # a gap of one cell: no contact
    assert not contact_cells(inst).any()
    # encode samples the full-size instance map per block, then marks the contacts
    full = np.zeros((64, 128), np.int32)
    full[10:54, 10:64] = 1
    full[10:54, 64:118] = 2
    b = encode(full, (full > 0).astype(np.uint8))["boundary"][0]
    assert set(np.flatnonzero(b.any(0))) == {15, 16}  # the cells either side of x = 64 (cell 16 starts there)


def test_boundary_loss_by_hand():
    """Class-balanced BCE: half the mean over contact cells plus half the mean over the rest. At
    logit 0 every cell costs ln 2, so ln 2; with the non-contact cells right and sure, half the
    contact cells' ln 2; ignored cells (invalid) cost nothing."""
    from workers.nets.segnet import boundary_loss

    target = torch.zeros(1, 1, 4, 4)
    target[0, 0, 1, 1:3] = 1.0
    valid = torch.ones(1, 1, 4, 4, dtype=torch.bool)
    assert boundary_loss(torch.zeros_like(target), target, valid).item() == pytest.approx(np.log(2), rel=1e-6)
    sure_negatives = torch.where(target > 0, torch.tensor(0.0), torch.tensor(-30.0))
    assert boundary_loss(sure_negatives, target, valid).item() == pytest.approx(0.5 * np.log(2), rel=1e-6)
    valid[0, 0, 1, 1:3] = False  # contacts ignored: no positive term at all
    assert boundary_loss(sure_negatives, target, valid).item() == pytest.approx(0.0, abs=1e-9)


def test_decode_cuts_merged_neighbours_along_their_contact():
    """Two touching objects with one centre and every offset pointing at it (so the votes cannot
    part them): the contact map cuts the instance in two. The cut part is scored by its own
    (low) heat; a lone object, or parts of one category when the category test is on, stay whole."""
    inst = np.zeros((64, 128), np.int32)
    inst[10:54, 10:64] = 1
    inst[10:54, 64:118] = 2
    t = encode(inst, inst.astype(np.uint8))
    t["center"][0, :, 16:] = 0.0
    one = encode((inst > 0).astype(np.int32), inst.astype(np.uint8))  # offsets of one object over both
    sem, center, _ = _perfect_logits(t, 3)
    offsets = one["offset"]
    contact = np.where(t["boundary"] > 0, 6.0, -6.0).astype(np.float32)
    (merged,) = decode(sem, center, offsets, out_hw=inst.shape, boundary_logits=contact)  # cuts off: one
    cut = DecodeParams(cut_threshold=0.5)
    out = decode(sem, center, offsets, out_hw=inst.shape, params=cut, boundary_logits=contact)
    assert len(out) == 2
    for k in (1, 2):
        d = max(out, key=lambda d: (d.mask & (inst == k)).sum())
        assert (d.mask & (inst == k)).sum() / (d.mask | (inst == k)).sum() > 0.85
        assert int(np.argmax(d.category_probs)) == k - 1
    assert out[0].mask[:, :64].sum() > out[0].mask[:, 64:].sum()  # the peak's side is the stronger
    (no_map,) = decode(sem, center, offsets, out_hw=inst.shape, params=cut)  # a network without the head
    assert np.array_equal(no_map.mask, merged.mask)
    # one category on both sides and the category test on: not cut
    s1, c1, _ = _perfect_logits(encode(inst, (inst > 0).astype(np.uint8)), 2)
    same = DecodeParams(cut_threshold=0.5, cut_other_category=True)
    assert len(decode(s1, c1, offsets, out_hw=inst.shape, params=same, boundary_logits=contact)) == 1
    assert len(decode(sem, center, offsets, out_hw=inst.shape, params=same, boundary_logits=contact)) == 2
    # a contact line that leaves one side too small (a sliver under cut_min_frac) cuts nothing
    small = DecodeParams(cut_threshold=0.5, cut_min_frac=0.6)
    assert len(decode(sem, center, offsets, out_hw=inst.shape, params=small, boundary_logits=contact)) == 1


def test_a_contact_head_starts_afresh_on_a_checkpoint_without_one():
    from workers.nets.weights import SHIPPED_DIR
    from workers.training.loop import warm_start

    shipped = SHIPPED_DIR / "segnet-v1.safetensors"
    sd, meta = load_checkpoint(shipped)
    config = SegNetConfig.from_dict({**meta["config"], "boundary": True})
    model = SegNet(config)
    with pytest.raises(ValueError):
        warm_start(model, shipped, "segnet", config)
    warm_start(model, shipped, "segnet", config, may_differ=("boundary",), reinit=("boundary_head.",))
    got = model.state_dict()
    assert all(torch.equal(got[k], v) for k, v in sd.items())
    assert any(k.startswith("boundary_head.") for k in got)
    assert model(torch.zeros(1, 3, 64, 96))["boundary"].shape == (1, 1, 16, 24)


def test_semantic_distill_loss_by_hand():
    """KL(teacher || student) per cell: a teacher at (0.25, 0.75) against a uniform student costs
    0.25 ln(0.25 / 0.5) + 0.75 ln(0.75 / 0.5) = 0.1308; a student equal to its teacher nothing;
    invalid cells are left out of the mean."""
    from workers.nets.segnet import semantic_distill_loss

    teacher = torch.zeros(1, 2, 2, 2)
    teacher[:, 1] = np.log(3.0)
    valid = torch.ones(1, 2, 2, dtype=torch.bool)
    want = 0.25 * np.log(0.5) + 0.75 * np.log(1.5)
    assert semantic_distill_loss(torch.zeros_like(teacher), teacher, valid).item() == pytest.approx(want, rel=1e-5)
    assert semantic_distill_loss(teacher.clone(), teacher, valid).item() == pytest.approx(0.0, abs=1e-7)
    student = torch.zeros_like(teacher)
    student[0, :, 0, 0] = torch.tensor([5.0, -5.0])  # far off in one cell, which is then ignored
    valid[0, 0, 0] = False
    assert semantic_distill_loss(student, teacher, valid).item() == pytest.approx(want, rel=1e-5)


def test_training_loss_holds_the_student_to_its_teachers_semantic_map():
    from workers.training.train_detector import _loss

    torch.manual_seed(0)
    net = SegNet(SegNetConfig(categories=("a", "b"), width=16)).eval()
    inst, sem = _two_boxes(64, 96)
    batch = (torch.rand(1, 3, 64, 96) * 255, {k: torch.from_numpy(v)[None] for k, v in encode(inst, sem).items()})
    w = SegNetLossWeights(distill=2.0)
    same = _loss(net, batch, w, teacher=net)
    assert same["distill"].item() == pytest.approx(0.0, abs=1e-6)
    other = SegNet(SegNetConfig(categories=("a", "b"), width=16)).eval()
    got = _loss(net, batch, w, teacher=other)
    assert got["distill"].item() > 1e-4
    plain = _loss(net, batch, SegNetLossWeights())
    assert "distill" not in plain
    assert got["total"].item() == pytest.approx(plain["total"].item() + 2.0 * got["distill"].item(), rel=1e-5)


def test_lateral_mimic_loss_by_hand():
    """Each stride's MSE over the teacher's variance there, then their mean. Stride one: teacher
    (1, 3), student (2, 2): MSE 1, variance 1 -> 1.0 (a student that outputs the teacher's mean
    scores 1). Stride two: teacher (0, 0, 0, 4), student zeros: MSE 16 / 4 = 4, variance
    (1 + 1 + 1 + 9) / 4 = 3 -> 4 / 3. Mean 7 / 6; a student equal to its teacher scores 0."""
    from workers.nets.segnet import lateral_mimic_loss

    teacher = [torch.tensor([[1.0, 3.0]]), torch.tensor([[0.0, 0.0, 0.0, 4.0]])]
    student = [torch.tensor([[2.0, 2.0]]), torch.zeros(1, 4)]
    assert lateral_mimic_loss(student, teacher).item() == pytest.approx(7 / 6, rel=1e-6)
    assert lateral_mimic_loss([t.clone() for t in teacher], teacher).item() == pytest.approx(0.0, abs=1e-7)


def test_a_larger_backbone_grows_from_a_checkpoints_decoder_and_mimics_its_laterals(tmp_path):
    """grow: a MobileNetV3-large SegNet takes a small one's decoder and heads (not its backbone or
    laterals, which take other channels); with laterals equal to the teacher's it gives the
    teacher's maps; the mimic-only loss is the laterals' regression alone, and a checkpoint of
    another width is refused."""
    from workers.training.train_detector import _loss, grow

    torch.manual_seed(0)
    small = SegNet(SegNetConfig(categories=("a", "b"), width=16, boundary=True, backbone="mobilenet_v3_small")).eval()
    path = save_checkpoint(tmp_path / "small.safetensors", small.state_dict(), {"kind": "segnet", "config": small.config.to_dict()})
    large = SegNet(SegNetConfig(categories=("a", "b"), width=16, boundary=True, backbone="mobilenet_v3_large")).eval()
    record = grow(large, str(path))
    assert record["grown_from"] == "mobilenet_v3_small"
    mine, theirs = large.state_dict(), small.state_dict()
    assert all(torch.equal(mine[k], v) for k, v in theirs.items() if not k.startswith(("backbone.", "lateral.")))
    assert mine["lateral.0.weight"].shape[1] != theirs["lateral.0.weight"].shape[1]

    image = torch.rand(1, 3, 64, 96) * 255
    with torch.no_grad():
        lats = small.laterals(image)
        assert torch.allclose(large.decode(lats)["center"], small(image)["center"])
    inst, sem = _two_boxes(64, 96)
    batch = (image, {k: torch.from_numpy(v)[None] for k, v in encode(inst, sem).items()})
    only = _loss(large, batch, SegNetLossWeights(mimic=1.0, task=False), teacher=small)
    assert set(only) == {"total", "mimic"} and only["mimic"].item() > 0.1
    both = _loss(large, batch, SegNetLossWeights(mimic=0.5), teacher=small)
    plain = _loss(large, batch, SegNetLossWeights())
    assert both["total"].item() == pytest.approx(plain["total"].item() + 0.5 * both["mimic"].item(), rel=1e-5)

    wide = SegNet(SegNetConfig(categories=("a", "b"), width=24, boundary=True, backbone="mobilenet_v3_large"))
    with pytest.raises(ValueError, match="width"):
        grow(wide, str(path))
