"""The raw-GL depth renderer against hand-checked geometry and against pyrender."""
import numpy as np
import pytest
import trimesh

from cad_store.depth_gl import linear_depth, projection_matrix
from cad_store.frames import make_transform, view_rotation
from cad_store.render import get_renderer, k_matrix


def test_projection_matrix_is_pyrenders():
    import pyrender

    K = k_matrix(300.0, 310.0, 159.5, 121.0)
    cam = pyrender.IntrinsicsCamera(300.0, 310.0, 160.0, 121.5, znear=0.05, zfar=50.0)
    np.testing.assert_allclose(projection_matrix(K, 320, 240, 0.05, 50.0), cam.get_projection_matrix(320, 240))
    # hand values: 2 fx / W = 600 / 320; 1 - 2 (cx + 0.5) / W = 1 - 320 / 320 = 0
    P = projection_matrix(K, 320, 240, 0.05, 50.0)
    assert P[0, 0] == pytest.approx(1.875) and P[0, 2] == pytest.approx(0.0) and P[3, 2] == -1.0


def test_linear_depth_hand_values():
    n, f = 0.1, 10.0
    # window depth 0 is the near plane, 1 the cleared background; ndc 0 (window 0.5): 2 n f / (f + n)
    out = linear_depth(np.array([0.0, 0.5, 1.0], np.float32), n, f)
    assert out.tolist() == pytest.approx([0.1, 2 * n * f / (f + n), 0.0], rel=1e-6)


@pytest.fixture(scope="module")
def raw():
    r = get_renderer()
    box = trimesh.creation.box((1.0, 1.0, 1.0))
    r.add_model("depth-gl-box", [box])
    r.render("depth-gl-box", make_transform(np.eye(3), [0, 0, 4.0]), k_matrix(100, 100, 31.5, 31.5), 64, 64, color=False)
    if r._raw is None:
        pytest.skip("no raw GL depth path on this machine")
    return r


def test_a_cube_face_on_is_where_and_as_far_as_geometry_says(raw):
    # unit cube 4 m away, face-on: the front face at 3.5 m; its image is f * 1 / 3.5 px wide
    K = k_matrix(350.0, 350.0, 99.5, 79.5)
    depth = raw._raw.render("depth-gl-box", make_transform(np.eye(3), [0.0, 0.0, 4.0]), K, 200, 160)
    assert depth[80, 100] == pytest.approx(3.5, abs=1e-3)
    fg = depth > 0
    ys, xs = np.nonzero(fg)
    assert xs.mean() == pytest.approx(99.5, abs=0.05) and ys.mean() == pytest.approx(79.5, abs=0.05)
    assert fg[80].sum() == 100  # 350 / 3.5 = 100 px wide, sampled at pixel centres
    assert depth[0, 0] == 0.0


def test_raw_and_pyrender_silhouettes_agree_and_colour_still_renders(raw):
    R = view_rotation(30, 20, 5)
    T = make_transform(R, [0.03, -0.02, 3.0])
    K = k_matrix(500.0, 500.0, 199.5, 149.5)
    d_raw = raw.render("depth-gl-box", T, K, 400, 300, color=False)[1]
    raw_saved, raw._raw = raw._raw, None  # the same call through pyrender's depth-only pass
    try:
        d_pr = raw.render("depth-gl-box", T, K, 400, 300, color=False)[1]
    finally:
        raw._raw = raw_saved
    a, b = d_raw > 0, d_pr > 0
    assert (a & b).sum() / (a | b).sum() > 0.99
    both = a & b
    assert np.median(np.abs(d_raw[both] - d_pr[both])) < 1e-3
    rgb, depth = raw.render("depth-gl-box", T, K, 400, 300, color=True)  # the pyrender context after raw GL
    assert rgb[depth > 0].mean() > 20 and ((depth > 0) ^ b).sum() < 0.02 * b.sum()


def test_back_faces_are_culled_as_pyrender_does(raw):
    # one triangle facing +z (counter-clockwise seen from +z): seen from +z it is drawn, from -z not
    tri = trimesh.Trimesh([[-0.5, -0.5, 0], [0.5, -0.5, 0], [0, 0.5, 0]], [[0, 1, 2]], process=False)
    raw.add_model("depth-gl-tri", [tri])
    K = k_matrix(100.0, 100.0, 31.5, 31.5)
    facing = make_transform(np.diag([1.0, -1.0, -1.0]), [0, 0, 3.0])  # camera on +z looking down -z
    away = make_transform(np.eye(3), [0, 0, 3.0])  # camera on -z looking at its back
    for T, visible in ((facing, True), (away, False)):
        d_raw = raw.render("depth-gl-tri", T, K, 64, 64, color=False)[1]
        saved, raw._raw = raw._raw, None
        try:
            d_pr = raw.render("depth-gl-tri", T, K, 64, 64, color=False)[1]
        finally:
            raw._raw = saved
        assert (d_raw > 0).any() == visible == (d_pr > 0).any()


def test_a_dropped_model_frees_its_buffers_and_can_come_back(raw):
    K = k_matrix(100.0, 100.0, 31.5, 31.5)
    T = make_transform(np.eye(3), [0, 0, 4.0])
    before = raw.render("depth-gl-box", T, K, 64, 64, color=False)[1]
    raw._raw.drop_model("depth-gl-box")
    assert not raw._raw.has_model("depth-gl-box")
    again = raw.render("depth-gl-box", T, K, 64, 64, color=False)[1]  # re-registered from the merged mesh
    np.testing.assert_array_equal(before, again)


def test_flat_colour_is_pyrenders_shading_of_the_face_colour(raw):
    """render_flat: a face-on face under a head-on light against a hand value of pyrender's BRDF
    (mesh.frag, default material metallic 0.2 / roughness 0.8), and against pyrender itself;
    the silhouette is the depth path's."""
    from cad_store.render import Light

    box = trimesh.creation.box((1.0, 1.0, 1.0))
    box.visual.face_colors = np.tile([100, 150, 200, 255], (len(box.faces), 1))
    raw.add_model("depth-gl-box-coloured", [box])
    K = k_matrix(350.0, 350.0, 99.5, 79.5)
    T = make_transform(np.eye(3), [0.0, 0.0, 4.0])
    light = Light(direction_cam=(0.0, 0.0, 1.0), intensity=3.0, ambient=0.35)
    rgb, mask = raw.render_flat("depth-gl-box-coloured", T, K, 200, 160, light, supersample=1)
    # n = v = l: F = f0 = 0.232, G = 1, D = 1 / (pi 0.8^4) = 0.7771; light = 3 (0.768 x 0.768 / pi
    # + 0.232 x 0.7771 / 4.001) + 0.35 = 1.0484; out = (c x 1.0484) ** (1 / 2.2) x 255
    assert rgb[80, 100].tolist() == [170, 205, 233]
    assert rgb[0, 0].tolist() == [0, 0, 0] and not mask[0, 0]
    depth = raw.render("depth-gl-box-coloured", T, K, 200, 160, color=False)[1]
    np.testing.assert_array_equal(mask, depth > 0)  # both sample pixel centres
    rgb_ss, mask_ss = raw.render_flat("depth-gl-box-coloured", T, K, 200, 160, light)  # 2x supersampled
    assert rgb_ss[80, 100].tolist() == [170, 205, 233]
    assert (mask_ss & mask).sum() / (mask_ss | mask).sum() > 0.98
    R = view_rotation(35, 25, 10)
    T2 = make_transform(R, [0.05, 0.0, 4.0])
    side = Light(direction_cam=(0.2, 0.4, 1.0), intensity=3.0, ambient=0.35)
    rgb2, mask2 = raw.render_flat("depth-gl-box-coloured", T2, K, 200, 160, side)
    pr_rgb, pr_depth = raw.render("depth-gl-box-coloured", T2, K, 200, 160, color=True, light=side)
    inner = mask2 & (pr_depth > 0)
    inner[:, 1:] &= inner[:, :-1]  # away from edges, where pyrender's 4x multisampling blends
    inner[1:] &= inner[:-1]
    diff = np.abs(rgb2[inner].astype(int) - pr_rgb[inner].astype(int))
    assert inner.sum() > 1000 and diff.mean() < 1.5 and np.percentile(diff, 99) <= 3, (diff.mean(), diff.max())


def test_flat_colour_mesh_and_the_pyrender_fallback(raw):
    from cad_store.render import flat_colour_mesh

    tri = trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]], process=False)
    tri.visual.vertex_colors = [[255, 0, 0, 255], [0, 255, 0, 255], [0, 0, 255, 255]]
    pos, nrm, col = flat_colour_mesh([tri])
    assert pos.shape == nrm.shape == col.shape == (3, 3)
    np.testing.assert_allclose(nrm, [[0, 0, 1]] * 3)  # counter-clockwise in x-y: +z
    np.testing.assert_allclose(col, np.eye(3))
    box = trimesh.creation.box((1.0, 1.0, 1.0))
    box.visual.face_colors = np.tile([100, 150, 200, 255], (len(box.faces), 1))
    raw.add_model("depth-gl-box-coloured", [box])  # no-op when the test above registered it
    T = make_transform(view_rotation(20, 10, 0), [0.0, 0.0, 4.0])
    K = k_matrix(300.0, 300.0, 79.5, 59.5)
    saved, raw._raw = raw._raw, None  # no raw GL: pyrender's colour render and its depth
    try:
        rgb, mask = raw.render_flat("depth-gl-box-coloured", T, K, 160, 120)
        pr_rgb, pr_depth = raw.render("depth-gl-box-coloured", T, K, 160, 120, color=True)
    finally:
        raw._raw = saved
    np.testing.assert_array_equal(rgb, pr_rgb)
    np.testing.assert_array_equal(mask, pr_depth > 0)


def test_silhouettes_drawn_side_by_side_are_each_poses_own_render(raw):
    """Renderer.silhouettes (one pass of tiles, read back once) against one render() per pose,
    for more poses than a pass holds (two passes), in order; the tiles do not bleed into each other."""
    from cad_store.depth_gl import TILES

    K = k_matrix(150.0, 150.0, 55.5, 55.5)
    poses = [make_transform(view_rotation(17 * k, 10 + 3 * k, 4 * k - 20), [0.1 * (k % 3) - 0.1, 0.0, 3.0])
             for k in range(TILES + 3)]
    sils = raw.silhouettes("depth-gl-box", poses, K, 112, 112)
    assert len(sils) == len(poses) and all(s.shape == (112, 112) and s.dtype == bool for s in sils)
    for T, s in zip(poses, sils):
        one = raw.render("depth-gl-box", T, K, 112, 112, color=False)[1] > 0
        # the same rasterisation shifted by whole pixels: at most the odd edge pixel rounds the other way
        assert (s ^ one).sum() <= 2 and one.sum() > 500
    # a pose far off to the side covers its own tile only: its neighbours stay as they were
    off = make_transform(np.eye(3), [1.6, 0.0, 3.0])  # the box's image crosses the tile's right edge
    a, b, c = raw.silhouettes("depth-gl-box", [poses[0], off, poses[0]], K, 112, 112)
    np.testing.assert_array_equal(a, c)
    assert b[:, -1].any() and (a ^ (raw.render("depth-gl-box", poses[0], K, 112, 112, color=False)[1] > 0)).sum() <= 2
    assert raw.silhouettes("depth-gl-box", [], K, 112, 112) == []
