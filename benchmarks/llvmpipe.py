"""A timed Mesa llvmpipe (OpenGL 3.3 core, headless EGL via moderngl) path for the benchmarks.

`tests/gl_reference.render_gl` is the image-formation reference, but it creates the frame
buffer, vertex buffer and vertex array on every call, which would dominate a timing. This
module reuses its shaders and uniform helpers (so the image formation is exactly the
reference's: Phong interpolation, the same illumination GLSL, GL_LESS, back-face culling) and
creates the context, program, buffers and frame buffer **once**; `LlvmpipeRenderer.render`
then times only what a frame costs: uniforms + clear + indexed draw + glFinish + readback of
the RGBA32F colour buffer.

Differences to `render_gl` that do not change the image: an indexed draw (`glDrawElements`,
gl_PrimitiveID is still the face index) instead of de-indexed arrays, and only the colour
attachment is read back (diffrast's forward returns rgb, alpha, depth and normal; reading the
colour buffer is the part every use needs).
"""

from __future__ import annotations

import importlib
import os
import pathlib
import sys
import time

import numpy as np

_TESTS = pathlib.Path(__file__).resolve().parents[1] / "tests"


def gl_reference():
    """The colleague's reference module `tests/gl_reference.py` (imported, never edited).

    Under pytest the tests import it as top-level `gl_reference`; reuse that module (and its
    one EGL context) when present, else import it from the tests folder the same way.
    """
    if "gl_reference" in sys.modules:
        return sys.modules["gl_reference"]
    if str(_TESTS) not in sys.path:
        sys.path.append(str(_TESTS))
    return importlib.import_module("gl_reference")


def available() -> tuple[bool, str]:
    """(True, renderer string) when a headless GL 3.3 context works, else (False, reason)."""
    try:
        gl = gl_reference()
    except Exception as exc:  # noqa: BLE001
        return False, f"cannot import tests/gl_reference.py: {exc!r}"
    try:
        if not gl.gl_available():
            return False, f"no headless OpenGL (EGL) context: {gl._GL.get('error')!r}"
        return True, gl.gl_renderer_name()
    except Exception as exc:  # noqa: BLE001
        return False, repr(exc)


def gl_info() -> dict:
    """GL_RENDERER / GL_VERSION / GL_VENDOR of the shared context, plus LP_NUM_THREADS."""
    gl = gl_reference()
    info = gl._context().info
    return {
        "GL_RENDERER": str(info.get("GL_RENDERER", "?")),
        "GL_VERSION": str(info.get("GL_VERSION", "?")),
        "GL_VENDOR": str(info.get("GL_VENDOR", "?")),
        "LP_NUM_THREADS": os.environ.get("LP_NUM_THREADS", "(default: all cores)"),
    }


def light_dicts(ambient_intensity, ambient_color, point_position, point_color,
                point_intensity, attenuation=(1.0, 0.0, 0.0)):
    """The benchmark's lights in gl_reference's dict format."""
    return [
        {"type": "ambient", "color": list(ambient_color), "intensity": float(ambient_intensity)},
        {"type": "point", "position": list(point_position), "color": list(point_color),
         "intensity": float(point_intensity), "attenuation": list(attenuation)},
    ]


class LlvmpipeRenderer:
    """One mesh, one frame buffer, one program, set up once; `render(view, projection)` per frame.

    `vertices`, `normals` [V 3], `faces` [F 3] (object space), `model` 4x4, `material` and
    `lights` as in `gl_reference` (dicts). Phong shading, back-face culling, background black.
    """

    def __init__(self, *, vertices, faces, normals, model, width, height, material, lights,
                 colors=None, cull_backfaces=True, background=(0.0, 0.0, 0.0)):
        import moderngl

        self._mgl = moderngl
        gl = self._gl = gl_reference()
        self.ctx = gl._context()
        self.prog = gl._program("phong")
        v = np.asarray(vertices, np.float64).reshape(-1, 3)
        f = np.asarray(faces, np.int64).reshape(-1, 3)
        n = np.asarray(normals, np.float64).reshape(-1, 3)
        mat = gl._parse_material(material)
        col = (np.broadcast_to(mat["color"], v.shape) if colors is None
               else np.asarray(colors, np.float64).reshape(-1, 3))
        self.model = np.asarray(model, np.float64).reshape(4, 4)
        self.normal_matrix = np.linalg.inv(self.model[:3, :3]).T
        self.material = mat
        self.lights = lights
        self.width, self.height = int(width), int(height)
        self.num_faces = len(f)
        self.cull = bool(cull_backfaces)
        self.background = tuple(float(x) for x in background)
        data = np.ascontiguousarray(np.concatenate([v, n, col], axis=1), dtype=np.float32)
        self.vbo = self.ctx.buffer(data.tobytes())
        self.ibo = self.ctx.buffer(np.ascontiguousarray(f, dtype=np.uint32).tobytes())
        self.vao = self.ctx.vertex_array(
            self.prog, [(self.vbo, "3f 3f 3f", "in_pos", "in_nrm", "in_col")],
            index_buffer=self.ibo, index_element_size=4)
        self.color_rb = self.ctx.renderbuffer((self.width, self.height), components=4,
                                              dtype="f4")
        self.depth_rb = self.ctx.depth_renderbuffer((self.width, self.height))
        self.fbo = self.ctx.framebuffer(color_attachments=[self.color_rb],
                                        depth_attachment=self.depth_rb)
        self._out = bytearray(self.width * self.height * 4 * 4)

    def release(self):
        for r in (self.fbo, self.color_rb, self.depth_rb, self.vao, self.ibo, self.vbo):
            try:
                r.release()
            except Exception:  # noqa: BLE001
                pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.release()

    def _state(self):
        mgl, ctx = self._mgl, self.ctx
        self.fbo.use()
        ctx.viewport = (0, 0, self.width, self.height)
        ctx.scissor = None
        ctx.disable(mgl.BLEND)
        ctx.enable(mgl.DEPTH_TEST)
        ctx.depth_func = "<"
        if self.cull:
            ctx.enable(mgl.CULL_FACE)
            ctx.front_face = "ccw"
            ctx.cull_face = "back"
        else:
            ctx.disable(mgl.CULL_FACE)

    def render(self, view, projection) -> np.ndarray:
        """One frame: uniforms, clear, draw, glFinish, RGBA32F readback → [H W 4], top row first."""
        gl = self._gl
        view = np.asarray(view, np.float64).reshape(4, 4)
        proj = np.asarray(projection, np.float64).reshape(4, 4)
        eye = np.linalg.inv(view)[:3, 3]
        self._state()
        gl._set(self.prog, "u_mvp", gl._mat_bytes(proj @ view @ self.model))
        gl._set(self.prog, "u_model", gl._mat_bytes(self.model))
        gl._set(self.prog, "u_normal_matrix", gl._mat_bytes(self.normal_matrix))
        gl._set_lighting(self.prog, eye, self.material, self.lights, two_sided=not self.cull)
        bg = self.background
        self.fbo.clear(red=bg[0], green=bg[1], blue=bg[2], alpha=0.0, depth=1.0)
        self.vao.render(self._mgl.TRIANGLES, vertices=3 * self.num_faces)
        self.ctx.finish()
        self.fbo.read_into(self._out, components=4, dtype="f4", clamp=False)
        img = np.frombuffer(self._out, np.float32).reshape(self.height, self.width, 4)
        return img[::-1]

    def time_frames(self, views, projections, repeats: int, warmup: int = 2) -> list[float]:
        """Wall seconds of rendering all `views` (a batch rendered one after the other), per run."""
        for _ in range(warmup):
            for v, p in zip(views, projections):
                self.render(v, p)
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            for v, p in zip(views, projections):
                self.render(v, p)
            times.append(time.perf_counter() - t0)
        return times
