"""Rotational symmetry about canonical +z (cad_store/symmetry.py): detection from real cached
renders of primitives, the render-checked meaning of Symmetry.rotations(), the symmetry-aware
pose tools and ADD / ADD-S with hand-computed values."""
import sys

import numpy as np
import pytest
import trimesh
from trimesh.creation import box, cylinder

from app.schemas import CadModelInfo, CadModelStatus
from cad_store.cache import CacheParams, RenderCache, build_model_views, save_views
from cad_store.frames import geodesic_deg, make_transform, rot_x, rot_z, rotation_to_angles, view_rotation
from cad_store.ingest import prepare_model
from cad_store.render import get_renderer, k_matrix
from cad_store.symmetry import (
    Symmetry,
    add,
    add_s,
    canonical_equivalent,
    detect_symmetry,
    order_from_scores,
    symmetric_geodesic_deg,
)

# --- shapes (trimesh primitives are z-up; uploaded with up +z, front -y they are canonical as built)


def _box(ext, at=(0, 0, 0)):
    m = box(extents=ext)
    m.apply_translation(at)
    return m


def _cyl(r, h, at, sections=24):
    m = cylinder(radius=r, height=h, sections=sections)
    m.apply_translation(at)
    return m


def _stool(back=False, drawer=False):
    parts = [_box((0.8, 0.8, 0.08), (0, 0, 0.45))]
    parts += [_box((0.06, 0.06, 0.45), (sx * 0.35, sy * 0.35, 0.205)) for sx in (-1, 1) for sy in (-1, 1)]
    if back:  # a chair: mirror-symmetric (x -> -x) only
        parts.append(_box((0.8, 0.06, 0.5), (0, 0.37, 0.74)))
    if drawer:  # an almost 4-fold (and almost 2-fold) stool: a small drawer on the front
        parts.append(_box((0.3, 0.1, 0.08), (0, -0.36, 0.37)))
    return trimesh.util.concatenate(parts)


def _tripod():
    """Round seat (48-gon: 7.5-degree steps) on three round legs at 120 degrees: 3-fold about the
    bbox centre (the seat sets the bbox)."""
    parts = [_cyl(0.4, 0.06, (0, 0, 0.45), sections=48)]
    for t in (90, 210, 330):
        x, y = 0.3 * np.cos(np.radians(t)), 0.3 * np.sin(np.radians(t))
        parts.append(_cyl(0.03, 0.45, (x, y, 0.2)))
    return trimesh.util.concatenate(parts)


def _car():
    """Mirror-symmetric (x -> -x) body with the cabin towards the back and four wheels."""
    wheel = trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0])
    parts = [_box((0.8, 1.8, 0.4), (0, 0, 0.3)), _box((0.7, 0.8, 0.3), (0, 0.25, 0.65))]
    for sx in (-1, 1):
        for sy in (-1, 1):
            w = cylinder(radius=0.15, height=0.1, sections=24, transform=wheel)
            w.apply_translation([sx * 0.42, sy * 0.6, 0.15])
            parts.append(w)
    return trimesh.util.concatenate(parts)


def _mug():
    handle = trimesh.creation.torus(major_radius=0.15, minor_radius=0.03)
    handle.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
    handle.apply_translation([0.3, 0, 0])
    return trimesh.util.concatenate([cylinder(radius=0.3, height=0.7, sections=64), handle])


SHAPES = {  # name: (mesh factory, expected order)
    "cylinder": (lambda: cylinder(radius=0.3, height=1.0, sections=64), 0),
    "square_box": (lambda: box(extents=(1.0, 1.0, 0.6)), 4),
    "rect_box": (lambda: box(extents=(1.0, 0.6, 0.5)), 2),
    "tripod": (_tripod, 3),
    "box_with_bump": (lambda: trimesh.util.concatenate([box(extents=(1, 1, 0.6)), _box((0.2, 0.2, 0.2), (0.55, 0.2, 0))]), 1),
    "stool_with_drawer": (lambda: _stool(drawer=True), 1),
    "chair": (lambda: _stool(back=True), 1),
    "car": (_car, 1),
    "mug": (lambda: _mug(), 1),  # a body of revolution with a handle
}
PARAMS = CacheParams()  # the production crop size: the thresholds were measured at it


def _prepared(mesh):
    return prepare_model(mesh.export(file_type="obj").encode(), "obj", 1.0, "+z", "-y")


@pytest.fixture(scope="module")
def views():
    """name -> (PreparedModel, build_model_views arrays); about 3-5 s per model."""
    out = {}
    for name, (make, _) in SHAPES.items():
        pm = _prepared(make())
        out[name] = (pm, build_model_views(f"sym-{name}", pm, PARAMS))
    return out


@pytest.mark.parametrize("name", list(SHAPES))
def test_detected_order(views, name):
    pm, arrays = views[name]
    sym = detect_symmetry(arrays["depth"], radius=pm.radius)
    assert sym.order == SHAPES[name][1], (name, np.round(sym.scores, 4))
    assert arrays["sym_order"] == sym.order  # what build_model_views stores
    assert len(sym.scores) == 23 and np.allclose(sym.scores, sym.scores[::-1])  # k and 24 - k


def test_radius_estimate_and_masks_agree(views):
    for name in ("square_box", "chair", "tripod"):
        pm, arrays = views[name]
        masks = np.unpackbits(arrays["mask"], axis=-1, count=PARAMS.crop_size).astype(bool)
        assert detect_symmetry(arrays["depth"]).order == SHAPES[name][1]
        assert detect_symmetry(arrays["depth"], masks, radius=pm.radius).order == SHAPES[name][1]


def test_almost_symmetric_is_not_close_to_the_threshold(views):
    """The drawer breaks the 2- and 4-fold symmetry clearly (score >> threshold)."""
    from cad_store.symmetry import MATCH_SCORE

    s = detect_symmetry(views["stool_with_drawer"][1]["depth"]).scores
    assert min(s[5], s[11]) > 5 * MATCH_SCORE  # shifts 6 and 12 bins (90 and 180 degrees)
    s = detect_symmetry(views["square_box"][1]["depth"]).scores
    assert max(s[5], s[11]) < MATCH_SCORE / 4


# --- the meaning of rotations() and canonical_equivalent, checked on renders


def _depth(key, R):
    W = H = 96
    K = k_matrix(110.0, 110.0, (W - 1) / 2, (H - 1) / 2)
    return get_renderer().render(key, make_transform(R, [0, 0, 3.0]), K, W, H, color=False)[1]


def test_azimuth_shift_is_a_right_rotation_about_up():
    """view_rotation(a + t, e, i) = view_rotation(a, e, i) @ Rz(t): the camera at azimuth a + t sees
    the model turned by Rz(t) as seen from azimuth a (what the detector relies on)."""
    for a, e, i, t in [(10, 20, 5, 30), (200, -40, -20, 75), (350, 80, 170, 15)]:
        assert np.allclose(view_rotation(a + t, e, i), view_rotation(a, e, i) @ rot_z(t))


@pytest.mark.parametrize("name", ["square_box", "rect_box", "tripod"])
def test_rotations_map_the_model_onto_itself(views, name):
    pm, arrays = views[name]
    key = f"sym-check-{name}"
    get_renderer().add_model(key, pm.parts)
    try:
        sym = Symmetry(int(arrays["sym_order"]))
        R = view_rotation(37.0, 23.0, 11.0)  # off the bin grid
        ref = _depth(key, R)
        for S in sym.rotations():
            assert np.abs(_depth(key, R @ S) - ref).max() < 1e-3
            Rc = canonical_equivalent(R @ S, sym)
            assert np.abs(_depth(key, Rc) - ref).max() < 1e-3  # the same image
        other = _depth(key, R @ rot_z(360.0 / sym.order / 2))  # half a symmetry step: not the same
        assert ((other > 0) != (ref > 0)).mean() > 0.005
    finally:
        get_renderer().drop_model(key)


# --- cache hook


def _info(cad_id="cad_symtest"):
    return CadModelInfo(cad_id=cad_id, name="t", category="thing", status=CadModelStatus.ready, file_type="obj",
                        units="m", scale=1.0, up_axis="+z", front_axis="-y", extents=[1, 1, 1], faces=12,
                        vertices=8, created_at="2026-01-01T00:00:00+00:00")


def test_cache_load_reads_the_stored_symmetry(views, tmp_path):
    _, arrays = views["rect_box"]
    cache = RenderCache(tmp_path, PARAMS)
    info = _info()
    save_views(cache.path_for(info), arrays)
    mv = cache.load_model(info)
    assert mv.symmetry.order == 2 and mv.symmetry.is_symmetric


# --- order decision from scores and from synthetic depth stacks (no renders)


def test_order_from_scores():
    s = np.ones(24)
    s[0] = 0
    assert order_from_scores(s) == 1
    s[[6, 12, 18]] = 0.001
    assert order_from_scores(s) == 4
    s[12] = 0.5  # 90 degrees matches but 180 does not: not a group, be conservative
    assert order_from_scores(s) == 1
    s[[8, 16]] = 0.0
    assert order_from_scores(s) == 3
    assert order_from_scores(np.zeros(24)) == 0
    # a 20-gon (measured): every shift near the threshold, 90 degrees exact -> continuous, not 12
    half = [0, 0.0044, 0.0067, 0.008, 0.0067, 0.0044, 0.0, 0.0044, 0.0067, 0.008, 0.0067, 0.0044, 0.0]
    assert order_from_scores(np.array(half + half[1:12][::-1])) == 0
    assert order_from_scores(np.array([0] + [0.009] * 23)) == 1


def test_detect_on_synthetic_stacks():
    h = w = 32
    inside = np.zeros((h, w), bool)
    inside[8:24, 8:24] = True
    # azimuth bin az shows look az % period (looks differ in depth by 0.1 radius): symmetric
    # under shifts by multiples of `period` bins only
    looks = [np.where(inside, 3.5 + 0.1 * j, 0.0) for j in range(24)]
    for period, want in [(24, 1), (12, 2), (6, 4), (8, 3), (1, 0)]:
        depth = np.stack([looks[az % period] for az in range(24) for _ in range(12)]).astype(np.float16)
        assert detect_symmetry(depth, radius=1.0).order == want, period
    with pytest.raises(ValueError):
        detect_symmetry(np.zeros((10, 8, 8)))


# --- Symmetry, canonical_equivalent, symmetric_geodesic_deg


def test_symmetry_rotations():
    assert not Symmetry().is_symmetric and len(Symmetry(1).rotations()) == 1
    r4 = Symmetry(4).rotations()
    assert len(r4) == 4 and np.allclose(r4[0], np.eye(3)) and np.allclose(r4[1], rot_z(90))
    assert Symmetry(0).is_symmetric and Symmetry(0).is_continuous and len(Symmetry(0).rotations()) == 24
    with pytest.raises(ValueError):
        Symmetry(-1)


def test_canonical_equivalent_hand_values():
    R = view_rotation(100.0, 20.0, 5.0)
    # order 4: azimuths 100, 190, 280, 10 -> 10
    assert np.allclose(canonical_equivalent(R, Symmetry(4)), view_rotation(10.0, 20.0, 5.0))
    # order 2: azimuths 100 and 280 (= -80) -> 280
    assert np.allclose(canonical_equivalent(R, Symmetry(2)), view_rotation(280.0, 20.0, 5.0))
    # continuous: azimuth exactly 0, elevation and in-plane kept
    assert np.allclose(canonical_equivalent(view_rotation(123.0, -30.0, 40.0), Symmetry(0)), view_rotation(0.0, -30.0, 40.0))
    # none: unchanged
    assert np.allclose(canonical_equivalent(R, Symmetry(1)), R)
    # tie (n = 2, azimuth 90 or 270) -> the non-negative azimuth, 90
    R90 = view_rotation(90.0, 10.0, 0.0)
    assert np.allclose(canonical_equivalent(R90, Symmetry(2)), R90)
    assert np.allclose(canonical_equivalent(R90 @ rot_z(180), Symmetry(2)), R90)
    # straight down: azimuth is folded into in-plane (rotation_to_angles), returned as is
    Rdown = view_rotation(0.0, 90.0, 30.0)
    assert np.allclose(canonical_equivalent(Rdown, Symmetry(0)), Rdown)


@pytest.mark.parametrize("order", [0, 2, 3, 4, 6, 8, 12])
def test_canonical_equivalent_is_a_class_function(order):
    rng = np.random.default_rng(order)
    sym = Symmetry(order)
    for _ in range(20):
        a, e, i = rng.uniform(0, 360), rng.uniform(-80, 80), rng.uniform(-180, 180)
        R = view_rotation(a, e, i)
        c = canonical_equivalent(R, sym)
        t = rng.choice(sym.angles_deg()) if order else rng.uniform(0, 360)
        assert np.allclose(canonical_equivalent(R @ rot_z(t), sym), c, atol=1e-9)
        az = rotation_to_angles(c)[0]
        assert min(az, 360 - az) <= (180.0 / order if order else 1e-6) + 1e-6
        assert symmetric_geodesic_deg(c, R, sym) < 1e-4  # an equivalent rotation


def test_symmetric_geodesic_hand_values():
    R = view_rotation(30.0, 15.0, -10.0)
    s4 = Symmetry(4)
    assert symmetric_geodesic_deg(R, R @ rot_z(90), s4) == pytest.approx(0.0, abs=1e-5)
    assert symmetric_geodesic_deg(R, R @ rot_z(45), s4) == pytest.approx(45.0, abs=1e-6)
    assert symmetric_geodesic_deg(R, R @ rot_z(100), s4) == pytest.approx(10.0, abs=1e-6)
    assert symmetric_geodesic_deg(R, R @ rot_z(100), Symmetry(1)) == pytest.approx(100.0, abs=1e-6)
    assert symmetric_geodesic_deg(R, R @ rot_x(20), s4) == pytest.approx(20.0, abs=1e-6)
    s0 = Symmetry(0)
    assert symmetric_geodesic_deg(R, R @ rot_z(77), s0) == pytest.approx(0.0, abs=1e-5)
    # the up axis tilts by 30 degrees; the extra turn about up is free
    assert symmetric_geodesic_deg(R, R @ rot_x(30) @ rot_z(50), s0) == pytest.approx(30.0, abs=1e-6)


def test_continuous_geodesic_matches_a_fine_search():
    rng = np.random.default_rng(1)
    phis = np.arange(0.0, 360.0, 0.01)
    for _ in range(5):
        Ra = view_rotation(*rng.uniform([0, -80, -180], [360, 80, 180]))
        Rb = view_rotation(*rng.uniform([0, -80, -180], [360, 80, 180]))
        M = Rb.T @ Ra  # geodesic(Ra Rz(phi), Rb) = angle of M Rz(phi); its trace in closed form
        c, s = np.cos(np.radians(phis)), np.sin(np.radians(phis))
        tr = (M[0, 0] + M[1, 1]) * c + (M[0, 1] - M[1, 0]) * s + M[2, 2]
        brute = np.degrees(np.arccos(np.clip((tr.max() - 1) / 2, -1, 1)))
        spot = min(geodesic_deg(Ra @ rot_z(p), Rb) for p in phis[:: 100])  # coarse direct check
        assert symmetric_geodesic_deg(Ra, Rb, Symmetry(0)) == pytest.approx(brute, abs=1e-3)
        assert symmetric_geodesic_deg(Ra, Rb, Symmetry(0)) <= spot + 1e-9


# --- ADD / ADD-S


def test_add_and_add_s_hand_values():
    I = np.eye(4)
    line = np.array([[0.0, 0, 0], [1, 0, 0], [3, 0, 0]])
    T = make_transform(np.eye(3), [1.2, 0, 0])  # est points 1.2, 2.2, 4.2; nearest gt 1, 3, 3
    assert add(line, T, I) == pytest.approx(1.2)
    assert add_s(line, T, I) == pytest.approx((0.2 + 0.8 + 1.2) / 3)
    pair = np.array([[1.0, 0, 0], [-1, 0, 0]])
    flip = make_transform(rot_z(180), [0, 0, 0])
    assert add(pair, flip, I) == pytest.approx(2.0)
    assert add_s(pair, flip, I) == pytest.approx(0.0)
    up = make_transform(np.eye(3), [0, 0, 1])
    assert add(pair, up, I) == pytest.approx(1.0) and add_s(pair, up, I) == pytest.approx(1.0)
    assert add(pair, up[:3], I[:3]) == pytest.approx(1.0)  # (3, 4) accepted


def test_add_s_without_scipy_matches(monkeypatch):
    rng = np.random.default_rng(2)
    pts = rng.normal(size=(3000, 3))
    Te = make_transform(view_rotation(10, 20, 30), [0.1, -0.2, 0.3])
    Tg = make_transform(view_rotation(15, 25, 35), [0.0, 0.0, 0.0])
    with_scipy = add_s(pts, Te, Tg)
    monkeypatch.setitem(sys.modules, "scipy.spatial", None)  # import now raises ImportError
    assert add_s(pts, Te, Tg) == pytest.approx(with_scipy, rel=1e-12)
    assert add_s(pts, Te, Tg) <= add(pts, Te, Tg)
