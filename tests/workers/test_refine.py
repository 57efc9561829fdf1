"""Refine stage: its geometry by hand, and the search on real renders of the small catalog."""
import numpy as np
import pytest

from cad_store.cache import RenderCache
from cad_store.catalog import Catalog
from cad_store.frames import geodesic_deg, make_transform, view_rotation
from cad_store.render import get_renderer
from cad_store.views import mask_bbox
from tests.scenes import render_scene
from workers.stages.detect import mask_iou
from workers.stages.refine import crop_frame, crop_intrinsics, moment_step, perturb, refine_pose


def _project(K, T, p=(0.0, 0.0, 0.0)):
    x = K @ (T[:3, :3] @ np.asarray(p) + T[:3, 3])
    return x[:2] / x[2]


def test_perturb_rotation_hand_values():
    # rotations about the camera axes (cv2.Rodrigues): 90 deg about z takes x to y; 180 deg about
    # x flips y and z; no rotation leaves R alone
    T = make_transform(np.eye(3), [0.0, 0.0, 2.0])
    K = np.eye(3)

    def R_of(p):
        return perturb(T, K, np.array(p, float))[:3, :3]

    np.testing.assert_allclose(R_of([0, 0, 90, 0, 0, 0]) @ [1, 0, 0], [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(R_of([180, 0, 0, 0, 0, 0]), np.diag([1.0, -1, -1]), atol=1e-12)
    np.testing.assert_allclose(R_of([0, 0, 0, 0, 0, 0]), np.eye(3))


def test_crop_frame_maps_the_box_centre_to_the_crop_centre():
    C = crop_frame((100, 50, 300, 150), 112, margin=0.25)
    # side = 200 * 1.5 = 300 px -> scale 112 / 300; the box centre (200, 100) lands mid-crop
    np.testing.assert_allclose(C @ [200, 100, 1], [55.5, 55.5, 1], atol=1e-9)
    assert C[0, 0] == pytest.approx(112 / 300)


def test_perturb_moves_the_projection_by_the_requested_pixels():
    K = np.array([[500.0, 0, 60], [0, 500, 60], [0, 0, 1]])
    T = make_transform(view_rotation(30, 10, 0), [0.1, -0.05, 2.0])
    u0 = _project(K, T)
    # 4 px right, 3 px down
    np.testing.assert_allclose(_project(K, perturb(T, K, np.array([0, 0, 0, 4, -3, 0]))), u0 + [4, -3], atol=1e-9)
    # along the ray: the origin's projection stays put, its depth grows by e^0.1
    T2 = perturb(T, K, np.array([0, 0, 0, 0, 0, 0.1]))
    np.testing.assert_allclose(_project(K, T2), u0, atol=1e-9)
    assert T2[2, 3] == pytest.approx(2.0 * np.exp(0.1))
    # rotation about the camera z axis through the origin: 10 deg of rotation, origin unmoved
    T3 = perturb(T, K, np.array([0, 0, 10, 0, 0, 0]))
    assert geodesic_deg(T3[:3, :3], T[:3, :3]) == pytest.approx(10.0)
    np.testing.assert_allclose(T3[:3, 3], T[:3, 3])


def test_moment_step_matches_centroid_and_area():
    K = np.eye(3)
    target = np.zeros((100, 100), bool)
    target[40:60, 50:70] = True  # centroid (59.5, 49.5), area 400
    rendered = np.zeros_like(target)
    rendered[10:50, 10:50] = True  # centroid (29.5, 29.5), area 1600
    T = make_transform(np.eye(3), [0.0, 0.0, 1.0])
    T2 = moment_step(T, K, rendered, target)
    # twice the side in the render -> twice the depth; shift of (30, 20) px at f = 1, z = 1
    assert T2[2, 3] == pytest.approx(2.0)
    np.testing.assert_allclose(T2[:2, 3] / T2[2, 3], [30.0, 20.0])


@pytest.fixture(scope="module")
def env(small_settings):
    catalog = Catalog.from_settings(small_settings)
    cache = RenderCache(small_settings.cache_dir)
    cache.load(catalog.list())
    return catalog, {m.name: m.cad_id for m in catalog.list()}


@pytest.mark.parametrize("name,a,e,i", [("furniture-kit/chairDesk", 40, 20, 4), ("car-kit/sedan", 130, 10, -6)])
def test_refine_recovers_a_perturbed_pose_on_a_real_render(env, name, a, e, i):
    catalog, by_name = env
    scene = render_scene(catalog, by_name[name], a, e, i)
    S = 112
    C = crop_frame(mask_bbox(scene.mask), S)
    K_crop = crop_intrinsics(scene.K, C)
    import cv2

    target = cv2.warpAffine(scene.mask.astype(np.uint8), C[:2], (S, S), flags=cv2.INTER_NEAREST) > 0
    r = get_renderer()

    def render(T, K):
        return r.render(scene.cad_id, T, K, S, S, color=False)[1] > 0

    # off by about half a bin in rotation, a few pixels and 6 % in depth
    T0 = perturb(scene.T_cam_from_canon, K_crop, np.array([6.0, -5.0, 3.0, 3.0, -2.0, 0.06]))
    err0 = geodesic_deg(T0[:3, :3], scene.T_cam_from_canon[:3, :3])
    out = refine_pose(render, T0, K_crop, target, max_renders=60)
    err1 = geodesic_deg(out.T_cam_from_canon[:3, :3], scene.T_cam_from_canon[:3, :3])
    assert out.iou_start < 0.85 and out.iou > 0.93 and out.iou >= out.iou_start
    assert out.renders <= 60
    assert err1 < 0.6 * err0
    t, t_gt = out.T_cam_from_canon[:3, 3], scene.T_cam_from_canon[:3, 3]
    assert np.linalg.norm(t - t_gt) / np.linalg.norm(t_gt) < 0.03
    assert out.iou == pytest.approx(mask_iou(render(out.T_cam_from_canon, K_crop), target))
    # a step's poses rendered at once: the search is the same (exactly, given the same silhouettes) ...
    same = refine_pose(render, T0, K_crop, target, max_renders=60,
                       render_many=lambda Ts, K: [render(T, K) for T in Ts])
    np.testing.assert_array_equal(same.T_cam_from_canon, out.T_cam_from_canon)
    assert (same.iou, same.renders) == (out.iou, out.renders)
    # ... and with the renderer's tiled silhouettes it lands as well (edge pixels may round otherwise)
    tiled = refine_pose(render, T0, K_crop, target, max_renders=60,
                        render_many=lambda Ts, K: r.silhouettes(scene.cad_id, Ts, K, S, S))
    assert tiled.renders == out.renders and tiled.iou == pytest.approx(out.iou, abs=0.01)


def test_appearance_scores_hand_values():
    from workers.stages.refine import Appearance, appearance_scores

    def scores(photo, render, t, r):
        return appearance_scores(Appearance.of(photo), Appearance.of(render), t, r)[:2]

    m = np.zeros((20, 20), bool)
    m[5:15, 5:15] = True
    photo = np.zeros((20, 20, 3), np.uint8)
    photo[5:15, 5:10] = (200, 50, 50)
    photo[5:15, 10:15] = (100, 25, 25)
    # the same pattern at another exposure: ncc 1, same chroma -> colour 1
    brighter = np.clip(photo.astype(int) * 1.2, 0, 255).astype(np.uint8)
    ncc, colour = scores(photo, brighter, m, m)
    assert ncc == pytest.approx(1.0, abs=1e-6) and colour > 0.9
    # the pattern mirrored: ncc -1
    ncc, _ = scores(photo, photo[:, ::-1].copy(), m, m)
    assert ncc == pytest.approx(-1.0, abs=1e-6)
    # a green render of a red object: colour far below 1
    green = photo[..., [1, 0, 2]].copy()
    assert scores(photo, green, m, m)[1] < 0.2
    # the same mean colour laid out the other way round: the layout term tells them apart
    a = np.zeros((20, 20, 3), np.uint8)
    a[5:15, 5:10], a[5:15, 10:15] = (200, 40, 40), (40, 200, 40)
    b = a[:, ::-1].copy()
    assert scores(a, b, m, m)[1] < 0.5 < scores(a, a, m, m)[1]
    # masks that hardly meet: no evidence
    assert scores(photo, photo, m, np.zeros_like(m)) == (0.0, 0.0)


def test_crop_view_samples_the_photo_where_the_crop_frame_says():
    from workers.stages.refine import CropView

    rgb = np.zeros((300, 400, 3), np.uint8)
    rgb[100:200, 150:250] = 255
    mask = rgb[..., 0] > 0
    cv = CropView.of(rgb, mask, (149.5, 99.5, 249.5, 199.5), 64, margin=0.25)
    # the box fills the middle 1/1.5 of the crop in both the mask and the photo
    assert cv.target.sum() == pytest.approx((64 / 1.5) ** 2, rel=0.06)
    assert np.abs((cv.rgb[..., 0] > 127) ^ cv.target).sum() < 64 * 4


def test_lab_hog_hist_hand_values():
    from workers.stages.refine import Appearance, appearance_scores

    def scores(photo, render, m):
        return appearance_scores(Appearance.of(photo), Appearance.of(render), m, m)

    m = np.zeros((28, 28), bool)
    m[2:26, 2:26] = True
    flat = lambda rgb: np.broadcast_to(np.array(rgb, np.uint8), (28, 28, 3)).copy()
    # two neutral grays: Lab a = b = 128 in both (brightness left out) -> lab 1; same hue bin -> hist 1
    s = scores(flat((128, 128, 128)), flat((60, 60, 60)), m)
    assert s.lab == pytest.approx(1.0) and s.hist == pytest.approx(1.0)
    # red against gray: |(a, b)| far apart -> lab ~ 0; no hue / saturation bin shared -> hist 0
    s = scores(flat((200, 30, 30)), flat((128, 128, 128)), m)
    assert s.lab < 0.01 and s.hist == 0.0
    # half the pixels red, half green, against all red: the histograms share one half
    half = flat((200, 30, 30))
    half[:, 14:] = (30, 200, 30)
    assert scores(half, flat((200, 30, 30)), m).hist == pytest.approx(0.5)
    # stripes: the same stripes at another contrast -> hog 1; turned by 90 deg -> orthogonal bins, hog 0
    vert = flat((40, 40, 40))
    vert[:, ::4] = (220, 220, 220)
    vert[:, 1::4] = (220, 220, 220)
    dim = (vert.astype(int) // 2 + 20).astype(np.uint8)
    assert scores(vert, dim, m).hog == pytest.approx(1.0, abs=1e-6)
    assert scores(vert, vert.transpose(1, 0, 2).copy(), m).hog == pytest.approx(0.0, abs=1e-6)
