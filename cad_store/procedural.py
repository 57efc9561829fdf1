"""Procedural low-poly CAD models for the catalog categories "clock" and "motorcycle".

Our CC0 model kits contain no clocks and no motorcycles, so this module builds ten visibly
different models of each from trimesh primitives (cylinders, boxes, tori, annuli, spheres,
surfaces of revolution) plus two small in-house helpers (an ear-clipped prism and a lofted
super-ellipse tube; shapely is not a dependency). Everything is a pure, deterministic function
of the variant number; nothing runs at import.

Frame (glTF conventions), units metres:
- +y is up; the object's FRONT faces +z (a clock's dial looks along +z; a motorcycle's
  headlight / direction of travel is +z, so its length runs along z).
- Consequently the rider's LEFT is +x and right is -x. Kickstand and drive chain are on the
  left (+x), the exhaust is on the right (-x) except where a variant says otherwise (the sidecar
  combo has its sidecar on the right and a boxer's exhaust on both sides, and no kickstand).
- Motorcycles: min y = 0 (tyres on the ground), x = 0 is the bike's centre plane, centred in z
  on the bounding box. Standing clocks (alarm, mantel, longcase, digital): min y = 0, centred in
  x and z on the bounding box. Wall clocks: bounding-box centre at the origin.
- Sizes: clocks 0.2-0.5 m across, except the longcase (grandfather) clock, which is a realistic
  ~1.95 m tall; motorcycles 1.8-2.3 m long and 1.0-1.3 m tall.

Appearance: each part is a single flat colour (``trimesh.visual.ColorVisuals`` face colours,
exported to glTF as vertex colours; no textures, no UVs). Parts sharing a role are merged into
one named geometry ("tire", "dial", "hand_minute", "headlight", "exhaust", "kickstand", ...).
Asymmetric details (hands at different times, numerals, exhaust/kickstand/chain sides) let a
pose estimator tell front/back and left/right apart. Every model is under 8,000 faces.

Usage:  python -m cad_store.procedural cad_store/assets/procedural [--sheet docs/img/procedural_models.png]
"""
from __future__ import annotations

import argparse
import math
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import trimesh
from trimesh import creation
from trimesh.transformations import rotation_matrix

Color = Sequence[int]
Vec = Sequence[float]

N_VARIANTS = 10
MAX_FACES = 8000

# --------------------------------------------------------------------------------------------
# Part collection and primitives
# --------------------------------------------------------------------------------------------


class _Parts:
    """Collects coloured parts; parts added under the same name become one geometry."""

    def __init__(self) -> None:
        self._groups: dict[str, list[trimesh.Trimesh]] = {}

    def add(self, name: str, mesh: trimesh.Trimesh, color: Color) -> None:
        """Paint `mesh` one flat RGB(A) colour and file it under `name`."""
        rgba = np.array(list(color)[:4] + [255] * (4 - len(color)), dtype=np.uint8)
        mesh.visual = trimesh.visual.ColorVisuals(mesh, face_colors=np.tile(rgba, (len(mesh.faces), 1)))
        self._groups.setdefault(name, []).append(mesh)

    def scene(self, anchor: str) -> trimesh.Scene:
        """Merge groups and place them: anchor 'wall' (bbox centre at 0), 'floor' (min y = 0,
        x/z centred) or 'bike' (min y = 0, z centred, x left as the bike's centre plane)."""
        merged = {n: (ms[0] if len(ms) == 1 else trimesh.util.concatenate(ms)) for n, ms in self._groups.items()}
        lo = np.min([m.bounds[0] for m in merged.values()], axis=0)
        hi = np.max([m.bounds[1] for m in merged.values()], axis=0)
        mid = (lo + hi) / 2.0
        if anchor == "wall":
            t = -mid
        elif anchor == "floor":
            t = np.array([-mid[0], -lo[1], -mid[2]])
        elif anchor == "bike":
            t = np.array([0.0, -lo[1], -mid[2]])
        else:  # pragma: no cover - programming error
            raise ValueError(anchor)
        scene = trimesh.Scene()
        for name, mesh in merged.items():
            mesh.apply_translation(t)
            scene.add_geometry(mesh, geom_name=name, node_name=name)
        return scene


def _axis_tf(axis: str | Vec) -> np.ndarray:
    """4x4 rotation taking a primitive's +z axis onto `axis` ('x', 'y', 'z' or a vector)."""
    if isinstance(axis, str):
        if axis == "z":
            return np.eye(4)
        if axis == "x":
            return rotation_matrix(math.pi / 2, [0, 1, 0])
        if axis == "y":
            return rotation_matrix(-math.pi / 2, [1, 0, 0])
        raise ValueError(axis)
    v = np.asarray(axis, dtype=np.float64)
    return trimesh.geometry.align_vectors([0.0, 0.0, 1.0], v / np.linalg.norm(v))


def _place(mesh: trimesh.Trimesh, center: Vec = (0, 0, 0), axis: str | Vec = "z", rot: np.ndarray | None = None) -> trimesh.Trimesh:
    """Orient (+z -> axis, then optional extra 4x4 rotation) and translate a primitive."""
    T = _axis_tf(axis)
    if rot is not None:
        T = rot @ T
    T = T.copy()
    T[:3, 3] += np.asarray(center, dtype=np.float64)
    mesh.apply_transform(T)
    return mesh


def _rx(deg: float) -> np.ndarray:
    return rotation_matrix(math.radians(deg), [1, 0, 0])


def _ry(deg: float) -> np.ndarray:
    return rotation_matrix(math.radians(deg), [0, 1, 0])


def _rz(deg: float) -> np.ndarray:
    return rotation_matrix(math.radians(deg), [0, 0, 1])


def _box(size: Vec, center: Vec, rot: np.ndarray | None = None) -> trimesh.Trimesh:
    """Axis-aligned box of `size`, optionally rotated about its centre, at `center`."""
    return _place(creation.box(extents=size), center, "z", rot)


def _cyl(r: float, h: float, center: Vec, axis: str | Vec = "z", sections: int = 24, rot: np.ndarray | None = None) -> trimesh.Trimesh:
    """Cylinder of radius r and length h centred at `center`, along `axis`."""
    return _place(creation.cylinder(radius=r, height=h, sections=sections), center, axis, rot)


def _seg(p0: Vec, p1: Vec, r: float, sections: int = 8) -> trimesh.Trimesh:
    """Cylinder (tube, rod, spoke) from point p0 to point p1."""
    return creation.cylinder(radius=r, segment=np.array([p0, p1], dtype=np.float64), sections=sections)


def _polyline(pts: Sequence[Vec], r: float, sections: int = 8) -> list[trimesh.Trimesh]:
    """Tube along a polyline as a list of segments."""
    return [_seg(pts[i], pts[i + 1], r, sections) for i in range(len(pts) - 1)]


def _ring(r_in: float, r_out: float, h: float, center: Vec, axis: str | Vec = "z", sections: int = 32) -> trimesh.Trimesh:
    """Flat annulus (washer) of thickness h."""
    return _place(creation.annulus(r_min=r_in, r_max=r_out, height=h, sections=sections), center, axis)


def _torus(R: float, r: float, center: Vec, axis: str | Vec = "z", major: int = 32, minor: int = 8, axial_scale: float = 1.0) -> trimesh.Trimesh:
    """Torus around `axis`; axial_scale squashes/stretches the tube along the axis (tyres)."""
    m = creation.torus(major_radius=R, minor_radius=r, major_sections=major, minor_sections=minor)
    if axial_scale != 1.0:
        m.apply_scale([1.0, 1.0, axial_scale])
    return _place(m, center, axis)


def _ell(radii: Vec, center: Vec, count: tuple[int, int] = (8, 12), rot: np.ndarray | None = None) -> trimesh.Trimesh:
    """Ellipsoid with semi-axes `radii` (before the optional rotation)."""
    m = creation.uv_sphere(radius=1.0, count=list(count))
    m.apply_scale(np.asarray(radii, dtype=np.float64))
    return _place(m, center, "z", rot)


def _revolve(profile: Sequence[tuple[float, float]], center: Vec, axis: str | Vec = "z", sections: int = 16) -> trimesh.Trimesh:
    """Surface of revolution of (radius, height) points about `axis`."""
    return _place(creation.revolve(np.asarray(profile, dtype=np.float64), sections=sections), center, axis)


def _triangulate(poly: np.ndarray) -> list[tuple[int, int, int]]:
    """Ear-clipping triangulation of a simple polygon (n, 2); returns CCW index triples."""
    pts = np.asarray(poly, dtype=np.float64)
    area = 0.5 * np.sum(pts[:, 0] * np.roll(pts[:, 1], -1) - np.roll(pts[:, 0], -1) * pts[:, 1])
    idx = list(range(len(pts))) if area > 0 else list(range(len(pts)))[::-1]

    def cross(o: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
        return float((a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]))

    tris: list[tuple[int, int, int]] = []
    while len(idx) > 3:
        for k in range(len(idx)):
            i0, i1, i2 = idx[k - 1], idx[k], idx[(k + 1) % len(idx)]
            a, b, c = pts[i0], pts[i1], pts[i2]
            if cross(a, b, c) <= 1e-12:
                continue  # reflex or degenerate corner
            inside = False
            for j in idx:
                if j in (i0, i1, i2):
                    continue
                p = pts[j]
                if cross(a, b, p) >= 0 and cross(b, c, p) >= 0 and cross(c, a, p) >= 0:
                    inside = True
                    break
            if not inside:
                tris.append((i0, i1, i2))
                idx.pop(k)
                break
        else:  # pragma: no cover - only for self-intersecting input
            raise ValueError("polygon could not be triangulated")
    tris.append((idx[0], idx[1], idx[2]))
    return tris


def _prism(poly: Sequence[tuple[float, float]], depth: float, plane: str = "xy", offset: Vec = (0, 0, 0)) -> trimesh.Trimesh:
    """Extrude a simple polygon. plane 'xy': polygon in (x, y), extruded along z over
    [-depth/2, depth/2]; plane 'zy': polygon in (z, y) (a side profile), extruded along x."""
    p = np.asarray(poly, dtype=np.float64)
    n = len(p)
    tris = np.array(_triangulate(p))
    h = depth / 2.0
    if plane == "xy":
        bot = np.column_stack([p[:, 0], p[:, 1], np.full(n, -h)])
        top = np.column_stack([p[:, 0], p[:, 1], np.full(n, h)])
    elif plane == "zy":
        bot = np.column_stack([np.full(n, -h), p[:, 1], p[:, 0]])
        top = np.column_stack([np.full(n, h), p[:, 1], p[:, 0]])
    else:
        raise ValueError(plane)
    V = np.vstack([bot, top]) + np.asarray(offset, dtype=np.float64)
    faces = [tris[:, ::-1], tris + n]
    j = np.arange(n)
    k = (j + 1) % n
    faces.append(np.column_stack([j, k, k + n]))
    faces.append(np.column_stack([j, k + n, j + n]))
    mesh = trimesh.Trimesh(V, np.vstack(faces), process=True)
    mesh.fix_normals()
    return mesh


def _sections_mesh(S: np.ndarray) -> trimesh.Trimesh:
    """Closed tube through cross-sections S (n_sections, k, 3), convex end caps."""
    n, k, _ = S.shape
    i = np.arange(n - 1)[:, None]
    j = np.arange(k)[None, :]
    a = (i * k + j).ravel()
    b = (i * k + (j + 1) % k).ravel()
    c = ((i + 1) * k + (j + 1) % k).ravel()
    d = ((i + 1) * k + j).ravel()
    side = np.vstack([np.column_stack([a, b, c]), np.column_stack([a, c, d])])
    jj = np.arange(1, k - 1)
    cap0 = np.column_stack([np.zeros_like(jj), jj + 1, jj])
    last = (n - 1) * k
    cap1 = np.column_stack([np.full_like(jj, last), last + jj, last + jj + 1])
    mesh = trimesh.Trimesh(S.reshape(-1, 3), np.vstack([side, cap0, cap1]), process=True)
    mesh.fix_normals()
    return mesh


def _loft(stations: Sequence[tuple[float, float, float, float]], axis: str = "z", x0: float = 0.0, k: int = 12, power: float = 2.5) -> trimesh.Trimesh:
    """Lofted tube of super-ellipse cross-sections (power 2 = ellipse, larger = boxier).

    axis 'z': each station is (z, y_low, y_high, half_width_x);
    axis 'y': each station is (y, z_low, z_high, half_width_x). x0 shifts the tube in x.
    """
    phi = 2.0 * math.pi * np.arange(k) / k
    c, s = np.cos(phi), np.sin(phi)
    cx = np.sign(c) * np.abs(c) ** (2.0 / power)
    cy = np.sign(s) * np.abs(s) ** (2.0 / power)
    S = []
    for t, lo, hi, hw in stations:
        mid, hh = (lo + hi) / 2.0, (hi - lo) / 2.0
        xs = x0 + hw * cx
        if axis == "z":
            S.append(np.column_stack([xs, mid + hh * cy, np.full(k, t)]))
        elif axis == "y":
            S.append(np.column_stack([xs, np.full(k, t), mid + hh * cy]))
        else:
            raise ValueError(axis)
    return _sections_mesh(np.array(S))


def _arc(center_zy: Vec, radius: float, a0: float, a1: float, thick: float, half_w: float, x0: float = 0.0, n: int = 10) -> trimesh.Trimesh:
    """Curved strip (fender, mudguard) on a circle in the z-y plane; angles in degrees from +z
    towards +y (90 = top of the wheel)."""
    S = []
    for a in np.radians(np.linspace(a0, a1, n)):
        u = np.array([math.cos(a), math.sin(a)])
        pin = np.asarray(center_zy) + (radius - thick / 2) * u
        pout = np.asarray(center_zy) + (radius + thick / 2) * u
        S.append([[x0 + half_w, pin[1], pin[0]], [x0 + half_w, pout[1], pout[0]], [x0 - half_w, pout[1], pout[0]], [x0 - half_w, pin[1], pin[0]]])
    return _sections_mesh(np.array(S))


# --------------------------------------------------------------------------------------------
# Clock parts
# --------------------------------------------------------------------------------------------

_ROMAN = {1: "I", 2: "II", 3: "III", 4: "IIII", 5: "V", 6: "VI", 7: "VII", 8: "VIII", 9: "IX", 10: "X", 11: "XI", 12: "XII"}
_GLYPHS: dict[str, tuple[float, list[tuple[tuple[float, float], tuple[float, float]]]]] = {
    "I": (0.22, [((0.0, -0.5), (0.0, 0.5))]),
    "V": (0.62, [((-0.3, 0.5), (0.0, -0.5)), ((0.0, -0.5), (0.3, 0.5))]),
    "X": (0.62, [((-0.3, -0.5), (0.3, 0.5)), ((-0.3, 0.5), (0.3, -0.5))]),
}
_SEVEN = {
    "0": "abcdef", "1": "bc", "2": "abdeg", "3": "abcdg", "4": "bcfg",
    "5": "acdfg", "6": "acdefg", "7": "abc", "8": "abcdefg", "9": "abcdfg",
}


def _flat_bar(p0: tuple[float, float], p1: tuple[float, float], width: float, z: float, thick: float = 0.002) -> trimesh.Trimesh:
    """Thin box in the dial plane from 2-D point p0 to p1."""
    d = np.subtract(p1, p0)
    length = float(np.hypot(*d))
    ang = math.degrees(math.atan2(d[1], d[0]))
    mid = (np.add(p0, p1)) / 2.0
    return _box((length + width * 0.6, width, thick), (mid[0], mid[1], z), _rz(ang))


def _dir(theta_deg: float) -> np.ndarray:
    """Unit vector on the dial for a clockwise angle from 12 o'clock (seen from +z)."""
    t = math.radians(theta_deg)
    return np.array([math.sin(t), math.cos(t)])


def _numeral(P: _Parts, text: str, theta: float, rho: float, height: float, stroke: float, z: float, center: tuple[float, float], color: Color) -> None:
    """Roman numeral on a dial, its top pointing outwards at clock angle theta."""
    widths = [_GLYPHS[ch][0] * height for ch in text]
    gap = 0.14 * height
    total = sum(widths) + gap * (len(text) - 1)
    R = _rz(-theta)[:2, :2]
    base = np.asarray(center) + rho * _dir(theta)
    x = -total / 2.0
    for ch, w in zip(text, widths):
        xc = x + w / 2.0
        for (a, b) in _GLYPHS[ch][1]:
            pa = base + R @ np.array([xc + a[0] * height, a[1] * height])
            pb = base + R @ np.array([xc + b[0] * height, b[1] * height])
            P.add("markers", _flat_bar(tuple(pa), tuple(pb), stroke, z), color)
        x += w + gap


def _hand(P: _Parts, name: str, theta: float, length: float, width: float, tail: float, z: float, center: tuple[float, float], color: Color, tip: str | None = None) -> None:
    """One clock hand (thin box, optional 'diamond'/'disc'/'arrow' tip) at clock angle theta."""
    R = _rz(-theta)
    cx, cy = center
    parts = [_box((width, length + tail, 0.002), (0, (length - tail) / 2.0, 0))]
    if tip == "diamond":
        parts.append(_box((width * 2.6, width * 2.6, 0.002), (0, 0.72 * length, 0), _rz(45)))
    elif tip == "disc":
        parts.append(_cyl(width * 2.8, 0.002, (0, 0.74 * length, 0), "z", 16))
    elif tip == "arrow":
        parts.append(_cyl(width * 2.2, 0.002, (0, 0.92 * length, 0), "z", 3, rot=_rz(90)))
    for m in parts:
        m.apply_transform(R)
        m.apply_translation([cx, cy, z])
        P.add(name, m, color)


def _dial(
    P: _Parts,
    r: float,
    zf: float,
    hm: tuple[int, int, int | None],
    *,
    face: Color | None,
    ink: Color,
    hands: Color,
    style: str = "bars",
    tip: str | None = None,
    second_col: Color = (200, 30, 30),
    second_tip: str | None = None,
    center: tuple[float, float] = (0.0, 0.0),
    ticks60: bool = False,
    sections: int = 48,
) -> float:
    """Dial face (front at z = zf), 12 markers, hour/minute(/second) hands showing
    hm = (hour, minute, second or None); returns the z of the hands' front."""
    cx, cy = center
    if face is not None:
        P.add("dial", _cyl(r, 0.004, (cx, cy, zf - 0.002), "z", sections), face)
    zm = zf + 0.001
    for k in range(12):
        th = 30.0 * k
        d = _dir(th)
        big = k % 3 == 0
        if style == "bars":
            L, W = (0.16 * r, 0.05 * r) if big else (0.09 * r, 0.022 * r)
            offs = (-0.045 * r, 0.045 * r) if k == 0 else (0.0,)
            for o in offs:
                p = np.array([cx, cy]) + (0.9 * r - L / 2) * d + o * np.array([d[1], -d[0]])
                P.add("markers", _box((W, L, 0.002), (p[0], p[1], zm), _rz(-th)), ink)
        elif style == "dots":
            rr = 0.055 * r if big else 0.03 * r
            if k == 0:
                for o in (-0.06 * r, 0.06 * r):
                    p = np.array([cx, cy]) + 0.85 * r * d + o * np.array([1.0, 0.0])
                    P.add("markers", _cyl(rr, 0.002, (p[0], p[1], zm), "z", 12), ink)
            else:
                p = np.array([cx, cy]) + 0.85 * r * d
                P.add("markers", _cyl(rr, 0.002, (p[0], p[1], zm), "z", 12), ink)
        elif style == "roman":
            _numeral(P, _ROMAN[12 if k == 0 else k], th, 0.78 * r, 0.17 * r, 0.028 * r, zm, center, ink)
        else:
            raise ValueError(style)
    if ticks60:
        for k in range(60):
            if k % 5 == 0:
                continue
            d = _dir(6.0 * k)
            p = np.array([cx, cy]) + 0.95 * r * d
            P.add("markers", _box((0.01 * r, 0.05 * r, 0.002), (p[0], p[1], zm), _rz(-6.0 * k)), ink)
    h, m, s = hm
    _hand(P, "hand_hour", 30.0 * (h % 12) + 0.5 * m, 0.52 * r, 0.055 * r, 0.12 * r, zf + 0.004, center, hands, tip)
    _hand(P, "hand_minute", 6.0 * m + (0.1 * s if s else 0.0), 0.82 * r, 0.035 * r, 0.15 * r, zf + 0.007, center, hands, tip if tip == "diamond" else None)
    ztop = zf + 0.008
    if s is not None:
        _hand(P, "hand_second", 6.0 * s, 0.9 * r, 0.012 * r, 0.22 * r, zf + 0.010, center, second_col, second_tip)
        ztop = zf + 0.011
    P.add("hand_cap", _cyl(0.04 * r, 0.004, (cx, cy, ztop + 0.001), "z", 16), hands if s is None else second_col)
    return ztop + 0.003


def _seven_segment(P: _Parts, text: str, center: Vec, height: float, z: float, color: Color) -> None:
    """Seven-segment digits (and ':') centred at `center`, facing +z."""
    w = height * 0.5
    t = height * 0.12
    adv = w + height * 0.28
    n_digits = sum(ch.isdigit() for ch in text)
    total = n_digits * adv + (len(text) - n_digits) * adv * 0.45
    x = center[0] - total / 2.0
    y0 = center[1]
    for ch in text:
        if ch == ":":
            cxp = x + adv * 0.2
            for dy in (-0.22 * height, 0.22 * height):
                P.add("display", _box((t, t, 0.003), (cxp, y0 + dy, z)), color)
            x += adv * 0.45
            continue
        cxd = x + w / 2.0
        seg = {
            "a": ((cxd, y0 + height / 2), (w - t, t)), "d": ((cxd, y0 - height / 2), (w - t, t)),
            "g": ((cxd, y0), (w - t, t)),
            "b": ((cxd + w / 2, y0 + height / 4), (t, height / 2 - t)), "c": ((cxd + w / 2, y0 - height / 4), (t, height / 2 - t)),
            "e": ((cxd - w / 2, y0 - height / 4), (t, height / 2 - t)), "f": ((cxd - w / 2, y0 + height / 4), (t, height / 2 - t)),
        }
        for key in _SEVEN[ch]:
            (px, py), (sx, sy) = seg[key]
            P.add("display", _box((sx, sy, 0.003), (px, py, z)), color)
        x += adv


# --------------------------------------------------------------------------------------------
# Clocks
# --------------------------------------------------------------------------------------------

BLACK = (22, 22, 24)
WHITE = (245, 245, 242)
CREAM = (240, 228, 198)
BRASS = (196, 158, 62)
GOLD = (214, 178, 60)
CHROME = (205, 207, 212)
RED = (200, 30, 32)
GLASS = (45, 55, 68)


def _clock_round(P: _Parts) -> str:
    """0: round office/station wall clock, black rim, minute track, red seconds hand."""
    P.add("case", _cyl(0.150, 0.040, (0, 0, 0), "z", 48), (235, 235, 230))
    P.add("rim", _ring(0.148, 0.166, 0.052, (0, 0, 0.001), "z", 48), BLACK)
    _dial(P, 0.148, 0.0205, (10, 8, 37), face=WHITE, ink=BLACK, hands=BLACK, style="bars", ticks60=True, second_tip="disc")
    P.add("back", _box((0.03, 0.02, 0.008), (0, 0.12, -0.024)), (60, 60, 60))
    P.add("back", _box((0.062, 0.03, 0.014), (0.025, -0.02, -0.026)), (60, 60, 60))
    return "wall"


def _clock_square(P: _Parts) -> str:
    """1: square walnut wall clock with recessed cream dial, dot markers, arrow hands."""
    wood, o, b = (112, 70, 38), 0.30, 0.032
    for (sx, sy, px, py) in [(o, b, 0, (o - b) / 2), (o, b, 0, -(o - b) / 2), (b, o - 2 * b, (o - b) / 2, 0), (b, o - 2 * b, -(o - b) / 2, 0)]:
        P.add("case", _box((sx, sy, 0.05), (px, py, 0)), wood)
    P.add("case", _box((o - 2 * b, o - 2 * b, 0.012), (0, 0, -0.019)), (80, 50, 28))
    P.add("dial", _box((o - 2 * b, o - 2 * b, 0.004), (0, 0, 0.010)), CREAM)
    P.add("markers", _ring(0.112, 0.116, 0.002, (0, 0, 0.0125), "z", 48), (80, 50, 28))
    for sx in (-1, 1):
        for sy in (-1, 1):
            P.add("trim", _cyl(0.009, 0.004, (sx * (o / 2 - b / 2), sy * (o / 2 - b / 2), 0.026), "z", 12), BRASS)
    _dial(P, 0.105, 0.012, (3, 40, None), face=None, ink=(70, 40, 20), hands=(50, 30, 16), style="dots", tip="arrow")
    return "wall"


def _clock_octagon(P: _Parts) -> str:
    """2: octagonal schoolhouse clock with drop box and pendulum window."""
    oak = (172, 118, 58)
    P.add("case", _cyl(0.185, 0.05, (0, 0, 0), "z", 8, rot=_rz(22.5)), oak)
    P.add("case", _prism([(-0.085, -0.14), (0.085, -0.14), (0.085, -0.265), (0.0, -0.31), (-0.085, -0.265)], 0.044), (150, 100, 48))
    P.add("window", _box((0.09, 0.07, 0.004), (0, -0.215, 0.022)), GLASS)
    P.add("pendulum", _box((0.004, 0.05, 0.002), (0, -0.20, 0.025)), BRASS)
    P.add("pendulum", _cyl(0.02, 0.003, (0.0, -0.225, 0.0255), "z", 16), BRASS)
    P.add("bezel", _ring(0.125, 0.142, 0.02, (0, 0, 0.03), "z", 40), BRASS)
    _dial(P, 0.126, 0.034, (7, 25, None), face=(250, 246, 232), ink=BLACK, hands=BLACK, style="roman", tip="diamond", sections=40)
    P.add("case", _box((0.03, 0.015, 0.01), (0, 0.16, -0.03)), (90, 60, 30))
    return "wall"


def _clock_alarm(P: _Parts) -> str:
    """3: twin-bell alarm clock on two legs, with alarm hand and winding keys at the back."""
    body, yc, rb = (204, 32, 36), 0.12, 0.085
    P.add("case", _cyl(rb, 0.05, (0, yc, 0), "z", 40), body)
    P.add("bezel", _torus(rb, 0.007, (0, yc, 0.025), "z", 40, 6), CHROME)
    _dial(P, 0.078, 0.027, (6, 50, 12), face=WHITE, ink=BLACK, hands=BLACK, style="bars", second_col=(30, 30, 30), center=(0.0, yc))
    _hand(P, "hand_alarm", 30.0 * 7, 0.55 * 0.078, 0.02 * 0.078, 0.05 * 0.078, 0.027 + 0.0025, (0.0, yc), GOLD, "arrow")
    bell = [(0.046, 0.0), (0.045, 0.008), (0.040, 0.022), (0.028, 0.035), (0.012, 0.041), (0.0, 0.042)]
    for sx in (-1, 1):
        u = np.array([sx * math.sin(math.radians(38)), math.cos(math.radians(38)), 0.0])
        base = np.array([0, yc, 0]) + u * (rb - 0.005)
        P.add("bells", _revolve(bell, base, u, 20), CHROME)
        P.add("bells", _seg(np.array([0, yc, 0]) + u * 0.06, base + u * 0.03, 0.004, 6), CHROME)
        foot = np.array([sx * 0.085, 0.012, 0.0])
        top = np.array([0, yc, 0]) + 0.07 * np.array([sx * math.sin(math.radians(145)), math.cos(math.radians(145)), 0.0])
        P.add("legs", _seg(top, foot, 0.006, 8), CHROME)
        P.add("legs", _ell((0.013, 0.012, 0.013), foot, (6, 10)), CHROME)
    P.add("hammer", _seg((0, yc + rb - 0.005, 0.0), (0, yc + rb + 0.055, 0.0), 0.0035, 6), CHROME)
    P.add("hammer", _ell((0.008, 0.008, 0.008), (0, yc + rb + 0.055, 0.0), (6, 8)), CHROME)
    for x, w in ((-0.035, 0.03), (0.04, 0.022)):  # two winding keys of different size, at the back
        P.add("keys", _cyl(0.005, 0.03, (x, yc - 0.01, -0.04), "z", 8), CHROME)
        P.add("keys", _box((w, 0.016, 0.004), (x, yc - 0.01, -0.056)), CHROME)
    P.add("keys", _cyl(0.009, 0.01, (0.0, yc + 0.035, -0.03), "z", 12), BLACK)
    return "floor"


def _clock_mantel(P: _Parts) -> str:
    """4: 'Napoleon hat' mantel clock on a plinth with brass bun feet."""
    wood = (104, 40, 26)
    xs = np.linspace(0.19, -0.19, 25)
    top = [(x, 0.04 + 0.07 + 0.06 * (1 - (x / 0.19) ** 2) + 0.08 * math.exp(-((x / 0.07) ** 2))) for x in xs]
    P.add("case", _prism([(-0.19, 0.04), (0.19, 0.04)] + top, 0.11), wood)
    P.add("case", _box((0.42, 0.03, 0.135), (0, 0.025, 0)), (70, 28, 18))
    for sx in (-1, 1):
        for sz in (-1, 1):
            P.add("feet", _ell((0.014, 0.01, 0.014), (sx * 0.18, 0.01, sz * 0.05), (6, 10)), BRASS)
    c = (0.0, 0.165)
    P.add("bezel", _torus(0.058, 0.006, (c[0], c[1], 0.057), "z", 36, 6), BRASS)
    _dial(P, 0.055, 0.058, (2, 5, None), face=CREAM, ink=BLACK, hands=BLACK, style="roman", tip="diamond", center=c, sections=36)
    P.add("trim", _box((0.3, 0.006, 0.004), (0, 0.075, 0.056)), BRASS)
    P.add("trim", _ell((0.012, 0.015, 0.012), (0, 0.262, 0), (6, 10)), BRASS)
    return "floor"


def _clock_longcase(P: _Parts) -> str:
    """5: grandfather (longcase) clock, ~1.95 m: plinth, base, trunk with pendulum window,
    arched hood with columns, arched brass dial with moon disc and finials."""
    wood, dark = (96, 54, 30), (70, 38, 20)
    P.add("case", _box((0.52, 0.10, 0.30), (0, 0.05, 0)), dark)
    P.add("case", _box((0.48, 0.35, 0.27), (0, 0.275, 0)), wood)
    P.add("case", _box((0.44, 0.03, 0.25), (0, 0.465, 0)), dark)
    P.add("case", _box((0.36, 0.82, 0.22), (0, 0.89, 0)), wood)
    P.add("case", _box((0.46, 0.04, 0.28), (0, 1.32, 0)), dark)
    arch = [(0.22 * math.cos(a), 1.70 + 0.22 * math.sin(a)) for a in np.linspace(0, math.pi, 17)]
    P.add("case", _prism([(-0.22, 1.34), (0.22, 1.34)] + arch[:-1] + [(-0.22, 1.70)], 0.27), wood)
    P.add("window", _box((0.2, 0.55, 0.004), (0, 0.92, 0.111)), GLASS)
    P.add("pendulum", _box((0.012, 0.40, 0.003), (0, 0.96, 0.1145)), BRASS)
    P.add("pendulum", _cyl(0.055, 0.006, (0, 0.76, 0.116), "z", 24), BRASS)
    darch = [(0.155 * math.cos(a), 1.66 + 0.155 * math.sin(a)) for a in np.linspace(0, math.pi, 17)]
    P.add("dial_plate", _prism([(-0.155, 1.37), (0.155, 1.37)] + darch[:-1] + [(-0.155, 1.66)], 0.004, offset=(0, 0, 0.137)), BRASS)
    P.add("moon", _cyl(0.075, 0.003, (0, 1.70, 0.1395), "z", 24), (30, 50, 120))
    P.add("moon", _cyl(0.02, 0.002, (0.035, 1.73, 0.1415), "z", 16), (240, 220, 120))
    _dial(P, 0.135, 0.143, (11, 53, None), face=(228, 228, 220), ink=BLACK, hands=BLACK, style="roman", tip="diamond", center=(0.0, 1.51))
    for sx in (-1, 1):
        P.add("columns", _cyl(0.016, 0.36, (sx * 0.2, 1.52, 0.12), "y", 12), BRASS)
        P.add("finials", _ell((0.025, 0.025, 0.025), (sx * 0.19, 1.83, 0), (8, 10)), BRASS)
        P.add("finials", _cyl(0.02, 0.03, (sx * 0.19, 1.79, 0), "y", 10), BRASS)
    P.add("finials", _ell((0.03, 0.03, 0.03), (0, 1.95, 0), (8, 10)), BRASS)
    P.add("finials", _cyl(0.03, 0.03, (0, 1.915, 0), "y", 10), BRASS)
    return "floor"


def _clock_cuckoo(P: _Parts) -> str:
    """6: Black-Forest cuckoo clock: gabled house, overhanging roof, carved leaves and bird,
    bird door, pendulum leaf and two pine-cone weights on chains (at different heights)."""
    wood, roof, leaf = (92, 56, 30), (150, 96, 52), (60, 112, 48)
    P.add("case", _prism([(-0.12, 0.0), (0.12, 0.0), (0.12, 0.18), (0.0, 0.26), (-0.12, 0.18)], 0.13), wood)
    slope = math.degrees(math.atan2(0.08, 0.12))
    L = math.hypot(0.12, 0.08) + 0.05
    for sx in (-1, 1):
        c = np.array([sx * 0.06, 0.22]) + np.array([sx * math.cos(math.radians(slope)), -math.sin(math.radians(slope))]) * 0.022
        n = np.array([sx * math.sin(math.radians(slope)), math.cos(math.radians(slope))]) * 0.008
        P.add("roof", _box((L, 0.012, 0.17), (c[0] + n[0], c[1] + n[1], 0.0), _rz(-sx * slope)), roof)
    for k, a in enumerate((-50, -25, 0, 25, 50)):
        d = _dir(a)
        P.add("leaves", _ell((0.012, 0.035, 0.006), (d[0] * 0.03, 0.265 + d[1] * 0.03, 0.07), (6, 8), rot=_rz(-a)), leaf)
    P.add("bird", _ell((0.018, 0.012, 0.012), (0.0, 0.30, 0.07), (6, 10)), (110, 80, 50))
    P.add("bird", _ell((0.008, 0.008, 0.008), (0.017, 0.31, 0.07), (6, 8)), (110, 80, 50))
    P.add("door", _box((0.04, 0.05, 0.004), (0, 0.2, 0.067)), (30, 20, 12))
    P.add("door", _box((0.004, 0.05, 0.04), (-0.02, 0.2, 0.087)), roof)  # door swung open
    P.add("bird", _ell((0.012, 0.01, 0.02), (0.0, 0.2, 0.08), (6, 8)), (240, 200, 40))
    P.add("bird", _cyl(0.004, 0.012, (0.0, 0.2, 0.104), "z", 6), (230, 120, 20))
    _dial(P, 0.06, 0.069, (8, 17, None), face=CREAM, ink=BLACK, hands=BLACK, style="roman", tip="diamond", center=(0.0, 0.095), sections=32)
    P.add("pendulum", _box((0.006, 0.1, 0.003), (0, -0.05, 0.03)), (200, 170, 90))
    P.add("pendulum", _ell((0.03, 0.04, 0.005), (0, -0.1, 0.03), (6, 10)), leaf)
    for x, y in ((-0.06, -0.085), (0.06, -0.13)):
        P.add("chains", _seg((x, 0.0, 0.0), (x, y + 0.04, 0.0), 0.002, 4), (200, 170, 90))
        P.add("weights", _ell((0.016, 0.04, 0.016), (x, y, 0.0), (6, 10)), (120, 72, 34))
    return "wall"


def _clock_pocket(P: _Parts) -> str:
    """7: giant pocket-watch wall clock: gold case, crown, bow ring, chain, sub-seconds dial."""
    P.add("case", _cyl(0.14, 0.03, (0, 0, 0), "z", 48), GOLD)
    P.add("bezel", _torus(0.14, 0.008, (0, 0, 0.015), "z", 48, 6), GOLD)
    _dial(P, 0.132, 0.018, (1, 50, None), face=WHITE, ink=BLACK, hands=(30, 42, 120), style="roman", tip="diamond")
    P.add("subdial", _ring(0.024, 0.027, 0.002, (0, -0.068, 0.019), "z", 24), BLACK)
    _hand(P, "hand_second", 6.0 * 12, 0.022, 0.003, 0.004, 0.0215, (0.0, -0.068), (30, 42, 120))
    P.add("crown", _cyl(0.011, 0.03, (0, 0.15, 0), "y", 12), GOLD)
    P.add("crown", _cyl(0.02, 0.022, (0, 0.175, 0), "y", 16), (190, 150, 45))
    P.add("bow", _torus(0.04, 0.006, (0, 0.18, 0), "z", 28, 6), GOLD)
    for i in range(7):
        c = (0.04 + 0.026 * i, 0.215 - 0.006 * i ** 1.4, 0.0)
        P.add("chain", _torus(0.012, 0.0028, c, "z" if i % 2 == 0 else "x", 12, 4), GOLD)
    return "wall"


def _clock_sunburst(P: _Parts) -> str:
    """8: mid-century sunburst wall clock: gilt rays of two lengths with bead tips, navy dial."""
    ray = (210, 170, 70)
    for k in range(24):
        th = 15.0 * k + 7.5
        d = _dir(th)
        long = k % 2 == 0
        r1 = 0.228 if long else 0.175
        p = (0.1 + r1) / 2 * d
        P.add("rays", _box((0.011 if long else 0.007, r1 - 0.1, 0.006), (p[0], p[1], -0.005), _rz(-th)), ray)
        if long:
            q = (r1 + 0.008) * d
            P.add("rays", _cyl(0.012, 0.008, (q[0], q[1], -0.005), "z", 12), ray)
    P.add("case", _cyl(0.105, 0.03, (0, 0, -0.002), "z", 40), ray)
    P.add("bezel", _torus(0.094, 0.007, (0, 0, 0.013), "z", 40, 6), (230, 200, 90))
    _dial(P, 0.09, 0.0145, (4, 20, None), face=(22, 34, 78), ink=(230, 200, 90), hands=(230, 200, 90), style="dots", sections=40)
    return "wall"


def _clock_digital(P: _Parts) -> str:
    """9: digital alarm clock: rounded block, dark display with seven-segment '10:37',
    snooze bar and buttons on top, power cord at the back right."""
    body = (238, 238, 240)
    P.add("case", _loft([(-0.04, 0.006, 0.094, 0.105), (0.02, 0.006, 0.1, 0.11), (0.04, 0.008, 0.098, 0.108)], "z", k=24, power=6.0), body)
    P.add("screen", _box((0.18, 0.062, 0.003), (0, 0.055, 0.0405)), (24, 24, 30))
    _seven_segment(P, "10:37", (0.0, 0.055, 0.0), 0.04, 0.0435, (255, 48, 40))
    P.add("display", _cyl(0.0025, 0.003, (0.076, 0.034, 0.0435), "z", 8), (255, 48, 40))  # PM dot
    P.add("buttons", _box((0.12, 0.01, 0.03), (0, 0.103, 0.0)), (90, 90, 96))
    for x in (-0.08, 0.08):
        P.add("buttons", _cyl(0.007, 0.008, (x, 0.1, -0.02), "y", 12), (90, 90, 96))
    for x in (-0.09, 0.09):
        P.add("feet", _box((0.03, 0.006, 0.06), (x, 0.003, 0.0)), BLACK)
    P.add("cord", _seg((0.075, 0.02, -0.038), (0.082, 0.012, -0.085), 0.0035, 6), BLACK)
    P.add("back", _box((0.1, 0.04, 0.003), (-0.03, 0.05, -0.0405)), (200, 200, 204))
    return "floor"


_CLOCKS: list[Callable[[_Parts], str]] = [
    _clock_round, _clock_square, _clock_octagon, _clock_alarm, _clock_mantel,
    _clock_longcase, _clock_cuckoo, _clock_pocket, _clock_sunburst, _clock_digital,
]
CLOCK_NAMES = ["round wall", "square wall", "octagonal schoolhouse", "twin-bell alarm", "mantel", "longcase", "cuckoo", "pocket watch", "sunburst", "digital alarm"]
STANDING_CLOCKS = frozenset({3, 4, 5, 9})


def make_clock(variant: int) -> trimesh.Scene:
    """Clock model `variant` (0..9) as a trimesh Scene; dial faces +z, +y up, metres."""
    if not 0 <= variant < N_VARIANTS:
        raise ValueError(f"clock variant must be in 0..{N_VARIANTS - 1}, got {variant}")
    P = _Parts()
    anchor = _CLOCKS[variant](P)
    return P.scene(anchor)


# --------------------------------------------------------------------------------------------
# Motorcycle parts (built with the rear axle at z = 0 and the front axle at z = wheelbase)
# --------------------------------------------------------------------------------------------

TIRE = (28, 28, 30)
LENS = (255, 246, 205)
TAIL = (220, 20, 24)


def _wheel(P: _Parts, z: float, r: float, width: float, tread: float, *, rim: Color, hub: Color, style: str = "spokes", n: int = 24,
           discs: Sequence[int] = (), knobby: bool = False, x: float = 0.0) -> float:
    """Wheel with its axle on the x axis at (x, r, z), touching y = 0. `tread` is the tyre's
    radial height. Returns the rim radius."""
    c = np.array([x, r, z])
    P.add("tire", _torus(r - tread, tread, c, "x", 32, 8, axial_scale=width / (2 * tread)), TIRE)
    if knobby:
        for k in range(28):
            a = 2 * math.pi * k / 28
            u = np.array([0.0, math.sin(a), math.cos(a)])
            P.add("tire", _box((width * 0.85, 0.016, 0.03), c + u * (r - 0.01), _rx(-math.degrees(a))), TIRE)
    rr = r - 2 * tread
    P.add("rim", _ring(rr - 0.018, rr + 0.006, width * 0.55, c, "x", 32), rim)
    hub_len = width * 0.8 + 0.03
    P.add("hub", _cyl(0.045, hub_len, c, "x", 12), hub)
    if style == "spokes":
        for k in range(n):
            a = 2 * math.pi * (k + 0.5 * (k % 2)) / n
            u = np.array([0.0, math.sin(a), math.cos(a)])
            side = 1 if k % 2 else -1
            P.add("spokes", _seg(c + np.array([side * hub_len * 0.4, 0, 0]) + 0.04 * u, c + (rr - 0.016) * u, 0.0025, 3), hub)
    elif style == "cast":
        for k in range(n):
            a = 2 * math.pi * k / n
            u = np.array([0.0, math.sin(a), math.cos(a)])
            p = c + u * (rr - 0.01 + 0.04) / 2
            P.add("spokes", _box((0.02, rr - 0.05, 0.026), p, _rx(-math.degrees(a) + 90)), rim)
    elif style == "disc":
        P.add("spokes", _cyl(rr - 0.01, width * 0.35, c, "x", 24), rim)
        P.add("hub", _cyl(0.05, width * 0.45, c, "x", 10), hub)
    for sx in discs:
        P.add("brakes", _cyl(min(0.16, rr - 0.03), 0.006, c + np.array([sx * (width * 0.35 + 0.01), 0, 0]), "x", 24), (150, 150, 156))
        P.add("brakes", _box((0.03, 0.07, 0.05), c + np.array([sx * (width * 0.35 + 0.03), 0.1, -0.08]), _rx(-40)), (40, 40, 44))
    return rr


def _fork(P: _Parts, axle: np.ndarray, rake: float, length: float, half_x: float, *, lower: Color, upper: Color, r: float = 0.024, clamp: Color = BLACK) -> tuple[np.ndarray, np.ndarray]:
    """Telescopic fork from the front axle up along the rake angle (degrees from vertical).
    Returns (top-clamp centre, unit fork direction)."""
    d = np.array([0.0, math.cos(math.radians(rake)), -math.sin(math.radians(rake))])
    mid = axle + d * length * 0.45
    top = axle + d * length
    for sx in (-1, 1):
        o = np.array([sx * half_x, 0, 0])
        P.add("fork", _seg(axle + o, mid + o, r * 1.25, 10), lower)
        P.add("fork", _seg(mid + o, top + o, r, 10), upper)
    for t in (0.0, -0.13):
        P.add("fork", _box((2 * half_x + 0.07, 0.035, 0.07), top + d * (t - 0.01), _rx(rake)), clamp)
    return top, d


def _bars(P: _Parts, top: np.ndarray, half_w: float, rise: float, back: float, *, color: Color, drop: float = 0.0, riser: float = 0.05) -> list[np.ndarray]:
    """Handlebar from the top clamp: risers, bar out to +-half_w, grips. Returns the two bar ends."""
    ends = []
    for sx in (-1, 1):
        base = top + np.array([sx * 0.05, 0.0, 0.0])
        rtop = base + np.array([0.0, riser, 0.0])
        if riser > 0:
            P.add("handlebar", _seg(base, rtop, 0.014, 8), color)
        end = rtop + np.array([sx * (half_w - 0.05), rise - drop, -back])
        mid = rtop + np.array([sx * (half_w - 0.05) * 0.55, (rise - drop) * 0.85, -back * 0.35])
        P.add("handlebar", _seg(rtop, mid, 0.012, 8), color)
        P.add("handlebar", _seg(mid, end, 0.012, 8), color)
        grip = end + np.array([sx * 0.1, 0.0, -0.02])
        P.add("grips", _seg(end, grip, 0.017, 8), BLACK)
        P.add("grips", _box((0.02, 0.012, 0.12), end + np.array([sx * 0.05, -0.01, 0.06]), _ry(sx * 15)), (60, 60, 64))  # levers
        ends.append(grip)
    return ends


def _mirror(P: _Parts, base: np.ndarray, sx: int, *, color: Color = BLACK, height: float = 0.14, round_: bool = True) -> None:
    """Mirror on a stalk, on side sx (+1 left, -1 right)."""
    head = base + np.array([sx * 0.06, height, 0.02])
    P.add("mirrors", _seg(base, head, 0.006, 6), color)
    if round_:
        P.add("mirrors", _cyl(0.045, 0.02, head + np.array([0, 0.02, 0]), "z", 16), color)
    else:
        P.add("mirrors", _ell((0.06, 0.035, 0.012), head + np.array([sx * 0.02, 0.02, 0]), (6, 10)), color)


def _headlight(P: _Parts, pos: Vec, r: float, *, shell: Color = CHROME, depth: float = 0.09, lens: Color = LENS) -> None:
    """Round headlight facing +z centred at pos."""
    p = np.asarray(pos, dtype=np.float64)
    P.add("headlight", _cyl(r, depth, p, "z", 20), shell)
    P.add("headlight", _cyl(r * 0.86, 0.01, p + np.array([0, 0, depth / 2 + 0.002]), "z", 20), lens)


def _taillight(P: _Parts, pos: Vec, size: Vec = (0.1, 0.045, 0.03)) -> None:
    P.add("taillight", _box(size, pos), TAIL)


def _kickstand(P: _Parts, pivot: Vec, color: Color = BLACK) -> None:
    """Side stand on the rider's left (+x), swung down to the ground."""
    p = np.asarray(pivot, dtype=np.float64)
    foot = np.array([p[0] + 0.13, 0.012, p[2] - 0.14])
    P.add("kickstand", _seg(p, foot, 0.011, 8), color)
    P.add("kickstand", _box((0.05, 0.012, 0.06), foot + np.array([0, -0.004, 0])), color)


def _chain(P: _Parts, front: Vec, rear: Vec, r_front: float, r_rear: float, x: float, color: Color = (70, 70, 74)) -> None:
    """Drive chain and sprockets on side x (normally the left, +x)."""
    f = np.array([x, front[1], front[2]])
    b = np.array([x, rear[1], rear[2]])
    P.add("chain", _cyl(r_rear, 0.01, b, "x", 20), (150, 150, 155))
    P.add("chain", _cyl(r_front, 0.01, f, "x", 12), (150, 150, 155))
    P.add("chain", _seg(f + [0, r_front, 0], b + [0, r_rear, 0], 0.007, 4), color)
    P.add("chain", _seg(f - [0, r_front, 0], b - [0, r_rear, 0], 0.007, 4), color)


def _swingarm(P: _Parts, pivot: Vec, axle_z: float, axle_y: float, half_x: float, color: Color, r: float = 0.025, sides: Sequence[int] = (-1, 1)) -> None:
    for sx in sides:
        P.add("swingarm", _seg((sx * half_x, pivot[1], pivot[2]), (sx * half_x, axle_y, axle_z), r, 8), color)


def _pegs(P: _Parts, pos: Vec, half_x: float = 0.17) -> None:
    p = np.asarray(pos, dtype=np.float64)
    for sx in (-1, 1):
        P.add("pegs", _seg(p + [sx * (half_x - 0.07), 0, 0], p + [sx * half_x, 0, 0], 0.012, 6), (60, 60, 64))


def _vtwin(P: _Parts, crank: Vec, color: Color, fins: Color, *, size: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Air-cooled 45-degree V-twin: crankcase and two finned cylinders. Returns the two head
    positions (front, rear)."""
    c = np.asarray(crank, dtype=np.float64)
    P.add("engine", _box((0.22 * size, 0.2 * size, 0.34 * size), c), color)
    heads = []
    for ang in (22.5, -22.5):
        u = np.array([0.0, math.cos(math.radians(ang)), math.sin(math.radians(ang))])
        b = c + np.array([0, 0.08 * size, 0.07 * size * np.sign(ang)])
        P.add("engine", _seg(b, b + u * 0.25 * size, 0.05 * size, 12), color)
        for k in range(5):
            P.add("engine", _cyl(0.075 * size, 0.014, b + u * (0.06 + 0.04 * k) * size, u, 12), fins)
        h = b + u * 0.27 * size
        P.add("engine", _box((0.15 * size, 0.06 * size, 0.15 * size), h, _rx(-ang)), fins)
        heads.append(h)
    return heads[0], heads[1]


def _boxer(P: _Parts, crank: Vec, color: Color, fins: Color) -> list[np.ndarray]:
    """Flat-twin: crankcase with cylinders sticking out to both sides. Returns head centres."""
    c = np.asarray(crank, dtype=np.float64)
    P.add("engine", _box((0.26, 0.26, 0.38), c), color)
    heads = []
    for sx in (-1, 1):
        a = c + np.array([sx * 0.12, 0.05, 0.12])
        b = a + np.array([sx * 0.2, 0.03, 0.01])
        P.add("engine", _seg(a, b, 0.055, 12), color)
        for k in range(4):
            P.add("engine", _cyl(0.075, 0.012, a + (b - a) * (0.25 + 0.2 * k), "x", 12), fins)
        P.add("engine", _box((0.06, 0.14, 0.15), b + np.array([sx * 0.03, 0, 0])), fins)
        heads.append(b + np.array([sx * 0.03, 0, 0]))
    return heads


def _muffler(P: _Parts, pipe: Sequence[Vec], can0: Vec, can1: Vec, r_pipe: float, r_can: float, color: Color, end: Color = (50, 50, 54)) -> None:
    """Exhaust header (polyline) ending in a silencer can from can0 to can1."""
    for m in _polyline(pipe, r_pipe, 8):
        P.add("exhaust", m, color)
    P.add("exhaust", _seg(can0, can1, r_can, 14), color)
    d = np.subtract(can1, can0)
    d = d / np.linalg.norm(d)
    P.add("exhaust", _cyl(r_can * 0.7, 0.012, np.asarray(can1) + d * 0.004, d, 12), end)


# --------------------------------------------------------------------------------------------
# Motorcycles
# --------------------------------------------------------------------------------------------


def _moto_sport(P: _Parts) -> None:
    """0: sport bike: full fairing with twin headlights, smoked screen, clip-ons, high tail,
    cast wheels, inline-four, side exit can on the right."""
    main, white, frame = (204, 22, 34), (240, 240, 240), (160, 160, 166)
    wb = 1.40
    _wheel(P, 0.0, 0.31, 0.19, 0.09, rim=BLACK, hub=BLACK, style="cast", n=5, discs=(-1,))
    _wheel(P, wb, 0.31, 0.12, 0.085, rim=BLACK, hub=BLACK, style="cast", n=5, discs=(-1, 1))
    top, d = _fork(P, np.array([0, 0.31, wb]), 24, 0.74, 0.1, lower=(210, 170, 50), upper=(40, 40, 40))
    _bars(P, top + d * -0.06, 0.33, -0.04, 0.1, color=BLACK, riser=0.0)
    P.add("engine", _box((0.36, 0.3, 0.36), (0, 0.42, 0.78)), (60, 60, 64))
    P.add("frame", _seg((0.15, 0.93, 1.08), (0.15, 0.55, 0.55), 0.03, 8), frame)
    P.add("frame", _seg((-0.15, 0.93, 1.08), (-0.15, 0.55, 0.55), 0.03, 8), frame)
    P.add("fairing", _loft([(1.62, 0.80, 0.87, 0.05), (1.54, 0.70, 0.97, 0.15), (1.40, 0.67, 1.02, 0.21), (1.22, 0.60, 1.00, 0.23), (1.05, 0.50, 0.93, 0.23), (0.92, 0.46, 0.82, 0.21)]), main)
    P.add("fairing", _loft([(1.07, 0.24, 0.64, 0.205), (0.86, 0.2, 0.62, 0.215), (0.64, 0.22, 0.56, 0.19), (0.52, 0.3, 0.5, 0.12)]), white)
    P.add("windscreen", _box((0.3, 0.006, 0.3), (0, 1.06, 1.37), _rx(28)), (70, 80, 95))
    P.add("tank", _loft([(1.02, 0.80, 0.99, 0.17), (0.86, 0.80, 1.02, 0.19), (0.70, 0.78, 0.96, 0.17), (0.58, 0.78, 0.86, 0.13)]), main)
    P.add("seat", _loft([(0.62, 0.80, 0.86, 0.13), (0.34, 0.80, 0.87, 0.13)]), BLACK)
    P.add("tail", _loft([(0.64, 0.64, 0.82, 0.15), (0.36, 0.70, 0.85, 0.14), (0.10, 0.80, 0.95, 0.10), (-0.12, 0.87, 0.97, 0.045)]), white)
    P.add("tail", _loft([(0.30, 0.85, 0.9, 0.11), (0.10, 0.9, 0.965, 0.08)]), main)
    for sx in (-1, 1):
        P.add("headlight", _ell((0.055, 0.028, 0.03), (sx * 0.075, 0.85, 1.565), (6, 10), rot=_rz(-sx * 12)), LENS)
        P.add("decals", _cyl(0.075, 0.004, (sx * 0.232, 0.76, 1.18), "x", 20), white)
        _mirror(P, np.array([sx * 0.2, 0.97, 1.3]), sx, height=0.06, round_=False)
    _taillight(P, (0, 0.92, -0.12), (0.06, 0.03, 0.02))
    _swingarm(P, (0, 0.42, 0.58), 0.0, 0.31, 0.125, frame, 0.03)
    _chain(P, (0, 0.35, 0.65), (0, 0.31, 0.0), 0.04, 0.1, 0.14)
    _muffler(P, [(-0.08, 0.28, 0.95), (-0.12, 0.22, 0.7), (-0.16, 0.38, 0.46)], (-0.16, 0.38, 0.46), (-0.19, 0.62, 0.06), 0.025, 0.058, (170, 170, 178))
    _pegs(P, (0, 0.46, 0.5))
    _kickstand(P, (0.15, 0.3, 0.58))


def _moto_cruiser(P: _Parts) -> None:
    """1: cruiser: long and low, raised pull-back bars, big chrome headlight with spot lamps,
    V-twin, teardrop tank, valanced fenders, twin pipes on the right, footboards."""
    body, leather = (128, 16, 28), (120, 80, 44)
    wb = 1.55
    _wheel(P, 0.0, 0.32, 0.2, 0.11, rim=CHROME, hub=CHROME, style="spokes", n=32)
    _wheel(P, wb, 0.33, 0.12, 0.10, rim=CHROME, hub=CHROME, style="spokes", n=32, discs=(1,))
    top, d = _fork(P, np.array([0, 0.33, wb]), 32, 0.82, 0.11, lower=CHROME, upper=CHROME, r=0.025, clamp=CHROME)
    _bars(P, top, 0.37, 0.08, 0.26, color=CHROME, riser=0.09)
    hl = np.array([0, 0.33, wb]) + d * 0.6 + np.array([0, 0, 0.12])
    _headlight(P, hl, 0.095)
    for sx in (-1, 1):
        _headlight(P, hl + np.array([sx * 0.17, -0.1, -0.02]), 0.05, depth=0.06)
        _mirror(P, top + np.array([sx * 0.25, 0.07, -0.08]), sx, color=CHROME, height=0.09)
    P.add("frame", _seg(top + d * -0.06, (0, 0.72, 0.4), 0.03, 8), BLACK)
    for sx in (-1, 1):
        P.add("frame", _polyline([top + d * -0.12 + [sx * 0.03, 0, 0], (sx * 0.08, 0.16, 1.0), (sx * 0.08, 0.16, 0.45), (sx * 0.08, 0.36, 0.4), (sx * 0.11, 0.32, 0.0)], 0.022, 8)[0], BLACK)
        for m in _polyline([(sx * 0.08, 0.16, 1.0), (sx * 0.08, 0.16, 0.45), (sx * 0.08, 0.36, 0.4), (sx * 0.12, 0.32, 0.0)], 0.022, 8):
            P.add("frame", m, BLACK)
        P.add("footboards", _box((0.11, 0.02, 0.26), (sx * 0.2, 0.27, 1.02)), BLACK)
    _vtwin(P, (0, 0.33, 0.75), (50, 50, 54), CHROME)
    P.add("engine", _cyl(0.09, 0.04, (-0.16, 0.6, 0.74), "x", 20), CHROME)  # air cleaner, right side
    P.add("engine", _ell((0.03, 0.09, 0.16), (0.14, 0.28, 0.5), (6, 12)), CHROME)  # primary cover, left side
    P.add("tank", _loft([(1.14, 0.88, 0.96, 0.08), (1.02, 0.83, 1.02, 0.16), (0.82, 0.8, 1.0, 0.17), (0.62, 0.78, 0.9, 0.12)]), body)
    P.add("seat", _loft([(0.64, 0.63, 0.71, 0.15), (0.42, 0.6, 0.72, 0.19), (0.3, 0.64, 0.8, 0.15), (0.12, 0.7, 0.8, 0.12), (0.0, 0.72, 0.79, 0.1)]), leather)
    P.add("fender", _arc((0.0, 0.32), 0.38, 25, 172, 0.014, 0.135, n=14), body)
    P.add("fender", _arc((wb, 0.33), 0.38, 25, 150, 0.012, 0.085, n=12), body)
    _muffler(P, [(-0.07, 0.62, 0.93), (-0.17, 0.3, 0.98), (-0.17, 0.22, 0.55)], (-0.17, 0.22, 0.55), (-0.18, 0.26, -0.3), 0.03, 0.045, CHROME)
    _muffler(P, [(-0.08, 0.58, 0.55), (-0.16, 0.38, 0.52)], (-0.16, 0.38, 0.52), (-0.18, 0.4, -0.28), 0.03, 0.045, CHROME)
    _taillight(P, (0, 0.66, -0.37), (0.08, 0.04, 0.03))
    _chain(P, (0, 0.3, 0.58), (0, 0.32, 0.0), 0.05, 0.14, 0.14, (40, 40, 44))
    _kickstand(P, (0.13, 0.2, 0.7))


def _moto_dirt(P: _Parts) -> None:
    """2: dirt bike: tall and thin, 21-inch knobbly front, long fork, beak fender, number
    plate with small lamp, high flat seat, high pipe on the right."""
    orange, white = (242, 104, 14), (246, 246, 246)
    wb = 1.48
    _wheel(P, 0.0, 0.34, 0.12, 0.1, rim=BLACK, hub=orange, style="spokes", n=28, discs=(-1,), knobby=True)
    _wheel(P, wb, 0.36, 0.09, 0.09, rim=BLACK, hub=orange, style="spokes", n=28, discs=(1,), knobby=True)
    top, d = _fork(P, np.array([0, 0.36, wb]), 27, 0.88, 0.095, lower=(30, 30, 30), upper=(210, 170, 50), r=0.026, clamp=orange)
    ends = _bars(P, top + d * 0.02, 0.34, 0.04, 0.05, color=(60, 60, 64), riser=0.05)
    for e in ends:
        P.add("handguards", _ell((0.035, 0.035, 0.08), e + np.array([0.0, 0.0, 0.07]), (6, 8)), orange)
    clamp_low = top + d * -0.14
    P.add("fender", _loft([(clamp_low[2] + 0.34, 0.9, 0.93, 0.045), (clamp_low[2] + 0.18, 0.93, 0.96, 0.085), (clamp_low[2] - 0.02, 0.93, 0.97, 0.09), (clamp_low[2] - 0.12, 0.9, 0.94, 0.06)]), white)
    P.add("plate", _box((0.24, 0.22, 0.02), top + d * -0.06 + np.array([0, 0.0, 0.08]), _rx(-27)), white)
    _headlight(P, top + d * -0.08 + np.array([0, 0.0, 0.1]), 0.035, shell=BLACK, depth=0.03)
    P.add("frame", _polyline([top + d * -0.05, (0, 0.98, 0.7), (0, 0.8, 0.42), (0, 0.48, 0.5)], 0.02, 8)[0], (40, 60, 140))
    for m in _polyline([top + d * -0.15, (0, 0.2, 0.95), (0, 0.15, 0.65), (0, 0.48, 0.5), (0, 0.8, 0.42), (0, 0.98, 0.7)], 0.02, 8):
        P.add("frame", m, (40, 60, 140))
    P.add("engine", _box((0.17, 0.24, 0.3), (0, 0.38, 0.72)), (60, 60, 64))
    P.add("engine", _seg((0, 0.48, 0.78), (0, 0.66, 0.84), 0.065, 12), (90, 90, 96))
    P.add("engine", _box((0.2, 0.03, 0.36), (0, 0.2, 0.74), _rx(-8)), BLACK)  # skid plate
    P.add("tank", _loft([(1.0, 0.9, 1.05, 0.1), (0.78, 0.93, 1.04, 0.12), (0.62, 0.93, 1.0, 0.1)]), orange)
    for sx in (-1, 1):
        P.add("shrouds", _loft([(1.04, 0.7, 1.04, 0.02), (0.85, 0.72, 1.02, 0.03), (0.72, 0.8, 0.98, 0.02)], x0=sx * 0.14), orange)
    P.add("seat", _loft([(0.95, 0.97, 1.03, 0.07), (0.72, 0.98, 1.05, 0.12), (0.12, 0.99, 1.05, 0.11), (-0.1, 1.0, 1.04, 0.08)]), BLACK)
    P.add("tail", _loft([(0.34, 0.86, 0.98, 0.15), (0.05, 0.9, 1.0, 0.11), (-0.42, 0.98, 1.01, 0.06)]), white)
    _taillight(P, (0, 0.97, -0.38), (0.05, 0.03, 0.03))
    _swingarm(P, (0, 0.48, 0.55), 0.0, 0.34, 0.1, (150, 150, 156), 0.022)
    P.add("frame", _seg((0, 0.4, 0.3), (0, 0.85, 0.45), 0.03, 8), (240, 200, 30))  # shock spring
    _chain(P, (0, 0.4, 0.62), (0, 0.34, 0.0), 0.035, 0.11, 0.1)
    _muffler(P, [(-0.03, 0.62, 0.9), (-0.09, 0.5, 0.95), (-0.13, 0.45, 0.7), (-0.14, 0.68, 0.42)], (-0.14, 0.68, 0.42), (-0.15, 0.86, -0.02), 0.022, 0.048, (190, 190, 196))
    _pegs(P, (0, 0.42, 0.52))
    _kickstand(P, (0.1, 0.38, 0.55))


def _moto_scooter(P: _Parts) -> None:
    """3: classic scooter: small disc wheels, leg shield, flat floor, bulbous rear body,
    headlight on the handlebar cowl, round mirrors, rear rack; engine and exhaust right."""
    mint, cream, leather = (142, 210, 188), (246, 238, 214), (116, 74, 42)
    wb = 1.30
    _wheel(P, 0.0, 0.21, 0.11, 0.07, rim=(200, 200, 204), hub=CHROME, style="disc")
    _wheel(P, wb, 0.21, 0.11, 0.07, rim=(200, 200, 204), hub=CHROME, style="disc")
    top, d = _fork(P, np.array([0, 0.21, wb]), 25, 0.5, 0.0, lower=(60, 60, 64), upper=(60, 60, 64), r=0.02, clamp=(60, 60, 64))
    head = top + d * 0.36
    P.add("frame", _seg(top, head, 0.03, 10), (60, 60, 64))
    P.add("body", _loft([(0.27, 0.9, 1.03, 0.16), (0.5, 0.94, 1.07, 0.21), (0.78, 0.96, 1.09, 0.21), (0.93, 0.93, 1.05, 0.17), (0.99, 0.94, 1.02, 0.09)], axis="y"), mint)
    P.add("body", _box((0.34, 0.07, 0.58), (0, 0.27, 0.65)), mint)
    for k in range(4):
        P.add("floor_mats", _box((0.015, 0.006, 0.5), (-0.09 + 0.06 * k, 0.31, 0.66)), (40, 40, 44))
    P.add("body", _loft([(0.52, 0.3, 0.66, 0.1), (0.38, 0.26, 0.74, 0.19), (0.15, 0.24, 0.78, 0.245), (-0.12, 0.28, 0.76, 0.235), (-0.3, 0.4, 0.7, 0.16), (-0.37, 0.52, 0.64, 0.07)]), mint)
    P.add("fender", _arc((wb, 0.21), 0.26, 10, 165, 0.02, 0.075, n=12), mint)
    P.add("body", _loft([(head[2] - 0.1, head[1] - 0.05, head[1] + 0.06, 0.08), (head[2], head[1] - 0.06, head[1] + 0.07, 0.12), (head[2] + 0.09, head[1] - 0.04, head[1] + 0.05, 0.08)]), mint)
    _headlight(P, head + np.array([0, 0.0, 0.1]), 0.06, shell=mint, depth=0.05)
    P.add("horn", _box((0.1, 0.12, 0.01), (0, 0.78, 1.095), _rx(-8)), CHROME)
    for sx in (-1, 1):
        P.add("handlebar", _seg(head + [sx * 0.1, 0.02, -0.02], head + [sx * 0.3, 0.02, -0.06], 0.013, 8), (60, 60, 64))
        P.add("grips", _seg(head + [sx * 0.3, 0.02, -0.06], head + [sx * 0.4, 0.02, -0.07], 0.017, 8), BLACK)
        _mirror(P, head + np.array([sx * 0.2, 0.04, -0.04]), sx, color=CHROME, height=0.12)
    P.add("seat", _loft([(0.5, 0.74, 0.81, 0.12), (0.28, 0.76, 0.86, 0.16), (-0.05, 0.76, 0.86, 0.16), (-0.2, 0.74, 0.81, 0.11)]), leather)
    for sx in (-1, 1):
        P.add("rack", _seg((sx * 0.1, 0.8, -0.2), (sx * 0.1, 0.8, -0.4), 0.008, 6), CHROME)
    P.add("rack", _seg((-0.1, 0.8, -0.4), (0.1, 0.8, -0.4), 0.008, 6), CHROME)
    _taillight(P, (0, 0.6, -0.36), (0.09, 0.05, 0.03))
    P.add("engine", _box((0.12, 0.16, 0.36), (-0.11, 0.2, 0.05)), (120, 120, 126))
    _muffler(P, [(-0.12, 0.14, 0.2), (-0.18, 0.16, 0.05)], (-0.18, 0.16, 0.05), (-0.19, 0.2, -0.3), 0.02, 0.045, (90, 90, 96))
    P.add("trim", _box((0.02, 0.02, 0.5), (0.0, 0.28, 0.1)), cream)
    _kickstand(P, (0.12, 0.2, 0.42))


def _moto_touring(P: _Parts) -> None:
    """4: touring bike: wide batwing fairing with tall screen, boxer twin, hard panniers,
    top box, two-up seat with backrest, crash bars."""
    blue, silver = (26, 46, 102), (182, 186, 192)
    wb = 1.58
    _wheel(P, 0.0, 0.32, 0.18, 0.1, rim=silver, hub=silver, style="cast", n=10, discs=(-1,))
    _wheel(P, wb, 0.32, 0.13, 0.09, rim=silver, hub=silver, style="cast", n=10, discs=(-1, 1))
    top, d = _fork(P, np.array([0, 0.32, wb]), 27, 0.8, 0.12, lower=silver, upper=(60, 60, 64))
    _bars(P, top, 0.33, 0.05, 0.12, color=BLACK, riser=0.05)
    z0 = top[2]
    P.add("fairing", _loft([(z0 + 0.36, 0.78, 0.9, 0.1), (z0 + 0.28, 0.62, 1.0, 0.28), (z0 + 0.14, 0.56, 1.05, 0.4), (z0 - 0.04, 0.56, 1.04, 0.42), (z0 - 0.16, 0.62, 0.98, 0.34)]), blue)
    P.add("windscreen", _box((0.5, 0.008, 0.3), (0, 1.12, z0 + 0.19), _rx(62)), (160, 178, 196))
    for sx in (-1, 1):
        P.add("headlight", _ell((0.075, 0.04, 0.02), (sx * 0.12, 0.84, z0 + 0.345), (6, 10)), LENS)
        P.add("fairing", _box((0.12, 0.24, 0.16), (sx * 0.29, 0.44, 1.02)), blue)
        _mirror(P, np.array([sx * 0.4, 0.96, z0 + 0.02]), sx, color=blue, height=0.04, round_=False)
        P.add("crashbars", _seg((sx * 0.15, 0.55, 1.05), (sx * 0.42, 0.4, 0.98), 0.014, 8), CHROME)
        P.add("crashbars", _seg((sx * 0.42, 0.4, 0.98), (sx * 0.15, 0.2, 0.9), 0.014, 8), CHROME)
        P.add("panniers", _loft([(0.45, 0.36, 0.76, 0.09), (0.1, 0.34, 0.78, 0.1), (-0.16, 0.36, 0.74, 0.09)], x0=sx * 0.31, power=5.0), blue)
        P.add("panniers", _box((0.02, 0.03, 0.5), (sx * 0.41, 0.62, 0.15)), silver)
    _boxer(P, (0, 0.38, 0.82), silver, (140, 142, 148))
    P.add("tank", _loft([(1.12, 0.86, 1.0, 0.19), (0.92, 0.84, 1.04, 0.21), (0.72, 0.84, 0.98, 0.18)]), blue)
    P.add("seat", _loft([(0.74, 0.8, 0.87, 0.17), (0.46, 0.77, 0.87, 0.19), (0.32, 0.82, 0.93, 0.17), (0.04, 0.84, 0.95, 0.16)]), BLACK)
    P.add("seat", _box((0.32, 0.16, 0.06), (0, 1.03, -0.02), _rx(-12)), BLACK)
    P.add("topbox", _loft([(-0.04, 0.86, 1.14, 0.21), (-0.36, 0.88, 1.12, 0.2)], power=5.0), blue)
    P.add("frame", _seg(top + d * -0.05, (0, 0.78, 0.3), 0.03, 8), (60, 60, 64))
    _taillight(P, (0, 1.0, -0.37), (0.3, 0.04, 0.02))
    _taillight(P, (0, 0.62, -0.2), (0.14, 0.04, 0.03))
    P.add("fender", _arc((0.0, 0.32), 0.38, 60, 150, 0.012, 0.11, n=8), blue)
    _swingarm(P, (0, 0.4, 0.6), 0.0, 0.32, 0.12, (60, 60, 64), 0.03, sides=(-1,))
    P.add("swingarm", _seg((0.12, 0.4, 0.6), (0.12, 0.32, 0.0), 0.045, 10), (60, 60, 64))  # shaft drive, left
    _muffler(P, [(-0.32, 0.42, 0.9), (-0.2, 0.24, 0.7), (-0.22, 0.26, 0.5)], (-0.22, 0.26, 0.5), (-0.24, 0.34, 0.0), 0.025, 0.055, CHROME)
    _pegs(P, (0, 0.34, 0.6))
    _kickstand(P, (0.14, 0.25, 0.62))


def _moto_chopper(P: _Parts) -> None:
    """5: chopper: extended raked fork, skinny 21-inch front, fat rear, ape-hanger bars, peanut
    tank with flames, low solo seat, sissy bar, straight drag pipes on the right."""
    purple, flame = (98, 30, 140), (250, 130, 20)
    wb = 1.62
    _wheel(P, 0.0, 0.31, 0.24, 0.11, rim=CHROME, hub=CHROME, style="spokes", n=32)
    _wheel(P, wb, 0.34, 0.07, 0.07, rim=CHROME, hub=CHROME, style="spokes", n=36)
    top, d = _fork(P, np.array([0, 0.34, wb]), 38, 0.92, 0.09, lower=CHROME, upper=CHROME, r=0.02, clamp=CHROME)
    _bars(P, top, 0.34, 0.16, 0.12, color=CHROME, riser=0.04)
    _headlight(P, np.array([0, 0.34, wb]) + d * 0.62 + np.array([0, 0, 0.09]), 0.06)
    P.add("frame", _polyline([top + d * -0.05, (0, 0.74, 0.45), (0, 0.62, 0.2)], 0.026, 8)[0], BLACK)
    for m in _polyline([(0, 0.74, 0.45), (0, 0.62, 0.2)], 0.026, 8):
        P.add("frame", m, BLACK)
    for sx in (-1, 1):
        for m in _polyline([top + d * -0.15 + [sx * 0.02, 0, 0], (sx * 0.07, 0.2, 0.95), (sx * 0.09, 0.17, 0.4), (sx * 0.14, 0.31, 0.0)], 0.022, 8):
            P.add("frame", m, BLACK)
        P.add("frame", _seg((sx * 0.09, 0.62, 0.2), (sx * 0.14, 0.31, 0.0), 0.02, 8), BLACK)
        for m in _polyline([(sx * 0.14, 0.34, 0.02), (sx * 0.12, 0.76, -0.06), (sx * 0.1, 1.08, -0.12)], 0.012, 8):
            P.add("sissybar", m, CHROME)
        P.add("forward_controls", _seg((sx * 0.09, 0.28, 0.95), (sx * 0.25, 0.28, 1.05), 0.014, 6), CHROME)
        P.add("tank", _ell((0.012, 0.025, 0.11), (sx * 0.105, 0.94, 0.82), (6, 10), rot=_rx(-8)), flame)
    P.add("sissybar", _seg((0.1, 1.08, -0.12), (-0.1, 1.08, -0.12), 0.012, 8), CHROME)
    P.add("sissybar", _box((0.18, 0.16, 0.04), (0, 0.95, -0.08), _rx(-10)), BLACK)
    _vtwin(P, (0, 0.34, 0.68), (50, 50, 54), CHROME)
    P.add("engine", _cyl(0.085, 0.04, (-0.15, 0.58, 0.68), "x", 16), CHROME)
    P.add("tank", _loft([(1.0, 0.92, 1.0, 0.06), (0.9, 0.88, 1.04, 0.1), (0.72, 0.86, 1.0, 0.09), (0.62, 0.88, 0.96, 0.05)]), purple)
    P.add("seat", _loft([(0.58, 0.62, 0.68, 0.12), (0.38, 0.61, 0.7, 0.15), (0.24, 0.65, 0.76, 0.1)]), BLACK)
    P.add("fender", _arc((0.0, 0.31), 0.36, 40, 150, 0.012, 0.145, n=10), purple)
    _muffler(P, [(-0.06, 0.6, 0.86), (-0.16, 0.4, 0.88)], (-0.16, 0.4, 0.88), (-0.2, 0.5, -0.25), 0.03, 0.04, CHROME)
    _muffler(P, [(-0.07, 0.56, 0.5), (-0.18, 0.33, 0.52)], (-0.18, 0.33, 0.52), (-0.22, 0.42, -0.22), 0.03, 0.04, CHROME)
    _taillight(P, (0, 0.58, -0.32), (0.06, 0.03, 0.03))
    _chain(P, (0, 0.3, 0.52), (0, 0.31, 0.0), 0.05, 0.14, 0.16, (40, 40, 44))
    _kickstand(P, (0.1, 0.2, 0.6))


def _moto_cafe(P: _Parts) -> None:
    """6: cafe racer: long flat tank with stripe, humped single seat, clip-ons, round headlight
    with fly-screen, wire wheels, finned parallel twin, 2-into-1 megaphone on the right."""
    green, cream, leather = (0, 84, 48), (240, 232, 200), (92, 56, 30)
    wb = 1.40
    _wheel(P, 0.0, 0.32, 0.12, 0.09, rim=CHROME, hub=(150, 150, 156), style="spokes", n=36)
    _wheel(P, wb, 0.32, 0.1, 0.08, rim=CHROME, hub=(150, 150, 156), style="spokes", n=36, discs=(1,))
    top, d = _fork(P, np.array([0, 0.32, wb]), 27, 0.72, 0.1, lower=CHROME, upper=BLACK, r=0.022)
    _bars(P, top + d * -0.06, 0.32, -0.05, 0.1, color=CHROME, riser=0.0)
    hl = top + d * -0.12 + np.array([0, 0, 0.13])
    _headlight(P, hl, 0.085)
    P.add("windscreen", _box((0.22, 0.006, 0.16), hl + np.array([0, 0.13, 0.0]), _rx(22)), (70, 80, 95))
    P.add("gauges", _cyl(0.045, 0.04, top + np.array([0, 0.04, -0.02]), "y", 16), BLACK)
    P.add("tank", _loft([(1.05, 0.8, 0.94, 0.13), (0.86, 0.78, 1.0, 0.15), (0.6, 0.76, 0.96, 0.14), (0.48, 0.76, 0.88, 0.1)]), green)
    P.add("tank", _loft([(1.03, 0.93, 0.948, 0.025), (0.86, 0.995, 1.008, 0.03), (0.6, 0.955, 0.968, 0.03), (0.5, 0.87, 0.887, 0.025)]), cream)
    P.add("seat", _loft([(0.5, 0.74, 0.81, 0.12), (0.24, 0.74, 0.82, 0.12)]), leather)
    P.add("tail", _loft([(0.26, 0.7, 0.9, 0.13), (0.08, 0.72, 0.93, 0.12), (-0.14, 0.75, 0.86, 0.07)]), green)
    _taillight(P, (0, 0.79, -0.15), (0.06, 0.04, 0.02))
    P.add("frame", _seg(top + d * -0.06, (0, 0.7, 0.35), 0.025, 8), BLACK)
    for sx in (-1, 1):
        for m in _polyline([top + d * -0.15 + [sx * 0.02, 0, 0], (sx * 0.07, 0.2, 0.95), (sx * 0.08, 0.2, 0.5), (sx * 0.08, 0.72, 0.3), (sx * 0.07, 0.74, -0.1)], 0.018, 8):
            P.add("frame", m, BLACK)
        P.add("shocks", _seg((sx * 0.13, 0.34, 0.06), (sx * 0.12, 0.73, 0.22), 0.022, 8), CHROME)
    P.add("engine", _box((0.3, 0.2, 0.32), (0, 0.35, 0.76)), (170, 170, 176))
    for k in range(6):
        P.add("engine", _box((0.28, 0.014, 0.19), (0, 0.48 + 0.032 * k, 0.8 + 0.006 * k), _rx(10)), (190, 190, 196))
    P.add("engine", _box((0.24, 0.05, 0.17), (0, 0.68, 0.84), _rx(10)), (150, 150, 156))
    P.add("engine", _box((0.08, 0.12, 0.14), (-0.16, 0.5, 0.52)), BLACK)  # oil tank, right
    P.add("engine", _box((0.07, 0.1, 0.12), (0.16, 0.52, 0.5)), (40, 40, 44))  # battery box, left
    for x in (-0.07, 0.07):
        P.add("exhaust", _seg((x, 0.56, 0.92), (x * 1.4, 0.38, 1.0), 0.022, 8), CHROME)
        P.add("exhaust", _seg((x * 1.4, 0.38, 1.0), (-0.12, 0.26, 0.72), 0.022, 8), CHROME)
    _muffler(P, [(-0.12, 0.26, 0.72), (-0.16, 0.3, 0.45)], (-0.16, 0.3, 0.45), (-0.18, 0.4, -0.05), 0.026, 0.055, CHROME)
    P.add("fender", _arc((0.0, 0.32), 0.37, 60, 125, 0.01, 0.07, n=6), CHROME)
    _swingarm(P, (0, 0.42, 0.5), 0.0, 0.32, 0.11, BLACK, 0.022)
    _chain(P, (0, 0.33, 0.58), (0, 0.32, 0.0), 0.04, 0.12, 0.13)
    for sx in (-1, 1):
        P.add("pegs", _seg((sx * 0.1, 0.43, 0.36), (sx * 0.18, 0.43, 0.36), 0.012, 6), (60, 60, 64))
    _kickstand(P, (0.1, 0.24, 0.5))


def _moto_naked(P: _Parts) -> None:
    """7: naked / streetfighter: red trellis frame, exposed inline-four with headers, wide flat
    bar, small round lamp, radiator, stubby can right, single-sided swingarm left."""
    yellow, trellis, grey = (244, 198, 20), (206, 34, 30), (72, 72, 78)
    wb = 1.45
    _wheel(P, 0.0, 0.31, 0.19, 0.09, rim=yellow, hub=BLACK, style="cast", n=6, discs=(-1,))
    _wheel(P, wb, 0.31, 0.12, 0.085, rim=yellow, hub=BLACK, style="cast", n=6, discs=(-1, 1))
    top, d = _fork(P, np.array([0, 0.31, wb]), 25, 0.75, 0.1, lower=(210, 170, 50), upper=BLACK)
    ends = _bars(P, top, 0.35, 0.02, 0.06, color=BLACK, riser=0.06)
    for sx, e in zip((-1, 1), ends):  # _bars returns (right, left) ends
        _mirror(P, e + np.array([-sx * 0.14, 0.0, 0.03]), sx, height=0.1, round_=False)
    _headlight(P, top + d * -0.1 + np.array([0, -0.02, 0.15]), 0.07, shell=BLACK, depth=0.1)
    P.add("windscreen", _box((0.16, 0.006, 0.09), top + np.array([0, 0.04, 0.15]), _rx(30)), BLACK)
    P.add("radiator", _box((0.36, 0.3, 0.04), (0, 0.55, 1.02), _rx(15)), (40, 40, 44))
    P.add("tank", _loft([(1.08, 0.86, 1.04, 0.17), (0.92, 0.86, 1.06, 0.2), (0.74, 0.84, 0.98, 0.18), (0.62, 0.84, 0.9, 0.13)]), yellow)
    for sx in (-1, 1):
        P.add("shrouds", _loft([(1.08, 0.62, 0.9, 0.02), (0.94, 0.66, 0.92, 0.03), (0.82, 0.72, 0.86, 0.02)], x0=sx * 0.2), yellow)
    P.add("seat", _loft([(0.64, 0.8, 0.86, 0.13), (0.38, 0.82, 0.88, 0.13)]), BLACK)
    P.add("tail", _loft([(0.42, 0.78, 0.88, 0.12), (0.2, 0.86, 0.98, 0.09), (-0.04, 0.96, 1.03, 0.04)]), yellow)
    _taillight(P, (0, 0.99, -0.06), (0.05, 0.025, 0.02))
    P.add("plate", _seg((0, 0.86, 0.1), (0, 0.6, -0.12), 0.01, 6), BLACK)
    P.add("plate", _box((0.18, 0.12, 0.006), (0, 0.56, -0.14), _rx(-15)), (230, 230, 230))
    tpts = [top + d * -0.04, (0, 0.86, 0.8), (0, 0.78, 0.55), (0, 0.62, 0.5)]
    bpts = [top + d * -0.2, (0, 0.5, 0.95), (0, 0.5, 0.68), (0, 0.42, 0.52)]
    for sx in (-1, 1):
        o = np.array([sx * 0.14, 0, 0])
        T = [np.asarray(p) + o for p in tpts]
        B = [np.asarray(p) + o for p in bpts]
        for i in range(3):
            P.add("frame", _seg(T[i], T[i + 1], 0.012, 6), trellis)
            P.add("frame", _seg(B[i], B[i + 1], 0.012, 6), trellis)
            P.add("frame", _seg(T[i], B[i + 1], 0.012, 6), trellis)
            P.add("frame", _seg(T[i + 1], B[i + 1], 0.012, 6), trellis)
    P.add("engine", _box((0.4, 0.22, 0.32), (0, 0.36, 0.76)), grey)
    P.add("engine", _box((0.36, 0.2, 0.2), (0, 0.56, 0.87), _rx(30)), grey)
    P.add("engine", _box((0.38, 0.06, 0.2), (0, 0.67, 0.82), _rx(30)), BLACK)
    for i in range(4):
        x = -0.135 + 0.09 * i
        P.add("exhaust", _seg((x, 0.56, 1.0), (x, 0.3, 1.04), 0.018, 8), (190, 190, 196))
        P.add("exhaust", _seg((x, 0.3, 1.04), (x * 0.3, 0.18, 0.8), 0.018, 8), (190, 190, 196))
    P.add("exhaust", _box((0.16, 0.12, 0.26), (0, 0.18, 0.68)), (60, 60, 64))
    _muffler(P, [(-0.06, 0.18, 0.58), (-0.16, 0.3, 0.42)], (-0.16, 0.3, 0.42), (-0.18, 0.46, 0.18), 0.025, 0.065, BLACK, (170, 170, 176))
    P.add("swingarm", _loft([(0.52, 0.36, 0.48, 0.03), (0.26, 0.32, 0.42, 0.035), (0.0, 0.27, 0.35, 0.03)], x0=0.13, power=4.0), (170, 170, 176))
    _chain(P, (0, 0.35, 0.6), (0, 0.31, 0.0), 0.04, 0.1, 0.17)
    _pegs(P, (0, 0.44, 0.48))
    _kickstand(P, (0.15, 0.3, 0.56))


def _moto_sidecar(P: _Parts) -> None:
    """8: sidecar outfit (sidecar on the right, -x): classic boxer-twin bike with sprung solo
    seat, boat-shaped tub with screen and spare wheel, third wheel, both-side exhausts."""
    olive, brown = (86, 96, 52), (96, 66, 38)
    wb = 1.45
    _wheel(P, 0.0, 0.3, 0.1, 0.09, rim=BLACK, hub=olive, style="spokes", n=24)
    _wheel(P, wb, 0.3, 0.1, 0.09, rim=BLACK, hub=olive, style="spokes", n=24, discs=(1,))
    top, d = _fork(P, np.array([0, 0.3, wb]), 26, 0.74, 0.1, lower=olive, upper=BLACK, r=0.022)
    _bars(P, top, 0.38, 0.06, 0.12, color=BLACK, riser=0.04)
    _headlight(P, top + d * -0.15 + np.array([0, 0, 0.14]), 0.085, shell=olive)
    P.add("fender", _arc((wb, 0.3), 0.36, 10, 160, 0.012, 0.075, n=12), olive)
    P.add("fender", _arc((0.0, 0.3), 0.36, 40, 185, 0.012, 0.08, n=12), olive)
    P.add("frame", _seg(top + d * -0.05, (0, 0.72, 0.3), 0.028, 8), BLACK)
    for sx in (-1, 1):
        for m in _polyline([top + d * -0.15 + [sx * 0.02, 0, 0], (sx * 0.08, 0.2, 0.98), (sx * 0.08, 0.2, 0.5), (sx * 0.08, 0.68, 0.3)], 0.02, 8):
            P.add("frame", m, BLACK)
        P.add("shocks", _seg((sx * 0.1, 0.32, 0.06), (sx * 0.1, 0.68, 0.24), 0.02, 8), BLACK)
    heads = _boxer(P, (0, 0.36, 0.78), (150, 150, 150), (120, 120, 124))
    P.add("tank", _loft([(1.1, 0.84, 0.96, 0.14), (0.9, 0.82, 1.0, 0.16), (0.66, 0.8, 0.94, 0.13)]), olive)
    P.add("seat", _loft([(0.62, 0.78, 0.84, 0.12), (0.45, 0.8, 0.87, 0.15), (0.36, 0.84, 0.9, 0.14)]), brown)
    P.add("seat", _seg((0, 0.72, 0.45), (0, 0.8, 0.45), 0.02, 8), CHROME)
    P.add("seat", _box((0.24, 0.05, 0.22), (0, 0.72, 0.08)), brown)
    _swingarm(P, (0, 0.38, 0.5), 0.0, 0.3, 0.1, BLACK, 0.02)
    for sx, h in zip((-1, 1), heads):
        _muffler(P, [h + [0, -0.05, 0.05], (sx * 0.18, 0.22, 0.8), (sx * 0.18, 0.26, 0.45)], (sx * 0.18, 0.26, 0.45), (sx * 0.18, 0.32, -0.15), 0.022, 0.045, CHROME)
    _taillight(P, (0, 0.62, -0.35), (0.07, 0.04, 0.03))
    xs = -0.78
    P.add("sidecar", _loft([(1.52, 0.52, 0.6, 0.05), (1.32, 0.42, 0.74, 0.22), (0.95, 0.38, 0.8, 0.3), (0.45, 0.38, 0.8, 0.3), (0.1, 0.42, 0.76, 0.27), (-0.06, 0.48, 0.72, 0.2)], x0=xs, k=16), olive)
    P.add("sidecar", _loft([(0.72, 0.79, 0.83, 0.2), (0.25, 0.79, 0.84, 0.22)], x0=xs, k=12, power=4.0), (36, 36, 30))
    P.add("windscreen", _box((0.42, 0.14, 0.006), (xs, 0.88, 0.8), _rx(-25)), (150, 168, 186))
    P.add("sidecar", _torus(0.2, 0.07, (xs, 0.55, -0.14), "z", 28, 8, axial_scale=0.6), TIRE)
    P.add("sidecar", _cyl(0.13, 0.05, (xs, 0.55, -0.13), "z", 20), olive)
    P.add("sidecar", _arc((0.55, 0.28), 0.34, 20, 160, 0.012, 0.07, x0=-1.17, n=10), olive)
    _wheel(P, 0.55, 0.28, 0.1, 0.085, rim=BLACK, hub=olive, style="spokes", n=20, x=-1.17)
    for (p0, p1) in [((-0.08, 0.22, 0.95), (xs + 0.25, 0.42, 1.0)), ((-0.08, 0.35, 0.05), (xs + 0.25, 0.45, 0.1)), ((xs - 0.2, 0.42, 0.55), (-1.12, 0.28, 0.55)), ((-0.06, 0.7, 0.32), (xs + 0.2, 0.7, 0.35))]:
        P.add("chassis", _seg(p0, p1, 0.022, 8), BLACK)
    _pegs(P, (0, 0.3, 0.62))


def _moto_moped(P: _Parts) -> None:
    """9: moped: tall thin wire wheels, step-through frame, pedals and cranks, small engine,
    spring saddle, rear rack, a single mirror on the left."""
    blue, white, leather = (60, 138, 206), (236, 236, 236), (110, 70, 40)
    wb = 1.2
    _wheel(P, 0.0, 0.3, 0.05, 0.04, rim=CHROME, hub=CHROME, style="spokes", n=28)
    _wheel(P, wb, 0.3, 0.05, 0.04, rim=CHROME, hub=CHROME, style="spokes", n=28)
    top, d = _fork(P, np.array([0, 0.3, wb]), 20, 0.68, 0.05, lower=blue, upper=blue, r=0.014, clamp=blue)
    stem = top + np.array([0, 0.08, 0])
    P.add("frame", _seg(top, stem, 0.016, 8), CHROME)
    ends = _bars(P, stem, 0.3, 0.02, 0.16, color=CHROME, riser=0.0)
    _mirror(P, ends[1] + np.array([-0.1, 0.0, 0.02]), 1, color=CHROME, height=0.13)  # left only
    _headlight(P, stem + np.array([0, -0.03, 0.09]), 0.06, shell=white, depth=0.07)
    bb = np.array([0, 0.3, 0.5])
    for m in _polyline([top + d * -0.03, top + d * -0.2 + [0, 0, -0.05], (0, 0.42, 0.62), bb], 0.028, 10):
        P.add("frame", m, blue)
    P.add("frame", _seg(bb, (0, 0.86, 0.28), 0.022, 8), blue)
    for sx in (-1, 1):
        P.add("frame", _seg(bb + [sx * 0.03, 0, 0], (sx * 0.05, 0.3, 0.0), 0.013, 6), blue)
        P.add("frame", _seg((sx * 0.02, 0.78, 0.3), (sx * 0.05, 0.3, 0.0), 0.012, 6), blue)
    P.add("body", _loft([(0.62, 0.3, 0.62, 0.06), (0.46, 0.26, 0.74, 0.12), (0.3, 0.3, 0.74, 0.12), (0.2, 0.36, 0.7, 0.08)]), white)
    P.add("engine", _box((0.12, 0.14, 0.2), (0, 0.2, 0.5)), (140, 140, 146))
    P.add("engine", _seg((0, 0.24, 0.58), (0, 0.34, 0.68), 0.04, 10), (170, 170, 176))
    P.add("seat", _seg((0, 0.84, 0.26), (0, 0.9, 0.24), 0.014, 8), CHROME)
    P.add("seat", _loft([(0.38, 0.9, 0.95, 0.04), (0.26, 0.9, 0.97, 0.1), (0.12, 0.9, 0.97, 0.12)]), leather)
    for sx in (-1, 1):
        P.add("seat", _seg((sx * 0.06, 0.9, 0.14), (sx * 0.06, 0.84, 0.13), 0.008, 6), CHROME)
    for sx in (-1, 1):
        P.add("rack", _seg((sx * 0.08, 0.72, 0.05), (sx * 0.08, 0.72, -0.38), 0.009, 6), CHROME)
        P.add("rack", _seg((sx * 0.08, 0.72, -0.3), (sx * 0.06, 0.3, 0.0), 0.008, 6), CHROME)
    for z in (0.05, -0.12, -0.26, -0.38):
        P.add("rack", _seg((-0.08, 0.72, z), (0.08, 0.72, z), 0.008, 6), CHROME)
    _taillight(P, (0, 0.68, -0.4), (0.07, 0.04, 0.03))
    P.add("fender", _arc((0.0, 0.3), 0.33, 60, 175, 0.008, 0.04, n=10), white)
    P.add("fender", _arc((wb, 0.3), 0.33, 20, 125, 0.008, 0.04, n=10), white)
    # pedals: right crank forward-down, left crank opposite (asymmetric), chainring on the right
    for sx, ang in ((-1, -30), (1, 150)):
        a = math.radians(ang)
        end = bb + np.array([sx * 0.1, 0.16 * math.sin(a), 0.16 * math.cos(a)])
        P.add("pedals", _seg(bb + [sx * 0.08, 0, 0], end, 0.01, 6), CHROME)
        P.add("pedals", _box((0.09, 0.02, 0.05), end + [sx * 0.05, 0, 0]), BLACK)
    P.add("pedals", _cyl(0.08, 0.008, bb + [-0.07, 0, 0], "x", 20), CHROME)
    _chain(P, bb, (0, 0.3, 0.0), 0.08, 0.06, -0.07)
    _chain(P, (0, 0.2, 0.52), (0, 0.3, 0.0), 0.03, 0.09, 0.07)
    _muffler(P, [(-0.04, 0.18, 0.58), (-0.1, 0.14, 0.42)], (-0.1, 0.14, 0.42), (-0.12, 0.2, 0.05), 0.016, 0.035, CHROME)
    _kickstand(P, (0.06, 0.28, 0.4))


_MOTOS: list[Callable[[_Parts], None]] = [
    _moto_sport, _moto_cruiser, _moto_dirt, _moto_scooter, _moto_touring,
    _moto_chopper, _moto_cafe, _moto_naked, _moto_sidecar, _moto_moped,
]
MOTORCYCLE_NAMES = ["sport", "cruiser", "dirt", "scooter", "touring", "chopper", "cafe racer", "naked", "sidecar combo", "moped"]


def make_motorcycle(variant: int) -> trimesh.Scene:
    """Motorcycle model `variant` (0..9) as a trimesh Scene; headlight faces +z, +y up,
    tyres on y = 0, metres."""
    if not 0 <= variant < N_VARIANTS:
        raise ValueError(f"motorcycle variant must be in 0..{N_VARIANTS - 1}, got {variant}")
    P = _Parts()
    _MOTOS[variant](P)
    return P.scene("bike")


# --------------------------------------------------------------------------------------------
# Export and contact sheet
# --------------------------------------------------------------------------------------------

FAMILIES: dict[str, Callable[[int], trimesh.Scene]] = {"clock": make_clock, "motorcycle": make_motorcycle}


def export_all(out_dir: Path) -> list[Path]:
    """Write <family>_<NN>.glb for every family and variant into out_dir; returns the paths."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for family, make in FAMILIES.items():
        for v in range(N_VARIANTS):
            path = out_dir / f"{family}_{v:02d}.glb"
            make(v).export(str(path), file_type="glb")
            paths.append(path)
    return paths


def _look_at(eye: np.ndarray, target: np.ndarray, up: Vec = (0.0, 1.0, 0.0)) -> np.ndarray:
    """OpenGL camera pose (camera looks down its -z) at `eye` looking at `target`."""
    z = eye - target
    z = z / np.linalg.norm(z)
    x = np.cross(up, z)
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, eye
    return T


SHEET_VIEWS: dict[str, tuple[float, float]] = {"front": (0.0, 0.0), "3/4": (40.0, 20.0)}


def contact_sheet(out_png: Path, views: dict[str, tuple[float, float]] | None = None, tile: int = 220) -> Path:
    """Render every model of every family from each view (name -> (azimuth towards +x,
    elevation) degrees; default front and 3/4) into one labelled PNG. Needs an OpenGL context
    (e.g. PYOPENGL_PLATFORM=egl). One OffscreenRenderer is used for the whole sheet."""
    import pyrender
    from PIL import Image, ImageDraw

    views = views or SHEET_VIEWS
    jobs = [(f, v, make(v)) for f, make in FAMILIES.items() for v in range(N_VARIANTS)]
    per_row = 5
    cols = per_row * len(views)
    rows = math.ceil(len(jobs) / per_row)
    label_h = 16
    sheet = Image.new("RGB", (cols * tile, rows * (tile + label_h)), (255, 255, 255))
    draw = ImageDraw.Draw(sheet)
    renderer = pyrender.OffscreenRenderer(tile, tile)
    yfov = math.radians(30.0)
    try:
        for j, (family, v, scene_tm) in enumerate(jobs):
            lo, hi = scene_tm.bounds
            center = (lo + hi) / 2.0
            corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]) - center
            for k, (vname, (az, el)) in enumerate(views.items()):
                scene = pyrender.Scene(bg_color=[0.93, 0.93, 0.95, 1.0], ambient_light=[0.35, 0.35, 0.35])
                for name, geom in scene_tm.geometry.items():
                    scene.add(pyrender.Mesh.from_trimesh(geom, smooth=False), name=name)
                a, e = math.radians(az), math.radians(el)
                fwd = np.array([math.sin(a) * math.cos(e), math.sin(e), math.cos(a) * math.cos(e)])
                R = _look_at(fwd, np.zeros(3))[:3, :3]
                cam = corners @ R  # bbox corners in camera axes; fit each inside the frustum
                dist = 1.05 * float(np.max(cam[:, 2] + np.max(np.abs(cam[:, :2]), axis=1) / math.tan(yfov / 2.0)))
                eye = center + dist * fwd
                pose = _look_at(eye, center)
                scene.add(pyrender.PerspectiveCamera(yfov=yfov, znear=dist * 0.05, zfar=dist * 3.0), pose=pose)
                light_eye = center + dist * np.array([math.sin(a + 0.5) * 0.8, 0.7, math.cos(a + 0.5) * 0.8])
                scene.add(pyrender.DirectionalLight(color=np.ones(3), intensity=3.0), pose=_look_at(light_eye, center))
                color, _ = renderer.render(scene)
                col = (j % per_row) * len(views) + k
                row = j // per_row
                x0, y0 = col * tile, row * (tile + label_h)
                sheet.paste(Image.fromarray(color), (x0, y0 + label_h))
                draw.text((x0 + 4, y0 + 2), f"{family}_{v:02d} {vname}", fill=(0, 0, 0))
    finally:
        renderer.delete()
    out_png = Path(out_png)
    out_png.parent.mkdir(parents=True, exist_ok=True)
    sheet.save(out_png)
    return out_png


def main(argv: Sequence[str] | None = None) -> None:
    """CLI: export all models into a folder, optionally render the contact sheet."""
    ap = argparse.ArgumentParser(prog="python -m cad_store.procedural", description=__doc__.split("\n")[0])
    ap.add_argument("out_dir", type=Path, help="folder for clock_NN.glb / motorcycle_NN.glb")
    ap.add_argument("--sheet", type=Path, default=None, help="also render a contact sheet PNG here (needs OpenGL, e.g. PYOPENGL_PLATFORM=egl)")
    args = ap.parse_args(argv)
    for p in export_all(args.out_dir):
        print(p)
    if args.sheet is not None:
        print(contact_sheet(args.sheet))


if __name__ == "__main__":
    main()
