"""One long-lived pyrender renderer per process (headless EGL).

pyrender pitfalls handled here: a pyrender.Mesh binds to the context of the renderer that first
drew it, and deleting a renderer breaks the others in the process — so there is exactly one
OffscreenRenderer, resized as needed, and its meshes are kept by model key.

Depth-only renders (silhouettes for placement and refinement) go through cad_store/depth_gl.py,
raw OpenGL in a context of its own (~1 ms instead of ~1.8-2.3 ms, sampled at pixel centres), and
so do the colour renders that placed candidates are compared with (`render_flat`: pyrender's
shading of vertex colours in one draw call, 2x supersampled, about a quarter of pyrender's time);
`CADPOSE_RAW_DEPTH=false` keeps both in pyrender. The render cache, the overlays and the test
sets use pyrender's colour renders.

Camera convention in: OpenCV K (pixel (0, 0) = centre of the top-left pixel) and
T_cam_from_canon (OpenCV camera). Out: rgb (H, W, 3) uint8 and depth (H, W) float32 metres
(0 = background).
"""
from __future__ import annotations

import logging
import os
import threading
from dataclasses import dataclass

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

import cv2  # noqa: E402
import numpy as np  # noqa: E402

RENDERER_VERSION = "pyrender-egl-1"


@dataclass(frozen=True)
class Light:
    """Directional light in camera coordinates (OpenCV), plus ambient level."""

    direction_cam: tuple[float, float, float] = (0.0, 0.3, 1.0)  # headlight, slightly from above
    intensity: float = 3.0
    color: tuple[float, float, float] = (1.0, 1.0, 1.0)
    ambient: float = 0.35


HEADLIGHT = Light()


def k_matrix(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def _import_torchvision_first() -> None:
    """torchvision imports triton, which segfaults when loaded after an EGL context exists (seen
    here with Mesa): load it before the first context, so a process may render first and run the
    networks later. Without torch installed there is nothing to do."""
    try:
        import torchvision  # noqa: F401
    except ImportError:
        pass


class Renderer:
    def __init__(self) -> None:
        import pyrender

        self._pyrender = pyrender
        self._renderer = None
        self._scenes: dict[str, tuple] = {}  # key -> (scene, camera node, light node)
        self._depth_scenes: dict[str, tuple] = {}  # key -> (merged-mesh scene, camera node)
        self._merged: dict[str, tuple[np.ndarray, np.ndarray]] = {}  # key -> (vertices, faces) for depth_gl
        self._parts: dict[str, list] = {}  # key -> trimesh parts, for the raw flat-colour mesh
        self._raw = None  # depth_gl.DepthRenderer, made with the pyrender context
        self._lock = threading.Lock()

    def _ensure(self, width: int, height: int):
        if self._renderer is None:
            _import_torchvision_first()
            self._renderer = self._pyrender.OffscreenRenderer(width, height)
            from app.settings import get_settings  # the process's settings, read once

            if get_settings().raw_depth:
                try:
                    from cad_store.depth_gl import DepthRenderer

                    self._raw = DepthRenderer()
                except Exception as e:  # a GL without 3.3 core: pyrender's path still works
                    logging.getLogger(__name__).warning("raw depth renderer unavailable (%s); using pyrender", e)
        elif (self._renderer.viewport_width, self._renderer.viewport_height) != (width, height):
            self._renderer.viewport_width = width
            self._renderer.viewport_height = height
        return self._renderer

    def has_model(self, key: str) -> bool:
        return key in self._scenes

    def add_model(self, key: str, parts) -> None:
        """Register trimesh parts (canonical frame) under `key`; no-op when already present.
        Each model keeps its own scene (meshes, camera, light nodes): a render only moves the
        camera and light, which costs a fraction of building a scene per call."""
        if key in self._scenes:
            return
        import trimesh

        pr = self._pyrender
        scene = pr.Scene(bg_color=[0, 0, 0, 0])
        for p in parts:
            scene.add(pr.Mesh.from_trimesh(p, smooth=False))
        cam = scene.add(pr.IntrinsicsCamera(1.0, 1.0, 0.0, 0.0))
        light = scene.add(pr.DirectionalLight())
        self._scenes[key] = (scene, cam, light)
        # depth-only renders need no materials: all parts as one plain mesh, one draw call
        # (refinement renders a model ~50 times per photo; models have up to dozens of parts)
        merged = trimesh.util.concatenate([trimesh.Trimesh(p.vertices, p.faces, process=False) for p in parts])
        self._merged[key] = (np.asarray(merged.vertices), np.asarray(merged.faces))
        self._parts[key] = list(parts)

    def _depth_scene(self, key: str) -> tuple:
        """pyrender's scene of the merged mesh, built on first use (only without the raw path)."""
        if key not in self._depth_scenes:
            import trimesh

            pr = self._pyrender
            scene = pr.Scene(bg_color=[0, 0, 0, 0])
            scene.add(pr.Mesh.from_trimesh(trimesh.Trimesh(*self._merged[key], process=False), smooth=False))
            self._depth_scenes[key] = (scene, scene.add(pr.IntrinsicsCamera(1.0, 1.0, 0.0, 0.0)))
        return self._depth_scenes[key]

    def drop_model(self, key: str) -> None:
        self._scenes.pop(key, None)
        self._depth_scenes.pop(key, None)
        self._merged.pop(key, None)
        self._parts.pop(key, None)
        if self._raw is not None:
            self._raw.drop_model(key)

    def render(
        self,
        key: str,
        T_cam_from_canon: np.ndarray,
        K: np.ndarray,
        width: int,
        height: int,
        color: bool = True,
        light: Light = HEADLIGHT,
        znear: float = 0.01,
        zfar: float = 1000.0,
    ) -> tuple[np.ndarray | None, np.ndarray]:
        pr = self._pyrender
        with self._lock:
            renderer = self._ensure(width, height)
            scene, cam_node, light_node = self._scenes[key]
            if not color and self._raw is not None:
                if not self._raw.has_model(key):
                    self._raw.add_model(key, *self._merged[key])
                return None, self._raw.render(key, T_cam_from_canon, K, width, height, znear, zfar)
            if not color:
                scene, cam_node = self._depth_scene(key)
            # pyrender's IntrinsicsCamera measures cx, cy in GL pixel units (pixel centres at +0.5).
            cam = cam_node.camera
            cam.fx, cam.fy, cam.cx, cam.cy = K[0, 0], K[1, 1], K[0, 2] + 0.5, K[1, 2] + 0.5
            cam.znear, cam.zfar = znear, zfar
            flip = np.diag([1.0, -1.0, -1.0, 1.0])
            cam_pose = np.linalg.inv(T_cam_from_canon) @ flip  # T_canon_from_camGL
            scene.set_pose(cam_node, cam_pose)
            if color:
                scene.ambient_light = np.array([light.ambient] * 3)
                d = np.asarray(light.direction_cam, float)
                d = d / np.linalg.norm(d)
                # DirectionalLight shines along its node's -z; build a GL frame whose -z is `d` (cv coords).
                from cad_store.frames import rotation_between

                R_light_cv = rotation_between(np.array([0.0, 0.0, 1.0]), d)  # cv: z forward
                light_pose_cam_gl = np.eye(4)
                light_pose_cam_gl[:3, :3] = flip[:3, :3] @ R_light_cv @ flip[:3, :3]
                light_node.light.color = np.asarray(light.color, float)
                light_node.light.intensity = light.intensity
                scene.set_pose(light_node, cam_pose @ light_pose_cam_gl)
                rgb, depth = renderer.render(scene)
                return np.ascontiguousarray(rgb[..., :3]), depth.astype(np.float32)
            depth = renderer.render(scene, flags=pr.RenderFlags.DEPTH_ONLY)
            return None, depth.astype(np.float32)

    def silhouettes(self, key: str, Ts: list[np.ndarray], K: np.ndarray, width: int, height: int,
                    znear: float = 0.01, zfar: float = 1000.0) -> list[np.ndarray]:
        """(height, width) bool silhouettes (depth > 0) of the model at each pose of Ts: the raw
        renderer draws them side by side and reads them back at once (depth_gl.silhouettes);
        without it, one pyrender depth render each."""
        with self._lock:
            self._ensure(width, height)
            if self._raw is not None:
                if not self._raw.has_model(key):
                    self._raw.add_model(key, *self._merged[key])
                return self._raw.silhouettes(key, list(Ts), K, width, height, znear, zfar)
        return [self.render(key, T, K, width, height, color=False, znear=znear, zfar=zfar)[1] > 0 for T in Ts]

    def render_flat(self, key: str, T_cam_from_canon: np.ndarray, K: np.ndarray, width: int, height: int,
                    light: Light = HEADLIGHT, supersample: int = 2) -> tuple[np.ndarray, np.ndarray]:
        """A cheap colour render for comparing with a photo: (rgb (H, W, 3) uint8, mask (H, W) bool).
        Raw GL when available: one draw call with pyrender's shading of vertex colours, 2x
        supersampled in 2.4-3.3 ms against pyrender's 8-12 ms (side by side). Otherwise pyrender's
        colour render and its depth > 0. supersample: the raw render is drawn that many times
        larger and area-averaged (mask: coverage >= 1/2), in place of pyrender's 4x multisampling
        (tuning-set top-1 78.1 % at 1, 79.2 % at 2, 79.9 % with pyrender's renders;
        docs/BENCHMARKS.md)."""
        with self._lock:
            self._ensure(width, height)
            if self._raw is not None:
                if not self._raw.has_colour_model(key):
                    self._raw.add_colour_model(key, *flat_colour_mesh(self._parts[key]))
                s = max(1, int(supersample))
                # pixel centres: x_big = s (x + 0.5) - 0.5
                Ks = np.array([[K[0, 0] * s, 0.0, (K[0, 2] + 0.5) * s - 0.5], [0.0, K[1, 1] * s, (K[1, 2] + 0.5) * s - 0.5],
                               [0.0, 0.0, 1.0]])
                rgb, mask = self._raw.render_colour(key, T_cam_from_canon, Ks, width * s, height * s, light.direction_cam,
                                                    light.ambient, light.intensity)
                if s == 1:
                    return rgb, mask
                rgb = cv2.resize(rgb, (width, height), interpolation=cv2.INTER_AREA)
                mask = cv2.resize(mask.astype(np.float32), (width, height), interpolation=cv2.INTER_AREA) >= 0.5
                return rgb, mask
        rgb, depth = self.render(key, T_cam_from_canon, K, width, height, color=True, light=light)
        return rgb, depth > 0


def flat_colour_mesh(parts) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """trimesh parts (vertex or face colours) -> unshared triangle vertices (3N, 3), each with its
    face's normal (3N, 3) and its colour (3N, 3) in 0..1, as pyrender shades smooth=False meshes."""
    pos, nrm, col = [], [], []
    for p in parts:
        tri = np.asarray(p.vertices)[np.asarray(p.faces)].reshape(-1, 3)
        pos.append(tri)
        nrm.append(np.repeat(np.asarray(p.face_normals), 3, axis=0))
        v = p.visual
        if getattr(v, "kind", None) == "face":
            c = np.repeat(np.asarray(v.face_colors)[:, :3], 3, axis=0)
        elif getattr(v, "kind", None) == "vertex":
            c = np.asarray(v.vertex_colors)[np.asarray(p.faces)].reshape(-1, 4)[:, :3]
        else:  # no colours: pyrender's default white
            c = np.full((len(tri), 3), 255)
        col.append(c / 255.0)
    return np.vstack(pos), np.vstack(nrm), np.vstack(col)


_RENDERER: Renderer | None = None
_RENDERER_LOCK = threading.Lock()


def get_renderer() -> Renderer:
    """The process-wide renderer (created on first use)."""
    global _RENDERER
    with _RENDERER_LOCK:
        if _RENDERER is None:
            _RENDERER = Renderer()
        return _RENDERER
