"""Eqs. 10-13 and 26-31 against hand-checked values, and the frame conventions."""
import math

import numpy as np
import pytest

from cad_store import frames


def test_angles_to_matrix_hand_values():
    # a = 90, e = 0, i = 0: r11 = cos0 cos90 - 0 = 0; r12 = 0 + cos0 cos0 sin90 = 1; r13 = 0;
    # r21 = -sin90 = -1; r22 = cos0 cos0 cos90 = 0; r23 = 0; r31 = 0; r32 = 0; r33 = 1.
    R = frames.angles_to_matrix(90, 0, 0)
    assert np.allclose(R, [[0, 1, 0], [-1, 0, 0], [0, 0, 1]], atol=1e-12)
    # a = 0, e = 90, i = 0: r13 = sin90 sin0 = 0, r23 = sin90 cos0 = 1, r32 = -cos0 sin90 = -1, r33 = 0,
    # r22 = cos0 cos90 cos0 = 0, r11 = 1.
    R = frames.angles_to_matrix(0, 90, 0)
    assert np.allclose(R, [[1, 0, 0], [0, 0, 1], [0, -1, 0]], atol=1e-12)
    # a = 30, e = 60, i = 45: r13 = sin60 sin30 = 0.4330127, r31 = sin45 sin60 = 0.6123724,
    # r33 = cos60 = 0.5, r11 = cos45 cos30 - sin45 cos60 sin30 = 0.6123724 - 0.1767767 = 0.4355958
    R = frames.angles_to_matrix(30, 60, 45)
    assert R[0, 2] == pytest.approx(0.4330127, abs=1e-6)
    assert R[2, 0] == pytest.approx(0.6123724, abs=1e-6)
    assert R[2, 2] == pytest.approx(0.5, abs=1e-9)
    assert R[0, 0] == pytest.approx(0.4355958, abs=1e-6)


def test_angles_to_matrix_is_transposed_zxz_product():
    for a, e, i in [(10, 20, 30), (200, -40, 170), (359, 89, -120)]:
        R = frames.angles_to_matrix(a, e, i)
        assert np.allclose(R, (frames.rot_z(i) @ frames.rot_x(e) @ frames.rot_z(a)).T)
        assert np.allclose(R @ R.T, np.eye(3)) and np.linalg.det(R) == pytest.approx(1)


def test_view_rotation_meaning():
    # a = e = i = 0: camera looks at the front (canonical -y face) horizontally, z-up appears up.
    R = frames.view_rotation(0, 0, 0)
    assert np.allclose(R @ [0, 0, 1], [0, -1, 0], atol=1e-12)  # up -> image up (OpenCV -y)
    assert np.allclose(R @ [0, -1, 0], [0, 0, -1], atol=1e-12)  # front faces the camera
    # e = 90: looking straight down: canonical up points away from the image plane towards camera
    R = frames.view_rotation(0, 90, 0)
    assert np.allclose(R @ [0, 0, 1], [0, 0, -1], atol=1e-12)


@pytest.mark.parametrize("a,e,i", [(0, 0, 0), (37, 12, -5), (200, -60, 170), (359, 85, 30), (90, -10, -179)])
def test_rotation_to_angles_round_trip(a, e, i):
    R = frames.view_rotation(a, e, i)
    a2, e2, i2 = frames.rotation_to_angles(R)
    assert frames.geodesic_deg(frames.view_rotation(a2, e2, i2), R) < 1e-6


def test_paper_quaternion_hand_values():
    # a = e = 0, i = 90: x = sin45 = 0.7071, y = 0, z = 0, w = cos45 = 0.7071
    assert np.allclose(frames.paper_quaternion(0, 0, 90), [math.sqrt(0.5), 0, 0, math.sqrt(0.5)])
    # a = 180, e = i = 0: x = -sin90 sin0 cos0 = 0, y = 0 + sin90 cos0 sin0 = 0, z = sin90 = 1, w = 0
    assert np.allclose(frames.paper_quaternion(180, 0, 0), [0, 0, 1, 0], atol=1e-12)
    q = frames.paper_quaternion(33, -21, 140)
    assert np.linalg.norm(q) == pytest.approx(1.0)


def test_matrix_to_quaternion_and_geodesic():
    q = frames.matrix_to_quaternion(frames.rot_z(90))  # [w, x, y, z] = [cos45, 0, 0, sin45]
    assert np.allclose(q, [math.sqrt(0.5), 0, 0, math.sqrt(0.5)])
    assert frames.geodesic_deg(np.eye(3), frames.rot_x(30)) == pytest.approx(30)
    assert frames.geodesic_deg(frames.rot_z(170), frames.rot_z(-170)) == pytest.approx(20)


def test_opencv_to_opengl():
    T = frames.make_transform(np.eye(3), [0.1, 0.2, 3.0])
    G = frames.opencv_to_opengl(T)
    assert np.allclose(G[:3, 3], [0.1, -0.2, -3.0])


def test_canon_from_uploaded():
    R = frames.canon_from_uploaded_rotation("+y", "+z")  # glTF: up +y, front +z
    assert np.allclose(R @ [0, 1, 0], [0, 0, 1])  # up -> canonical +z
    assert np.allclose(R @ [0, 0, 1], [0, -1, 0])  # front -> canonical -y
    assert np.linalg.det(R) == pytest.approx(1)
    R = frames.canon_from_uploaded_rotation("+z", "-y")
    assert np.allclose(R, np.eye(3))
    with pytest.raises(ValueError):
        frames.canon_from_uploaded_rotation("+y", "-y")


def test_rotation_between():
    for u, v in [([0, 0, 1], [0.3, -0.2, 1]), ([1, 0, 0], [-1, 0, 0]), ([0, 0, 1], [0, 0, 1])]:
        R = frames.rotation_between(np.array(u, float), np.array(v, float))
        v = np.array(v, float) / np.linalg.norm(v)
        assert np.allclose(R @ (np.array(u) / np.linalg.norm(u)), v)
        assert np.linalg.det(R) == pytest.approx(1)
