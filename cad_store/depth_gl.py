"""Depth-only renders in raw OpenGL: the silhouettes of placement and refinement, about 2x cheaper.

pyrender spends ~1.8 ms on a 112 px depth render, mostly fixed cost: Python per draw, and a
4x multisampled framebuffer (hard-coded) that is resolved by a blit before the read. A silhouette
needs neither. This renderer draws a model's merged mesh with one minimal shader into a
single-sample depth framebuffer in its own EGL context (pyrender makes its context current on
every render, so the two do not disturb each other) and reads the depth back.

Its output is pyrender's depth convention (metres along the optical axis, 0 = background) with
the same projection (pyrender.IntrinsicsCamera's matrix). A depth pixel is sampled at its centre,
where pyrender's resolve takes one sample of the 4x pattern, off centre: the two silhouettes
differ along edges by a sub-pixel shift (tests/cad_store/test_depth_gl.py).
"""
from __future__ import annotations

import ctypes

import numpy as np

_VERTEX = """#version 330 core
layout(location = 0) in vec3 position;
uniform mat4 mvp;
void main() { gl_Position = mvp * vec4(position, 1.0); }
"""
_FRAGMENT = """#version 330 core
void main() { }
"""


def projection_matrix(K: np.ndarray, width: int, height: int, znear: float, zfar: float) -> np.ndarray:
    """OpenGL projection of OpenCV intrinsics K (pixel (0, 0) = centre of the top-left pixel):
    pyrender's own IntrinsicsCamera matrix, with its cx, cy in GL pixel units (+0.5), as
    cad_store.render passes them."""
    from pyrender import IntrinsicsCamera

    cam = IntrinsicsCamera(K[0, 0], K[1, 1], K[0, 2] + 0.5, K[1, 2] + 0.5, znear=znear, zfar=zfar)
    return cam.get_projection_matrix(width, height)


def linear_depth(buf: np.ndarray, znear: float, zfar: float) -> np.ndarray:
    """Window depth in [0, 1] (1 = cleared) -> metres along the axis, 0 for background (pyrender's
    formula)."""
    d = buf.astype(np.float64)
    bg = d >= 1.0
    ndc = 2.0 * d - 1.0
    out = 2.0 * znear * zfar / (zfar + znear - ndc * (zfar - znear))
    out[bg] = 0.0
    return out.astype(np.float32)


class DepthRenderer:
    """Raw-GL depth renders of registered meshes (canonical frame), one EGL context of its own."""

    def __init__(self) -> None:
        from pyrender.platforms.egl import EGLPlatform

        self._platform = EGLPlatform(64, 64)
        self._platform.init_context()
        self._platform.make_current()
        from OpenGL import GL

        self._gl = GL
        self._program = self._link()
        self._mvp = GL.glGetUniformLocation(self._program, "mvp")
        self._models: dict[str, tuple[int, int, int, int]] = {}  # key -> (VAO, VBO, EBO, index count)
        self._fbo = None
        self._size = (0, 0)

    def _link(self) -> int:
        GL = self._gl
        program = GL.glCreateProgram()
        for kind, src in ((GL.GL_VERTEX_SHADER, _VERTEX), (GL.GL_FRAGMENT_SHADER, _FRAGMENT)):
            sh = GL.glCreateShader(kind)
            GL.glShaderSource(sh, src)
            GL.glCompileShader(sh)
            if not GL.glGetShaderiv(sh, GL.GL_COMPILE_STATUS):
                raise RuntimeError(GL.glGetShaderInfoLog(sh).decode())
            GL.glAttachShader(program, sh)
        GL.glLinkProgram(program)
        if not GL.glGetProgramiv(program, GL.GL_LINK_STATUS):
            raise RuntimeError(GL.glGetProgramInfoLog(program).decode())
        return program

    def _framebuffer(self, width: int, height: int) -> None:
        GL = self._gl
        if self._size == (width, height):
            return
        if self._fbo is not None:
            GL.glDeleteFramebuffers(1, [self._fbo])
            GL.glDeleteRenderbuffers(1, [self._depth_rb])
        self._depth_rb = GL.glGenRenderbuffers(1)
        GL.glBindRenderbuffer(GL.GL_RENDERBUFFER, self._depth_rb)
        GL.glRenderbufferStorage(GL.GL_RENDERBUFFER, GL.GL_DEPTH_COMPONENT24, width, height)
        self._fbo = GL.glGenFramebuffers(1)
        GL.glBindFramebuffer(GL.GL_FRAMEBUFFER, self._fbo)
        GL.glFramebufferRenderbuffer(GL.GL_FRAMEBUFFER, GL.GL_DEPTH_ATTACHMENT, GL.GL_RENDERBUFFER, self._depth_rb)
        GL.glDrawBuffer(GL.GL_NONE)
        GL.glReadBuffer(GL.GL_NONE)
        if GL.glCheckFramebufferStatus(GL.GL_FRAMEBUFFER) != GL.GL_FRAMEBUFFER_COMPLETE:
            raise RuntimeError("depth framebuffer incomplete")
        self._size = (width, height)

    def has_model(self, key: str) -> bool:
        return key in self._models

    def add_model(self, key: str, vertices: np.ndarray, faces: np.ndarray) -> None:
        if key in self._models:
            return
        GL = self._gl
        self._platform.make_current()
        vao = GL.glGenVertexArrays(1)
        GL.glBindVertexArray(vao)
        vbo, ebo = GL.glGenBuffers(2)
        v = np.ascontiguousarray(vertices, np.float32)
        f = np.ascontiguousarray(faces, np.uint32)
        GL.glBindBuffer(GL.GL_ARRAY_BUFFER, vbo)
        GL.glBufferData(GL.GL_ARRAY_BUFFER, v.nbytes, v, GL.GL_STATIC_DRAW)
        GL.glBindBuffer(GL.GL_ELEMENT_ARRAY_BUFFER, ebo)
        GL.glBufferData(GL.GL_ELEMENT_ARRAY_BUFFER, f.nbytes, f, GL.GL_STATIC_DRAW)
        GL.glEnableVertexAttribArray(0)
        GL.glVertexAttribPointer(0, 3, GL.GL_FLOAT, GL.GL_FALSE, 0, ctypes.c_void_p(0))
        GL.glBindVertexArray(0)
        self._models[key] = (vao, vbo, ebo, int(f.size))

    def drop_model(self, key: str) -> None:
        if key not in self._models:
            return
        GL = self._gl
        vao, vbo, ebo, _ = self._models.pop(key)
        self._platform.make_current()
        GL.glDeleteVertexArrays(1, [vao])
        GL.glDeleteBuffers(2, [vbo, ebo])

    def render(self, key: str, T_cam_from_canon: np.ndarray, K: np.ndarray, width: int, height: int,
               znear: float = 0.01, zfar: float = 1000.0) -> np.ndarray:
        """(height, width) float32 depth in metres, 0 = background."""
        GL = self._gl
        self._platform.make_current()
        self._framebuffer(width, height)
        vao, _, _, n = self._models[key]
        # camera: OpenCV (x right, y down, z forward) -> OpenGL (y up, z backward)
        V = np.diag([1.0, -1.0, -1.0, 1.0]) @ np.asarray(T_cam_from_canon, np.float64)
        mvp = (projection_matrix(K, width, height, znear, zfar) @ V).astype(np.float32)
        GL.glBindFramebuffer(GL.GL_FRAMEBUFFER, self._fbo)
        GL.glViewport(0, 0, width, height)
        GL.glEnable(GL.GL_DEPTH_TEST)
        GL.glDepthFunc(GL.GL_LESS)
        GL.glEnable(GL.GL_CULL_FACE)  # back faces culled, as pyrender does for single-sided materials:
        GL.glCullFace(GL.GL_BACK)  # an open mesh seen from behind leaves the same holes as in colour
        GL.glFrontFace(GL.GL_CCW)
        GL.glClearDepth(1.0)
        GL.glClear(GL.GL_DEPTH_BUFFER_BIT)
        GL.glUseProgram(self._program)
        GL.glUniformMatrix4fv(self._mvp, 1, GL.GL_TRUE, mvp)
        GL.glBindVertexArray(vao)
        GL.glDrawElements(GL.GL_TRIANGLES, n, GL.GL_UNSIGNED_INT, ctypes.c_void_p(0))
        GL.glBindVertexArray(0)
        buf = GL.glReadPixels(0, 0, width, height, GL.GL_DEPTH_COMPONENT, GL.GL_FLOAT)
        depth = np.frombuffer(buf, np.float32).reshape(height, width)[::-1]
        return linear_depth(depth, znear, zfar)
