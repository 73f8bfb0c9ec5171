"""Freeing a new value is one selector: the camera's focal length (`fov_y`, and K in the OpenCV
form), a light's colour and a texture, each with a finite-difference gradient check (float64,
forward and reverse mode) and a recovery from a synthetic target, from Python and from the
command line (`--free camera.fov_y,light[1].color`, `--free texture`).
"""

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

import diffrast as dr
import fitting as ft
from diffrast import scene_file as sf
from fitting.app import cli
from helpers import textured_cube

SIZE = 16
SOFT = dr.RenderSettings(mode="soft", sigma=1e-3, gamma=1e-2)
HARD = dr.RenderSettings(mode="hard")
LM = ft.solvers.LevenbergMarquardt(rtol=1e-10, atol=1e-12)
F64 = jnp.float64


def _scene(camera=None) -> dr.Scene:
    """The textured cube, seen from the front-right, an ambient and a coloured point light."""
    mesh = textured_cube(4)
    mesh = dr.Mesh(jnp.asarray(mesh.vertices, F64), mesh.faces, uvs=jnp.asarray(mesh.uvs, F64),
                   texture=jnp.asarray(mesh.texture, F64))
    if camera is None:
        camera = dr.PerspectiveCamera(jnp.array([0.7, 0.9, 2.6]), jnp.zeros(3, F64),
                                      fov_y=jnp.asarray(40.0, F64), width=SIZE, height=SIZE)
    lights = (dr.AmbientLight(intensity=jnp.asarray(0.3, F64)),
              dr.PointLight(jnp.array([2.0, 3.0, 3.0]), color=jnp.array([0.9, 0.6, 0.3])))
    return dr.Scene(mesh, camera, lights, dr.Material(ka=jnp.asarray(0.3, F64)))


def _opencv_scene() -> dr.Scene:
    K, R, t = _scene().camera.to_opencv()
    K = jnp.array([[22.0, 0.0, 7.5], [0.0, 22.0, 7.5], [0.0, 0.0, 1.0]])
    return _scene(dr.OpenCVCamera.from_K(K, R, t, width=SIZE, height=SIZE))


FREE = {
    "fov_y": ft.Free(lambda s: s.camera.fov_y, ft.LogScale),
    "light colour": ft.Free(lambda s: s.lights[1].color, ft.LogScale),
    "texture": ft.Free(lambda s: s.mesh.texture, ft.Logit),
    "K": ft.Free(lambda s: s.camera.focal, ft.LogScale),
}


def _target(scene, settings):
    """The render, faded to the background where the coverage is low: soft-mode colours jump
    where a nearly transparent candidate leaves the cut-off radius (`fitting.LossConfig`)."""
    out = dr.render(scene, settings)
    return ft.losses.fade_to_background(out.rgb, out.alpha, settings.background)


def _residuals(scene, free, settings):
    params = ft.Params.create(scene, free)
    image = np.zeros((scene.camera.height, scene.camera.width, 3))
    objective = ft.Objective.create(params, [image], settings, fade=True)
    # The target rendered with the objective's planned capacity: the same compiled program
    # as the residuals' renders.
    objective = objective.with_targets([_target(scene, objective.settings)])
    return params, lambda y: ft.residual_fn(y, objective)[0]


@pytest.mark.parametrize("name", ["fov_y+light colour+texture",
                                  pytest.param("K", marks=pytest.mark.slow)])
def test_gradients_match_finite_differences(name):
    if name == "K":
        scene, free = _opencv_scene(), [FREE["K"], ft.Free(lambda s: s.camera.principal)]
    else:
        scene, free = _scene(), [FREE["fov_y"], FREE["light colour"], FREE["texture"]]
    params, f = _residuals(scene, free, SOFT)
    y = jnp.asarray(np.random.default_rng(0).normal(0, 0.02, params.size))
    check_grads(f, (y,), order=1, modes=("fwd", "rev"), atol=2e-5, rtol=2e-5, eps=1e-6)
    # Every free leaf changes the image: J[:, leaf] t ≠ 0 for a random t inside the leaf
    # (for almost every t exactly when J[:, leaf] ≠ 0), through the jvp program compiled
    # above (a jacfwd would compile a batched one).
    rng = np.random.default_rng(1)
    for name, sl in params.leaf_slices().items():
        t = np.zeros(params.size)
        t[sl] = rng.standard_normal(sl.stop - sl.start)
        _, image_t = jax.jvp(f, (y,), (jnp.asarray(t),))
        assert float(jnp.abs(image_t).sum()) > 0, name


def _perturbed(scene, name):
    if name == "fov_y":
        return dataclasses.replace(scene, camera=dataclasses.replace(
            scene.camera, fov_y=jnp.asarray(46.0, F64)))
    if name == "light colour":
        light = dataclasses.replace(scene.lights[1], color=jnp.array([0.5, 0.5, 0.5]))
        return dataclasses.replace(scene, lights=(scene.lights[0], light))
    if name == "texture":
        flat = jnp.full(scene.mesh.texture.shape, 0.5, F64)
        return dataclasses.replace(scene, mesh=dataclasses.replace(scene.mesh, texture=flat))
    return dataclasses.replace(scene, camera=dataclasses.replace(
        scene.camera, focal=jnp.array([19.0, 25.0])))


@pytest.mark.slow
@pytest.mark.parametrize("name", list(FREE))
def test_recovery_from_python(name):
    true = _opencv_scene() if name == "K" else _scene()
    settings = SOFT if name in ("fov_y", "K") else HARD
    result = ft.fit(_perturbed(true, name), [_target(true, settings)], FREE[name], LM,
                    settings=settings, loss=ft.LossConfig(fade=True), steps=30, patience=30,
                    loss_rtol=1e-20, uncertainty=False, progress=False)
    (estimate,) = result.estimates.values()
    (truth,) = result.params.read(true).values()
    error = np.max(np.abs(estimate.value - np.asarray(truth)))
    if name == "texture":  # texels are seen at a few pixels each: recovered, not to 1e-9
        assert error < 1e-3, (error, result.stopped)
    else:
        assert error < 1e-6 * max(1.0, float(np.max(np.abs(truth)))), (error, result.stopped)
    assert result.loss < 1e-6 * result.initial_loss


# ------------------------------------------------------------------ from the command line


def _spec(fov_y=40.0, color=(0.9, 0.6, 0.3), mesh=None) -> sf.SceneSpec:
    spec = sf.SceneSpec(
        mesh=mesh or sf.MeshSpec(builtin="default"),
        camera=sf.CameraSpec(eye=(2.0, 1.5, 2.5), fov_y=fov_y, width=SIZE * 2,
                             height=SIZE * 2),
        lights=(sf.LightSpec(type="ambient", intensity=0.3),
                sf.LightSpec(type="point", position=(2.0, 3.0, 3.0), color=color,
                             attenuation=(1.0, 0.0, 0.0))),
        render=sf.RenderSpec(mode="soft", sigma=1e-3, gamma=1e-2))
    return spec


def _target_png(spec, path):
    scene, settings = sf.build_scene(spec, dtype=jnp.float64)
    rgb = np.asarray(dr.render(scene, settings).rgb)
    dr.save_image(path, np.round(np.clip(rgb, 0, 1) * 65535).astype(np.uint16))  # 16-bit


def _fit(tmp_path, capsys, initial, target, free, *extra):
    sf.dump_scene_file(initial, tmp_path / "initial.toml")
    out = tmp_path / "out"
    code = cli.main(["fit", str(tmp_path / "initial.toml"), "--target", str(target), "--free",
                     free, "--steps", "40", "--patience", "40", "-o", str(out), *extra])
    err = capsys.readouterr().err
    assert code in (0, 3), err
    return out, json.loads((out / "result.json").read_text())


@pytest.mark.slow
def test_fov_y_and_light_colour_from_the_command_line(tmp_path, capsys):
    _target_png(_spec(), tmp_path / "target.png")
    initial = _spec(fov_y=46.0, color=(0.5, 0.5, 0.5))
    out, result = _fit(tmp_path, capsys, initial, tmp_path / "target.png",
                       "camera.fov_y,light[1].color")
    assert result["free"] == ["camera.fov_y", "lights[1].color"]
    fov, color = result["parameters"]["camera.fov_y"], result["parameters"]["lights[1].color"]
    assert fov["initial"] == pytest.approx(46.0) and fov["unit"] == "degrees"
    assert abs(fov["value"] - 40.0) < 2e-3, fov
    np.testing.assert_allclose(color["value"], [0.9, 0.6, 0.3], atol=2e-3)
    fitted = sf.load_scene_file(out / "fitted.toml")
    assert fitted.camera.fov_y == pytest.approx(fov["value"])
    assert fitted.lights[1].color == pytest.approx(tuple(color["value"]))


@pytest.mark.slow
def test_texture_from_the_command_line(tmp_path, capsys):
    true_mesh = textured_cube(4)
    dr.save_mesh(true_mesh, tmp_path / "true.obj")
    flat = dataclasses.replace(true_mesh, texture=np.full((4, 4, 3), 0.5, np.float32))
    (tmp_path / "init").mkdir()
    dr.save_mesh(flat, tmp_path / "init" / "cube.obj")
    truth = np.asarray(dr.load_mesh(tmp_path / "true.obj").texture)  # as stored (8-bit)
    spec = dataclasses.replace(_spec(mesh=sf.MeshSpec(path=str(tmp_path / "true.obj"))),
                               render=sf.RenderSpec(mode="hard"))
    spec = dataclasses.replace(spec, camera=dataclasses.replace(spec.camera,
                                                                eye=(0.7, 0.9, 2.6)))
    _target_png(spec, tmp_path / "target.png")
    initial = dataclasses.replace(spec, mesh=sf.MeshSpec(path=str(tmp_path / "init" /
                                                                  "cube.obj")))
    out, result = _fit(tmp_path, capsys, initial, tmp_path / "target.png", "texture")
    assert result["free"] == ["mesh.texture"]
    fitted = np.asarray(result["parameters"]["mesh.texture"]["value"]).reshape(truth.shape)
    assert np.max(np.abs(fitted - truth)) < 1e-3
    scene_file = sf.load_scene_file(out / "fitted.toml")
    assert scene_file.mesh.path.endswith("fitted_mesh.obj")
    written = np.asarray(dr.load_mesh(scene_file.mesh.path).texture)
    assert np.max(np.abs(written - truth)) <= 1 / 255 + 1e-3  # stored as an 8-bit texture
