"""Parameterisations: reparameterisation round trips, free-name resolution, binding, specs."""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import diffrast as dr
import fitting as ft
from diffrast import scene_file as sf
from fitting import names, spec_out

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
    with pytest.raises(ValueError, match="intensity"):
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
        ft.Logit(1.0, name="material.ka")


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
    assert r.labels("transform")[3] == "transform.rotation_vector_deg[0]"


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


# ------------------------------------------------------------------ names


def _lights():
    return (dr.AmbientLight(intensity=0.2), dr.PointLight(position=(1.0, 2.0, 3.0)),
            dr.DirectionalLight(direction=(0.0, 1.0, 0.0)))


@pytest.mark.parametrize("free, expected", [
    ("pose", ["pose"]),
    ("pose.rotation", ["pose.rotation"]),
    ("pose.rotation, pose.translation", ["pose"]),
    ("light", ["light[0].intensity", "light[1].position", "light[1].intensity",
               "light[2].direction", "light[2].intensity"]),
    ("light[1]", ["light[1].position", "light[1].intensity"]),
    ("light.intensity", ["light[0].intensity", "light[1].intensity", "light[2].intensity"]),
    ("material", ["material.ka", "material.kd", "material.ks", "material.shininess"]),
    ("material.ks,pose,light[1].position", ["pose", "light[1].position", "material.ks"]),
    ("camera", ["camera.eye", "camera.target"]),
    ("colors,material.color", ["material.color", "colors"]),
])
def test_resolve(free, expected):
    assert names.resolve(free, _lights(), 1, [True]) == expected


def test_resolve_multiview_camera_names():
    assert names.resolve("camera.eye,camera[1].target", _lights(), 2, [True, True]) == [
        "camera[0].eye", "camera[1].eye", "camera[1].target"]


@pytest.mark.parametrize("free, message", [
    ("materal", "did you mean 'material'"),
    ("light[3].position", "3 light"),
    ("light[0].position", "ambient light"),
    ("light.direction2", "unknown parameter"),
    ("camera[2].eye", "view"),
    ("pose.scale", "unknown parameter"),
    ("", "no parameter"),
])
def test_resolve_errors_name_the_token(free, message):
    with pytest.raises(ValueError, match=message):
        names.resolve(free, _lights(), 1, [True])


def test_resolve_field_no_light_has():
    with pytest.raises(ValueError, match="no light of the scene has a 'position'"):
        names.resolve("light.position", (dr.AmbientLight(),), 1, [True])


def test_fixed_camera_cannot_be_freed():
    with pytest.raises(ValueError, match="fixed camera"):
        names.resolve("camera", _lights(), 1, [False])


# ------------------------------------------------------------------ spaces and binding


@pytest.fixture(scope="module")
def spec():
    s = sf.with_overrides(sf.default_scene(), width=24, height=20)
    lights = s.lights + (sf.LightSpec(type="directional", direction=(0.0, 1.0, 1.0),
                                      intensity=0.3),)
    return dataclasses.replace(s, lights=lights, transform=sf.TransformSpec(
        scale=(1.0, 2.0, 0.5), rotation=(1.0, 1.0, 0.0, 30.0), translation=(0.1, 0.2, 0.3)))


def test_y0_reproduces_the_scene_file(spec):
    base = ft.SceneBase.from_spec(spec, dtype=jnp.float64)
    space = ft.ParamSpace.create(base, "pose,camera,light,material,colors,material.color")
    ref, _ = sf.build_scene(spec, dtype=jnp.float64)
    (scene,) = space.bind(space.y0())
    np.testing.assert_allclose(scene.model, ref.model, atol=1e-14)
    np.testing.assert_allclose(scene.camera.view, ref.camera.view, atol=1e-14)
    np.testing.assert_allclose(scene.camera.projection, ref.camera.projection, atol=1e-14)
    for a, b in zip(scene.lights, ref.lights):
        if isinstance(a, dr.DirectionalLight):  # kept unit length (the shader normalises)
            b = dataclasses.replace(b, direction=b.direction / jnp.linalg.norm(b.direction))
        for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
            np.testing.assert_allclose(x, y, atol=1e-14)
    for f in ("ka", "kd", "ks", "shininess", "color"):
        np.testing.assert_allclose(getattr(scene.material, f), getattr(ref.material, f),
                                   atol=1e-12)
    np.testing.assert_allclose(scene.mesh.colors, ref.mesh.colors, atol=1e-12)


def test_values_inverse_round_trip_and_layout(spec):
    base = ft.SceneBase.from_spec(spec, dtype=jnp.float64)
    space = ft.ParamSpace.create(base, "pose,light,material,camera.eye")
    assert space.size == 6 + 3 + (1 + 3 + 1 + 2 + 1) + 4
    y = jnp.asarray(RNG.standard_normal(space.size) * 0.2)
    back = space.inverse(space.values(y))
    np.testing.assert_allclose(back, y, atol=1e-9)
    assert len(space.labels) == space.user_vector(y).shape[0]


def test_bind_changes_only_free_values(spec):
    base = ft.SceneBase.from_spec(spec, dtype=jnp.float64)
    space = ft.ParamSpace.create(base, "light[1].position")
    (s0,) = space.bind(space.y0())
    (s1,) = space.bind(jnp.array([0.5, 0.0, 0.0]))
    np.testing.assert_allclose(s1.lights[1].position - s0.lights[1].position, [0.5, 0, 0])
    np.testing.assert_allclose(s1.model, s0.model)
    np.testing.assert_allclose(s1.material.kd, s0.material.kd)


def test_unit_coefficients_start_inside_and_bad_ones_are_rejected(spec):
    zero_ks = dataclasses.replace(spec, material=dataclasses.replace(spec.material, ks=0.0))
    space = ft.ParamSpace.create(ft.SceneBase.from_spec(zero_ks), "material.ks")
    assert float(space.values(space.y0())["material.ks"]) == pytest.approx(1e-3)
    big_kd = dataclasses.replace(spec, material=dataclasses.replace(spec.material, kd=1.5))
    with pytest.raises(ValueError, match="material.kd"):
        ft.ParamSpace.create(ft.SceneBase.from_spec(big_kd), "material")


def test_decompose_model_recovers_trs():
    M = np.asarray(dr.transforms.compose(
        dr.transforms.translate(jnp.array([1.0, -2.0, 0.5])),
        dr.transforms.rotate(jnp.array([0.2, 1.0, -0.3]), 1.1),
        dr.transforms.scale(jnp.array([2.0, 0.5, 1.5]))))
    t, R, s = ft.decompose_model(M)
    np.testing.assert_allclose(t, [1.0, -2.0, 0.5], atol=1e-6)
    np.testing.assert_allclose(s, [2.0, 0.5, 1.5], atol=1e-6)
    rebuilt = np.eye(4)
    rebuilt[:3, :3] = R * s
    rebuilt[:3, 3] = t
    np.testing.assert_allclose(rebuilt, M, atol=1e-6)


def test_fitted_spec_writes_the_pose_back_as_trs(spec, tmp_path):
    base = ft.SceneBase.from_spec(spec, dtype=jnp.float64)
    space = ft.ParamSpace.create(base, "pose,light[1].position,material.ks,camera.eye")
    y = jnp.asarray(RNG.standard_normal(space.size) * 0.3)
    fitted = spec_out.fitted_spec(spec, space, y)
    path = tmp_path / "fitted.toml"
    sf.dump_scene_file(fitted, path)
    scene, _ = sf.build_scene(sf.load_scene_file(path), dtype=jnp.float64)
    (expected,) = space.bind(y)
    np.testing.assert_allclose(scene.model, expected.model, atol=1e-9)
    np.testing.assert_allclose(scene.lights[1].position, expected.lights[1].position,
                               atol=1e-12)
    np.testing.assert_allclose(scene.material.ks, expected.material.ks, atol=1e-12)
    np.testing.assert_allclose(scene.camera.view, expected.camera.view, atol=1e-9)
    assert fitted.transform.scale == pytest.approx((1.0, 2.0, 0.5))


def test_rotation_axis_degrees_identity_and_pi():
    assert spec_out.rotation_axis_degrees(np.eye(3)) == (0.0, 1.0, 0.0, 0.0)
    x, y, z, deg = spec_out.rotation_axis_degrees(Rotation.from_rotvec([0, 0, math.pi])
                                                  .as_matrix())
    assert deg == pytest.approx(180.0) and abs(z) == pytest.approx(1.0)


def test_scene_base_from_scene_and_fixed_view():
    scene, _ = sf.build_scene(sf.with_overrides(sf.default_scene(), width=16, height=16),
                              dtype=jnp.float64)
    base = ft.SceneBase.from_scene(scene)
    space = ft.ParamSpace.create(base, "pose")
    (bound,) = space.bind(space.y0())
    np.testing.assert_allclose(bound.model, scene.model, atol=1e-12)
    np.testing.assert_allclose(bound.camera.view, scene.camera.view)
    with pytest.raises(ValueError, match="fixed camera"):
        ft.ParamSpace.create(base, "camera")


def test_free_camera_moves_the_view_and_is_written_back(spec):
    base = ft.SceneBase.from_spec(spec, dtype=jnp.float64)
    space = ft.ParamSpace.create(base, "camera")
    assert space.names == ("camera.eye", "camera.target")
    J = jax.jacfwd(lambda y: space.bind(y)[0].camera.view)(space.y0())
    assert np.abs(np.asarray(J)).sum(axis=(0, 1)).min() > 0  # every parameter moves the view
    y = jnp.asarray([0.1, -0.2, 0.3, 0.05, 0.0, -0.1])
    fitted = spec_out.fitted_spec(spec, space, y)
    assert fitted.camera.eye == pytest.approx(tuple(np.add(spec.camera.eye, [0.1, -0.2, 0.3])))
    assert fitted.camera.target == pytest.approx((0.05, 0.0, -0.1))


def test_multiview_names_and_view_specs(spec):
    cams = [spec.camera, dataclasses.replace(spec.camera, eye=(3.0, 0.0, 1.0))]
    base = ft.SceneBase.from_spec(spec, views=cams, dtype=jnp.float64)
    space = ft.ParamSpace.create(base, "camera[1].eye,pose")
    assert space.names == ("pose", "camera[1].eye")
    y = jnp.zeros(space.size).at[6].set(0.5)
    scenes = space.bind(y)
    assert len(scenes) == 2
    np.testing.assert_allclose(scenes[0].model, scenes[1].model)
    specs = spec_out.view_specs(cams, space, y)
    assert specs[0] == cams[0] and specs[1].eye == pytest.approx((3.5, 0.0, 1.0))
