"""NaN-free by construction: random and singular scenes, finite values and gradients.

Hypothesis draws small scenes (6 vertices, 4 faces, 16×16 pixels, so every example runs the
same compiled programs) with random geometry, cameras, lights and materials, mixed with the
singular cases that break differentiable renderers: zero-area and duplicated (coplanar,
overlapping) faces, vertices on pixel-centre grids, behind the camera and on the near plane,
the eye at a vertex, a point light at a vertex (also with attenuation (0, 0, 1), i.e. 1/d²),
a light at the eye, a light in a face's plane (N·L = 0), low and high shininess, rotation by 0
and by π. For each, the image, its reverse-mode gradient (with respect to the vertices, eye,
light position, material and pose) and a forward-mode derivative must all be finite, in hard
and in soft mode. `DIFFRAST_FUZZ_EXAMPLES` sets the number of examples (default 300 per
mode in CI; `-m slow` with 10,000 is recorded in benchmarks/RESULTS.md).

The whole module runs in a fresh Python process (`test_fuzz_and_long_fuzz_in_a_fresh_process`
starts `pytest -n 0` on it with `DIFFRAST_FUZZ_CHILD=1`): inside a long-lived test worker that
had compiled hundreds of other programs, XLA's compilation of the hard-mode program crashed
twice (SIGSEGV, then SIGABRT, in `backend_compile_and_load`), while the same tests pass in a
process of their own. In the parent the tests below are skipped with that reason.
"""

import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import diffrast as dr
from diffrast import transforms as tf

CHILD = os.environ.get("DIFFRAST_FUZZ_CHILD") == "1"
in_child = pytest.mark.skipif(
    not CHILD, reason="run in a fresh process by test_fuzz_and_long_fuzz_in_a_fresh_process")

V, F, SIZE = 6, 4, 16
CAPACITY = 2 * F * SIZE * SIZE  # every box of every sub-triangle fits: never overflows
EXAMPLES = int(os.environ.get("DIFFRAST_FUZZ_EXAMPLES", "300"))


def _scene(p, faces, attenuation, shading):
    eye = p["eye"]
    cam = dr.Camera.look_at(eye, p["target"], jnp.array([0.0, 1.0, 0.0]), fov_y=50.0,
                            near=0.1, far=10.0, width=SIZE, height=SIZE)
    lights = (dr.AmbientLight(intensity=0.2),
              dr.PointLight(position=p["light"], attenuation=attenuation),
              dr.DirectionalLight(direction=p["light_dir"]))
    material = dr.Material(color=p["color"], ka=p["k"][0], kd=p["k"][1], ks=p["k"][2],
                           shininess=p["shininess"])
    model = tf.translate(p["t"]) @ tf.rotation_from_rotvec(p["rotvec"])
    mesh = dr.Mesh(vertices=p["vertices"], faces=faces)
    return dr.Scene(mesh, cam, lights, material, model)


def _make(mode, shading):
    settings = dr.RenderSettings(mode=mode, shading=shading, sigma=1e-3, gamma=1e-3,
                                 cull_backfaces=False, capacity=CAPACITY, chunk=CAPACITY)

    def loss(p, faces, attenuation, weights):
        out = dr.render(_scene(p, faces, attenuation, shading), settings)
        return (jnp.sum(out.rgb * weights[..., :3]) + jnp.sum(out.alpha * weights[..., 3])
                + 1e-2 * jnp.sum(out.depth)), out

    value_and_grad = jax.jit(jax.value_and_grad(loss, has_aux=True))

    @jax.jit
    def forward(p, tangent, faces, attenuation, weights):
        return jax.jvp(lambda q: loss(q, faces, attenuation, weights)[0], (p,), (tangent,))

    return value_and_grad, forward


_PROGRAMS = {}


def _programs(mode, shading):
    if (mode, shading) not in _PROGRAMS:
        _PROGRAMS[mode, shading] = _make(mode, shading)
    return _PROGRAMS[mode, shading]


coord = st.one_of(st.floats(-1.5, 1.5, allow_nan=False, width=32),
                  st.sampled_from([0.0, 0.25, -0.25, 0.5, -0.5, 1.0]))
vec3 = st.tuples(coord, coord, coord)
SINGULAR = ["none", "light_at_vertex", "light_at_eye", "eye_at_vertex", "vertex_behind",
            "vertex_on_near_plane", "zero_area", "duplicate_face", "light_in_face_plane",
            "all_degenerate", "rotation_pi", "rotation_zero"]


@st.composite
def scenes(draw, case=None):
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    vertices = np.array([draw(vec3) for _ in range(V)], np.float64)
    faces = rng.integers(0, V, size=(F, 3))
    eye = np.array([draw(st.floats(-1, 1)), draw(st.floats(-1, 1)), draw(st.floats(2, 4))])
    target = np.array(draw(vec3)) * 0.2
    light = np.array(draw(vec3)) * 2
    light_dir = np.array(draw(vec3)) + np.array([0.0, 0.0, 1e-3])
    rotvec = np.array(draw(vec3))
    attenuation = draw(st.sampled_from([(1.0, 0.0, 0.0), (0.0, 0.0, 1.0), (0.0, 1.0, 0.0),
                                        (1.0, 0.5, 0.25)]))
    case = draw(st.sampled_from(SINGULAR)) if case is None else case
    t = np.array(draw(vec3)) * 0.2
    if case in ("light_at_vertex", "eye_at_vertex", "vertex_behind", "vertex_on_near_plane",
                "light_in_face_plane"):
        t[:] = 0.0  # with rotvec = 0 below, the model matrix is exactly the identity
    forward = (target - eye) / np.linalg.norm(target - eye)
    if case == "light_at_vertex":
        light = vertices[faces[0, 0]].copy()
        rotvec[:] = 0.0
        attenuation = draw(st.sampled_from([(0.0, 0.0, 1.0), (0.0, 1.0, 0.0), attenuation]))
    elif case == "light_at_eye":
        light = eye.copy()
    elif case == "eye_at_vertex":
        vertices[faces[1, 1]] = eye
        rotvec[:] = 0.0
    elif case == "vertex_behind":
        vertices[faces[2, 0]] = eye - 0.7 * forward
        rotvec[:] = 0.0
    elif case == "vertex_on_near_plane":
        vertices[faces[0, 2]] = eye + 0.1 * forward
        rotvec[:] = 0.0
    elif case == "zero_area":
        a, b = vertices[faces[0, 0]], vertices[faces[0, 1]]
        vertices[faces[0, 2]] = a + 0.5 * (b - a)
    elif case == "duplicate_face":
        faces[1] = faces[0]
    elif case == "light_in_face_plane":
        a, b = vertices[faces[0, 0]], vertices[faces[0, 1]]
        light = a + 2.0 * (b - a)
        rotvec[:] = 0.0
    elif case == "all_degenerate":
        faces[:, 2] = faces[:, 1]
    elif case == "rotation_pi":
        rotvec = rotvec / max(np.linalg.norm(rotvec), 1e-9) * np.pi
        if not np.any(rotvec):
            rotvec = np.array([np.pi, 0.0, 0.0])
    elif case == "rotation_zero":
        rotvec[:] = 0.0
    p = {
        "vertices": vertices, "eye": eye, "target": target, "light": light,
        "light_dir": light_dir, "rotvec": rotvec, "t": t,
        "color": rng.uniform(0, 1, 3),
        "k": np.array([draw(st.floats(0, 1)), draw(st.floats(0, 1)), draw(st.floats(0, 1))]),
        "shininess": np.array(draw(st.sampled_from([0.5, 1.0, 2.0, 7.3, 32.0, 200.0]))),
    }
    p = {k: jnp.asarray(v, jnp.float64) for k, v in p.items()}
    tangent = {k: jnp.asarray(rng.normal(size=np.shape(v)), jnp.float64) for k, v in p.items()}
    weights = jnp.asarray(rng.uniform(-1, 1, (SIZE, SIZE, 4)), jnp.float64)
    return case, p, tangent, jnp.asarray(faces, jnp.int32), jnp.asarray(attenuation), weights


def _check(mode, shading, example):
    case, p, tangent, faces, attenuation, weights = example
    value_and_grad, forward = _programs(mode, shading)
    (value, out), grads = value_and_grad(p, faces, attenuation, weights)
    for name, x in [("value", value), ("rgb", out.rgb), ("alpha", out.alpha),
                    ("depth", out.depth)] + [(f"grad {k}", g) for k, g in grads.items()]:
        assert np.all(np.isfinite(np.asarray(x))), f"{case}: {name} not finite"
    primal, derivative = forward(p, tangent, faces, attenuation, weights)
    assert np.isfinite(float(primal)) and np.isfinite(float(derivative)), f"{case}: jvp"
    assert not bool(out.overflow)


_FUZZ = settings(max_examples=EXAMPLES, deadline=None, derandomize=True, database=None,
                 suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


@in_child
@pytest.mark.parametrize("mode,shading", [("hard", "gouraud"), ("soft", "phong")])
def test_values_and_gradients_are_finite(mode, shading):
    @_FUZZ
    @given(scenes())
    def run(example):
        _check(mode, shading, example)

    run()


@in_child
@pytest.mark.parametrize("case", SINGULAR)
@pytest.mark.parametrize("mode,shading", [("hard", "gouraud"), ("soft", "phong"),
                                          ("hard", "flat")])
def test_every_singular_case_is_finite(case, mode, shading):
    # Each singular case at least once in every mode, whatever hypothesis draws above.
    @settings(max_examples=3, deadline=None, derandomize=True, database=None,
              suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
    @given(scenes(case))
    def run(example):
        _check(mode, shading, example)

    run()


@in_child
@pytest.mark.slow
@pytest.mark.skipif(not os.environ.get("DIFFRAST_FUZZ_LONG"),
                    reason="the 10,000-example run: set DIFFRAST_FUZZ_LONG=1")
@pytest.mark.parametrize("mode,shading", [("hard", "gouraud"), ("soft", "phong")])
def test_values_and_gradients_are_finite_long(mode, shading):
    @settings(_FUZZ, max_examples=10_000)
    @given(scenes())
    def run(example):
        _check(mode, shading, example)

    run()


@pytest.mark.slow
@pytest.mark.skipif(CHILD, reason="this is the fresh process")
def test_fuzz_and_long_fuzz_in_a_fresh_process():
    env = dict(os.environ, DIFFRAST_FUZZ_CHILD="1")
    env.pop("PYTEST_XDIST_WORKER", None)
    proc = subprocess.run([sys.executable, "-m", "pytest", "-q", "-n", "0", "-p",
                           "no:cacheprovider", __file__], capture_output=True, text=True,
                          env=env, timeout=3600, cwd=os.path.dirname(os.path.dirname(__file__)))
    assert proc.returncode == 0, proc.stdout[-6000:] + proc.stderr[-3000:]
    print(proc.stdout.strip().splitlines()[-1])
