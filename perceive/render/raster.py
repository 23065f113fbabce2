"""Exact triangle-id rasterisation with OpenGL (OSMesa, software, no anti-aliasing).

One draw call renders every triangle of a scene into a 32-bit integer colour buffer holding
``gl_PrimitiveID + 1`` (0 = nothing) with a 32-bit float depth test. Everything else (depth, UV,
part, instance, normals, colour) is computed from this id buffer analytically in numpy by
intersecting the pixel-centre ray with the winning triangle (see :mod:`perceive.render.scene`), so
labels are exact by construction and agree with a re-projection of the posed meshes.

Pixel-centre convention: OpenCV's (the centre of column c, row r is at (u, v) = (c, r)). OpenGL
samples window position (c + 0.5, r + 0.5), so the projection shifts the principal point by half a
pixel; a pixel is covered by a triangle iff its OpenCV centre lies inside the projected triangle
(ties on shared edges follow OpenGL's top-left rule, so each pixel belongs to exactly one triangle).
"""

from __future__ import annotations

import os

import numpy as np

os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")

_VS = """#version 330 core
layout(location = 0) in vec3 pos;
uniform mat4 P;
void main() { gl_Position = P * vec4(pos, 1.0); }
"""
_FS = """#version 330 core
out uint fid;
void main() { fid = uint(gl_PrimitiveID) + 1u; }
"""

Z_NEAR = 0.05
"""Near clipping distance, metres (geometry closer than this to the camera plane is cut)."""
Z_FAR = 1000.0
"""Far clipping distance, metres."""


def gl_projection(fx: float, fy: float, cx: float, cy: float, width: int, height: int,
                  near: float = Z_NEAR, far: float = Z_FAR) -> np.ndarray:
    """(4, 4) clip-from-camera matrix for OpenCV camera coordinates (x right, y down, z forward).

    The window row of OpenGL counts from the bottom; the buffer is flipped after reading, so row r
    of the returned image is image row r.
    """
    P = np.zeros((4, 4))
    P[0, 0] = 2.0 * fx / width
    P[0, 2] = 2.0 * (cx + 0.5) / width - 1.0
    P[1, 1] = -2.0 * fy / height
    P[1, 2] = 1.0 - 2.0 * (cy + 0.5) / height
    P[2, 2] = (far + near) / (far - near)
    P[2, 3] = -2.0 * far * near / (far - near)
    P[3, 2] = 1.0
    return P


class _OSMesaContext:
    """One core-profile OSMesa context per process, shared by the rasterisers of every image size
    (they draw into their own framebuffer objects; the context's own buffer is never used). Creating
    it directly, not through pyrender, saves pyrender's import in every worker."""

    def __init__(self):
        from OpenGL import arrays
        from OpenGL.osmesa import (
            OSMESA_CONTEXT_MAJOR_VERSION,
            OSMESA_CONTEXT_MINOR_VERSION,
            OSMESA_CORE_PROFILE,
            OSMESA_DEPTH_BITS,
            OSMESA_FORMAT,
            OSMESA_PROFILE,
            OSMESA_RGBA,
            OSMesaCreateContextAttribs,
        )

        attrs = arrays.GLintArray.asArray([OSMESA_FORMAT, OSMESA_RGBA, OSMESA_DEPTH_BITS, 24, OSMESA_PROFILE,
                                           OSMESA_CORE_PROFILE, OSMESA_CONTEXT_MAJOR_VERSION, 3,
                                           OSMESA_CONTEXT_MINOR_VERSION, 3, 0])
        self._context = OSMesaCreateContextAttribs(attrs, None)
        if not self._context:
            raise RuntimeError("OSMesaCreateContextAttribs failed (OpenGL 3.3 core profile unavailable)")
        self._buffer = arrays.GLubyteArray.zeros((1, 1, 4))
        self.program = None

    def make_current(self) -> None:
        from OpenGL import GL as gl
        from OpenGL.osmesa import OSMesaMakeCurrent

        if not OSMesaMakeCurrent(self._context, self._buffer, gl.GL_UNSIGNED_BYTE, 1, 1):
            raise RuntimeError("OSMesaMakeCurrent failed")


_CONTEXT: _OSMesaContext | None = None


def has_context() -> bool:
    """Whether this process has created its OpenGL context (and with it llvmpipe's worker threads,
    which a forked child would not have: such a process must not fork workers that render)."""
    return _CONTEXT is not None


def _shared_context() -> _OSMesaContext:
    global _CONTEXT
    if _CONTEXT is None:
        try:
            _CONTEXT = _OSMesaContext()
        except Exception as e:  # missing libOSMesa, or PyOpenGL bound to another platform
            raise RuntimeError(f"cannot create an OSMesa OpenGL context ({e}); install libosmesa6 "
                               "(apt-get install libosmesa6) and set PYOPENGL_PLATFORM=osmesa before anything "
                               "imports OpenGL") from e
    _CONTEXT.make_current()
    return _CONTEXT


class IdRasterizer:
    """Off-screen triangle-id renderer of a fixed image size; one per process (not thread-safe)."""

    def __init__(self, width: int, height: int):
        from OpenGL import GL as gl
        from OpenGL.GL import shaders

        self.width, self.height = int(width), int(height)
        self._platform = _shared_context()
        if self._platform.program is None:
            self._platform.program = shaders.compileProgram(shaders.compileShader(_VS, gl.GL_VERTEX_SHADER),
                                                            shaders.compileShader(_FS, gl.GL_FRAGMENT_SHADER))
        self._gl = gl
        self._prog = self._platform.program
        self._fbo = gl.glGenFramebuffers(1)
        gl.glBindFramebuffer(gl.GL_FRAMEBUFFER, self._fbo)
        self._rb = gl.glGenRenderbuffers(2)
        gl.glBindRenderbuffer(gl.GL_RENDERBUFFER, self._rb[0])
        gl.glRenderbufferStorage(gl.GL_RENDERBUFFER, gl.GL_R32UI, self.width, self.height)
        gl.glFramebufferRenderbuffer(gl.GL_FRAMEBUFFER, gl.GL_COLOR_ATTACHMENT0, gl.GL_RENDERBUFFER, self._rb[0])
        gl.glBindRenderbuffer(gl.GL_RENDERBUFFER, self._rb[1])
        gl.glRenderbufferStorage(gl.GL_RENDERBUFFER, gl.GL_DEPTH_COMPONENT32F, self.width, self.height)
        gl.glFramebufferRenderbuffer(gl.GL_FRAMEBUFFER, gl.GL_DEPTH_ATTACHMENT, gl.GL_RENDERBUFFER, self._rb[1])
        if gl.glCheckFramebufferStatus(gl.GL_FRAMEBUFFER) != gl.GL_FRAMEBUFFER_COMPLETE:
            raise RuntimeError("OSMesa: integer framebuffer is incomplete")
        self._vao = gl.glGenVertexArrays(1)
        gl.glBindVertexArray(self._vao)
        self._vbo, self._ebo = gl.glGenBuffers(2)
        self._uP = gl.glGetUniformLocation(self._prog, "P")
        gl.glEnable(gl.GL_DEPTH_TEST)
        gl.glDepthFunc(gl.GL_LESS)
        gl.glDisable(gl.GL_CULL_FACE)
        gl.glDisable(gl.GL_MULTISAMPLE)
        gl.glDisable(gl.GL_BLEND)
        gl.glDisable(gl.GL_DITHER)
        gl.glViewport(0, 0, self.width, self.height)

    def _draw(self, v: np.ndarray, f: np.ndarray) -> None:
        """Upload float32 (V, 3) vertices and uint32 (F, 3) faces and draw them (nothing when F = 0)."""
        if not len(f):
            return
        gl = self._gl
        gl.glBindBuffer(gl.GL_ARRAY_BUFFER, self._vbo)
        gl.glBufferData(gl.GL_ARRAY_BUFFER, v.nbytes, v, gl.GL_STREAM_DRAW)
        gl.glEnableVertexAttribArray(0)
        gl.glVertexAttribPointer(0, 3, gl.GL_FLOAT, False, 12, None)
        gl.glBindBuffer(gl.GL_ELEMENT_ARRAY_BUFFER, self._ebo)
        gl.glBufferData(gl.GL_ELEMENT_ARRAY_BUFFER, f.nbytes, f, gl.GL_STREAM_DRAW)
        gl.glDrawElements(gl.GL_TRIANGLES, f.size, gl.GL_UNSIGNED_INT, None)

    def rasterize(self, vertices_cam: np.ndarray, faces: np.ndarray, fx: float, fy: float, cx: float,
                  cy: float) -> np.ndarray:
        """(H, W) uint32 buffer: 1 + index into ``faces`` of the nearest triangle, 0 where none.

        ``vertices_cam`` (V, 3) camera-frame metres; ``faces`` (F, 3) vertex indices. Faces are not
        culled (both sides count).
        """
        gl = self._gl
        self._platform.make_current()
        v = np.ascontiguousarray(vertices_cam, dtype=np.float32)
        f = np.ascontiguousarray(faces, dtype=np.uint32)
        gl.glBindFramebuffer(gl.GL_FRAMEBUFFER, self._fbo)
        gl.glViewport(0, 0, self.width, self.height)  # context state, shared by all sizes
        gl.glUseProgram(self._prog)
        P = gl_projection(fx, fy, cx, cy, self.width, self.height).astype(np.float32)
        gl.glUniformMatrix4fv(self._uP, 1, gl.GL_TRUE, P)
        gl.glBindVertexArray(self._vao)
        gl.glClearBufferuiv(gl.GL_COLOR, 0, np.zeros(4, np.uint32))
        gl.glClearBufferfv(gl.GL_DEPTH, 0, np.ones(1, np.float32))
        self._draw(v, f)
        gl.glReadBuffer(gl.GL_COLOR_ATTACHMENT0)
        buf = gl.glReadPixels(0, 0, self.width, self.height, gl.GL_RED_INTEGER, gl.GL_UNSIGNED_INT)
        ids = np.frombuffer(buf, dtype=np.uint32).reshape(self.height, self.width)
        return np.ascontiguousarray(ids[::-1])

    def rasterize_cells(self, meshes: list[tuple[np.ndarray, np.ndarray, float, float, float, float]],
                        sizes: list[tuple[int, int]], cull: bool = False) -> list[np.ndarray | None]:
        """Coverage of each mesh ``(vertices_cam, faces, fx, fy, cx, cy)`` rendered alone into an image
        of its ``(width, height)`` in ``sizes``: nonzero where a triangle covers the pixel centre, as
        in :meth:`rasterize` (there is no depth test, so which triangle is not defined). The images
        are packed side by side into this buffer and rendered with one draw call and one read-back;
        a mesh must project inside its image (nothing clips it there). Returns a uint32 view per mesh,
        or None for those that did not fit the buffer (render them in another call).

        ``cull``: draw only the triangles facing one way (which way does not matter): for closed meshes
        that covers the same pixels, since a ray that meets a closed surface crosses it both ways
        (pixel centres exactly on a silhouette edge may go either way).
        """
        gl = self._gl
        # Shelf packing, tallest first: (x, y) of each cell from the top-left of the read-back image.
        order = sorted(range(len(meshes)), key=lambda k: -sizes[k][1])
        place: dict[int, tuple[int, int]] = {}
        x = y = shelf = 0
        for k in order:
            w, h = sizes[k]
            if x + w > self.width:
                x, y, shelf = 0, y + shelf, 0
            if w > self.width or y + h > self.height:
                continue
            place[k] = (x, y)
            x += w
            shelf = max(shelf, h)
        if not place:
            return [None] * len(meshes)
        hr = max(place[k][1] + sizes[k][1] for k in place)  # rows in use, read back from the bottom
        # Each mesh's camera and its cell's offset folded into its vertices (x' = fx x + cx' z,
        # y' = fy y + cy' z, z' = z), so one unit camera projects every mesh into its cell and a
        # single draw renders them all.
        vs, fs, base = [], [], 0
        for k in sorted(place):
            vc, faces, fx, fy, cx, cy = meshes[k]
            ox, oy = place[k]
            vc = np.asarray(vc, np.float64)
            w = np.empty((len(vc), 3), np.float32)
            w[:, 0] = fx * vc[:, 0] + (cx + ox) * vc[:, 2]
            w[:, 1] = fy * vc[:, 1] + (cy + oy) * vc[:, 2]
            w[:, 2] = vc[:, 2]
            vs.append(w)
            fs.append(np.asarray(faces, np.int64) + base)
            base += len(vc)
        v = np.concatenate(vs)
        f = np.concatenate(fs).astype(np.uint32)
        self._platform.make_current()
        gl.glBindFramebuffer(gl.GL_FRAMEBUFFER, self._fbo)
        gl.glViewport(0, 0, self.width, hr)
        gl.glUseProgram(self._prog)
        P = gl_projection(1.0, 1.0, 0.0, 0.0, self.width, hr).astype(np.float32)
        gl.glUniformMatrix4fv(self._uP, 1, gl.GL_TRUE, P)
        gl.glBindVertexArray(self._vao)
        gl.glEnable(gl.GL_SCISSOR_TEST)
        gl.glScissor(0, 0, self.width, hr)
        gl.glClearBufferuiv(gl.GL_COLOR, 0, np.zeros(4, np.uint32))
        gl.glDisable(gl.GL_DEPTH_TEST)
        if cull:
            gl.glEnable(gl.GL_CULL_FACE)
        try:
            self._draw(v, f)
            gl.glReadBuffer(gl.GL_COLOR_ATTACHMENT0)
            buf = gl.glReadPixels(0, 0, self.width, hr, gl.GL_RED_INTEGER, gl.GL_UNSIGNED_INT)
        finally:  # the context's state is shared by every rasteriser of this process
            gl.glDisable(gl.GL_CULL_FACE)
            gl.glEnable(gl.GL_DEPTH_TEST)
            gl.glDisable(gl.GL_SCISSOR_TEST)
        ids = np.frombuffer(buf, dtype=np.uint32).reshape(hr, self.width)[::-1]
        out: list[np.ndarray | None] = [None] * len(meshes)
        for k, (ox, oy) in place.items():
            out[k] = ids[oy:oy + sizes[k][1], ox:ox + sizes[k][0]]
        return out

    def close(self) -> None:
        """Free this size's buffers (the shared context stays for the other sizes)."""
        if self._platform is not None:
            gl = self._gl
            self._platform.make_current()
            gl.glDeleteFramebuffers(1, [self._fbo])
            gl.glDeleteRenderbuffers(2, self._rb)
            gl.glDeleteBuffers(2, [self._vbo, self._ebo])
            gl.glDeleteVertexArrays(1, [self._vao])
            self._platform = None


_cache: dict[tuple[int, int], IdRasterizer] = {}


def get_rasterizer(width: int, height: int) -> IdRasterizer:
    """Process-wide rasteriser for an image size (created on first use)."""
    key = (int(width), int(height))
    r = _cache.get(key)
    if r is None:
        r = IdRasterizer(*key)
        _cache[key] = r
    return r
