"""Independent reference renderers for diffrast's hard image formation.

Two references that share nothing with diffrast's code:

* `render_gl`: real OpenGL 3.3 core (Mesa llvmpipe through a headless EGL context, via
  moderngl). The rasterizer, clipper, depth test and perspective-correct interpolation are
  Mesa's; only the illumination model is ours (GLSL, float32).
* `raycast_reference`: a brute-force numpy ray caster (float64): one world-space ray per
  pixel centre, nearest ray/triangle hit, world-space (= perspective-correct) barycentrics,
  the same illumination model in numpy. Small scenes only.

Both implement docs/DESIGN.md exactly:

* clip = P·V·M·[x, y, z, 1]; glViewport(0, 0, W, H); glDepthRange(0, 1); depth test GL_LESS
  (ties keep the face drawn first, i.e. the smaller face index); pixel centres at
  (i + 0.5, j + 0.5); images are returned top row first.
* Front faces are counter-clockwise; face normal = normalize((v1 − v0) × (v2 − v1)) of the
  WORLD-space vertices.
* Illumination in world space (P world position, N world normal, E = normalize(eye − P) with
  eye = inverse(view)[:3, 3] for a perspective camera; E = inverse(view)'s +z axis, the same
  everywhere, for an orthographic one, whose viewer is at infinity):
      C = clamp(C_obj·(ka·Σ I_a + Σ kd·I_l·max(N·L, 0)·att) + Σ ks·I_l·spec·att, 0, 1)
  spec = max(H·N, 0)^ns (blinn, H = normalize(L + E)) or max(E·R, 0)^ns (phong,
  R = 2N(N·L) − L), and spec = 0 where N·L <= 0.
* When culling is off (two-sided lighting) the normal is turned towards the eye at every
  shading point: N ← −N where N·E < 0.
* flat: lit once per face at its world centroid with the face normal, C_obj = mean of the
  three vertex colours. gouraud: lit at each vertex with the world vertex normal
  normalize(normal_matrix·n), colour interpolated. phong: world position, unit world vertex
  normal and C_obj interpolated, normal renormalised, lit per pixel.

`render_gl` lives here; `raycast_reference` and the numpy helpers (matrices, `illuminate_np`)
live in tests/numpy_reference.py and are re-exported here, so importers need only this module.

Both return `dict(rgb=float32[H, W, 3], mask=bool[H, W], depth=float32[H, W] (window depth,
1 for background), face_id=int32[H, W] (-1 for background))`, top row first.

Lights are dicts: `{"type": "ambient", "color": [3], "intensity": s}`,
`{"type": "point", "position": [3], "color", "intensity", "attenuation": [c, l, q]}`,
`{"type": "directional", "direction": [3] (towards the light), "color", "intensity"}`.
The material is a dict `{"color": [3], "ka", "kd", "ks", "shininess", "specular"}`.
"""

from __future__ import annotations

import multiprocessing
import os
import sys

import numpy as np

from numpy_reference import (
    _parse_lights,
    _parse_material,
    _prepare,
    illuminate_np,
    look_at_np,
    ortho_np,
    perspective_np,
    raycast_reference,
    to_image8,
)

MAX_LIGHTS = 16  # per kind (ambient, point, directional)

__all__ = [
    "MAX_LIGHTS",
    "gl_available",
    "gl_renderer_name",
    "render_gl",
    "render_gl_image8",
    "raycast_reference",
    "illuminate_np",
    "look_at_np",
    "perspective_np",
    "ortho_np",
    "to_image8",
]

# --------------------------------------------------------------------------------------
# OpenGL (moderngl + EGL)
# --------------------------------------------------------------------------------------

_GL = {"tried": False, "ctx": None, "error": None, "programs": {}}

_LIGHTING_GLSL = """
#define MAX_LIGHTS %(max_lights)d
uniform vec4 u_viewer;
uniform int u_two_sided;
uniform float u_ka;
uniform float u_kd;
uniform float u_ks;
uniform float u_ns;
uniform int u_blinn;
uniform int u_n_amb;
uniform vec3 u_amb_I[MAX_LIGHTS];
uniform int u_n_point;
uniform vec3 u_pt_pos[MAX_LIGHTS];
uniform vec3 u_pt_I[MAX_LIGHTS];
uniform vec3 u_pt_att[MAX_LIGHTS];
uniform int u_n_dir;
uniform vec3 u_dir_L[MAX_LIGHTS];
uniform vec3 u_dir_I[MAX_LIGHTS];

vec3 safe_normalize(vec3 v) {
    float l = length(v);
    return l > 0.0 ? v / l : vec3(0.0);
}

void light_term(vec3 N, vec3 E, vec3 L, vec3 I, float att, inout vec3 diff, inout vec3 spec) {
    float ndl = dot(N, L);
    diff += u_kd * I * (max(ndl, 0.0) * att);
    if (ndl > 0.0) {
        float c;
        if (u_blinn != 0) {
            c = dot(safe_normalize(L + E), N);
        } else {
            c = dot(E, 2.0 * N * ndl - L);
        }
        float s = c > 0.0 ? pow(c, u_ns) : 0.0;
        spec += u_ks * I * (s * att);
    }
}

vec3 illuminate(vec3 P, vec3 N, vec3 c_obj) {
    N = safe_normalize(N);
    vec3 E = safe_normalize(u_viewer.xyz - u_viewer.w * P);
    if (u_two_sided != 0 && dot(N, E) < 0.0) N = -N;
    vec3 amb = vec3(0.0);
    for (int i = 0; i < u_n_amb; ++i) amb += u_amb_I[i];
    vec3 diff = vec3(0.0);
    vec3 spec = vec3(0.0);
    for (int i = 0; i < u_n_point; ++i) {
        vec3 to_l = u_pt_pos[i] - P;
        float d = length(to_l);
        vec3 L = safe_normalize(to_l);
        float att = 1.0 / (u_pt_att[i].x + u_pt_att[i].y * d + u_pt_att[i].z * d * d);
        light_term(N, E, L, u_pt_I[i], att, diff, spec);
    }
    for (int i = 0; i < u_n_dir; ++i) {
        light_term(N, E, u_dir_L[i], u_dir_I[i], 1.0, diff, spec);
    }
    return clamp(c_obj * (u_ka * amb + diff) + spec, 0.0, 1.0);
}
""" % {"max_lights": MAX_LIGHTS}

_HEADER = "#version 330 core\nprecision highp float;\nprecision highp int;\n"

_VS = {
    "flat": _HEADER + _LIGHTING_GLSL + """
uniform mat4 u_mvp;
uniform mat4 u_model;
in vec3 in_pos;
in vec3 in_v0;
in vec3 in_v1;
in vec3 in_v2;
in vec3 in_c0;
in vec3 in_c1;
in vec3 in_c2;
flat out vec3 v_color;
void main() {
    vec3 w0 = (u_model * vec4(in_v0, 1.0)).xyz;
    vec3 w1 = (u_model * vec4(in_v1, 1.0)).xyz;
    vec3 w2 = (u_model * vec4(in_v2, 1.0)).xyz;
    vec3 n = cross(w1 - w0, w2 - w1);
    vec3 c_world = (w0 + w1 + w2) / 3.0;
    v_color = illuminate(c_world, n, (in_c0 + in_c1 + in_c2) / 3.0);
    gl_Position = u_mvp * vec4(in_pos, 1.0);
}
""",
    "gouraud": _HEADER + _LIGHTING_GLSL + """
uniform mat4 u_mvp;
uniform mat4 u_model;
uniform mat3 u_normal_matrix;
in vec3 in_pos;
in vec3 in_nrm;
in vec3 in_col;
smooth out vec3 v_color;
void main() {
    vec3 P = (u_model * vec4(in_pos, 1.0)).xyz;
    vec3 N = safe_normalize(u_normal_matrix * in_nrm);
    v_color = illuminate(P, N, in_col);
    gl_Position = u_mvp * vec4(in_pos, 1.0);
}
""",
    "phong": _HEADER + """
uniform mat4 u_mvp;
uniform mat4 u_model;
uniform mat3 u_normal_matrix;
in vec3 in_pos;
in vec3 in_nrm;
in vec3 in_col;
smooth out vec3 v_P;
smooth out vec3 v_N;
smooth out vec3 v_C;
vec3 safe_normalize_v(vec3 v) {
    float l = length(v);
    return l > 0.0 ? v / l : vec3(0.0);
}
void main() {
    v_P = (u_model * vec4(in_pos, 1.0)).xyz;
    v_N = safe_normalize_v(u_normal_matrix * in_nrm);
    v_C = in_col;
    gl_Position = u_mvp * vec4(in_pos, 1.0);
}
""",
}

_FS = {
    "flat": _HEADER + """
flat in vec3 v_color;
out vec4 frag;
void main() { frag = vec4(v_color, float(gl_PrimitiveID + 1)); }
""",
    "gouraud": _HEADER + """
smooth in vec3 v_color;
out vec4 frag;
void main() { frag = vec4(v_color, float(gl_PrimitiveID + 1)); }
""",
    "phong": _HEADER + _LIGHTING_GLSL + """
smooth in vec3 v_P;
smooth in vec3 v_N;
smooth in vec3 v_C;
out vec4 frag;
void main() {
    frag = vec4(illuminate(v_P, safe_normalize(v_N), v_C), float(gl_PrimitiveID + 1));
}
""",
}


def _context():
    """The process-wide headless EGL context (created once); raises on failure."""
    if not _GL["tried"]:
        _GL["tried"] = True
        try:
            import moderngl

            _GL["ctx"] = moderngl.create_standalone_context(require=330, backend="egl")
        except Exception as exc:  # noqa: BLE001 - any failure means "no GL here"
            _GL["error"] = exc
    if _GL["ctx"] is None:
        raise RuntimeError(f"no headless OpenGL (EGL) context: {_GL['error']!r}")
    return _GL["ctx"]


def _gl_available_here() -> bool:
    """True when a headless OpenGL 3.3 context can be created (tried once, cached)."""
    try:
        _context()
        return True
    except Exception:  # noqa: BLE001
        return False


def _gl_renderer_name_here() -> str:
    """GL_RENDERER of the context (e.g. 'llvmpipe (LLVM 15.0.6, 256 bits)')."""
    return str(_context().info.get("GL_RENDERER", "?"))


def _program(shading):
    progs = _GL["programs"]
    if shading not in progs:
        progs[shading] = _context().program(vertex_shader=_VS[shading],
                                            fragment_shader=_FS[shading])
    return progs[shading]


def _set(prog, name, value):
    """Set a uniform if the linker kept it (unused uniforms are optimised out)."""
    try:
        u = prog[name]
    except KeyError:
        return
    if isinstance(value, (bytes, bytearray)):
        u.write(value)
    else:
        u.value = value


def _mat_bytes(m):
    """Column-major float32 bytes of a (column-vector convention) numpy matrix."""
    return np.ascontiguousarray(np.asarray(m, np.float64).T, dtype=np.float32).tobytes()


def _vec3_array_bytes(a):
    out = np.zeros((MAX_LIGHTS, 3), np.float32)
    out[: len(a)] = a
    return out.tobytes()


def _set_lighting(prog, eye, mat, lights, two_sided):
    (amb, (pp, pi, pa), (dl, di)) = _parse_lights(lights)
    for kind, n in (("ambient", len(amb)), ("point", len(pp)), ("directional", len(dl))):
        if n > MAX_LIGHTS:
            raise ValueError(f"render_gl supports at most {MAX_LIGHTS} {kind} lights; got {n}")
    viewer = [float(x) for x in np.asarray(eye, np.float64).reshape(-1)]
    viewer = viewer + [1.0] if len(viewer) == 3 else viewer  # an eye point [3] or a viewer [4]
    _set(prog, "u_viewer", tuple(viewer))
    _set(prog, "u_two_sided", int(two_sided))
    _set(prog, "u_ka", mat["ka"])
    _set(prog, "u_kd", mat["kd"])
    _set(prog, "u_ks", mat["ks"])
    _set(prog, "u_ns", mat["shininess"])
    _set(prog, "u_blinn", int(mat["specular"] == "blinn"))
    _set(prog, "u_n_amb", len(amb))
    _set(prog, "u_amb_I", _vec3_array_bytes(amb))
    _set(prog, "u_n_point", len(pp))
    _set(prog, "u_pt_pos", _vec3_array_bytes(pp))
    _set(prog, "u_pt_I", _vec3_array_bytes(pi))
    _set(prog, "u_pt_att", _vec3_array_bytes(pa))
    _set(prog, "u_n_dir", len(dl))
    _set(prog, "u_dir_L", _vec3_array_bytes(dl))
    _set(prog, "u_dir_I", _vec3_array_bytes(di))


def _render_gl_here(*, vertices, faces, normals=None, colors=None, model=None, view, projection,
              width, height, lights, material, shading="phong", cull_backfaces=True,
              background=(0.0, 0.0, 0.0)):
    """Render one mesh with OpenGL (see the module docstring for the exact image formation).

    GL state: RGBA32F colour renderbuffer + DEPTH_COMPONENT24 renderbuffer, no multisampling,
    glViewport(0, 0, W, H), default glDepthRange(0, 1), no depth clamp, GL_DEPTH_TEST with
    GL_LESS, depth cleared to 1, colour cleared to (background, 0), no blending, GL_CULL_FACE
    (back, front face CCW) iff `cull_backfaces`; non-indexed glDrawArrays(GL_TRIANGLES) of the
    de-indexed faces, so gl_PrimitiveID is the face index (written into alpha as id + 1).
    """
    import moderngl

    ctx = _context()
    v, f, nrm, col, model, view, normal_matrix, eye = _prepare(
        vertices, faces, normals, colors, model, view, material, shading, projection)
    mat = _parse_material(material)
    proj = np.asarray(projection, np.float64).reshape(4, 4)
    width, height = int(width), int(height)
    bg = np.asarray(background, np.float64).reshape(3)
    mvp = proj @ view @ model

    prog = _program(shading)
    _set(prog, "u_mvp", _mat_bytes(mvp))
    _set(prog, "u_model", _mat_bytes(model))
    _set(prog, "u_normal_matrix", _mat_bytes(normal_matrix))
    _set_lighting(prog, eye, mat, lights, two_sided=not cull_backfaces)

    def per_corner(a):  # [V, 3] → de-indexed [3F, 3]
        return a[f].reshape(-1, 3)

    if shading == "flat":
        names = ["in_pos", "in_v0", "in_v1", "in_v2", "in_c0", "in_c1", "in_c2"]
        cols = [per_corner(v)] + [np.repeat(v[f[:, k]], 3, axis=0) for k in range(3)]
        cols += [np.repeat(col[f[:, k]], 3, axis=0) for k in range(3)]
    else:
        names = ["in_pos", "in_nrm", "in_col"]
        cols = [per_corner(v), per_corner(nrm), per_corner(col)]
    data = np.ascontiguousarray(np.concatenate(cols, axis=1), dtype=np.float32)

    color_rb = ctx.renderbuffer((width, height), components=4, dtype="f4")
    depth_rb = ctx.depth_renderbuffer((width, height))
    fbo = ctx.framebuffer(color_attachments=[color_rb], depth_attachment=depth_rb)
    resources = [fbo, color_rb, depth_rb]
    try:
        fbo.use()
        ctx.viewport = (0, 0, width, height)
        ctx.scissor = None
        ctx.disable(moderngl.BLEND)
        ctx.enable(moderngl.DEPTH_TEST)
        ctx.depth_func = "<"
        if cull_backfaces:
            ctx.enable(moderngl.CULL_FACE)
            ctx.front_face = "ccw"
            ctx.cull_face = "back"
        else:
            ctx.disable(moderngl.CULL_FACE)
        fbo.clear(red=float(bg[0]), green=float(bg[1]), blue=float(bg[2]), alpha=0.0,
                  depth=1.0)
        if len(f):
            vbo = ctx.buffer(data.tobytes())
            resources.append(vbo)
            vao = ctx.vertex_array(prog, [(vbo, " ".join(["3f"] * len(names)), *names)])
            resources.append(vao)
            vao.render(moderngl.TRIANGLES, vertices=3 * len(f))
        ctx.finish()
        rgba = np.frombuffer(fbo.read(components=4, dtype="f4", clamp=False),
                             np.float32).reshape(height, width, 4)[::-1]
        depth = np.frombuffer(fbo.read(components=1, attachment=-1, dtype="f4"),
                              np.float32).reshape(height, width)[::-1]
    finally:
        for r in reversed(resources):
            r.release()
    mask = rgba[..., 3] > 0.5
    face_id = np.where(mask, np.rint(rgba[..., 3]).astype(np.int64) - 1, -1).astype(np.int32)
    rgb = np.where(mask[..., None], rgba[..., :3], bg.astype(np.float32)).astype(np.float32)
    depth = np.where(mask, depth, np.float32(1.0)).astype(np.float32)
    return dict(rgb=np.ascontiguousarray(rgb), mask=mask, depth=np.ascontiguousarray(depth),
                face_id=face_id)


def render_gl_image8(**kwargs) -> np.ndarray:
    """`render_gl(...)["rgb"]` as round(255·C) uint8 [H, W, 3]."""
    return to_image8(render_gl(**kwargs)["rgb"])


# ------------------------------------------------------------------ process isolation
# Mesa's llvmpipe and XLA both carry an LLVM; in one process, an XLA compilation after GL has
# been initialised has been seen to segfault (a pytest worker crashed in test_fuzz_finite).
# Under pytest every GL call therefore runs in one helper process (spawned, no JAX in it);
# elsewhere (benchmarks/llvmpipe.py times GL in-process) the calls run here.
_ISOLATE = "pytest" in sys.modules and not os.environ.get("DIFFRAST_GL_SERVER")
_SERVER: dict = {}
_HERE = {"render_gl": lambda **kw: _render_gl_here(**kw),
         "gl_available": lambda: _gl_available_here(),
         "gl_renderer_name": lambda: _gl_renderer_name_here()}


def _serve(conn) -> None:
    """The helper process: answer `(name, kwargs)` requests until `None`."""
    os.environ["DIFFRAST_GL_SERVER"] = "1"
    while True:
        request = conn.recv()
        if request is None:
            return
        name, kwargs = request
        try:
            conn.send(("ok", _HERE[name](**kwargs)))
        except Exception as exc:  # noqa: BLE001 - re-raised in the caller
            conn.send(("error", RuntimeError(f"{type(exc).__name__}: {exc}")))


def _call(name: str, **kwargs):
    if not _ISOLATE:
        return _HERE[name](**kwargs)
    if "conn" not in _SERVER:
        ctx = multiprocessing.get_context("spawn")
        here, there = ctx.Pipe()
        env = os.environ.get("DIFFRAST_GL_SERVER")
        os.environ["DIFFRAST_GL_SERVER"] = "1"  # inherited by the child: no recursion
        try:
            proc = ctx.Process(target=_serve, args=(there,), daemon=True)
            proc.start()
        finally:
            if env is None:
                os.environ.pop("DIFFRAST_GL_SERVER", None)
        _SERVER.update(conn=here, proc=proc)
    _SERVER["conn"].send((name, kwargs))
    status, value = _SERVER["conn"].recv()
    if status == "error":
        raise value
    return value


def gl_available() -> bool:
    """True when a headless OpenGL 3.3 context can be created (tried once, cached)."""
    return _call("gl_available")


def gl_renderer_name() -> str:
    """GL_RENDERER of the context (e.g. 'llvmpipe (LLVM 15.0.6, 256 bits)')."""
    return _call("gl_renderer_name")


def render_gl(**kwargs) -> dict:
    """`_render_gl_here` (see there for the arguments and the result), in the GL helper
    process under pytest."""
    return _call("render_gl", **kwargs)
