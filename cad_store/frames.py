"""Frames and rotation conventions (pure functions; angles in degrees unless named *_rad).

Frames:
- uploaded model frame: the mesh file as uploaded, after the unit scale (metres).
- canonical frame: centred on the model's bbox centre, Pascal3D+ axes: +z up, front faces -y.
- camera frame: OpenCV (x right, y down, z forward). OpenGL/ARKit camera = diag(1,-1,-1) of it.

Viewpoint (a, e, i) = (azimuth, elevation, in-plane), Pascal3D+ meaning: e = 0 camera at the
horizon, e = +90 looking straight down; i rotates the image about the optical axis.
The camera rotation is   R_cam_from_canon(a, e, i) = Rz(i) Rx(e + 90) Rz(a)
                                                   = angles_to_matrix(a, e + 90, i).T
where angles_to_matrix holds the paper's entries (Eqs. 26-31). The +90 is the PoseContrast
`ele + 90` label shift; the transpose is what those entries need to map canonical -> camera
(PAPER.md, checked numerically). A render test pins the whole chain (tests/cad_store).
"""
from __future__ import annotations

import numpy as np

_AXES = {"+x": (1, 0, 0), "-x": (-1, 0, 0), "+y": (0, 1, 0), "-y": (0, -1, 0), "+z": (0, 0, 1), "-z": (0, 0, -1)}

CV_TO_GL = np.diag([1.0, -1.0, -1.0, 1.0])


def rot_x(deg: float) -> np.ndarray:
    t = np.deg2rad(deg)
    c, s = np.cos(t), np.sin(t)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]], dtype=np.float64)


def rot_z(deg: float) -> np.ndarray:
    t = np.deg2rad(deg)
    c, s = np.cos(t), np.sin(t)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]], dtype=np.float64)


def angles_to_matrix(a: float, e: float, i: float) -> np.ndarray:
    """Paper Eqs. 26-31 (entries of PoseContrast's angles_to_matrix), degrees -> (3, 3) float64."""
    a, e, i = np.deg2rad([a, e, i])
    ca, sa, ce, se, ci, si = np.cos(a), np.sin(a), np.cos(e), np.sin(e), np.cos(i), np.sin(i)
    return np.array(
        [
            [ci * ca - si * ce * sa, si * ca + ci * ce * sa, se * sa],
            [-ci * sa - si * ce * ca, -si * sa + ci * ce * ca, se * ca],
            [si * se, -ci * se, ce],
        ],
        dtype=np.float64,
    )


def view_rotation(a: float, e: float, i: float) -> np.ndarray:
    """R_cam_from_canon (OpenCV camera) for viewpoint (a, e, i) in degrees; (3, 3) float64."""
    return angles_to_matrix(a, e + 90.0, i).T


def rotation_to_angles(R: np.ndarray) -> tuple[float, float, float]:
    """Inverse of view_rotation: R_cam_from_canon (3, 3) -> (a in [0,360), e in [-90,90], i in [-180,180))."""
    R = np.asarray(R, dtype=np.float64)
    beta = np.degrees(np.arccos(np.clip(R[2, 2], -1.0, 1.0)))  # beta = e + 90 in [0, 180]
    if np.hypot(R[2, 0], R[2, 1]) < 1e-9:
        # Looking straight down/up: azimuth and in-plane are one angle; put it all in in-plane.
        a = 0.0
        i = np.degrees(np.arctan2(-R[0, 1], R[0, 0])) if R[2, 2] > 0 else np.degrees(np.arctan2(R[0, 1], R[0, 0]))
    else:
        a = np.degrees(np.arctan2(R[2, 0], R[2, 1]))
        i = np.degrees(np.arctan2(R[0, 2], -R[1, 2]))
    return float(a % 360.0), float(beta - 90.0), float((i + 180.0) % 360.0 - 180.0)


def paper_quaternion(a: float, e: float, i: float) -> np.ndarray:
    """Paper Eqs. 10-13: (a, e, i) degrees -> unit quaternion [x, y, z, w] used by the loss L_Q."""
    a, e, i = np.deg2rad([a, e, i]) / 2.0
    x = np.cos(a) * np.cos(e) * np.sin(i) - np.sin(a) * np.sin(e) * np.cos(i)
    y = np.cos(a) * np.sin(e) * np.cos(i) + np.sin(a) * np.cos(e) * np.sin(i)
    z = np.sin(a) * np.cos(e) * np.cos(i) - np.cos(a) * np.sin(e) * np.sin(i)
    w = np.cos(a) * np.cos(e) * np.cos(i) + np.sin(a) * np.sin(e) * np.sin(i)
    return np.array([x, y, z, w], dtype=np.float64)


def matrix_to_quaternion(R: np.ndarray) -> np.ndarray:
    """(3, 3) rotation -> unit quaternion [w, x, y, z] (SPEC order), w >= 0."""
    R = np.asarray(R, dtype=np.float64)
    t = np.trace(R)
    if t > 0:
        s = np.sqrt(t + 1.0) * 2
        q = [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2]) * 2
        q = [(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s]
    elif R[1, 1] > R[2, 2]:
        s = np.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2]) * 2
        q = [(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s]
    else:
        s = np.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1]) * 2
        q = [(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s]
    q = np.array(q) / np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def geodesic_deg(R1: np.ndarray, R2: np.ndarray) -> float:
    """Rotation error d(R1, R2) = arccos((trace(R1^T R2) - 1) / 2) in degrees (Section 4.2)."""
    c = (np.trace(np.asarray(R1).T @ np.asarray(R2)) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def opencv_to_opengl(T: np.ndarray) -> np.ndarray:
    """T_cam_from_model for an OpenCV camera -> the same pose for an OpenGL/ARKit camera (4, 4)."""
    return CV_TO_GL @ np.asarray(T, dtype=np.float64)


def canon_from_uploaded_rotation(up_axis: str = "+y", front_axis: str = "+z") -> np.ndarray:
    """(3, 3) rotation taking uploaded-frame vectors to canonical axes (up -> +z, front -> -y)."""
    if up_axis not in _AXES or front_axis not in _AXES:
        raise ValueError(f"axes must be one of {sorted(_AXES)}")
    up, front = np.array(_AXES[up_axis], float), np.array(_AXES[front_axis], float)
    if abs(up @ front) > 0.5:
        raise ValueError("up_axis and front_axis must be perpendicular")
    y = -front
    z = up
    x = np.cross(y, z)
    return np.stack([x, y, z])  # rows: canonical axes expressed in uploaded coordinates


def make_transform(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.asarray(t, dtype=np.float64).reshape(3)
    return T


def rotation_between(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Smallest rotation taking unit vector u to unit vector v (Rodrigues); (3, 3)."""
    u = np.asarray(u, float) / np.linalg.norm(u)
    v = np.asarray(v, float) / np.linalg.norm(v)
    axis = np.cross(u, v)
    s, c = np.linalg.norm(axis), float(u @ v)
    if s < 1e-12:
        if c > 0:
            return np.eye(3)
        perp = np.array([1.0, 0, 0]) if abs(u[0]) < 0.9 else np.array([0, 1.0, 0])
        axis = np.cross(u, perp)
        axis /= np.linalg.norm(axis)
        return 2 * np.outer(axis, axis) - np.eye(3)
    k = axis / s
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + s * K + (1 - c) * K @ K
