"""Mesh ingest (mesh_invalid reasons) and the SQLite catalog."""
import numpy as np
import pytest
import trimesh

from app.errors import CadposeError, ErrorCode
from cad_store.catalog import Catalog, category_slug
from cad_store.ingest import prepare_model, unit_scale


def _box_bytes(ext="obj", extents=(1.0, 2.0, 3.0)) -> bytes:
    m = trimesh.creation.box(extents=extents)
    return m.export(file_type=ext) if ext != "glb" else trimesh.Scene(m).export(file_type="glb")


@pytest.fixture
def catalog(tmp_path):
    return Catalog(tmp_path / "c.sqlite", tmp_path / "meshes", max_faces=1000)


@pytest.mark.parametrize("ext", ["obj", "glb", "ply", "stl", "off"])
def test_every_format_loads(ext):
    data = _box_bytes(ext)
    data = data.encode() if isinstance(data, str) else data
    pm = prepare_model(data, ext, scale=0.01)
    assert pm.n_faces == 12
    assert sorted(pm.extents_m) == pytest.approx([0.01, 0.02, 0.03])


def test_canonical_frame_and_transform():
    # box 1 x 2 x 3 (x, y, z) centred at (5, 0, 0), up +y, front +z: canonical z = uploaded y,
    # canonical -y = uploaded z, so canonical extents are (1, 3, 2), centred at the origin.
    m = trimesh.creation.box(extents=(1, 2, 3))
    m.apply_translation([5, 0, 0])
    pm = prepare_model(m.export(file_type="obj").encode(), "obj", 1.0)
    canon = np.concatenate([p.vertices for p in pm.parts])
    assert np.allclose(canon.max(0) - canon.min(0), [1, 3, 2])
    assert np.allclose((canon.max(0) + canon.min(0)) / 2, 0)
    T = pm.T_canon_from_model
    assert np.allclose(T @ [5.5, 1, 1.5, 1], [0.5, -1.5, 1, 1])  # the +x+y+z corner


@pytest.mark.parametrize(
    "data,ext,why",
    [
        (b"v 0 0 0\nv 1 0 0\nf 1 2 9\nthis is not obj", "obj", "broken"),
        (b"", "glb", "empty"),
        (b"glTF\x02\x00\x00\x00\x0c\x00\x00\x00", "glb", "empty glb"),
        (b"v nan 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", "obj", "non-finite"),
        (b"v 0 0 0\nv 0 0 0\nv 0 0 0\nf 1 2 3\n", "obj", "zero extent"),
        (b"solid x\nendsolid x\n", "stl", "no triangles"),
    ],
)
def test_bad_meshes_are_mesh_invalid(data, ext, why):
    with pytest.raises(CadposeError) as err:
        prepare_model(data, ext)
    assert err.value.code == ErrorCode.mesh_invalid, why


def test_face_limit(catalog):
    data = trimesh.creation.icosphere(subdivisions=4).export(file_type="obj").encode()  # 5120 faces
    with pytest.raises(CadposeError) as err:
        catalog.add(data, "ball.obj", "ball")
    assert err.value.code == ErrorCode.mesh_invalid and "limit" in err.value.message


def test_units_and_scale():
    assert unit_scale("cm") == 0.01 and unit_scale("in") == 0.0254 and unit_scale("m", 2.5) == 2.5
    with pytest.raises(CadposeError):
        unit_scale("furlong")
    with pytest.raises(CadposeError):
        unit_scale("m", -1)


def test_catalog_add_list_get_remove(catalog):
    data = _box_bytes("obj").encode()
    a = catalog.add(data, "box.obj", "Crate", units="cm")
    assert a.category == "crate" and a.status.value == "pending" and a.extents == pytest.approx([0.01, 0.02, 0.03])
    assert catalog.add(data, "again.obj", "crate").cad_id == a.cad_id  # same bytes -> same model
    b = catalog.add(_box_bytes("obj", (1, 1, 1)).encode(), "cube.obj", "new-category")
    assert set(catalog.categories()) == {"crate", "new-category"}
    assert [m.cad_id for m in catalog.list(category="crate")] == [a.cad_id]
    catalog.remove(a.cad_id)
    with pytest.raises(CadposeError) as err:
        catalog.get(a.cad_id)
    assert err.value.code == ErrorCode.not_found
    assert catalog.get(b.cad_id).faces == 12


def test_category_slug():
    assert category_slug(" Dining Table ") == "dining_table"
    with pytest.raises(CadposeError):
        category_slug("../etc")


def test_catalog_watcher_sees_every_commit(catalog, tmp_path):
    """The worker's per-job 'anything new?' check: true once at first, then only after a change,
    including a change made by another process's connection to the same file."""
    import sqlite3

    watch = catalog.watcher()
    assert watch.changed() and not watch.changed()
    a = catalog.add(_box_bytes("obj").encode(), "box.obj", "crate")
    assert watch.changed() and not watch.changed()
    catalog.get(a.cad_id)  # reads are not changes
    assert not watch.changed()
    with sqlite3.connect(tmp_path / "c.sqlite") as other:  # e.g. the API process
        other.execute("UPDATE models SET status = 'ready' WHERE cad_id = ?", (a.cad_id,))
    assert watch.changed()
    catalog.remove(a.cad_id)
    assert watch.changed() and not watch.changed()
