"""PoseNet and its losses: Eqs. 4, 7-9, 10-15 against hand-checked values; shapes of every
module and Table 9 variant; the torchvision backbone loader."""
import math

import numpy as np
import pytest
import torch
import torchvision

from cad_store import bins as cbins
from cad_store import frames
from workers.nets.pose_losses import (PoseLossWeights, expected_quaternion_loss, geodesic_deg_t, paper_quaternion,
                                      pose_loss, pose_nce, quaternion_loss, quaternion_loss_from_output,
                                      view_rotation_t)
from workers.nets.posenet import (CBAM, CGF, GCE, VARIANTS, VUF, BinPredictor, PoseNet, PoseNetConfig, bins_to_angles,
                                  decode_angles, encode_angles, load_backbone, mirror_average, top_bins, vuf_uncertainty, vuf_weight)



@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    """One intra-op thread: the tensors are tiny, and on a busy 2-core box 2 threads ran ~6x slower."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def _fake_out(bins, offsets, b=1):
    """Network-like output with one-hot bin logits at `bins` (a, e, i) and `offsets` at every bin."""
    out = {}
    for k, (name, n) in enumerate((("azimuth", 24), ("elevation", 12), ("inplane", 24))):
        lg = torch.full((b, n), -1e4, dtype=torch.float64)
        lg[:, bins[k]] = 0.0
        out[f"{name}_logits"] = lg
        out[f"{name}_offset"] = torch.full((b, n), float(offsets[k]), dtype=torch.float64)
    return out


# ---------------------------------------------------------------- Eqs. 7-9 (VUF)

def test_eq7_9_hand_values():
    # p = [.1, .6, .2, .1]: i_max = 1, V_diff = [ln 2, 0, ln 2, ln 5]
    # V_uncer = .1 ln2 + .2 ln2 + .1 ln5 = 0.368888; w = 1 / ln(0.368888 + e) = 0.887111
    p = torch.tensor([[0.1, 0.6, 0.2, 0.1]], dtype=torch.float64)
    assert vuf_uncertainty(p).item() == pytest.approx(0.3 * math.log(2) + 0.1 * math.log(5))
    assert vuf_weight(p).item() == pytest.approx(0.8871109, abs=1e-6)
    # a spike: V_uncer = 0, w = 1 / ln(e) = 1
    spike = torch.zeros(1, 12, dtype=torch.float64)
    spike[0, 5] = 1.0
    assert vuf_weight(spike).item() == pytest.approx(1.0)
    # uniform over 4 (ties: i_max = 0): V = (0 + ln2 + ln5 + ln10) / 4 = ln(100) / 4 = 1.151293, w = 0.739019
    u = torch.full((1, 4), 0.25, dtype=torch.float64)
    assert vuf_uncertainty(u).item() == pytest.approx(math.log(100) / 4)
    assert vuf_weight(u).item() == pytest.approx(0.7390194, abs=1e-6)
    # the same mass further from i_max is more uncertain (Eq. 7 grows with |i - i_max|)
    near = torch.tensor([[0.0, 0.5, 0.5, 0.0, 0.0]])
    far = torch.tensor([[0.0, 0.5, 0.0, 0.0, 0.5]])
    assert vuf_weight(far).item() < vuf_weight(near).item()


def test_vuf_fuse_weights_and_concatenates():
    fa, fe, fi = torch.tensor([[2.0, 2.0]]), torch.tensor([[1.0, -1.0]]), torch.tensor([[3.0, 0.0]])
    la = torch.log(torch.tensor([[0.1, 0.6, 0.2, 0.1]]))  # w = 0.887111
    le = torch.tensor([[0.0, -1e4, -1e4]])  # spike: w = 1
    li = torch.zeros(1, 4)  # uniform: w = 0.739019
    fused, w = VUF.fuse([fa, fe, fi], [la, le, li])
    assert w[0].tolist() == pytest.approx([0.8871109, 1.0, 0.7390194], abs=1e-6)
    expect = [2 * 0.8871109, 2 * 0.8871109, 1.0, -1.0, 3 * 0.7390194, 0.0]
    assert fused[0].tolist() == pytest.approx(expect, abs=1e-5)


# ---------------------------------------------------------------- Eqs. 10-15 (quaternion loss)

def test_quaternion_matches_cad_store_and_is_unit():
    rng = np.random.default_rng(0)
    ang = rng.uniform([0, -90, -180], [360, 90, 180], size=(6, 3))
    q = paper_quaternion(torch.tensor(ang))
    for k in range(6):
        assert q[k].numpy() == pytest.approx(frames.paper_quaternion(*ang[k]), abs=1e-12)
    assert torch.linalg.norm(q, dim=-1).numpy() == pytest.approx(np.ones(6), abs=1e-12)


def test_quaternion_is_zyx_of_paper_angles():
    # Eqs. 11-14 are the quaternion of Rz(a) Ry(e) Rx(i) (documented in pose_losses)
    a, e, i = 40.0, -25.0, 70.0
    t = np.deg2rad(e)
    ry = np.array([[np.cos(t), 0, np.sin(t)], [0, 1, 0], [-np.sin(t), 0, np.cos(t)]])
    rx = np.array(frames.rot_x(i))
    wxyz = frames.matrix_to_quaternion(frames.rot_z(a) @ ry @ rx)
    x, y, z, w = frames.paper_quaternion(a, e, i)
    q = np.array([w, x, y, z]) * (1 if w >= 0 else -1)
    assert q == pytest.approx(wxyz, abs=1e-9)


def test_eq15_hand_values():
    gt = torch.tensor([0.0, 0.0, 0.0], dtype=torch.float64)
    # Q(90, 0, 0) = (0, 0, sin 45, cos 45): <Q, Q_gt> = cos 45, L = 3 (1 - 0.5) = 1.5
    assert quaternion_loss(torch.tensor([90.0, 0.0, 0.0], dtype=torch.float64), gt).item() == pytest.approx(1.5)
    # Q(90, 90, 0) = (-0.5, 0.5, 0.5, 0.5): <Q, Q_gt> = 0.5, L = 3 (1 - 0.25) = 2.25
    q = paper_quaternion(torch.tensor([90.0, 90.0, 0.0], dtype=torch.float64))
    assert q.tolist() == pytest.approx([-0.5, 0.5, 0.5, 0.5])
    assert quaternion_loss(torch.tensor([90.0, 90.0, 0.0], dtype=torch.float64), gt).item() == pytest.approx(2.25)
    assert quaternion_loss(gt, gt, alpha=1.0).item() == pytest.approx(0.0)


@pytest.mark.parametrize("axis,n", [(0, 24), (1, 12), (2, 24)])
def test_fig6_loss_over_bins(axis, n):
    # GT at the centre of bin 0 (other angles at bin centres); predictions at every bin centre
    gt_bins = [0, 3, 1]
    gt_bins[axis] = 0
    centre = bins_to_angles(torch.tensor(gt_bins), torch.full((3,), 0.5, dtype=torch.float64))
    pb = torch.tensor(gt_bins).repeat(n, 1)
    pb[:, axis] = torch.arange(n)
    preds = bins_to_angles(pb, torch.full((n, 3), 0.5, dtype=torch.float64))
    loss = quaternion_loss(preds, centre.expand(n, 3))
    assert loss[0].item() == pytest.approx(0.0, abs=1e-12)
    # one angle off by d: L = 3 sin^2(d / 2); 4 bins = 60 degrees -> 3 sin^2 30 = 0.75
    assert loss[4].item() == pytest.approx(0.75)
    assert loss.numpy() == pytest.approx([3 * math.sin(math.radians(7.5 * b)) ** 2 for b in range(n)], abs=1e-9)
    if n == 24:  # equidistant bins equal, opposite bin the maximum (alpha = 3)
        for k in range(1, 12):
            assert loss[k].item() == pytest.approx(loss[24 - k].item())
        assert int(loss.argmax()) == 12 and loss[12].item() == pytest.approx(3.0)
    else:  # elevation: monotone away from the truth, largest at the far end (165 degrees)
        assert torch.all(loss[1:] > loss[:-1])


def test_expected_and_argmax_quaternion_loss_agree_on_one_hot():
    gt = torch.tensor([[10.0, 20.0, -30.0]], dtype=torch.float64)
    out = _fake_out((5, 4, 9), (0.25, 0.5, 0.75))
    pred = bins_to_angles(torch.tensor([[5, 4, 9]]), torch.tensor([[0.25, 0.5, 0.75]], dtype=torch.float64))
    # pred = (78.75, -22.5, -33.75)
    assert pred[0].tolist() == pytest.approx([78.75, -22.5, -33.75])
    want = quaternion_loss(pred, gt).item()
    assert want > 0.1
    assert expected_quaternion_loss(out, gt).item() == pytest.approx(want, abs=1e-9)
    assert quaternion_loss_from_output(out, gt, mode="argmax").item() == pytest.approx(want, abs=1e-9)
    # two equally likely azimuth bins: the expectation is the mean of their losses
    out["azimuth_logits"][0, 6] = 0.0
    pred2 = pred.clone()
    pred2[0, 0] = 15 * 6.25
    assert expected_quaternion_loss(out, gt).item() == pytest.approx(0.5 * (want + quaternion_loss(pred2, gt).item()))


# ---------------------------------------------------------------- Eq. 4 (bins + offsets)

@pytest.mark.parametrize("angle,bins,offsets", [
    ((0.0, 0.0, 0.0), (0, 6, 12), (0.0, 0.0, 0.0)),
    ((359.9, -90.0, -180.0), (23, 0, 0), (359.9 / 15 - 23, 0.0, 0.0)),
    ((360.0, 89.99, 179.99), (0, 11, 23), (0.0, 179.99 / 15 - 11, 359.99 / 15 - 23)),
    ((-7.5, 37.5, 7.5), (23, 8, 12), (0.5, 0.5, 0.5)),
    ((727.5, -52.5, 100.0), (0, 2, 18), (0.5, 0.5, 280 / 15 - 18)),
])
def test_bin_offset_round_trip(angle, bins, offsets):
    a = torch.tensor([angle], dtype=torch.float64)
    b, o = encode_angles(a)
    assert b[0].tolist() == list(bins)
    assert o[0].tolist() == pytest.approx(list(offsets), abs=1e-9)
    back = bins_to_angles(b, o)[0].tolist()
    want = [angle[0] % 360.0, angle[1], (angle[2] + 180.0) % 360.0 - 180.0]
    assert back == pytest.approx(want, abs=1e-9)
    # same grid as the cache (cad_store.bins)
    cb = cbins.bins_of(*angle)
    assert [x[0] for x in cb] == list(bins)
    # decode_angles from a network-like output gives the same angles
    assert decode_angles(_fake_out(bins, (0, 0, 0)))[0].tolist() == pytest.approx(
        bins_to_angles(b, torch.zeros(1, 3, dtype=torch.float64))[0].tolist())


def test_decode_uses_the_argmax_bin_offset_and_clamps():
    out = _fake_out((2, 7, 13), (0.0, 0.0, 0.0))
    out["azimuth_offset"][0, 2] = 0.4  # a = 15 * 2.4 = 36
    out["elevation_offset"][0, 7] = 1.7  # clamped to 1: e = 15 * 8 - 90 = 30
    out["inplane_offset"][0, 13] = -0.2  # clamped to 0: i = 15 * 13 - 180 = 15
    out["inplane_offset"][0, 12] = 0.9  # another bin's offset is not used
    assert decode_angles(out)[0].tolist() == pytest.approx([36.0, 30.0, 15.0])
    assert decode_angles(out, clamp_offset=False)[0].tolist() == pytest.approx([36.0, 40.5, 12.0])


def test_top_bins_hand_values():
    pa = torch.zeros(1, 24)
    pa[0, 3], pa[0, 20], pa[0, 0] = 0.5, 0.3, 0.2
    pe = torch.zeros(1, 12)
    pe[0, 5], pe[0, 6] = 0.6, 0.4
    out = {"azimuth_logits": torch.log(pa), "elevation_logits": torch.log(pe)}
    b, p = top_bins(out, 3)
    # joint: (3,5) .30, (3,6) .20, (20,5) .18, then (20,6) and (0,5) .12
    assert b[0].tolist() == [[3, 5], [3, 6], [20, 5]]
    assert p[0].tolist() == pytest.approx([0.30, 0.20, 0.18], abs=1e-6)
    assert cbins.view_index(*b[0, 0].tolist()) == 3 * 12 + 5


def test_mirror_is_the_view_from_minus_azimuth_and_minus_inplane():
    """Why mirror_average maps (a, e, i) -> (-a, e, -i): an image mirrored left-right is the
    camera's x flipped; for a model symmetric about canonical x = 0 that is R(-a, e, -i)."""
    Mx = np.diag([-1.0, 1.0, 1.0])
    for a, e, i in ((34.5, 20.0, 8.0), (200.0, -10.0, -25.0), (95.0, 60.0, 170.0)):
        assert Mx @ frames.view_rotation(a, e, i) @ Mx == pytest.approx(frames.view_rotation(-a, e, -i), abs=1e-9)


def test_mirror_average_hand_values():
    # the crop sees a = 34.5 (bin 2, offset 0.3), e = 15 (bin 7, 0.0), i = 8 (label 188: bin 12, 0.5333);
    # its mirror image sees a = -34.5 = 325.5 (bin 21, 0.7), e = 15, i = -8 (label 172: bin 11, 0.4667)
    out = _fake_out((2, 7, 12), (0.3, 0.0, 8.0 / 15.0))
    mir = _fake_out((21, 7, 11), (0.7, 0.0, 7.0 / 15.0))
    avg = mirror_average(out, mir)
    assert decode_angles(avg)[0].tolist() == pytest.approx([34.5, 15.0, 8.0])
    # disagreeing halves: the crop says bin 2, the mirror bin 21 -> bin 2 twice, 50 / 50 with bin 5
    mir2 = _fake_out((18, 7, 11), (0.5, 0.0, 0.5))
    p = mirror_average(out, mir2)["azimuth_logits"].softmax(-1)[0]
    assert p[2].item() == pytest.approx(0.5) and p[5].item() == pytest.approx(0.5)
    assert mirror_average(out, mir2)["azimuth_offset"][0, 5].item() == pytest.approx((0.3 + 0.5) / 2)


# ---------------------------------------------------------------- modules

def test_module_shapes():
    x = torch.randn(2, 32, 3, 3)
    vuf = VUF(32, vuf_ch=8).eval()
    v = vuf(torch.randn(2, 32), (3, 3))
    assert v["map"].shape == (2, 32, 3, 3) and v["weight"].shape == (2, 3)
    assert v["vuf_azimuth_logits"].shape == (2, 24) and v["vuf_elevation_logits"].shape == (2, 12)
    assert torch.all(v["map"][:, :, 0, 0, None, None] == v["map"])  # broadcast: tiled over h x w
    dense = VUF(32, vuf_ch=8, expand="dense", hw=(3, 3)).eval()
    dv = dense(torch.randn(2, 32), (3, 3))["map"]
    assert dv.shape == (2, 32, 3, 3) and not torch.allclose(dv[:, :, 0, 0], dv[:, :, 2, 1])
    assert dense(torch.randn(2, 32), (5, 4))["map"].shape == (2, 32, 5, 4)  # other crop size
    assert GCE(32, 32).eval()(x, x).shape == x.shape
    assert CBAM(32).eval()(x).shape == x.shape
    assert CGF(32, 32).eval()(x, x).shape == x.shape
    p = BinPredictor(32, 8).eval()(torch.randn(2, 32))
    assert {k: tuple(t.shape) for k, t in p.items()} == {
        "azimuth_logits": (2, 24), "elevation_logits": (2, 12), "inplane_logits": (2, 24),
        "azimuth_offset": (2, 24), "elevation_offset": (2, 12), "inplane_offset": (2, 24)}


def test_attention_compositions_hand_values():
    x = torch.randn(2, 16, 3, 3)
    g = torch.randn(2, 16, 3, 3)
    gce = GCE(16, 16).eval()
    torch.nn.init.zeros_(gce.att[-1].weight), torch.nn.init.zeros_(gce.att[-1].bias)
    assert torch.allclose(gce(x, g), 1.5 * x)  # X * sigmoid(0) + X
    cbam = CBAM(16).eval()
    for m in cbam.modules():
        if isinstance(m, torch.nn.Conv2d):
            torch.nn.init.zeros_(m.weight)
    assert torch.allclose(cbam(x), 0.25 * x, atol=1e-6)  # channel 0.5 x spatial 0.5 (BN at init stats)
    cgf = CGF(16, 16).eval()
    torch.nn.init.zeros_(cgf.semantic[-1].weight), torch.nn.init.zeros_(cgf.semantic[-1].bias)
    assert torch.allclose(cgf(x, g), cgf.agg(x))  # no context: agg(sigmoid(att) * 0 + X)


@pytest.mark.parametrize("variant", VARIANTS)
def test_every_variant_shapes(variant):
    cfg = PoseNetConfig(backbone="mobilenet_v3_small", variant=variant, input_size=64, vuf_channels=16,
                        categories=("car", "chair", "sofa"))
    net = PoseNet(cfg).eval()
    with torch.no_grad():
        out = net(torch.rand(2, 3, 64, 64) * 255)
    assert out["azimuth_logits"].shape == (2, 24) and out["azimuth_offset"].shape == (2, 24)
    assert out["elevation_logits"].shape == (2, 12) and out["elevation_offset"].shape == (2, 12)
    assert out["inplane_logits"].shape == (2, 24) and out["inplane_offset"].shape == (2, 24)
    assert out["category_logits"].shape == (2, 3) and out["feature"].shape == (2, 576)
    assert ("vuf_weight" in out) == (variant != "baseline")
    assert (net.gce is not None) == (variant in ("vuf_gce", "vuf_full", "proposed"))
    assert (net.cgf is not None) == (variant in ("vuf_full", "proposed"))
    ang = decode_angles(out)
    assert ang.shape == (2, 3) and torch.all((ang[:, 0] >= 0) & (ang[:, 0] < 360) & (ang[:, 1].abs() <= 90))


def test_resnet_backbones_and_config_round_trip():
    for backbone, c in (("resnet18", 512), ("resnet50", 2048)):
        cfg = PoseNetConfig(backbone=backbone, variant="baseline" if c == 2048 else "proposed", input_size=64,
                            vuf_channels=16, vuf_expand="dense", predictor_channels=32)
        net = PoseNet(cfg).eval()
        with torch.no_grad():
            out = net(torch.rand(1, 3, 64, 64) * 255)
        assert out["feature"].shape == (1, c) and "category_logits" not in out
        assert out["inplane_offset"].shape == (1, 24)
    cfg = PoseNetConfig(backbone="mobilenet_v3_large", categories=("a", "b"))
    assert PoseNetConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ValueError):
        PoseNetConfig(variant="vuf+gce")
    with pytest.raises(ValueError):
        PoseNetConfig(backbone="vgg16")


def test_load_backbone_round_trip(tmp_path):
    sd = torchvision.models.resnet18(weights=None).state_dict()
    torch.save(sd, tmp_path / "r18.pth")
    net = PoseNet(PoseNetConfig(backbone="resnet18", variant="baseline", input_size=64))
    w = net.backbone.layer2[0].conv1.weight
    assert not torch.equal(w, sd["layer2.0.conv1.weight"])  # independent random init
    assert load_backbone(net, str(tmp_path / "r18.pth")) == []
    assert torch.equal(net.backbone.layer2[0].conv1.weight, sd["layer2.0.conv1.weight"])
    assert torch.equal(net.backbone.bn1.running_var, sd["bn1.running_var"])
    other = PoseNet(PoseNetConfig(backbone="mobilenet_v3_small", variant="baseline", input_size=64))
    with pytest.raises(ValueError):
        load_backbone(other, str(tmp_path / "r18.pth"))


# ---------------------------------------------------------------- pose_loss

def test_pose_loss_hand_values():
    b = 2
    out = {f"{n}_{k}": torch.zeros(b, m) for n, m in (("azimuth", 24), ("elevation", 12), ("inplane", 24))
           for k in ("logits", "offset")}
    out["category_logits"] = torch.zeros(b, 4)
    # bin centres: offsets 0.5 -> Smooth-L1(5 * 0, 5 * 0.5) = 2.5 - 0.5 = 2.0
    target = {"azimuth": torch.tensor([7.5, 97.5]), "elevation": torch.tensor([-82.5, 22.5]),
              "inplane": torch.tensor([-172.5, 7.5]), "category": torch.tensor([1, -1])}
    parts = pose_loss(out, target, PoseLossWeights())
    assert parts["bins"].item() == pytest.approx(2 * math.log(24) + math.log(12), abs=1e-5)
    assert parts["offset"].item() == pytest.approx(2.0, abs=1e-6)
    assert parts["category"].item() == pytest.approx(math.log(4), abs=1e-6)  # the -1 row ignored
    assert "quaternion" not in parts and "pose_nce" not in parts
    assert parts["total"].item() == pytest.approx(2 * math.log(24) + math.log(12) + 2.0 + math.log(4), abs=1e-5)
    assert PoseLossWeights.for_variant("proposed").quaternion == 1.0
    assert PoseLossWeights.for_variant("vuf_full").quaternion == 0.0
    q = pose_loss(out, target, PoseLossWeights.for_variant("proposed"))
    assert q["quaternion"].item() > 0
    assert q["total"].item() == pytest.approx(parts["total"].item() + q["quaternion"].item())


def test_geodesic_matches_cad_store():
    rng = np.random.default_rng(1)
    a1 = rng.uniform([0, -90, -180], [360, 90, 180], size=(5, 3))
    a2 = rng.uniform([0, -90, -180], [360, 90, 180], size=(5, 3))
    g = geodesic_deg_t(torch.tensor(a1), torch.tensor(a2))
    for k in range(5):
        assert view_rotation_t(torch.tensor(a1[k])).numpy() == pytest.approx(frames.view_rotation(*a1[k]), abs=1e-12)
        want = frames.geodesic_deg(frames.view_rotation(*a1[k]), frames.view_rotation(*a2[k]))
        assert g[k].item() == pytest.approx(want, abs=1e-6)


def test_pose_nce_hand_values():
    f = torch.tensor([[1.0, 0.0], [0.0, 1.0]], dtype=torch.float64)
    # 90 degrees apart: d = 0.5; s_pos = 1 / 0.5 = 2, s_neg = 0 -> log(1 + 0.5 e^-2) = 0.0654765
    ang = torch.tensor([[0.0, 0.0, 0.0], [90.0, 0.0, 0.0]], dtype=torch.float64)
    assert pose_nce(f, f, ang, tau=0.5).item() == pytest.approx(0.0654765, abs=1e-6)
    # same pose: negatives weigh 0 -> loss 0
    assert pose_nce(f, f, torch.zeros(2, 3, dtype=torch.float64), tau=0.5).item() == pytest.approx(0.0, abs=1e-9)


def test_proposed_backward_reaches_every_parameter():
    torch.manual_seed(0)
    cfg = PoseNetConfig(backbone="mobilenet_v3_small", variant="proposed", input_size=64, vuf_channels=16,
                        predictor_channels=16, categories=("car", "chair"))
    net = PoseNet(cfg).train()
    out = net(torch.rand(4, 3, 64, 64) * 255)
    target = {"azimuth": torch.tensor([10.0, 100.0, 200.0, 300.0]), "elevation": torch.tensor([-10.0, 0.0, 30.0, 60.0]),
              "inplane": torch.tensor([0.0, -20.0, 5.0, 170.0]), "category": torch.tensor([0, 1, 1, 0]),
              "positive_feature": torch.randn(4, 576)}
    parts = pose_loss(out, target, PoseLossWeights.for_variant("proposed", pose_nce=0.1))
    assert set(parts) == {"total", "bins", "offset", "quaternion", "vuf_bins", "category", "pose_nce"}
    parts["total"].backward()
    dead = [n for n, p in net.named_parameters() if p.grad is None or not torch.isfinite(p.grad).all()
            or p.grad.abs().sum() == 0]
    assert dead == []


def test_warm_start_at_a_larger_input_size_only_where_allowed():
    """`train pose --init ... --crop-size 160`: the shipped 128 px network (v4) continues at 160 px
    (nothing in its "broadcast" VUF is sized by the input), never into another backbone."""
    from workers.nets.weights import load_checkpoint
    from workers.stages.pose_net import SHIPPED_DIR
    from workers.training.loop import warm_start

    v4 = SHIPPED_DIR / "posenet-v4.safetensors"
    sd, meta = load_checkpoint(v4)
    base = PoseNetConfig.from_dict(meta["config"])
    assert base.input_size == 128 and base.vuf_expand == "broadcast"
    larger = PoseNetConfig.from_dict({**meta["config"], "input_size": 160})
    model = PoseNet(larger)
    with pytest.raises(ValueError):  # the size is part of the config unless the caller allows it
        warm_start(model, v4, "posenet", larger)
    init = warm_start(model, v4, "posenet", larger, may_differ=("input_size",))
    assert init["file"] == v4.name
    assert all(torch.equal(v, sd[k]) for k, v in model.state_dict().items())
    out = model.eval()(torch.rand(1, 3, 160, 160) * 255)
    assert out["azimuth_logits"].shape == (1, 24)
    other = PoseNetConfig.from_dict({**meta["config"], "input_size": 160, "backbone": "mobilenet_v3_large"})
    with pytest.raises(ValueError):
        warm_start(PoseNet(other), v4, "posenet", other, may_differ=("input_size",))


def test_gpu_bench_steps_run_and_learn_on_the_cpu():
    """`cadpose bench gpu` cannot run here (no CUDA); its measuring code takes any device, so the
    same training step (proposed losses, mixed precision, optimiser) and inference run on the CPU:
    the loss on one repeated batch must fall and every timing must be there."""
    from workers.bench.gpu_pose import gpu_pose_bench, measure

    torch.manual_seed(0)
    res = measure("mobilenet_v3_small", 64, device="cpu", iters=6, batch=4)
    first, last = res["loss_first_last"]
    assert last < first
    assert res["train_img_per_s_b4"] > 0 and res["infer_ms_b1"] > 0 and res["infer_ms_b4"] > 0
    if not torch.cuda.is_available():
        assert gpu_pose_bench() == []  # says so and measures nothing
