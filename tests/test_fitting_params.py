"""Parameterisations: reparameterisation round trips, `Free` selections and binding."""

import dataclasses
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import unchecked
from scipy.spatial.transform import Rotation

import diffrast as dr
import fitting as ft
from diffrast import scene_file as sf
from jax.test_util import check_grads

from fitting.app.free import parse_free
from fitting.app.scenes import fitted_spec, scene_from_spec

RNG = np.random.default_rng(1)


# ------------------------------------------------------------------ reparameterisations


def test_additive_round_trip():
    r = ft.Additive(jnp.array([1.0, -2.0, 3.0]))
    u = jnp.array([0.1, 0.2, -0.3])
    np.testing.assert_allclose(r(u), [1.1, -1.8, 2.7])
    np.testing.assert_allclose(r.inverse(r(u)), u, atol=1e-15)
    np.testing.assert_allclose(r(jnp.zeros(3)), r.base)


@pytest.mark.parametrize("base", [0.3, 1e-3, 40.0])
def test_log_scale_round_trip_and_positivity(base):
    r = ft.LogScale(jnp.asarray(base))
    for u in (-30.0, -1.0, 0.0, 2.0):
        v = r(jnp.array([u]))
        assert float(v) > 0
        np.testing.assert_allclose(r.inverse(v), [u], atol=1e-12)
    with pytest.raises(ValueError, match=r"light\[0\].intensity: .* > 0 .* got 0: start it at "
                                         r"a small positive value"):
        ft.LogScale(0.0, name="light[0].intensity")


def test_logit_round_trip_and_range():
    base = jnp.array([[0.1, 0.5, 0.999], [0.002, 0.7, 0.3]])
    r = ft.Logit(base)
    assert r.size == 6
    np.testing.assert_allclose(r(jnp.zeros(6)), base, rtol=1e-12)
    u = jnp.asarray(RNG.standard_normal(6) * 3)
    v = r(u)
    assert np.all((np.asarray(v) > 0) & (np.asarray(v) < 1))
    np.testing.assert_allclose(r.inverse(v), u, atol=1e-9)
    with pytest.raises(ValueError, match="material.ka"):
        ft.Logit(1.5, name="material.ka")
    # Values close to a bound start exactly where they are (no silent clipping).
    np.testing.assert_allclose(ft.Logit(2e-4)(jnp.zeros(1)), 2e-4, rtol=1e-12)


@pytest.mark.parametrize("value, bound", [(0.0, "0"), (1.0, "1"), ([0.3, 0.0, 0.5], "0")])
def test_logit_refuses_to_start_on_a_bound(value, bound):
    with pytest.raises(ValueError, match=rf"material.ks: .* on the bound {bound} .* keep it "
                                         rf"fixed"):
        ft.Logit(jnp.asarray(value), name="material.ks")


def test_logit_clip_starts_bound_values_inside_with_a_warning():
    base = jnp.array([0.0, 0.4, 1.0, 0.9995])
    with pytest.warns(ft.StartValueWarning, match=r"mesh.texture: 3 of 4 initial value"):
        r = ft.Logit(base, name="mesh.texture", clip=True)
    np.testing.assert_allclose(r(jnp.zeros(4)), [1e-3, 0.4, 0.999, 0.999], rtol=1e-12)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # nothing moved: no warning
        ft.Logit(jnp.array([0.2, 0.8]), name="mesh.texture", clip=True)


def test_logit_and_log_scale_gradients_match_finite_differences():
    u = jnp.array([0.3, -1.2, 2.0])
    with pytest.warns(ft.StartValueWarning):
        clipped = ft.Logit(jnp.array([0.0, 0.5, 1.0]), clip=True)
    for r in (ft.Logit(jnp.array([1e-3, 0.5, 0.97])), ft.LogScale(jnp.array([1e-3, 1.0, 7.0])),
              clipped):
        check_grads(r, (u,), order=1, modes=("fwd", "rev"), atol=1e-7, rtol=1e-7, eps=1e-6)


@pytest.mark.parametrize("mode", ["full", "rotation", "translation"])
def test_rigid_round_trip(mode):
    base = np.asarray(ft.lie.se3_exp(jnp.asarray(RNG.standard_normal(6))))
    r = ft.Rigid(base, mode)
    u = jnp.asarray(RNG.standard_normal(r.size) * 0.5)
    M = r(u)
    np.testing.assert_allclose(M[:3, :3] @ M[:3, :3].T, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(r.inverse(M), u, atol=1e-10)
    if mode == "rotation":  # rotation about the object's own origin: translation unchanged
        np.testing.assert_allclose(M[:3, 3], base[:3, 3], atol=1e-12)
    np.testing.assert_allclose(r(jnp.zeros(r.size)), base, atol=1e-15)


def test_rigid_is_a_right_perturbation():
    base = np.asarray(ft.lie.se3_exp(jnp.array([0.3, -0.2, 0.5, 1.0, 2.0, 3.0])))
    w = np.array([0.2, 0.1, -0.3])
    M = np.asarray(ft.Rigid(base, "rotation")(jnp.asarray(w)))
    np.testing.assert_allclose(M[:3, :3], base[:3, :3] @ Rotation.from_rotvec(w).as_matrix(),
                               atol=1e-12)


def test_rigid_user_vector_is_translation_and_rotation_vector_in_degrees():
    w = np.array([0.1, -0.4, 0.2])
    M = np.eye(4)
    M[:3, :3] = Rotation.from_rotvec(w).as_matrix()
    M[:3, 3] = [1, 2, 3]
    r = ft.Rigid(np.eye(4))
    np.testing.assert_allclose(r.user_vector(jnp.asarray(M)), [1, 2, 3, *np.degrees(w)],
                               atol=1e-10)
    assert r.labels("model")[3] == "model.rotation_vector_deg[0]"


def test_rigid_keeps_the_scale_of_a_trs_matrix():
    """M0 = T·R·S: the fitted matrix is P0·exp(δ)·S, rigid part on SE(3), scale unchanged."""
    S = np.diag([2.0, 0.5, 1.5, 1.0])
    P0 = np.asarray(ft.lie.se3_exp(jnp.array([0.3, -0.2, 0.5, 1.0, 2.0, 3.0])))
    r = ft.Rigid(P0 @ S)
    np.testing.assert_allclose(r.scale, [2.0, 0.5, 1.5], atol=1e-12)
    u = jnp.asarray(RNG.standard_normal(6) * 0.4)
    M = np.asarray(r(u))
    expected = P0 @ np.asarray(ft.lie.se3_exp(u)) @ S
    np.testing.assert_allclose(M, expected, atol=1e-12)
    np.testing.assert_allclose(r.inverse(M), u, atol=1e-10)
    np.testing.assert_allclose(r(jnp.zeros(6)), P0 @ S, atol=1e-14)
    with pytest.raises(ValueError, match="zero column"):
        ft.Rigid(np.diag([1.0, 0.0, 1.0, 1.0]), name="model")


def test_unit_direction_round_trip_and_two_parameters():
    base = jnp.array([0.3, -1.0, 2.0])
    r = ft.UnitDirection(base)
    assert r.size == 2
    np.testing.assert_allclose(r(jnp.zeros(2)), base / jnp.linalg.norm(base), atol=1e-15)
    for _ in range(5):
        u = jnp.asarray(RNG.standard_normal(2) * 0.8)
        d = r(u)
        np.testing.assert_allclose(jnp.linalg.norm(d), 1.0, atol=1e-14)
        np.testing.assert_allclose(r.inverse(d), u, atol=1e-10)
    # the two directions are independent (full-rank Jacobian)
    J = jax.jacfwd(r)(jnp.zeros(2))
    assert np.linalg.matrix_rank(np.asarray(J)) == 2
    with pytest.raises(ValueError, match="non-zero"):
        ft.UnitDirection(jnp.zeros(3))


# ------------------------------------------------------------------ selections and binding


@pytest.fixture(scope="module")
def spec():
    s = sf.with_overrides(sf.default_scene(), width=24, height=20)
    lights = s.lights + (sf.LightSpec(type="directional", direction=(0.0, 1.0, 1.0),
                                      intensity=0.3),)
    return dataclasses.replace(s, lights=lights, transform=sf.TransformSpec(
        scale=(1.0, 2.0, 0.5), rotation=(1.0, 1.0, 0.0, 30.0), translation=(0.1, 0.2, 0.3)))


@pytest.fixture(scope="module")
def scene(spec):
    return scene_from_spec(spec, dtype=jnp.float64)[0]


def _all_free():
    return [ft.Free(lambda s: s.model, ft.Rigid),
            ft.Free(lambda s: s.camera.eye), ft.Free(lambda s: s.camera.target),
            ft.Free(lambda s: s.camera.fov_y, ft.LogScale),
            ft.Free(lambda s: s.lights[0].intensity, ft.LogScale),
            ft.Free(lambda s: s.lights[1].position),
            ft.Free(lambda s: s.lights[1].color, ft.LogScale),
            ft.Free(lambda s: s.lights[2].direction, ft.UnitDirection),
            ft.Free(lambda s: s.material.ks, ft.Logit),
            ft.Free(lambda s: s.material.shininess, ft.LogScale),
            ft.Free(lambda s: s.material.color, ft.Logit)]


def test_labels_are_the_selected_paths(scene):
    params = ft.Params.create(scene, _all_free())
    assert params.names == ("model", "camera.eye", "camera.target", "camera.fov_y",
                            "lights[0].intensity", "lights[1].position", "lights[1].color",
                            "lights[2].direction", "material.ks", "material.shininess",
                            "material.color")
    assert params.size == 6 + 3 + 3 + 1 + 1 + 3 + 3 + 2 + 1 + 1 + 3
    assert len(params.labels) == params.user_vector(params.y0()).shape[0]
    assert params.labels[:2] == ("model.translation[0]", "model.translation[1]")
    assert [p[0] for p in params.parts()][:2] == ["model.translation", "model.rotation_vector_deg"]
    assert params.geometric


def test_y0_reproduces_the_scene_file(spec, scene):
    params = ft.Params.create(scene, _all_free())
    ref, _ = sf.build_scene(spec, dtype=jnp.float64)
    (bound,) = params.bind(params.y0())
    np.testing.assert_allclose(bound.model, ref.model, atol=1e-14)
    np.testing.assert_allclose(bound.camera.view, ref.camera.view, atol=1e-14)
    np.testing.assert_allclose(bound.camera.projection, ref.camera.projection, atol=1e-14)
    for a, b in zip(bound.lights, ref.lights):
        if isinstance(a, dr.DirectionalLight):  # kept unit length (the shader normalises)
            b = dataclasses.replace(b, direction=b.direction / jnp.linalg.norm(b.direction))
        for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
            np.testing.assert_allclose(x, y, atol=1e-12)
    for f in ("ka", "kd", "ks", "shininess", "color"):
        np.testing.assert_allclose(getattr(bound.material, f), getattr(ref.material, f),
                                   atol=1e-12)


def test_values_inverse_round_trip(scene):
    params = ft.Params.create(scene, _all_free())
    y = jnp.asarray(RNG.standard_normal(params.size) * 0.2)
    np.testing.assert_allclose(params.inverse(params.values(y)), y, atol=1e-9)
    np.testing.assert_allclose(params.inverse(params.read(params.scene_at(y))), y, atol=1e-9)


def test_bind_changes_only_the_selected_leaves(scene):
    params = ft.Params.create(scene, ft.Free(lambda s: s.lights[1].position))
    s0 = params.scene_at(params.y0())
    s1 = params.scene_at(jnp.array([0.5, 0.0, 0.0]))
    np.testing.assert_allclose(s1.lights[1].position - s0.lights[1].position, [0.5, 0, 0])
    for a, b in zip(jax.tree_util.tree_leaves(eqx_without_light(s1)),
                    jax.tree_util.tree_leaves(eqx_without_light(s0))):
        np.testing.assert_array_equal(a, b)


def eqx_without_light(s):
    return dataclasses.replace(s, lights=s.lights[:1] + s.lights[2:])


def test_equal_selections_have_equal_static_parts(scene):
    """Two fits that free the same leaves (new lambdas each time) share compiled code."""
    import equinox as eqx

    a = ft.Params.create(scene, [ft.Free(lambda s: s.model, ft.Rigid)])
    b = ft.Params.create(scene, [ft.Free(lambda t: t.model, ft.Rigid)])
    sa, sb = (jax.tree_util.tree_structure(eqx.partition(p, eqx.is_array)[1]) for p in (a, b))
    assert sa == sb and eqx.partition(a, eqx.is_array)[1] == eqx.partition(b, eqx.is_array)[1]


@pytest.mark.parametrize("where, message", [
    (lambda s: s.camera.view, "computed value"),
    (lambda s: s.mesh.texture, "picks None"),
    (lambda s: s.mesh.faces, "not a float array"),
    (lambda s: s.lights, "one array leaf"),
])
def test_bad_selections_name_the_entry(scene, where, message):
    with pytest.raises(ValueError, match=message):
        ft.Params.create(scene, [ft.Free(lambda s: s.model, ft.Rigid), ft.Free(where)])


def test_selection_errors(scene):
    with pytest.raises(ValueError, match="selected twice"):
        ft.Params.create(scene, [ft.Free(lambda s: s.model), ft.Free(lambda s: s.model)])
    with pytest.raises(ValueError, match="nothing is free"):
        ft.Params.create(scene, [])
    with pytest.raises(TypeError, match="fitting.Free"), unchecked():
        ft.Params.create(scene, ["model"])
    with pytest.raises(ValueError, match="material.kd"):
        big = dataclasses.replace(scene, material=dataclasses.replace(scene.material, kd=1.5))
        ft.Params.create(big, ft.Free(lambda s: s.material.kd, ft.Logit))


def test_a_coefficient_at_zero_is_refused_not_moved(scene):
    # A Lambertian set-up (ks = 0) with ks freed: a clear error, never a silent start at 1e-3.
    zero = dataclasses.replace(scene, material=dataclasses.replace(scene.material, ks=0.0))
    with pytest.raises(ValueError, match=r"material.ks: initial value 0 is on the bound 0.*"
                                         r"e.g. 0.01, or keep it fixed"):
        ft.Params.create(zero, ft.Free(lambda s: s.material.ks, ft.Logit))
    with pytest.raises(ValueError, match=r"material.ks: initial value 0"):
        ft.Params.create(zero, parse_free("material", zero)[1])
    dark = dataclasses.replace(scene, lights=(dataclasses.replace(
        scene.lights[0], intensity=jnp.asarray(0.0)),) + tuple(scene.lights[1:]))
    with pytest.raises(ValueError, match=r"lights\[0\].intensity: .* got 0"):
        ft.Params.create(dark, parse_free("light", dark)[1])


def test_command_line_light_colour_is_a_positive_scale_written_back_in_the_schema(scene, spec):
    # White (the default) starts exactly at 1 and may end above it: LogScale, not Logit.
    scene, free = parse_free("light[1].color", scene)
    params = ft.Params.create(scene, free)
    assert params.reparams[0].__class__ is ft.LogScale
    np.testing.assert_array_equal(params.values(params.y0())["lights[1].color"],
                                  scene.lights[1].color)
    fitted = fitted_spec(spec, {"lights[1].color": np.array([1.5, 0.75, 0.3])})
    light = fitted.lights[1]
    assert max(light.color) == pytest.approx(1.0)
    np.testing.assert_allclose(np.array(light.color) * light.intensity,
                               np.array([1.5, 0.75, 0.3]) * spec.lights[1].intensity)
    assert fitted_spec(spec, {"lights[1].color": np.array([0.5, 0.2, 0.1])}).lights[1] \
        .intensity == spec.lights[1].intensity


def test_free_camera_moves_the_view(scene):
    params = ft.Params.create(scene, [ft.Free(lambda s: s.camera.eye),
                                      ft.Free(lambda s: s.camera.target)])
    J = jax.jacfwd(lambda y: params.bind(y)[0].camera.view)(params.y0())
    assert np.abs(np.asarray(J)).sum(axis=(0, 1)).min() > 0  # every parameter moves the view


def test_per_target_cameras(scene, spec):
    other = dr.PerspectiveCamera(jnp.array([3.0, 0.0, 1.0]), jnp.zeros(3), width=24,
                                 height=20)
    params = ft.Params.create(scene, ft.Free(lambda s: s.model, ft.Rigid),
                              cameras=[None, other])
    y = jnp.zeros(6).at[0].set(0.5)
    s0, s1 = params.bind(y)
    np.testing.assert_allclose(s0.model, s1.model)
    np.testing.assert_allclose(s0.camera.view, scene.camera.view)
    np.testing.assert_allclose(s1.camera.view, other.view)
    with pytest.raises(ValueError, match="no target uses"):
        ft.Params.create(scene, ft.Free(lambda s: s.camera.eye), cameras=[other])


def test_a_custom_tree_with_build():
    tree = {"scene": scene_from_spec(sf.with_overrides(sf.default_scene(), width=8,
                                                       height=8))[0],
            "lift": jnp.asarray(0.0)}
    params = ft.Params.create(tree, ft.Free(lambda t: t["lift"]), build=_lifted)
    assert params.names == ("lift",)
    s = params.scene_at(jnp.array([0.25]))
    np.testing.assert_allclose(s.model[1, 3] - tree["scene"].model[1, 3], 0.25)


def test_downscaled_params_keep_y_and_refuse_what_a_coarser_grid_would_change(scene):
    """`Params.downscaled(f)`: every camera downscaled, the same `y` moves the same leaves;
    refused where `y` would change meaning (free pixel-unit OpenCV intrinsics) or where the
    camera is made by `build`."""
    other = dr.PerspectiveCamera(jnp.array([3.0, 0.0, 1.0]), jnp.zeros(3), width=24,
                                 height=20)
    params = ft.Params.create(scene, [ft.Free(lambda s: s.model, ft.Rigid),
                                      ft.Free(lambda s: s.camera.fov_y, ft.LogScale)],
                              cameras=[None, other])
    small = params.downscaled(2)
    y = jnp.asarray(np.random.default_rng(0).normal(0.0, 0.1, params.size))
    for a, b in zip(params.bind(y), small.bind(y)):
        assert (b.camera.width, b.camera.height) == (a.camera.width // 2, a.camera.height // 2)
        np.testing.assert_allclose(b.model, a.model, atol=1e-12)
        np.testing.assert_allclose(b.camera.projection, a.camera.projection, atol=1e-12)
    assert small.names == params.names and small.size == params.size
    K = np.array([[30.0, 0.0, 11.5], [0.0, 30.0, 9.5], [0.0, 0.0, 1.0]])
    cv = dataclasses.replace(scene, camera=dr.OpenCVCamera.from_K(
        K, np.eye(3), np.array([0.0, 0.0, 4.0]), width=24, height=20))
    ft.Params.create(cv, ft.Free(lambda s: s.model, ft.Rigid)).downscaled(2)  # a pose: fine
    with pytest.raises(ValueError, match="camera.focal are in pixels"):
        ft.Params.create(cv, ft.Free(lambda s: s.camera.focal, ft.LogScale)).downscaled(2)
    tree = {"scene": scene, "lift": jnp.asarray(0.0)}
    with pytest.raises(ValueError, match="made by `build`"):
        ft.Params.create(tree, ft.Free(lambda t: t["lift"]), build=_lifted).downscaled(2)
    ft.Params.create(tree, ft.Free(lambda t: t["lift"]), build=_lifted,
                     cameras=[other]).downscaled(2)  # every target has its own camera: fine


def _lifted(tree):
    return dataclasses.replace(tree["scene"], model=tree["scene"].model.at[1, 3].add(
        tree["lift"]))


def test_a_solver_name_is_refused(scene):
    with pytest.raises(TypeError, match="names are for the command line"):
        ft.fit(scene, [np.zeros((20, 24, 3))], ft.Free(lambda s: s.model, ft.Rigid), "lm")
    with pytest.raises(TypeError, match="solver must be an optimistix"):
        ft.fit(scene, [np.zeros((20, 24, 3))], ft.Free(lambda s: s.model, ft.Rigid), 3.0)


def test_float32_geometry_with_a_float64_camera_fits_in_one_dtype():
    """Under jax_enable_x64, intrinsics from numpy give a float64 camera beside float32
    geometry: the fit promotes (as the render would) and casts every float leaf, instead of
    float32 parameters against float64 residuals (LM's linear solve refused those)."""
    s32, _ = scene_from_spec(sf.with_overrides(sf.default_scene(), width=12, height=12),
                             dtype=jnp.float32)
    cam = jax.tree.map(lambda x: x.astype(jnp.float64) if jnp.issubdtype(
        getattr(x, "dtype", int), jnp.floating) else x, s32.camera)
    mixed = dataclasses.replace(s32, camera=cam)
    assert s32.mesh.vertices.dtype == jnp.float32 and cam.view.dtype == jnp.float64
    params = ft.Params.create(mixed, ft.Free(lambda s: s.model, ft.Rigid))
    assert params.dtype == np.float64 and params.y0().dtype == jnp.float64
    floats = [x for x in jax.tree_util.tree_leaves(params.bind(params.y0())[0])
              if jnp.issubdtype(x.dtype, jnp.floating)]
    assert {x.dtype for x in floats} == {jnp.dtype(jnp.float64)}
    target = np.asarray(dr.render(s32, dr.RenderSettings(mode="soft")).rgb)
    result = ft.fit(mixed, [target], ft.Free(lambda s: s.model, ft.Rigid),
                    ft.solvers.LevenbergMarquardt(rtol=1e-6, atol=1e-8), steps=2,
                    uncertainty=False)
    assert result.scene.model.dtype == jnp.float64
    assert np.isfinite(float(result.loss))
    # A float32 scene stays float32.
    assert ft.Params.create(s32, ft.Free(lambda s: s.model, ft.Rigid)).dtype == np.float32
