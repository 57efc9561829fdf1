"""Mesh ingest: file bytes -> validated, unit-scaled model in canonical frame (or mesh_invalid).

A PreparedModel carries the parts to render (canonical frame, metres, colour visuals only — a
texture without UVs would crash the shader), the convex-hull vertices used by the fit stage, and
T_canon_from_model, the transform that takes uploaded-frame points (after the unit scale) to the
canonical frame (cad_store/frames.py). Every pose reported to clients is composed with it.
"""
from __future__ import annotations

import io
from dataclasses import dataclass

import numpy as np
import trimesh

from app.errors import CadposeError, ErrorCode
from cad_store.frames import canon_from_uploaded_rotation, make_transform

UNIT_SCALE = {"m": 1.0, "cm": 0.01, "mm": 0.001, "in": 0.0254}
FILE_TYPES = {"obj", "glb", "gltf", "ply", "stl", "off"}


@dataclass(frozen=True)
class PreparedModel:
    parts: list[trimesh.Trimesh]  # canonical frame, metres, ColorVisuals
    hull_vertices: np.ndarray  # (H, 3) float64, canonical frame, metres
    T_canon_from_model: np.ndarray  # (4, 4) float64
    extents_m: tuple[float, float, float]  # uploaded frame, metres
    n_faces: int
    n_vertices: int
    radius: float  # bounding-sphere radius about the canonical origin, metres

    @property
    def diameter(self) -> float:
        return 2.0 * self.radius


def file_type_of(filename: str) -> str:
    ext = filename.rsplit(".", 1)[-1].lower() if "." in filename else ""
    if ext not in FILE_TYPES:
        raise CadposeError(
            ErrorCode.mesh_invalid, f"unsupported mesh file type '.{ext}'; use one of {sorted(FILE_TYPES)}"
        )
    return ext


def unit_scale(units: str = "m", scale: float | None = None) -> float:
    if scale is not None:
        if not np.isfinite(scale) or scale <= 0:
            raise CadposeError(ErrorCode.mesh_invalid, "scale must be a positive finite number")
        return float(scale)
    if units not in UNIT_SCALE:
        raise CadposeError(ErrorCode.mesh_invalid, f"units must be one of {sorted(UNIT_SCALE)}")
    return UNIT_SCALE[units]


def load_parts(data: bytes, file_type: str) -> list[trimesh.Trimesh]:
    """Parse bytes into meshes with their scene transforms applied (uploaded frame, file units)."""
    try:
        loaded = trimesh.load(io.BytesIO(data), file_type=file_type, process=False)
    except Exception as exc:  # trimesh raises many types for bad files
        raise CadposeError(ErrorCode.mesh_invalid, f"could not parse the file as {file_type.upper()}: {exc}") from None
    if isinstance(loaded, trimesh.Scene):
        parts = []
        for node in loaded.graph.nodes_geometry:
            transform, geom_name = loaded.graph[node]
            geom = loaded.geometry[geom_name]
            if isinstance(geom, trimesh.Trimesh) and len(geom.faces):
                g = geom.copy()
                g.apply_transform(transform)
                parts.append(g)
        return parts
    if isinstance(loaded, trimesh.Trimesh):
        return [loaded] if len(loaded.faces) else []
    return []


def _color_visual(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """Replace textures by vertex colours (flat-colour kits map UVs into palettes, so this is exact)."""
    vis = mesh.visual
    try:
        if isinstance(vis, trimesh.visual.TextureVisuals):
            has_image = getattr(vis.material, "image", None) is not None or (
                getattr(vis.material, "baseColorTexture", None) is not None
            )
            if vis.uv is not None and has_image:
                mesh.visual = vis.to_color()
            else:
                color = np.asarray(getattr(vis.material, "main_color", [180, 180, 180, 255]), dtype=np.uint8)
                mesh.visual = trimesh.visual.ColorVisuals(mesh, face_colors=np.tile(color, (len(mesh.faces), 1)))
    except Exception:
        mesh.visual = trimesh.visual.ColorVisuals(mesh, face_colors=np.tile([180, 180, 180, 255], (len(mesh.faces), 1)))
    return mesh


def prepare_model(
    data: bytes,
    file_type: str,
    scale: float = 1.0,
    up_axis: str = "+y",
    front_axis: str = "+z",
    max_faces: int = 2_000_000,
    render_max_faces: int = 50_000,
) -> PreparedModel:
    """Validate and canonicalise a mesh file. Raises CadposeError(mesh_invalid) with the reason."""
    if not data:
        raise CadposeError(ErrorCode.mesh_invalid, "the mesh file is empty")
    try:
        R = canon_from_uploaded_rotation(up_axis, front_axis)
    except ValueError as exc:
        raise CadposeError(ErrorCode.mesh_invalid, str(exc)) from None
    parts = load_parts(data, file_type)
    if not parts:
        raise CadposeError(ErrorCode.mesh_invalid, "the file contains no triangles")
    n_faces = sum(len(p.faces) for p in parts)
    if n_faces > max_faces:
        raise CadposeError(ErrorCode.mesh_invalid, f"the mesh has {n_faces} faces; the limit is {max_faces}")
    verts = np.concatenate([np.asarray(p.vertices, dtype=np.float64) for p in parts]) * scale
    if not np.all(np.isfinite(verts)):
        raise CadposeError(ErrorCode.mesh_invalid, "the mesh has non-finite (NaN or infinite) vertex coordinates")
    lo, hi = verts.min(axis=0), verts.max(axis=0)
    extents = hi - lo
    if extents.max() <= 1e-9 or np.sort(extents)[1] <= 1e-9:
        raise CadposeError(ErrorCode.mesh_invalid, f"the mesh has zero extent (extents {extents.tolist()} m)")
    centre = (lo + hi) / 2.0
    T = make_transform(R, -R @ centre) @ np.diag([scale, scale, scale, 1.0])  # model(file units) -> canon
    T_canon_from_model = make_transform(R, -R @ centre)  # model frame is after the unit scale (SPEC)
    out_parts = []
    for p in parts:
        p = _color_visual(p)
        p.apply_transform(T)
        if n_faces > render_max_faces:  # simplify for rendering only; hull and extents use full mesh
            target = max(4, int(len(p.faces) * render_max_faces / n_faces))
            try:
                p = p.simplify_quadric_decimation(face_count=target)
            except Exception:
                pass  # keep full resolution if the simplifier is unavailable
        out_parts.append(p)
    canon = (verts - centre) @ R.T  # full-resolution vertices, canonical frame
    try:
        hull = trimesh.convex.convex_hull(canon).vertices
    except Exception:
        hull = canon
    return PreparedModel(
        parts=out_parts,
        hull_vertices=np.asarray(hull, dtype=np.float64),
        T_canon_from_model=T_canon_from_model,
        extents_m=tuple(float(x) for x in extents),
        n_faces=n_faces,
        n_vertices=len(verts),
        radius=float(np.linalg.norm(canon, axis=1).max()),
    )
