"""The render cache: every model rendered at the 288 bin-centre views (cad_store/bins.py).

Per view it stores the F x F bbox-normalised colour crop (gray), its silhouette mask, depth
(half resolution, float16, metres), the crop intrinsics K (fx, fy, cx, cy of that crop render),
the crop box in the base camera (normalised image coordinates), a rotation-covariant silhouette
descriptor and the local features of the crop; per model also its rotational symmetry order
about +z (cad_store/symmetry.py), detected from those depth maps at build time. In-plane
rotation is not rendered: the stages rotate 2D silhouettes / keypoints instead (as GigaPose does).

Files: <cache_dir>/<CACHE_KEY>/<cad_id>-<params>.npz. CACHE_KEY hashes the cache format, renderer,
feature kind/version and the view parameters, so a change to any of them invalidates everything;
the per-model part hashes the content id and import parameters (scale, axes).
"""
from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from app.schemas import CadModelInfo
from cad_store import bins
from cad_store.features import FEATURE_VERSION, Features, extract
from cad_store.frames import make_transform, view_rotation
from cad_store.ingest import PreparedModel
from cad_store.render import RENDERER_VERSION, get_renderer
from cad_store.symmetry import NO_SYMMETRY, Symmetry, detect_symmetry
from cad_store.views import bbox_crop_affine, silhouette_descriptor

CACHE_FORMAT = 2  # 2: per-model symmetry order


@dataclass(frozen=True)
class CacheParams:
    crop_size: int = 160  # F: templates and photo crops are matched at F x F
    sil_size: int = 48  # rotation-search silhouette descriptor side
    distance_factor: float = 3.5  # camera distance = factor * bounding radius
    feature_kind: str = "akaze"  # measured best of sift / akaze / orb_teblid (docs/BENCHMARKS.md)

    def key(self) -> str:
        blob = json.dumps(
            {"format": CACHE_FORMAT, "renderer": RENDERER_VERSION, "features": FEATURE_VERSION, **self.__dict__},
            sort_keys=True,
        )
        return f"v{CACHE_FORMAT}-" + hashlib.sha256(blob.encode()).hexdigest()[:12]


def model_file_key(info: CadModelInfo) -> str:
    blob = f"{info.cad_id}|{info.scale:.9g}|{info.up_axis}|{info.front_axis}"
    return f"{info.cad_id}-{hashlib.sha256(blob.encode()).hexdigest()[:8]}"


def view_pose(view: int, radius: float, params: CacheParams) -> np.ndarray:
    """T_cam_from_canon (4, 4) of a cached view: bin-centre (a, e), in-plane 0, looking at the origin."""
    a, e = bins.view_angles(view)
    return make_transform(view_rotation(a, e, 0.0), [0.0, 0.0, params.distance_factor * radius])


def crop_intrinsics(hull: np.ndarray, T: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray]:
    """K (3, 3) of the size x size render that frames the projected hull like bbox_crop_affine.

    Returns (K, box) where box = (u0, v0, u1, v1) is the hull's extent in normalised coordinates (f=1, c=0).
    """
    pc = hull @ T[:3, :3].T + T[:3, 3]
    uv = pc[:, :2] / pc[:, 2:3]
    box = np.array([uv[:, 0].min(), uv[:, 1].min(), uv[:, 0].max(), uv[:, 1].max()])
    A = bbox_crop_affine(box, size)  # normalised coords -> crop pixels
    K = np.array([[A[0, 0], 0, A[0, 2]], [0, A[1, 1], A[1, 2]], [0, 0, 1.0]])
    return K, box


def build_model_views(key: str, prepared: PreparedModel, params: CacheParams, progress=None) -> dict[str, np.ndarray]:
    """Render and describe the 288 views of one model -> arrays ready for np.savez_compressed."""
    renderer = get_renderer()
    renderer.add_model(key, prepared.parts)
    F = params.crop_size
    n = bins.N_VIEWS
    gray = np.zeros((n, F, F), np.uint8)
    masks = np.zeros((n, F, F), bool)
    depth = np.zeros((n, F // 2, F // 2), np.float16)
    Ks = np.zeros((n, 4), np.float32)
    boxes = np.zeros((n, 4), np.float32)
    sil = np.zeros((n, params.sil_size * params.sil_size), np.float16)
    kp_xy, kp_desc, kp_off = [], [], [0]
    try:
        for v in range(n):
            T = view_pose(v, prepared.radius, params)
            K, box = crop_intrinsics(prepared.hull_vertices, T, F)
            rgb, d = renderer.render(key, T, K, F, F, color=True)
            m = d > 0
            g = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
            g[~m] = 0
            gray[v], masks[v] = g, m
            depth[v] = cv2.resize(d, (F // 2, F // 2), interpolation=cv2.INTER_NEAREST).astype(np.float16)
            Ks[v] = (K[0, 0], K[1, 1], K[0, 2], K[1, 2])
            boxes[v] = box
            if m.any():
                sil[v] = silhouette_descriptor(m, params.sil_size)
            f = extract(g, m, params.feature_kind)
            kp_xy.append(f.xy)
            kp_desc.append(f.desc)
            kp_off.append(kp_off[-1] + len(f))
            if progress is not None:
                progress(1)
    finally:
        renderer.drop_model(key)
    return {
        "gray": gray,
        "mask": np.packbits(masks, axis=-1),
        "depth": depth,
        "K": Ks,
        "box": boxes,
        "sil": sil,
        "kp_xy": np.concatenate(kp_xy).astype(np.float32),
        "kp_desc": np.concatenate(kp_desc).astype(np.uint8),
        "kp_off": np.asarray(kp_off, np.int64),
        "radius": np.float64(prepared.radius),
        "hull": prepared.hull_vertices.astype(np.float64),
        "T_canon_from_model": prepared.T_canon_from_model,
        "sym_order": np.int64(detect_symmetry(depth, radius=prepared.radius).order),
    }


def save_views(path: Path, arrays: dict[str, np.ndarray]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + f".{os.getpid()}.tmp.npz")
    np.savez_compressed(tmp, **arrays)
    tmp.replace(path)  # atomic: a half-written file is never taken for a finished one


@dataclass
class ModelViews:
    """One model's cached views, in memory (the worker's read side)."""

    cad_id: str
    category: str
    name: str
    radius: float
    hull: np.ndarray  # (H, 3) float64 convex-hull vertices, canonical frame, metres
    T_canon_from_model: np.ndarray  # (4, 4) uploaded model frame -> canonical
    K: np.ndarray  # (288, 4) float32 crop intrinsics
    sil: np.ndarray  # (288, S*S) float32
    kp_xy: np.ndarray
    kp_desc: np.ndarray
    kp_off: np.ndarray
    path: Path
    binary: bool = False
    symmetry: Symmetry = NO_SYMMETRY  # rotational symmetry about canonical +z (cad_store/symmetry.py)
    _npz: object = field(default=None, repr=False)

    def features(self, view: int) -> Features:
        a, b = self.kp_off[view], self.kp_off[view + 1]
        return Features(self.kp_xy[a:b], self.kp_desc[a:b], self.binary)

    def _file(self):
        if self._npz is None:
            self._npz = np.load(self.path)
        return self._npz

    def gray(self, view: int) -> np.ndarray:
        return self._file()["gray"][view]

    def mask(self, view: int) -> np.ndarray:
        F = self._file()["gray"].shape[-1]
        return np.unpackbits(self._file()["mask"][view], axis=-1, count=F).astype(bool)


class RenderCache:
    """Load-once index of cached views: lookup(category, view) -> candidates of that category."""

    def __init__(self, cache_dir: Path, params: CacheParams | None = None):
        self.params = params or CacheParams()
        self.root = Path(cache_dir) / self.params.key()
        self.models: dict[str, ModelViews] = {}
        self._by_category: dict[str, list[str]] = {}

    def path_for(self, info: CadModelInfo) -> Path:
        return self.root / f"{model_file_key(info)}.npz"

    def has(self, info: CadModelInfo) -> bool:
        return self.path_for(info).exists()

    def load_model(self, info: CadModelInfo) -> ModelViews:
        path = self.path_for(info)
        with np.load(path) as z:
            mv = ModelViews(
                cad_id=info.cad_id,
                category=info.category,
                name=info.name,
                radius=float(z["radius"]),
                hull=z["hull"],
                T_canon_from_model=z["T_canon_from_model"],
                K=z["K"],
                sil=z["sil"].astype(np.float32),
                kp_xy=z["kp_xy"],
                kp_desc=z["kp_desc"],
                kp_off=z["kp_off"],
                path=path,
                binary=self.params.feature_kind != "sift",
                symmetry=Symmetry(int(z["sym_order"])),
            )
        self.models[info.cad_id] = mv
        self._by_category.setdefault(info.category, [])
        if info.cad_id not in self._by_category[info.category]:
            self._by_category[info.category].append(info.cad_id)
        return mv

    def load(self, infos: list[CadModelInfo]) -> int:
        """Load every model whose cache file exists; returns how many were loaded."""
        n = 0
        for info in infos:
            if info.cad_id not in self.models and self.has(info):
                self.load_model(info)
                n += 1
        return n

    def unload(self, cad_id: str) -> None:
        mv = self.models.pop(cad_id, None)
        if mv is not None:
            self._by_category[mv.category].remove(mv.cad_id)

    def categories(self) -> list[str]:
        return sorted(c for c, ids in self._by_category.items() if ids)

    def category_models(self, category: str) -> list[ModelViews]:
        return [self.models[i] for i in self._by_category.get(category, [])]

    def lookup(self, category: str, view: int) -> list[tuple[ModelViews, Features]]:
        """All candidates of `category` at cached view `view` with their features."""
        return [(m, m.features(view)) for m in self.category_models(category)]
