"""Pins the whole pose chain on real renders: uploaded frame -> canonical -> OpenCV camera -> pixels.

An asymmetric model (three small balls of different size on the uploaded +x, +y, +z axes) is
uploaded with the glTF defaults (up +y, front +z), rendered at a known viewpoint, and each ball
must appear where K [R | t] puts it, at the side of the image the convention promises.
"""
import numpy as np
import pytest
import trimesh
from scipy import ndimage

from cad_store.frames import make_transform, view_rotation
from cad_store.ingest import prepare_model
from cad_store.render import get_renderer, k_matrix


@pytest.fixture(scope="module")
def balls():
    parts = []
    for pos, r in [((0.5, 0, 0), 0.04), ((0, 0.5, 0), 0.06), ((0, 0, 0.5), 0.08), ((-0.5, -0.5, -0.5), 0.02)]:
        s = trimesh.creation.icosphere(subdivisions=3, radius=r)
        s.apply_translation(pos)
        parts.append(s)
    data = trimesh.util.concatenate(parts).export(file_type="obj").encode()
    pm = prepare_model(data, "obj", 1.0, "+y", "+z")
    get_renderer().add_model("balls-test", pm.parts)
    return pm


def _blobs(depth):
    lab, n = ndimage.label(depth > 0)
    out = []
    for k in range(1, n + 1):
        ys, xs = np.nonzero(lab == k)
        out.append((len(xs), xs.mean(), ys.mean()))
    return sorted(out)  # by area: -x-y-z ball, x ball, y ball, z ball


@pytest.mark.parametrize("a,e,i", [(0, 0, 0), (30, 20, 0), (200, -15, 10)])
def test_points_land_where_the_pose_says(balls, a, e, i):
    W, H = 320, 240
    K = k_matrix(300.0, 300.0, (W - 1) / 2, (H - 1) / 2)
    T_canon = make_transform(view_rotation(a, e, i), [0.0, 0.0, 4.0])
    _, depth = get_renderer().render("balls-test", T_canon, K, W, H, color=False)
    T = T_canon @ balls.T_canon_from_model  # T_cam_from_model: the pose reported to clients
    blobs = _blobs(depth)
    assert len(blobs) == 4
    for (area, u, v), p in zip(blobs, [(-0.5, -0.5, -0.5), (0.5, 0, 0), (0, 0.5, 0), (0, 0, 0.5)]):
        pc = T[:3, :3] @ np.array(p) + T[:3, 3]
        uv = (K @ pc)[:2] / pc[2]
        assert abs(u - uv[0]) < 1.0 and abs(v - uv[1]) < 1.0, (p, (u, v), uv)


def test_front_view_semantics(balls):
    """a = e = i = 0: the uploaded +y (up) ball is above the centre, the +z (front) ball is nearest
    the camera, and the +x ball is on the image's right (as in glTF's own default view)."""
    W, H = 320, 240
    K = k_matrix(300.0, 300.0, (W - 1) / 2, (H - 1) / 2)
    T = make_transform(view_rotation(0, 0, 0), [0.0, 0.0, 4.0]) @ balls.T_canon_from_model
    cam = {name: T[:3, :3] @ np.array(p) + T[:3, 3] for name, p in
           [("x", (0.5, 0, 0)), ("y", (0, 0.5, 0)), ("z", (0, 0, 0.5))]}
    assert cam["y"][1] < -0.4  # up in the image (OpenCV y down)
    assert cam["z"][2] < 4.0 - 0.4  # front ball is closer
    assert cam["x"][0] > 0.4  # glTF: x right, y up, z towards the viewer
