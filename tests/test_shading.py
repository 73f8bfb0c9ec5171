"""The lecture's illumination model against a plain numpy transcription, and its gradients."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

import diffrast as dr
from helpers import dr_lights


def _unit(v):
    return v / np.linalg.norm(v)


def numpy_illuminate(P, N, eye, c_obj, mat, lights):
    """One point at a time, the formula exactly as written in the issue / lecture."""
    out = []
    for p, n, c in zip(P, N, c_obj):
        n = _unit(n)
        e = _unit(eye - p)
        amb = np.zeros(3)
        diff = np.zeros(3)
        spec = np.zeros(3)
        for light in lights:
            rgb = np.asarray(light["color"]) * light["intensity"]
            if light["type"] == "ambient":
                amb += rgb
                continue
            if light["type"] == "point":
                v = np.asarray(light["position"]) - p
                dist = np.linalg.norm(v)
                l_vec = v / dist
                cc, ll, qq = light.get("attenuation", (1, 0, 0))
                att = 1 / (cc + ll * dist + qq * dist**2)
            else:
                l_vec = _unit(np.asarray(light["direction"]))
                att = 1.0
            ndl = n @ l_vec
            if mat["specular"] == "blinn":
                cs = n @ _unit(l_vec + e)
            else:
                cs = e @ (2 * n * ndl - l_vec)
            s = max(cs, 0) ** mat["shininess"] if ndl > 0 else 0.0
            diff += mat["kd"] * rgb * max(ndl, 0) * att
            spec += mat["ks"] * rgb * s * att
        out.append(np.clip(c * (mat["ka"] * amb + diff) + spec, 0, 1))
    return np.array(out)


LIGHTS = [
    {"type": "ambient", "color": [1.0, 0.9, 0.8], "intensity": 0.3},
    {"type": "point", "position": [2.0, 1.5, 2.5], "color": [1.0, 1.0, 1.0], "intensity": 0.8,
     "attenuation": [1.0, 0.1, 0.02]},
    {"type": "point", "position": [-2.0, 0.5, 1.0], "color": [0.3, 0.5, 1.0], "intensity": 0.6},
    {"type": "directional", "direction": [0.0, 1.0, 0.3], "color": [1.0, 0.8, 0.6],
     "intensity": 0.4},
]


@pytest.mark.parametrize("specular", ["blinn", "phong"])
def test_matches_numpy_formula(specular):
    rng = np.random.default_rng(0)
    P = rng.normal(size=(200, 3)) * 0.5
    N = rng.normal(size=(200, 3))
    C = rng.uniform(size=(200, 3))
    eye = np.array([0.3, 0.2, 4.0])
    mat = {"color": [0.5, 0.5, 0.5], "ka": 0.2, "kd": 0.6, "ks": 0.5, "shininess": 12.0,
           "specular": specular}
    ref = numpy_illuminate(P, N, eye, C, mat, LIGHTS)
    got = dr.illuminate(jnp.asarray(P), jnp.asarray(N), jnp.asarray(eye), jnp.asarray(C),
                        dr.Material(**mat), dr_lights(LIGHTS))
    np.testing.assert_allclose(got, ref, atol=1e-12)


@pytest.mark.parametrize("specular", ["blinn", "phong"])
def test_viewer_at_infinity_matches_numpy(specular):
    """A homogeneous viewer `(d, 0)` (an orthographic camera's) gives the view vector `d` at
    every point; against `numpy_reference.illuminate_np`, and equal to putting the eye point
    very far along `d`."""
    from numpy_reference import illuminate_np

    rng = np.random.default_rng(1)
    P, N, C = rng.normal(size=(50, 3)) * 0.5, rng.normal(size=(50, 3)), rng.uniform(size=(50, 3))
    d = _unit(np.array([0.3, -0.4, 1.0]))
    mat = {"color": [0.5, 0.5, 0.5], "ka": 0.2, "kd": 0.6, "ks": 0.5, "shininess": 12.0,
           "specular": specular}
    viewer = np.append(d, 0.0)
    got = dr.illuminate(jnp.asarray(P), jnp.asarray(N), jnp.asarray(viewer), jnp.asarray(C),
                        dr.Material(**mat), dr_lights(LIGHTS))
    np.testing.assert_allclose(got, illuminate_np(P, N, viewer, C, mat, LIGHTS), atol=1e-12)
    far = dr.illuminate(jnp.asarray(P), jnp.asarray(N), jnp.asarray(1e9 * d), jnp.asarray(C),
                        dr.Material(**mat), dr_lights(LIGHTS))
    np.testing.assert_allclose(got, far, atol=1e-7)
    assert float(jnp.max(jnp.abs(got - numpy_illuminate(P, N, 3 * d, C, mat, LIGHTS)))) > 1e-3
    with pytest.raises((TypeError, ValueError), match="eye"):  # jaxtyping, or as_viewer
        dr.illuminate(jnp.asarray(P), jnp.asarray(N), jnp.ones(2), jnp.asarray(C),
                      dr.Material(**mat), dr_lights(LIGHTS))


def test_orthographic_highlight_does_not_move_with_the_eye():
    """An orthographic camera's viewer is at infinity: moving its eye point along the viewing
    direction (same image) leaves every pixel unchanged, highlights included, in all three
    shading modes; the highlight sits where N is the half vector of L and the view axis."""
    sphere = dr.icosphere(3, dtype=jnp.float64)
    light = dr.DirectionalLight(direction=_unit(np.array([0.5, 0.3, 1.0])))
    mat = dr.Material(color=(0.6, 0.6, 0.6), ka=0.0, kd=0.5, ks=0.5, shininess=80.0)
    for shading in ("flat", "gouraud", "phong"):
        images = []
        for z in (1.5, 40.0):
            cam = dr.OrthographicCamera((0.0, 0.0, z), (0.0, 0.0, 0.0), height_world=2.4,
                                        near=0.1, far=z + 2, width=48, height=48)
            scene = dr.Scene(sphere, cam, (light,), mat)
            images.append(np.asarray(dr.render(scene, dr.RenderSettings(shading=shading)).rgb))
        np.testing.assert_allclose(images[0], images[1], atol=1e-9, err_msg=shading)
    h = _unit(np.asarray(light.direction) + np.array([0.0, 0.0, 1.0]))
    row, col = np.unravel_index(np.argmax(images[1].sum(-1)), images[1].shape[:2])
    x, y = (col + 0.5) / 48 * 2.4 - 1.2, 1.2 - (row + 0.5) / 48 * 2.4
    np.testing.assert_allclose([x, y], h[:2], atol=2 * 2.4 / 48)


def test_lambert_clamp_and_no_specular_behind():
    mat = dr.Material(color=(1, 1, 1), ka=0.0, kd=1.0, ks=1.0, shininess=1.0)
    light = (dr.DirectionalLight(direction=(0.0, 0.0, -1.0)),)  # from behind the surface
    # Eye in front: without the N·L > 0 rule, E·R or H·N would be positive here.
    c = dr.illuminate(jnp.zeros((1, 3)), jnp.array([[0.0, 0.0, 1.0]]), jnp.array([0.0, 0.0, 1.0]),
                      jnp.ones((1, 3)), mat, light)
    np.testing.assert_array_equal(c, 0.0)


def test_half_vector_differs_from_reflection_vector():
    n = jnp.array([[0.0, 0.0, 1.0]])
    light = (dr.DirectionalLight(direction=(np.sin(0.6), 0.0, np.cos(0.6))),)
    eye = jnp.array([-np.sin(0.2), 0.0, np.cos(0.2)]) * 5
    kw = dict(color=(1, 1, 1), ka=0.0, kd=0.0, ks=1.0, shininess=1.0)
    blinn = dr.illuminate(jnp.zeros((1, 3)), n, eye, jnp.ones((1, 3)), dr.Material(**kw), light)
    phong = dr.illuminate(jnp.zeros((1, 3)), n, eye, jnp.ones((1, 3)),
                          dr.Material(**kw, specular="phong"), light)
    # H is halfway between L (0.6 rad) and E (−0.2 rad): angle 0.2 to N. R is at −0.6: angle 0.4 to E.
    np.testing.assert_allclose(blinn[0, 0], np.cos(0.2), atol=1e-12)
    np.testing.assert_allclose(phong[0, 0], np.cos(0.4), atol=1e-12)


def test_clamped_to_one():
    mat = dr.Material(color=(1, 1, 1), ka=1.0, kd=1.0, ks=1.0, shininess=1.0)
    light = (dr.AmbientLight(intensity=5.0), dr.DirectionalLight(direction=(0, 0, 1), intensity=5))
    c = dr.illuminate(jnp.zeros((1, 3)), jnp.array([[0.0, 0.0, 1.0]]), jnp.array([0, 0, 2.0]),
                      jnp.ones((1, 3)), mat, light)
    np.testing.assert_array_equal(c, 1.0)


def _scene_fn(specular):
    P = jnp.array([[0.1, -0.2, 0.0], [0.3, 0.1, 0.2]])
    N = jnp.array([[0.1, 0.2, 1.0], [0.0, 0.5, 1.0]])
    eye = jnp.array([0.2, 0.3, 3.0])
    C = jnp.array([[0.6, 0.4, 0.2], [0.3, 0.7, 0.5]])

    def f(light_pos, light_dir, intensity, ka, kd, ks, shininess, color):
        mat = dr.Material(color=color, ka=ka, kd=kd, ks=ks, shininess=shininess,
                          specular=specular)
        lights = (dr.AmbientLight(intensity=0.2),
                  dr.PointLight(position=light_pos, intensity=intensity,
                                attenuation=jnp.array([1.0, 0.2, 0.05])),
                  dr.DirectionalLight(direction=light_dir, intensity=0.5 * intensity))
        return dr.illuminate(P, N, eye, C * color, mat, lights)

    args = (jnp.array([1.0, 1.2, 2.0]), jnp.array([0.2, 0.6, 1.0]), jnp.array(0.4),
            jnp.array(0.15), jnp.array(0.5), jnp.array(0.3), jnp.array(8.0),
            jnp.array([0.9, 0.8, 0.7]))
    return f, args


@pytest.mark.parametrize("specular", ["blinn", "phong"])
def test_gradients_lights_and_materials(specular):
    f, args = _scene_fn(specular)
    out = f(*args)
    assert np.all((out > 0) & (out < 1)), "keep the check away from the clamp"
    check_grads(f, args, order=1, modes=("fwd", "rev"), atol=1e-6, rtol=1e-6)


def test_singular_points_are_nan_free():
    mat = dr.Material(ka=0.1, kd=0.7, ks=0.5, shininess=16.0)

    def f(light_pos, shininess):
        m = dr.Material(ka=0.1, kd=0.7, ks=0.5, shininess=shininess)
        lights = (dr.PointLight(position=light_pos),)
        # Light exactly on the first point; second point has H·N = 0 exactly (grazing light).
        P = jnp.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
        N = jnp.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0]])
        return jnp.sum(dr.illuminate(P, N, jnp.array([0.0, 0.0, 2.0]), jnp.ones((2, 3)), m,
                                     lights))

    del mat
    for lp in [jnp.zeros(3), jnp.array([2.0, 0.0, 0.0])]:
        val = f(lp, jnp.array(16.0))
        g = jax.grad(f, argnums=(0, 1))(lp, jnp.array(16.0))
        assert np.isfinite(val)
        assert all(np.all(np.isfinite(x)) for x in g)


def test_bad_arguments_are_named():
    with pytest.raises(ValueError, match="specular"):
        dr.Material(specular="cook-torrance")
    with pytest.raises(ValueError, match="position"):
        dr.PointLight(position=(1.0, 2.0))
    with pytest.raises(TypeError, match=r"lights\[1\]"):
        dr.illuminate(jnp.zeros((1, 3)), jnp.ones((1, 3)), jnp.ones(3), jnp.ones((1, 3)),
                      dr.Material(), (dr.AmbientLight(), "sun"))


def test_texture_sampling_bilinear_and_orientation():
    tex = np.zeros((2, 2, 3))
    tex[0, 0] = [1, 0, 0]  # top-left texel
    tex[1, 1] = [0, 0, 1]  # bottom-right
    uv = jnp.array([[0.25, 0.75], [0.75, 0.25], [0.5, 0.5]])
    got = dr.sample_texture(jnp.asarray(tex), uv)
    np.testing.assert_allclose(got[0], [1, 0, 0])  # texel centre of the top-left texel
    np.testing.assert_allclose(got[1], [0, 0, 1])
    np.testing.assert_allclose(got[2], [0.25, 0, 0.25])


def _light_on_point_fn():
    """Sum of the illumination of two points, the first exactly at the point light."""
    P = jnp.array([[0.0, 0.0, 0.0], [0.3, 0.2, 0.0]])
    N = jnp.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0]])

    def f(light_pos, attenuation, intensity):
        lights = (dr.PointLight(light_pos, intensity=intensity, attenuation=attenuation),)
        out = dr.illuminate(P, N, jnp.array([0.0, 0.0, 2.0]), jnp.ones((2, 3)), dr.Material(),
                            lights)
        return jnp.sum(out)

    return f


def test_point_light_on_a_point_is_nan_free_in_values_grad_and_jvp():
    """Attenuation (0, 0, 1) and d = 0: 1/(q·d²) was inf, and 0·inf = NaN in value and grads."""
    f = _light_on_point_fn()
    args = (jnp.zeros(3), jnp.array([0.0, 0.0, 1.0]), jnp.array(0.05))
    val = f(*args)
    grads = jax.grad(f, argnums=(0, 1, 2))(*args)
    _, tangent = jax.jvp(f, args, (jnp.array([0.3, -0.2, 0.5]), jnp.array([0.1, 0.2, 0.3]),
                                   jnp.array(1.0)))
    assert np.isfinite(val) and np.isfinite(tangent)
    assert all(np.all(np.isfinite(g)) for g in grads)
    # The documented value: at d = 0 the light adds nothing to that point; the other point
    # (d ≈ 0.36, not saturated with intensity 0.05) gets the plain 1/(q·d²) attenuation.
    p = np.array([0.3, 0.2, 0.0])
    d = np.linalg.norm(p)
    mat = {"ka": 0.1, "kd": 0.7, "ks": 0.4, "shininess": 32.0, "specular": "blinn"}
    light = {"type": "point", "position": [0.0, 0.0, 0.0], "color": [1.0, 1.0, 1.0],
             "intensity": 0.05, "attenuation": [0.0, 0.0, 1.0]}
    expected = numpy_illuminate(p[None], np.array([[0.0, 0.0, 1.0]]), np.array([0.0, 0.0, 2.0]),
                                np.ones((1, 3)), mat, [light])
    assert d > 0
    np.testing.assert_allclose(val, expected.sum(), rtol=1e-12, atol=1e-12)


def test_point_light_close_to_a_point_saturates_finitely():
    """Tiny distances with attenuation (0, 0, 1): the floored denominator keeps grads finite."""
    f = _light_on_point_fn()
    for h in (1e-3, 1e-9, 1e-100, 1e-200):
        args = (jnp.array([0.0, 0.0, h]), jnp.array([0.0, 0.0, 1.0]), jnp.array(0.05))
        grads = jax.grad(f, argnums=(0, 1, 2))(*args)
        assert np.isfinite(f(*args))
        assert all(np.all(np.isfinite(g)) for g in grads), h


@pytest.mark.parametrize("corner", ["visible", "hidden"])
def test_gouraud_render_with_point_light_on_a_vertex_is_nan_free(corner):
    """A light on a cube corner, attenuation (0, 0, 1), Gouraud shading (vertex colours): the
    image and its gradient are finite, whether the corner is seen or hidden (forward mode is
    checked on `illuminate` above; the jvp of a render costs another compile)."""
    mesh = dr.cube()
    mesh = dr.Mesh(vertices=mesh.vertices.astype(jnp.float64), faces=mesh.faces)
    v = np.asarray(mesh.vertices)
    eye = np.array([2.0, 1.5, 2.5])
    k = int(np.argmin(np.linalg.norm(v - eye, axis=1)) if corner == "visible"
            else np.argmax(np.linalg.norm(v - eye, axis=1)))
    cam = dr.Camera.look_at(jnp.asarray(eye), jnp.zeros(3), jnp.array([0.0, 1.0, 0.0]),
                            fov_y=40.0, width=8, height=8)
    settings = dr.RenderSettings(shading="gouraud", capacity=2048)

    def f(light_pos, attenuation):
        lights = (dr.AmbientLight(intensity=0.2),
                  dr.PointLight(light_pos, intensity=0.3, attenuation=attenuation))
        scene = dr.Scene(mesh, cam, lights, dr.Material())
        return jnp.sum(dr.render(scene, settings).rgb)

    args = (jnp.asarray(v[k]), jnp.array([0.0, 0.0, 1.0]))
    val, grads = jax.value_and_grad(f, argnums=(0, 1))(*args)
    assert np.isfinite(val) and val > 0
    assert all(np.all(np.isfinite(g)) for g in grads)


BAD_API_VALUES = [
    # (constructor, kwargs, expected message), the scene file's rule in the comment
    (dr.Material, {"shininess": -1.0}, r"Material\(shininess=\.\.\.\) must be > 0; got -1\.0"),
    (dr.Material, {"shininess": 0.0}, r"Material\(shininess=\.\.\.\) must be > 0; got 0\.0"),
    (dr.Material, {"shininess": float("inf")}, r"Material\(shininess=\.\.\.\) must be finite"),
    (dr.Material, {"ks": -0.1}, r"Material\(ks=\.\.\.\) must be >= 0; got -0\.1"),
    (dr.Material, {"ka": float("nan")}, r"Material\(ka=\.\.\.\) must be finite; got nan"),
    (dr.Material, {"color": (1.5, 0.0, 0.0)},
     r"Material\(color=\.\.\.\) must have every component >= 0 and <= 1; got \[1\.5, 0\.0, 0\.0\]"),
    (dr.AmbientLight, {"intensity": -1.0}, r"AmbientLight\(intensity=\.\.\.\) must be >= 0"),
    (lambda **kw: dr.PointLight((0.0, 0.0, 1.0), **kw), {"intensity": -0.5},
     r"PointLight\(intensity=\.\.\.\) must be >= 0; got -0\.5"),
    (lambda **kw: dr.PointLight((0.0, 0.0, 1.0), **kw), {"attenuation": (0.0, 0.0, 0.0)},
     r"PointLight\(attenuation=\.\.\.\) must have every component >= 0 and not be all zero"),
    (lambda **kw: dr.PointLight((0.0, 0.0, 1.0), **kw), {"attenuation": (1.0, -0.1, 0.0)},
     r"PointLight\(attenuation=\.\.\.\) must have every component >= 0"),
    (dr.PointLight, {"position": (0.0, float("inf"), 0.0)},
     r"PointLight\(position=\.\.\.\) must be finite; got \[0\.0, inf, 0\.0\]"),
    (dr.DirectionalLight, {"direction": (0.0, 0.0, 0.0)},
     r"DirectionalLight\(direction=\.\.\.\) must not be all zero"),
    (lambda **kw: dr.DirectionalLight((0.0, 1.0, 0.0), **kw), {"color": (-0.1, 0.0, 0.0)},
     r"DirectionalLight\(color=\.\.\.\) must have every component >= 0 and <= 1"),
]


@pytest.mark.parametrize("make, kwargs, message", BAD_API_VALUES)
def test_api_rejects_what_the_scene_file_rejects(make, kwargs, message):
    with pytest.raises(ValueError, match=message):
        make(**kwargs)


@pytest.mark.parametrize("table, key, value, make", [
    ("material", "shininess", -1.0, lambda v: dr.Material(shininess=v)),
    ("material", "kd", -1.0, lambda v: dr.Material(kd=v)),
    ("material", "color", [1.5, 0.0, 0.0], lambda v: dr.Material(color=v)),
    ("light", "intensity", -1.0, lambda v: dr.AmbientLight(intensity=v)),
    ("light", "attenuation", [0.0, 0.0, 0.0], lambda v: dr.PointLight((0, 0, 1), attenuation=v)),
    ("light", "attenuation", [1.0, 0.0, -1.0], lambda v: dr.PointLight((0, 0, 1), attenuation=v)),
    ("render", "sigma", 0.0, lambda v: dr.RenderSettings(sigma=v)),
    ("render", "gamma", -1e-4, lambda v: dr.RenderSettings(gamma=v)),
    ("render", "background", [0.0, 2.0, 0.0], lambda v: dr.RenderSettings(background=v)),
])
def test_scene_file_and_api_agree(table, key, value, make):
    """Each value the scene file rejects is rejected by the Python API too (and vice versa the
    valid defaults construct fine in both)."""
    from diffrast import scene_file as sf

    data = {"mesh": {"builtin": "cube"}}
    if table == "light":
        light = {"type": "point" if key == "attenuation" else "ambient", key: value}
        if key == "attenuation":
            light["position"] = [0.0, 0.0, 1.0]
        data["light"] = [light]
    else:
        data[table] = {key: value}
    with pytest.raises(sf.SceneFileError):
        sf.parse_scene(data)
    with pytest.raises(ValueError, match=rf"\({key}=\.\.\.\) must"):
        make(value)


def test_traced_values_are_not_checked():
    """Under jit the values are unknown: construction must not fail (nor concretise)."""
    out = jax.jit(lambda s, i: dr.Material(shininess=s).shininess + dr.AmbientLight(
        intensity=i).intensity)(jnp.array(-1.0), jnp.array(-1.0))
    assert out == -2.0
