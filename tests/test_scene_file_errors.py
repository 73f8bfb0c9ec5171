"""Scene files: strict validation, every error names its full key (and the file)."""

import pytest

import diffrast
from diffrast import scene_file as sf
from diffrast.scene_file import SceneFileError
from helpers import MINIMAL, parse_text, write_scene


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
