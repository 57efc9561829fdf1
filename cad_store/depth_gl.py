"""Raw-OpenGL renders: the depth-only silhouettes of placement and refinement (about 2x cheaper
than pyrender's), and the flat colour renders placed candidates are compared with (~1.3 ms a
112 px render against pyrender's ~9 ms, with pyrender's own shading of vertex-coloured meshes).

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
# Flat-shaded colour with pyrender's own shading of a vertex-coloured mesh (its mesh.frag): the
# default material (metallic 0.2, roughness 0.8, white base), one directional light's
# metallic-roughness BRDF plus ambient, times the vertex colour, gamma 1 / 2.2. No MSAA.
_COLOUR_VERTEX = """#version 330 core
layout(location = 0) in vec3 position;
layout(location = 1) in vec3 normal;
layout(location = 2) in vec3 colour;
uniform mat4 mvp;
uniform mat4 model_view;  // canonical -> camera (OpenCV)
out vec3 v_normal;
out vec3 v_position;
out vec3 v_colour;
void main() {
    gl_Position = mvp * vec4(position, 1.0);
    v_normal = mat3(model_view) * normal;
    v_position = (model_view * vec4(position, 1.0)).xyz;
    v_colour = colour;
}
"""
_COLOUR_FRAGMENT = """#version 330 core
in vec3 v_normal;
in vec3 v_position;
in vec3 v_colour;
uniform vec3 to_light;  // unit vector towards the light, camera (OpenCV) frame
uniform float intensity;
uniform float ambient;
out vec4 frag;
const float PI = 3.141592653589793;
void main() {
    const float metallic = 0.2, roughness = 0.8;
    vec3 n = normalize(v_normal), v = normalize(-v_position), l = to_light, h = normalize(l + v);
    float nl = clamp(dot(n, l), 0.001, 1.0), nv = clamp(abs(dot(n, v)), 0.001, 1.0);
    float nh = clamp(dot(n, h), 0.0, 1.0), vh = clamp(dot(v, h), 0.0, 1.0);
    float c_diff = 0.96 * (1.0 - metallic), f0 = mix(0.04, 1.0, metallic);
    float F = f0 + (1.0 - f0) * pow(clamp(1.0 - vh, 0.0, 1.0), 5.0);
    float k = (roughness + 1.0) * (roughness + 1.0) / 8.0;
    float G = nv / (nv * (1.0 - k) + k) * nl / (nl * (1.0 - k) + k);
    float a2 = pow(roughness, 4.0), den = nh * nh * (a2 - 1.0) + 1.0;
    float D = a2 / (PI * den * den);
    float light = nl * intensity * ((1.0 - F) * c_diff / PI + F * G * D / (4.0 * nl * nv + 0.001)) + ambient;
    frag = vec4(clamp(pow(v_colour * light, vec3(1.0 / 2.2)), 0.0, 1.0), 1.0);
}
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


def mvp_matrix(P: np.ndarray, T_cam_from_canon: np.ndarray) -> np.ndarray:
    """(4, 4) float32 clip-from-canonical matrix: projection P after the camera pose, the camera
    turned from OpenCV's axes (x right, y down, z forward) to OpenGL's (y up, z backward)."""
    V = np.diag([1.0, -1.0, -1.0, 1.0]) @ np.asarray(T_cam_from_canon, np.float64)
    return (P @ V).astype(np.float32)


TILES = 12  # silhouettes drawn per pass (the refinement's compass search tries 12 poses a step)


class DepthRenderer:
    """Raw-GL depth renders of registered meshes (canonical frame), one EGL context of its own."""

    def __init__(self) -> None:
        from pyrender.platforms.egl import EGLPlatform

        self._platform = EGLPlatform(64, 64)
        self._platform.init_context()
        self._platform.make_current()
        from OpenGL import GL

        self._gl = GL
        self._program = self._link(_VERTEX, _FRAGMENT)
        self._mvp = GL.glGetUniformLocation(self._program, "mvp")
        self._models: dict[str, tuple[int, int, int, int]] = {}  # key -> (VAO, VBO, EBO, index count)
        self._fbos: dict[tuple, tuple] = {}  # (colour?, slot) -> ((width, height), framebuffer, renderbuffers)
        self._colour_program = self._link(_COLOUR_VERTEX, _COLOUR_FRAGMENT)
        self._cu = {n: GL.glGetUniformLocation(self._colour_program, n) for n in ("mvp", "model_view", "to_light", "ambient", "intensity")}
        self._colour_models: dict[str, tuple[int, int, int]] = {}  # key -> (VAO, VBO, vertex count)
        self._tile_depth: np.ndarray | None = None  # silhouettes()'s read-back buffer

    def _link(self, vertex_src: str, fragment_src: str) -> int:
        GL = self._gl
        program = GL.glCreateProgram()
        for kind, src in ((GL.GL_VERTEX_SHADER, vertex_src), (GL.GL_FRAGMENT_SHADER, fragment_src)):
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

    def _make_framebuffer(self, width: int, height: int, colour: bool) -> tuple[int, list[int]]:
        """A single-sample framebuffer: a 24-bit depth renderbuffer, and an RGBA8 one when colour.
        -> (framebuffer, its renderbuffers)."""
        GL = self._gl
        formats = ([GL.GL_RGBA8] if colour else []) + [GL.GL_DEPTH_COMPONENT24]
        rbs = [int(r) for r in np.atleast_1d(GL.glGenRenderbuffers(len(formats)))]
        fbo = GL.glGenFramebuffers(1)
        GL.glBindFramebuffer(GL.GL_FRAMEBUFFER, fbo)
        for rb, fmt in zip(rbs, formats):
            GL.glBindRenderbuffer(GL.GL_RENDERBUFFER, rb)
            GL.glRenderbufferStorage(GL.GL_RENDERBUFFER, fmt, width, height)
            attach = GL.GL_DEPTH_ATTACHMENT if fmt == GL.GL_DEPTH_COMPONENT24 else GL.GL_COLOR_ATTACHMENT0
            GL.glFramebufferRenderbuffer(GL.GL_FRAMEBUFFER, attach, GL.GL_RENDERBUFFER, rb)
        if not colour:
            GL.glDrawBuffer(GL.GL_NONE)
            GL.glReadBuffer(GL.GL_NONE)
        if GL.glCheckFramebufferStatus(GL.GL_FRAMEBUFFER) != GL.GL_FRAMEBUFFER_COMPLETE:
            raise RuntimeError(("colour" if colour else "depth") + " framebuffer incomplete")
        return fbo, rbs

    def _framebuffer(self, width: int, height: int, colour: bool, slot: str = "") -> int:
        """The depth or colour pass's framebuffer at this size (rebuilt when the size changes);
        slot: a pass of its own (the tiled silhouettes), so passes of other sizes do not rebuild it."""
        GL = self._gl
        key = (colour, slot)
        size, fbo, rbs = self._fbos.get(key, ((0, 0), None, []))
        if size != (width, height):
            if fbo is not None:
                GL.glDeleteFramebuffers(1, [fbo])
                GL.glDeleteRenderbuffers(len(rbs), rbs)
            fbo, rbs = self._make_framebuffer(width, height, colour)
            self._fbos[key] = ((width, height), fbo, rbs)
        return fbo

    def _start_pass(self, fbo: int, T_cam_from_canon, K, width: int, height: int, znear: float, zfar: float) -> np.ndarray:
        """Bind fbo, set the state both passes share; -> the (4, 4) float32 MVP matrix."""
        GL = self._gl
        GL.glBindFramebuffer(GL.GL_FRAMEBUFFER, fbo)
        GL.glViewport(0, 0, width, height)
        GL.glEnable(GL.GL_DEPTH_TEST)
        GL.glDepthFunc(GL.GL_LESS)
        GL.glEnable(GL.GL_CULL_FACE)  # back faces culled, as pyrender does for single-sided materials:
        GL.glCullFace(GL.GL_BACK)  # an open mesh seen from behind leaves the same holes as in colour
        GL.glFrontFace(GL.GL_CCW)
        GL.glClearDepth(1.0)
        return mvp_matrix(projection_matrix(K, width, height, znear, zfar), T_cam_from_canon)

    def _free(self, vao: int, buffers: list[int]) -> None:
        GL = self._gl
        self._platform.make_current()
        GL.glDeleteVertexArrays(1, [vao])
        GL.glDeleteBuffers(len(buffers), buffers)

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
        if key in self._models:
            vao, vbo, ebo, _ = self._models.pop(key)
            self._free(vao, [vbo, ebo])
        if key in self._colour_models:
            vao, vbo, _ = self._colour_models.pop(key)
            self._free(vao, [vbo])

    # -- flat colour ------------------------------------------------------------------------
    def has_colour_model(self, key: str) -> bool:
        return key in self._colour_models

    def add_colour_model(self, key: str, positions: np.ndarray, normals: np.ndarray, colours: np.ndarray) -> None:
        """Unshared triangle vertices (3N, 3) with their face's normal and colour (0..1 RGB)."""
        if key in self._colour_models:
            return
        GL = self._gl
        self._platform.make_current()
        data = np.ascontiguousarray(np.hstack([positions, normals, colours]), np.float32)
        vao = GL.glGenVertexArrays(1)
        GL.glBindVertexArray(vao)
        vbo = GL.glGenBuffers(1)
        GL.glBindBuffer(GL.GL_ARRAY_BUFFER, vbo)
        GL.glBufferData(GL.GL_ARRAY_BUFFER, data.nbytes, data, GL.GL_STATIC_DRAW)
        for loc in range(3):
            GL.glEnableVertexAttribArray(loc)
            GL.glVertexAttribPointer(loc, 3, GL.GL_FLOAT, GL.GL_FALSE, 36, ctypes.c_void_p(12 * loc))
        GL.glBindVertexArray(0)
        self._colour_models[key] = (vao, vbo, int(len(data)))

    def render_colour(self, key: str, T_cam_from_canon: np.ndarray, K: np.ndarray, width: int, height: int,
                      light_dir_cam=(0.0, 0.3, 1.0), ambient: float = 0.35, intensity: float = 3.0,
                      znear: float = 0.01, zfar: float = 1000.0) -> tuple[np.ndarray, np.ndarray]:
        """-> (rgb (height, width, 3) uint8, mask (height, width) bool). light_dir_cam: the
        direction the light travels, camera (OpenCV) frame, as cad_store.render.Light."""
        GL = self._gl
        self._platform.make_current()
        fbo = self._framebuffer(width, height, colour=True)
        vao, _, n = self._colour_models[key]
        mvp = self._start_pass(fbo, T_cam_from_canon, K, width, height, znear, zfar)
        d = -np.asarray(light_dir_cam, np.float64)
        d /= np.linalg.norm(d)
        GL.glClearColor(0.0, 0.0, 0.0, 0.0)
        GL.glClear(GL.GL_COLOR_BUFFER_BIT | GL.GL_DEPTH_BUFFER_BIT)
        GL.glUseProgram(self._colour_program)
        GL.glUniformMatrix4fv(self._cu["mvp"], 1, GL.GL_TRUE, mvp)
        GL.glUniformMatrix4fv(self._cu["model_view"], 1, GL.GL_TRUE, np.asarray(T_cam_from_canon, np.float32))
        GL.glUniform3f(self._cu["to_light"], *d.astype(np.float32))
        GL.glUniform1f(self._cu["ambient"], float(ambient))
        GL.glUniform1f(self._cu["intensity"], float(intensity))
        GL.glBindVertexArray(vao)
        GL.glDrawArrays(GL.GL_TRIANGLES, 0, n)
        GL.glBindVertexArray(0)
        buf = GL.glReadPixels(0, 0, width, height, GL.GL_RGBA, GL.GL_UNSIGNED_BYTE)
        rgba = np.frombuffer(buf, np.uint8).reshape(height, width, 4)[::-1]
        return np.ascontiguousarray(rgba[..., :3]), rgba[..., 3] > 0

    def render(self, key: str, T_cam_from_canon: np.ndarray, K: np.ndarray, width: int, height: int,
               znear: float = 0.01, zfar: float = 1000.0) -> np.ndarray:
        """(height, width) float32 depth in metres, 0 = background."""
        GL = self._gl
        self._platform.make_current()
        fbo = self._framebuffer(width, height, colour=False)
        vao, _, _, n = self._models[key]
        mvp = self._start_pass(fbo, T_cam_from_canon, K, width, height, znear, zfar)
        GL.glClear(GL.GL_DEPTH_BUFFER_BIT)
        GL.glUseProgram(self._program)
        GL.glUniformMatrix4fv(self._mvp, 1, GL.GL_TRUE, mvp)
        GL.glBindVertexArray(vao)
        GL.glDrawElements(GL.GL_TRIANGLES, n, GL.GL_UNSIGNED_INT, ctypes.c_void_p(0))
        GL.glBindVertexArray(0)
        buf = GL.glReadPixels(0, 0, width, height, GL.GL_DEPTH_COMPONENT, GL.GL_FLOAT)
        depth = np.frombuffer(buf, np.float32).reshape(height, width)[::-1]
        return linear_depth(depth, znear, zfar)

    def silhouettes(self, key: str, Ts: list[np.ndarray], K: np.ndarray, width: int, height: int,
                    znear: float = 0.01, zfar: float = 1000.0) -> list[np.ndarray]:
        """(height, width) bool silhouettes of the model at each pose of Ts, up to TILES of them
        drawn side by side into one framebuffer (a viewport and scissor box per tile) and read
        back once: one pass's set-up, synchronisation and read-back for twelve poses (measured
        0.5-0.8 x render()'s cost a silhouette, docs/BENCHMARKS.md). Each tile is render()'s
        rasterisation (its depth > 0) shifted by whole pixels: the same up to sub-pixel rounding
        at an edge."""
        if not Ts:
            return []
        GL = self._gl
        self._platform.make_current()
        n = len(Ts)
        fbo = self._framebuffer(width * TILES, height, colour=False, slot="tiles")
        vao, _, _, count = self._models[key]
        P = projection_matrix(K, width, height, znear, zfar)
        out = []
        for first in range(0, n, TILES):
            batch = Ts[first:first + TILES]
            self._start_pass(fbo, batch[0], K, width * TILES, height, znear, zfar)
            GL.glClear(GL.GL_DEPTH_BUFFER_BIT)
            GL.glUseProgram(self._program)
            GL.glBindVertexArray(vao)
            GL.glEnable(GL.GL_SCISSOR_TEST)  # no fragment of one tile may land in the next
            for i, T in enumerate(batch):
                GL.glViewport(width * i, 0, width, height)
                GL.glScissor(width * i, 0, width, height)
                GL.glUniformMatrix4fv(self._mvp, 1, GL.GL_TRUE, mvp_matrix(P, T))
                GL.glDrawElements(GL.GL_TRIANGLES, count, GL.GL_UNSIGNED_INT, ctypes.c_void_p(0))
            GL.glDisable(GL.GL_SCISSOR_TEST)
            GL.glBindVertexArray(0)
            # into one kept buffer whose rows are the pass's full width, not a fresh 0.6 MB array a pass
            if self._tile_depth is None or self._tile_depth.shape != (height, width * TILES):
                self._tile_depth = np.empty((height, width * TILES), np.float32)
            GL.glPixelStorei(GL.GL_PACK_ROW_LENGTH, width * TILES)
            try:
                GL.glReadPixels(0, 0, width * len(batch), height, GL.GL_DEPTH_COMPONENT, GL.GL_FLOAT, self._tile_depth)
            finally:  # the other read-backs assume tightly packed rows
                GL.glPixelStorei(GL.GL_PACK_ROW_LENGTH, 0)
            rows = self._tile_depth[::-1]
            out += [rows[:, width * i:width * (i + 1)] < 1.0 for i in range(len(batch))]  # depth 1 = cleared
        return out
