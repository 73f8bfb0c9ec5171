"""Scene files: parsing, defaults, paths, round trips, and building diffrast objects (skipped
until the renderer is importable). Strict validation (every error names its key) is in
tests/test_scene_file_errors.py."""

import json
import math
import os
import pathlib

import pytest

import diffrast
from diffrast import scene_file as sf
from diffrast.scene_file import (
    CameraSpec,
    LightSpec,
    MaterialSpec,
    MeshSpec,
    RenderSpec,
    SceneFileError,
    SceneSpec,
    TransformSpec,
)
from helpers import MINIMAL, parse_text, write_scene

EXAMPLES = pathlib.Path(__file__).resolve().parents[1] / "examples" / "scenes"

TETRA_OBJ = """\
v 0 0 0
v 1 0 0
v 0 1 0
v 0 0 1
f 1 3 2
f 1 2 4
f 1 4 3
f 2 3 4
"""

FULL = """\
[mesh]
path = "meshes/tetra.obj"
color = [0.8, 0.7, 0.6]

[transform]
scale = [1.5, 2, 0.5]
rotation = [0.0, 0.0, 1.0, 30.0]
translation = [0.1, -0.2, 0.3]

[camera]
eye = [1.0, 2.0, 5.0]
target = [0.0, 0.5, 0.0]
up = [0.0, 0.0, 1.0]
projection = "perspective"
fov_y = 60
near = 0.5
far = 50.0
width = 320
height = 200

[[light]]
type = "ambient"
color = [0.9, 0.9, 1.0]
intensity = 0.3

[[light]]
type = "point"
position = [2.0, 3.0, 4.0]
color = [1.0, 0.5, 0.25]
intensity = 2.0
attenuation = [1.0, 0.1, 0.01]

[[light]]
type = "directional"
direction = [-1.0, 1.0, 0.0]
color = [0.5, 0.5, 0.5]
intensity = 0.7

[material]
color = [0.2, 0.4, 0.6]
ka = 0.05
kd = 0.9
ks = 0.3
shininess = 12.5
specular = "phong"

[render]
mode = "soft"
shading = "gouraud"
sigma = 2e-5
gamma = 0.001
background = [1.0, 1.0, 1.0]
cull_backfaces = false
"""


@pytest.fixture
def full_scene(tmp_path):
    (tmp_path / "meshes").mkdir()
    (tmp_path / "meshes" / "tetra.obj").write_text(TETRA_OBJ)
    return write_scene(tmp_path, FULL)


# ---------------------------------------------------------------------------------------------
# Parsing every key
# ---------------------------------------------------------------------------------------------


def test_every_key_parsed(full_scene, tmp_path):
    spec = sf.load_scene_file(full_scene)
    assert spec.mesh == MeshSpec(
        path=str(tmp_path / "meshes" / "tetra.obj"), builtin=None, subdivisions=None,
        color=(0.8, 0.7, 0.6),
    )
    assert spec.transform == TransformSpec(
        scale=(1.5, 2.0, 0.5), rotation=(0.0, 0.0, 1.0, 30.0), translation=(0.1, -0.2, 0.3)
    )
    assert spec.camera == CameraSpec(
        eye=(1.0, 2.0, 5.0), target=(0.0, 0.5, 0.0), up=(0.0, 0.0, 1.0),
        projection="perspective", fov_y=60.0, ortho_height=None, near=0.5, far=50.0,
        width=320, height=200,
    )
    assert spec.lights == (
        LightSpec(type="ambient", color=(0.9, 0.9, 1.0), intensity=0.3),
        LightSpec(
            type="point", position=(2.0, 3.0, 4.0), color=(1.0, 0.5, 0.25), intensity=2.0,
            attenuation=(1.0, 0.1, 0.01),
        ),
        LightSpec(
            type="directional", direction=(-1.0, 1.0, 0.0), color=(0.5, 0.5, 0.5),
            intensity=0.7,
        ),
    )
    assert spec.material == MaterialSpec(
        color=(0.2, 0.4, 0.6), ka=0.05, kd=0.9, ks=0.3, shininess=12.5, specular="phong"
    )
    assert spec.render == RenderSpec(
        mode="soft", shading="gouraud", sigma=2e-5, gamma=0.001, background=(1.0, 1.0, 1.0),
        cull_backfaces=False,
    )
    # integers are accepted for float keys and stored as floats
    assert isinstance(spec.camera.fov_y, float) and isinstance(spec.transform.scale[1], float)
    assert isinstance(spec.camera.width, int)


def test_orthographic_and_builtins():
    spec = parse_text(
        """
        [mesh]
        builtin = "icosphere"
        subdivisions = 1
        [camera]
        projection = "orthographic"
        ortho_height = 3.5
        """
    )
    assert spec.mesh == MeshSpec(builtin="icosphere", subdivisions=1)
    assert spec.camera.projection == "orthographic"
    assert spec.camera.ortho_height == 3.5 and spec.camera.fov_y is None
    for name in sf.BUILTINS:
        spec = parse_text(f'[mesh]\nbuiltin = "{name}"\n')
        assert spec.mesh.builtin == name and spec.mesh.path is None
        assert spec.mesh.subdivisions == (3 if name == "icosphere" else None)


# ---------------------------------------------------------------------------------------------
# Defaults
# ---------------------------------------------------------------------------------------------


def test_defaults():
    spec = parse_text(MINIMAL)
    assert spec == SceneSpec(mesh=MeshSpec(builtin="cube"))
    assert spec.mesh.color is None
    assert spec.transform == TransformSpec(
        scale=(1.0, 1.0, 1.0), rotation=(0.0, 1.0, 0.0, 0.0), translation=(0.0, 0.0, 0.0)
    )
    c = spec.camera
    assert (c.eye, c.target, c.up) == ((0.0, 0.0, 3.0), (0.0, 0.0, 0.0), (0.0, 1.0, 0.0))
    assert (c.projection, c.fov_y, c.ortho_height) == ("perspective", 45.0, None)
    assert (c.near, c.far, c.width, c.height) == (0.1, 100.0, 256, 256)
    assert spec.lights == (
        LightSpec(type="ambient", color=(1.0, 1.0, 1.0), intensity=0.2),
        LightSpec(
            type="point", position=(2.0, 2.0, 2.0), color=(1.0, 1.0, 1.0), intensity=1.0,
            attenuation=(1.0, 0.0, 0.0),
        ),
    )
    m = spec.material
    assert (m.color, m.ka, m.kd, m.ks, m.shininess, m.specular) == (
        (0.7, 0.5, 0.3), 0.1, 0.7, 0.4, 32.0, "blinn"
    )
    r = spec.render
    assert (r.mode, r.shading, r.sigma, r.gamma, r.background, r.cull_backfaces) == (
        "hard", "phong", 1e-4, 1e-4, (0.0, 0.0, 0.0), True
    )


def test_light_defaults_and_empty_light_list():
    spec = parse_text(
        """
        [mesh]
        builtin = "cube"
        [[light]]
        type = "point"
        position = [0, 1, 2]
        [[light]]
        type = "directional"
        direction = [0, 0, 1]
        """
    )
    assert spec.lights == (
        LightSpec(type="point", position=(0.0, 1.0, 2.0), attenuation=(1.0, 0.0, 0.0)),
        LightSpec(type="directional", direction=(0.0, 0.0, 1.0)),
    )
    assert spec.lights[0].color == (1.0, 1.0, 1.0) and spec.lights[0].intensity == 1.0
    assert parse_text('light = []\n[mesh]\nbuiltin = "cube"\n').lights == ()


def test_orthographic_default_height():
    spec = parse_text('[mesh]\nbuiltin = "cube"\n[camera]\nprojection = "orthographic"\n')
    assert spec.camera.ortho_height == 2.0 and spec.camera.fov_y is None


# ---------------------------------------------------------------------------------------------
# Paths relative to the TOML file
# ---------------------------------------------------------------------------------------------


def test_mesh_path_is_relative_to_the_toml_file(tmp_path, monkeypatch):
    (tmp_path / "assets").mkdir()
    (tmp_path / "assets" / "tetra.obj").write_text(TETRA_OBJ)
    scene = write_scene(tmp_path / "scenes", '[mesh]\npath = "../assets/tetra.obj"\n')
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    spec = sf.load_scene_file(os.path.relpath(scene, elsewhere))
    assert spec.mesh.path == str(tmp_path / "assets" / "tetra.obj")
    assert os.path.isabs(spec.mesh.path)
    # the same relative path from the working directory is *not* used
    (elsewhere / "tetra.obj").write_text(TETRA_OBJ)
    scene2 = write_scene(tmp_path / "scenes", '[mesh]\npath = "tetra.obj"\n', name="s2.toml")
    with pytest.raises(SceneFileError, match="mesh.path: mesh file not found"):
        sf.load_scene_file(scene2)


def test_absolute_mesh_path(tmp_path):
    mesh = tmp_path / "tetra.obj"
    mesh.write_text(TETRA_OBJ)
    spec = parse_text(f"[mesh]\npath = {json.dumps(str(mesh))}\n", base_dir="/somewhere/else")
    assert spec.mesh.path == str(mesh)


# ---------------------------------------------------------------------------------------------
# Round trips
# ---------------------------------------------------------------------------------------------


def test_dump_load_round_trip_full(full_scene, tmp_path):
    spec = sf.load_scene_file(full_scene)
    out = tmp_path / "copies" / "deep" / "copy.toml"
    written = sf.dump_scene_file(spec, out)
    assert written == spec
    assert sf.load_scene_file(out) == spec
    # the mesh path is written relative to the new file
    text = out.read_text()
    assert 'path = "../../meshes/tetra.obj"' in text
    # atomic write: no temporary files left behind
    assert sorted(p.name for p in out.parent.iterdir()) == ["copy.toml"]


@pytest.mark.parametrize(
    "spec",
    [
        sf.default_scene(),
        SceneSpec(mesh=MeshSpec(builtin="icosphere", subdivisions=0)),
        SceneSpec(
            mesh=MeshSpec(builtin="torus", color=(0.1, 0.2, 0.3)),
            camera=CameraSpec(projection="orthographic", fov_y=None, ortho_height=1.25,
                              width=7, height=3),
            lights=(),
            transform=TransformSpec(rotation=(1.0, 1.0, 0.0, -12.345678901234567)),
            render=RenderSpec(sigma=1.2345e-7, gamma=3e-5, cull_backfaces=False),
        ),
    ],
    ids=["default", "icosphere", "no-lights-ortho"],
)
def test_dump_load_round_trip(tmp_path, spec):
    path = tmp_path / "scene.toml"
    sf.dump_scene_file(spec, path)
    assert sf.load_scene_file(path) == spec


def test_dump_round_trip_odd_file_name(tmp_path):
    name = 'we"ird \\ näme\t.obj'
    (tmp_path / name).write_text(TETRA_OBJ)
    spec = sf.load_scene_file(write_scene(tmp_path, f"[mesh]\npath = {json.dumps(name)}\n"))
    out = tmp_path / "out.toml"
    sf.dump_scene_file(spec, out)
    assert sf.load_scene_file(out) == spec


def test_dump_dict_validates_relative_to_destination(tmp_path):
    (tmp_path / "tetra.obj").write_text(TETRA_OBJ)
    out = tmp_path / "from_dict.toml"
    spec = sf.dump_scene_file({"mesh": {"path": "tetra.obj"}, "render": {"mode": "soft"}}, out)
    assert spec.mesh.path == str(tmp_path / "tetra.obj")
    assert sf.load_scene_file(out) == spec
    with pytest.raises(SceneFileError, match="render.mode"):
        sf.dump_scene_file({"mesh": {"builtin": "cube"}, "render": {"mode": "x"}}, tmp_path / "b.toml")
    assert not (tmp_path / "b.toml").exists()


def test_to_dict_is_json_and_parses_back(full_scene):
    spec = sf.load_scene_file(full_scene)
    d = spec.to_dict()
    assert json.loads(json.dumps(d)) == d
    assert sf.parse_scene(d, "/") == spec
    assert "ortho_height" not in d["camera"] and "direction" not in d["light"][0]


def test_overrides_and_size():
    spec = sf.default_scene()
    small = sf.with_overrides(spec, width=40, height=30, mode="soft", shading="flat")
    assert (small.camera.width, small.camera.height) == (40, 30)
    assert (small.render.mode, small.render.shading) == ("soft", "flat")
    assert sf.with_overrides(spec) == spec
    with pytest.raises(SceneFileError, match="render.mode"):
        sf.with_overrides(spec, mode="blurry")
    assert sf.parse_size("640x480") == (640, 480)
    assert sf.parse_size("32X24") == (32, 24)
    for bad in ("640", "0x10", "ax3", "10x10x10", "-1x4", ""):
        with pytest.raises(ValueError):
            sf.parse_size(bad)


# ---------------------------------------------------------------------------------------------
# Examples
# ---------------------------------------------------------------------------------------------


def test_examples_load():
    names = sorted(p.name for p in EXAMPLES.glob("*.toml"))
    assert {"default.toml", "icosphere_orthographic.toml", "cube_flat.toml", "mesh_file.toml"} <= set(names)
    for path in EXAMPLES.glob("*.toml"):
        spec = sf.load_scene_file(path)
        assert isinstance(spec, SceneSpec)
    mesh_file = sf.load_scene_file(EXAMPLES / "mesh_file.toml")
    assert mesh_file.mesh.path == str(EXAMPLES / "tetra.obj")
    assert sf.load_scene_file(EXAMPLES / "icosphere_orthographic.toml").camera.projection == "orthographic"
    assert sf.load_scene_file(EXAMPLES / "cube_flat.toml").render.shading == "flat"


def test_default_example_is_the_default_scene():
    assert sf.load_scene_file(EXAMPLES / "default.toml") == sf.default_scene()


def test_tetra_obj_is_closed_and_outward():
    trimesh = pytest.importorskip("trimesh")
    mesh = trimesh.load(EXAMPLES / "tetra.obj", force="mesh")
    assert mesh.faces.shape == (4, 3) and mesh.is_watertight and mesh.is_winding_consistent
    assert mesh.volume > 0  # counter-clockwise faces seen from outside


# ---------------------------------------------------------------------------------------------
# Building diffrast objects (needs the renderer modules)
# ---------------------------------------------------------------------------------------------


def _need_renderer():
    if not hasattr(diffrast, "render"):
        pytest.skip("the diffrast renderer (diffrast.render) is not available yet")


@pytest.mark.parametrize("name", ["default", "icosphere_orthographic", "cube_flat", "mesh_file"])
def test_build_examples(name):
    _need_renderer()
    import jax.numpy as jnp

    spec = sf.load_scene_file(EXAMPLES / f"{name}.toml")
    scene, settings = sf.build_scene(spec)
    assert isinstance(scene, diffrast.Scene) and isinstance(settings, diffrast.RenderSettings)
    assert (scene.camera.width, scene.camera.height) == (spec.camera.width, spec.camera.height)
    assert len(scene.lights) == len(spec.lights)
    kinds = {"ambient": diffrast.AmbientLight, "point": diffrast.PointLight,
             "directional": diffrast.DirectionalLight}
    for light, ls in zip(scene.lights, spec.lights):
        assert isinstance(light, kinds[ls.type])
    assert scene.material.specular == spec.material.specular
    assert (settings.mode, settings.shading, settings.cull_backfaces) == (
        spec.render.mode, spec.render.shading, spec.render.cull_backfaces
    )
    assert scene.model.shape == (4, 4) and scene.model.dtype == jnp.float32
    assert scene.mesh.vertices.dtype == jnp.float32


def test_build_model_matrix_and_mesh_colour():
    _need_renderer()
    import numpy as np

    spec = parse_text(
        """
        [mesh]
        builtin = "cube"
        color = [0.25, 0.5, 0.75]
        [transform]
        scale = [2, 3, 4]
        rotation = [0, 0, 1, 90]
        translation = [1, 2, 3]
        """
    )
    scene, _ = sf.build_scene(spec)
    expected = np.array(
        [[0.0, -3.0, 0.0, 1.0], [2.0, 0.0, 0.0, 2.0], [0.0, 0.0, 4.0, 3.0], [0, 0, 0, 1.0]]
    )
    np.testing.assert_allclose(np.asarray(scene.model), expected, atol=1e-6)
    colors = np.asarray(scene.mesh.colors)
    assert colors.shape == (scene.mesh.vertices.shape[0], 3)
    np.testing.assert_allclose(colors, np.broadcast_to([0.25, 0.5, 0.75], colors.shape))


def test_build_follows_dtype():
    _need_renderer()
    import jax.numpy as jnp

    scene, settings = sf.build_scene(sf.default_scene(), dtype=jnp.float64)
    assert scene.model.dtype == jnp.float64 and scene.mesh.vertices.dtype == jnp.float64
    assert settings.sigma.dtype == jnp.float64
    assert math.isclose(float(settings.sigma), 1e-4)
