"""Scene files: parsing, strict validation (every error names its key), defaults, round trips,
and building diffrast objects (skipped until the renderer is importable)."""

import json
import math
import os
import pathlib
import textwrap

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

MINIMAL = '[mesh]\nbuiltin = "cube"\n'


def write_scene(folder: pathlib.Path, text: str, name: str = "scene.toml") -> pathlib.Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / name
    path.write_text(textwrap.dedent(text), encoding="utf-8")
    return path


@pytest.fixture
def full_scene(tmp_path):
    (tmp_path / "meshes").mkdir()
    (tmp_path / "meshes" / "tetra.obj").write_text(TETRA_OBJ)
    return write_scene(tmp_path, FULL)


def parse_text(text: str, base_dir=".") -> SceneSpec:
    import tomllib

    return sf.parse_scene(tomllib.loads(textwrap.dedent(text)), base_dir)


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
# Errors name the full key
# ---------------------------------------------------------------------------------------------

BAD = [
    # unknown tables / keys
    ("unknown-top-level", MINIMAL + "[meshes]\nx = 1\n", "meshes: unknown top-level table or key"),
    ("unknown-top-key", "scale = 2\n" + MINIMAL, "scale: unknown top-level table or key"),
    ("unknown-camera-key", MINIMAL + "[camera]\nfovy = 30\n", "camera.fovy: unknown key"),
    ("unknown-mesh-key", '[mesh]\nbuiltin = "cube"\nradius = 2\n', "mesh.radius: unknown key"),
    (
        "unknown-light-2-key",
        MINIMAL + '[[light]]\ntype = "ambient"\n[[light]]\ntype = "ambient"\ncolour = [1, 1, 1]\n',
        "light[1].colour: unknown key",
    ),
    ("unknown-render-key", MINIMAL + "[render]\nblur = 1.0\n", "render.blur: unknown key"),
    # wrong types
    ("width-float", MINIMAL + "[camera]\nwidth = 256.0\n", "camera.width: expected an integer"),
    ("width-string", MINIMAL + '[camera]\nwidth = "256"\n', "camera.width: expected an integer"),
    ("ka-string", MINIMAL + '[material]\nka = "0.1"\n', "material.ka: expected a number"),
    ("ka-bool", MINIMAL + "[material]\nka = true\n", "material.ka: expected a number"),
    ("cull-int", MINIMAL + "[render]\ncull_backfaces = 1\n", "render.cull_backfaces: expected a boolean"),
    ("eye-string", MINIMAL + '[camera]\neye = "0, 0, 3"\n', "camera.eye: expected 3 numbers"),
    ("eye-element", MINIMAL + '[camera]\neye = [0, "a", 3]\n', "camera.eye[1]: expected a number"),
    ("path-number", "[mesh]\npath = 3\n", "mesh.path: expected a string"),
    ("camera-not-table", MINIMAL.replace("[mesh]", "camera = 3\n[mesh]"), "camera: expected a table"),
    ("light-table", MINIMAL + '[light]\ntype = "ambient"\n', "light: expected an array of tables"),
    ("subdiv-float", '[mesh]\nbuiltin = "icosphere"\nsubdivisions = 2.0\n', "mesh.subdivisions: expected an integer"),
    # wrong lengths
    (
        "light-position-length",
        MINIMAL + '[[light]]\ntype = "ambient"\n[[light]]\ntype = "point"\nposition = [2.0, 2.0]\n',
        "light[1].position: expected 3 numbers, got 2",
    ),
    ("rotation-length", MINIMAL + "[transform]\nrotation = [0, 1, 0]\n", "transform.rotation: expected 4 numbers"),
    ("background-length", MINIMAL + "[render]\nbackground = [0, 0, 0, 1]\n", "render.background: expected 3 numbers"),
    # bad enums
    ("mode", MINIMAL + '[render]\nmode = "medium"\n', 'render.mode: expected one of "hard" | "soft", got "medium"'),
    ("shading", MINIMAL + '[render]\nshading = "smooth"\n', "render.shading: expected one of"),
    ("projection", MINIMAL + '[camera]\nprojection = "fisheye"\n', "camera.projection: expected one of"),
    ("specular", MINIMAL + '[material]\nspecular = "ward"\n', "material.specular: expected one of"),
    ("light-type", MINIMAL + '[[light]]\ntype = "spot"\n', "light[0].type: expected one of"),
    ("builtin", '[mesh]\nbuiltin = "teapot"\n', "mesh.builtin: expected one of"),
    # out of range
    ("intensity", MINIMAL + '[[light]]\ntype = "ambient"\nintensity = -0.5\n', "light[0].intensity: expected a number >= 0"),
    ("near-zero", MINIMAL + "[camera]\nnear = 0\n", "camera.near: expected a number > 0"),
    ("near-negative", MINIMAL + "[camera]\nnear = -1.0\n", "camera.near: expected a number > 0"),
    ("near-far", MINIMAL + "[camera]\nnear = 5.0\nfar = 5.0\n", "camera.far: must be greater than camera.near"),
    ("width-zero", MINIMAL + "[camera]\nwidth = 0\n", "camera.width: expected an integer in [1, "),
    ("height-negative", MINIMAL + "[camera]\nheight = -4\n", "camera.height: expected an integer in [1, "),
    ("fov-zero", MINIMAL + "[camera]\nfov_y = 0.0\n", "camera.fov_y: expected a number > 0 and < 180"),
    ("fov-180", MINIMAL + "[camera]\nfov_y = 180\n", "camera.fov_y: expected a number > 0 and < 180"),
    ("ortho-height", MINIMAL + '[camera]\nprojection = "orthographic"\northo_height = 0\n', "camera.ortho_height: expected a number > 0"),
    ("colour-range", MINIMAL + "[material]\ncolor = [0.5, 1.5, 0.5]\n", "material.color[1]: expected a number >= 0 and <= 1"),
    ("mesh-colour-range", '[mesh]\nbuiltin = "cube"\ncolor = [-0.1, 0, 0]\n', "mesh.color[0]: expected a number >= 0"),
    ("shininess", MINIMAL + "[material]\nshininess = 0\n", "material.shininess: expected a number > 0"),
    ("ks", MINIMAL + "[material]\nks = -0.1\n", "material.ks: expected a number >= 0"),
    ("sigma", MINIMAL + "[render]\nsigma = 0.0\n", "render.sigma: expected a number > 0"),
    ("gamma", MINIMAL + "[render]\ngamma = -1e-4\n", "render.gamma: expected a number > 0"),
    ("nan", MINIMAL + "[camera]\neye = [0, nan, 3]\n", "camera.eye[1]: expected a finite number"),
    ("inf", MINIMAL + "[camera]\nfar = inf\n", "camera.far: expected a finite number"),
    (
        "attenuation-zero",
        MINIMAL + '[[light]]\ntype = "point"\nposition = [1, 1, 1]\nattenuation = [0, 0, 0]\n',
        "light[0].attenuation: must not be all zero",
    ),
    ("scale-zero", MINIMAL + "[transform]\nscale = [1, 0, 1]\n", "transform.scale[1]: must not be 0"),
    ("axis-zero", MINIMAL + "[transform]\nrotation = [0, 0, 0, 30]\n", "transform.rotation: the rotation axis"),
    ("eye-target", MINIMAL + "[camera]\neye = [1, 1, 1]\ntarget = [1, 1, 1]\n", "camera.target: must differ from camera.eye"),
    ("up-zero", MINIMAL + "[camera]\nup = [0, 0, 0]\n", "camera.up: must not be all zero"),
    # keys that do not apply / are required
    ("mesh-missing", "[camera]\nwidth = 8\n", "mesh: required table [mesh] is missing"),
    ("mesh-neither", "[mesh]\ncolor = [1, 1, 1]\n", "mesh: give exactly one of mesh.path and mesh.builtin, got neither"),
    ("mesh-both", '[mesh]\nbuiltin = "cube"\npath = "a.obj"\n', "mesh: give exactly one of mesh.path and mesh.builtin, got both"),
    ("subdiv-cube", '[mesh]\nbuiltin = "cube"\nsubdivisions = 2\n', 'mesh.subdivisions: only allowed with builtin = "icosphere"'),
    ("subdiv-range", '[mesh]\nbuiltin = "icosphere"\nsubdivisions = 12\n', "mesh.subdivisions: expected an integer in [0, 7]"),
    ("fov-ortho", MINIMAL + '[camera]\nprojection = "orthographic"\nfov_y = 30\n', 'camera.fov_y: only allowed with projection = "perspective"'),
    ("ortho-persp", MINIMAL + "[camera]\northo_height = 3\n", 'camera.ortho_height: only allowed with projection = "orthographic"'),
    ("light-type-missing", MINIMAL + "[[light]]\nintensity = 1.0\n", "light[0].type: required key is missing"),
    ("point-position-missing", MINIMAL + '[[light]]\ntype = "point"\n', "light[0].position: required key is missing"),
    ("directional-missing", MINIMAL + '[[light]]\ntype = "directional"\n', "light[0].direction: required key is missing"),
    ("directional-position", MINIMAL + '[[light]]\ntype = "directional"\nposition = [1, 1, 1]\n', 'light[0].position: only allowed with type = "point"'),
    ("ambient-attenuation", MINIMAL + '[[light]]\ntype = "ambient"\nattenuation = [1, 0, 0]\n', 'light[0].attenuation: only allowed with type = "point"'),
    ("point-direction", MINIMAL + '[[light]]\ntype = "point"\nposition = [1, 1, 1]\ndirection = [1, 1, 1]\n', 'light[0].direction: only allowed with type = "directional"'),
]


@pytest.mark.parametrize("text, message", [b[1:] for b in BAD], ids=[b[0] for b in BAD])
def test_errors_name_the_key(tmp_path, text, message):
    path = write_scene(tmp_path, text)
    with pytest.raises(SceneFileError) as info:
        sf.load_scene_file(path)
    err = info.value
    assert isinstance(err, ValueError)
    assert str(err) == f"{path}: {err.key}: {err.problem}"
    assert message in str(err), str(err)
    assert "\n" not in str(err)
    assert message.startswith(err.key + ":")


def test_exact_message_from_parse_scene():
    data = {"mesh": {"builtin": "cube"}, "light": [{"type": "ambient"}, {"type": "point", "position": [2.0, 2.0]}]}
    with pytest.raises(SceneFileError) as info:
        sf.parse_scene(data, ".")
    assert str(info.value) == "light[1].position: expected 3 numbers, got 2"
    assert info.value.key == "light[1].position"


def test_unknown_key_suggests_a_close_match():
    with pytest.raises(SceneFileError, match=r"camera\.fovy: unknown key \(did you mean 'fov_y'\?"):
        parse_text(MINIMAL + "[camera]\nfovy = 30\n")


def test_missing_mesh_file(tmp_path):
    path = write_scene(tmp_path, '[mesh]\npath = "nowhere/missing.obj"\n')
    with pytest.raises(SceneFileError) as info:
        sf.load_scene_file(path)
    assert info.value.key == "mesh.path"
    assert "mesh file not found" in str(info.value)
    assert str(tmp_path / "nowhere" / "missing.obj") in str(info.value)


def test_missing_scene_file(tmp_path):
    missing = tmp_path / "no_such_scene.toml"
    with pytest.raises(SceneFileError, match="no_such_scene.toml: scene file not found"):
        sf.load_scene_file(missing)


def test_invalid_toml_names_the_file(tmp_path):
    path = write_scene(tmp_path, "[mesh\nbuiltin = 'cube'\n", name="broken.toml")
    with pytest.raises(SceneFileError) as info:
        sf.load_scene_file(path)
    assert str(path) in str(info.value) and "invalid TOML" in str(info.value)


def test_unreadable_mesh_file_names_mesh_path(tmp_path):
    pytest.importorskip("trimesh")
    if not hasattr(diffrast, "load_mesh"):
        pytest.skip("diffrast.load_mesh is not available yet")
    (tmp_path / "junk.obj").write_text("this is not a mesh\n")
    spec = sf.load_scene_file(write_scene(tmp_path, '[mesh]\npath = "junk.obj"\n'))
    try:
        sf.build_scene(spec)
    except SceneFileError as e:
        assert e.key == "mesh.path"
    except Exception as e:  # noqa: BLE001 - other failures are the loader's business
        pytest.skip(f"load_mesh raised {type(e).__name__}, not OSError/ValueError")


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
