"""Procedural clock / motorcycle models (cad_store/procedural.py): build, determinism, GLB
round trip, realistic size and frame (+y up, front +z), face budget, variety within a family."""
from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest
import trimesh

from cad_store import procedural as proc

ASSETS = Path(proc.__file__).resolve().parent / "assets" / "procedural"
CASES = [(family, v) for family in proc.FAMILIES for v in range(proc.N_VARIANTS)]
IDS = [f"{f}_{v:02d}" for f, v in CASES]


@pytest.fixture(scope="module")
def scenes() -> dict[tuple[str, int], trimesh.Scene]:
    return {(f, v): proc.FAMILIES[f](v) for f, v in CASES}


@pytest.fixture(scope="module")
def meshes(scenes) -> dict[tuple[str, int], trimesh.Trimesh]:
    return {k: s.to_mesh() for k, s in scenes.items()}


def _geom(scene: trimesh.Scene, name: str) -> trimesh.Trimesh:
    assert name in scene.geometry, f"missing part {name!r}: {sorted(scene.geometry)}"
    return scene.geometry[name]


@pytest.mark.parametrize("case", CASES, ids=IDS)
def test_builds_with_colours_and_face_budget(case, scenes, meshes):
    scene, mesh = scenes[case], meshes[case]
    assert isinstance(scene, trimesh.Scene) and len(scene.geometry) >= 3
    assert 0 < len(mesh.faces) <= proc.MAX_FACES
    assert np.isfinite(mesh.vertices).all()
    for geom in scene.geometry.values():
        assert geom.visual.kind == "face"  # flat colours, never a texture
    colours = np.unique(np.vstack([g.visual.face_colors for g in scene.geometry.values()]), axis=0)
    assert len(colours) >= 3


@pytest.mark.parametrize("case", CASES, ids=IDS)
def test_deterministic(case, scenes):
    a, b = scenes[case], proc.FAMILIES[case[0]](case[1])
    assert list(a.geometry) == list(b.geometry)
    for name in a.geometry:
        ga, gb = a.geometry[name], b.geometry[name]
        np.testing.assert_array_equal(ga.vertices, gb.vertices)
        np.testing.assert_array_equal(ga.faces, gb.faces)
        np.testing.assert_array_equal(ga.visual.face_colors, gb.visual.face_colors)


def test_bad_variant_raises():
    for make in proc.FAMILIES.values():
        with pytest.raises(ValueError):
            make(proc.N_VARIANTS)
        with pytest.raises(ValueError):
            make(-1)


def _check_glb(path: Path, mesh: trimesh.Trimesh) -> None:
    loaded = trimesh.load(path, force="mesh")
    assert isinstance(loaded, trimesh.Trimesh)
    assert len(loaded.faces) > 0 and np.isfinite(loaded.vertices).all()
    assert len(loaded.faces) == len(mesh.faces)
    np.testing.assert_allclose(loaded.bounds, mesh.bounds, atol=1e-5)
    assert loaded.visual.kind == "vertex"  # glTF COLOR_0; no material textures
    assert len(np.unique(loaded.visual.vertex_colors, axis=0)) >= 3


def test_export_all_round_trip(tmp_path, meshes):
    paths = proc.export_all(tmp_path)
    assert [p.name for p in paths] == [f"{f}_{v:02d}.glb" for f, v in CASES]
    for (f, v), path in zip(CASES, paths):
        _check_glb(path, meshes[(f, v)])


def test_bundled_assets_match_generator(meshes):
    """The committed GLBs are what the generator makes now (regenerate if this fails)."""
    assert (ASSETS / "LICENSE.txt").is_file() and (ASSETS / "README.md").is_file()
    for f, v in CASES:
        _check_glb(ASSETS / f"{f}_{v:02d}.glb", meshes[(f, v)])


@pytest.mark.parametrize("v", range(proc.N_VARIANTS))
def test_clock_size_and_frame(v, scenes):
    scene = scenes[("clock", v)]
    lo, hi = scene.bounds
    ext = hi - lo
    if v == 5:  # longcase / grandfather clock: realistic floor-standing size
        assert 1.8 <= ext[1] <= 2.1 and ext[0] <= 0.6 and ext[2] <= 0.4
    else:
        assert 0.2 <= ext.max() <= 0.5
    if v in proc.STANDING_CLOCKS:
        assert abs(lo[1]) < 1e-9
        np.testing.assert_allclose([(lo[0] + hi[0]) / 2, (lo[2] + hi[2]) / 2], 0.0, atol=1e-9)
    else:
        np.testing.assert_allclose((lo + hi) / 2, 0.0, atol=1e-9)
    # The face (hands / digits) is on the +z side: the front.
    front = _geom(scene, "display" if v == 9 else "hand_minute")
    assert front.bounds[0][2] > (lo[2] + hi[2]) / 2
    if v != 9:
        dial_front = max(g.bounds[1][2] for n, g in scene.geometry.items() if n in ("dial", "dial_plate"))
        assert front.bounds[0][2] >= dial_front - 1e-6
        # The hour and minute hands point different ways (the time differs per variant).
        hh, mm = _geom(scene, "hand_hour"), _geom(scene, "hand_minute")
        assert not np.allclose(hh.bounds, mm.bounds, atol=1e-3)


@pytest.mark.parametrize("v", range(proc.N_VARIANTS))
def test_motorcycle_size_and_frame(v, scenes):
    scene = scenes[("motorcycle", v)]
    lo, hi = scene.bounds
    ext = hi - lo
    assert 1.8 <= ext[2] <= 2.3, ext  # length along z
    assert 1.0 <= ext[1] <= 1.3, ext  # height along y
    assert ext[0] < ext[2]
    assert abs(lo[1]) < 1e-9 and abs(_geom(scene, "tire").bounds[0][1]) < 1e-6  # on its tyres
    assert abs((lo[2] + hi[2]) / 2) < 1e-9
    length = ext[2]
    assert _geom(scene, "headlight").centroid[2] > 0.2 * length  # front is +z
    assert _geom(scene, "taillight").centroid[2] < -0.2 * length
    if v != 8:  # the sidecar outfit has no side stand and a pipe on each side
        assert _geom(scene, "kickstand").centroid[0] > 0.05  # rider's left is +x
        assert _geom(scene, "exhaust").centroid[0] < -0.02  # exhaust (silencer) on the right
    else:
        assert _geom(scene, "sidecar").centroid[0] < -0.5  # sidecar on the right


def _silhouettes(mesh: trimesh.Trimesh, n: int = 64) -> np.ndarray:
    """Front (x, y) and side (z, y) silhouettes on n x n grids, scale-normalised by the
    largest extent (aspect kept), from a fixed-seed surface sample."""
    pts, _ = trimesh.sample.sample_surface(mesh, 40000, seed=0)
    lo, hi = mesh.bounds
    q = (pts - (lo + hi) / 2) / (hi - lo).max() + 0.5  # in [0, 1]
    idx = np.clip((q * n).astype(int), 0, n - 1)
    masks = np.zeros((2, n, n), dtype=bool)
    masks[0, idx[:, 1], idx[:, 0]] = True
    masks[1, idx[:, 1], idx[:, 2]] = True
    return masks


@pytest.mark.parametrize("family", list(proc.FAMILIES))
def test_family_models_pairwise_different(family, meshes):
    sil = {v: _silhouettes(meshes[(family, v)]) for v in range(proc.N_VARIANTS)}
    sig = {}
    for v in range(proc.N_VARIANTS):
        m = meshes[(family, v)]
        sig[v] = (tuple(np.round(m.extents / m.extents.max(), 2)), len(m.faces))
    assert len(set(sig.values())) == proc.N_VARIANTS
    for a, b in itertools.combinations(range(proc.N_VARIANTS), 2):
        inter = np.logical_and(sil[a], sil[b]).sum()
        union = np.logical_or(sil[a], sil[b]).sum()
        assert inter / union < 0.95, f"{family} {a} vs {b}: silhouette IoU {inter / union:.3f}"
