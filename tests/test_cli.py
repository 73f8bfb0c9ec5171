"""The ``diffrast`` command line, run in-process through ``diffrast.cli.main`` (plus one
subprocess check of ``python -m diffrast``)."""

import json
import os
import pathlib
import subprocess
import sys

import pytest

import diffrast
from diffrast import cli
from diffrast import scene_file as sf

EXAMPLES = pathlib.Path(__file__).resolve().parents[1] / "examples" / "scenes"


def need_renderer():
    if not hasattr(diffrast, "render") or not hasattr(diffrast, "save_image"):
        pytest.skip("the diffrast renderer (render, save_image) is not available yet")


def read_png(path):
    import imageio.v3 as iio

    return iio.imread(path)


def small_scene(tmp_path):
    """A copy of the default scene at a small size (fast to render)."""
    spec = sf.with_overrides(sf.default_scene(), width=24, height=16)
    path = tmp_path / "small.toml"
    sf.dump_scene_file(spec, path)
    return path


# ---------------------------------------------------------------------------------------------
# Usage and scene errors (no renderer needed)
# ---------------------------------------------------------------------------------------------


def test_version(capsys):
    assert cli.main(["--version"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("diffrast ") and out.split()[1][0].isdigit()


def test_no_command_is_a_usage_error(capsys):
    assert cli.main([]) == 2
    assert "a command is required" in capsys.readouterr().err


def test_unknown_command_and_bad_options(capsys, tmp_path):
    assert cli.main(["frobnicate"]) == 2
    scene = str(EXAMPLES / "default.toml")
    assert cli.main(["render", scene, "--mode", "medium"]) == 2
    assert cli.main(["render", scene, "--size", "64"]) == 2
    assert "WIDTHxHEIGHT" in capsys.readouterr().err
    assert cli.main(["render", scene, "--size", "0x64"]) == 2


def test_help(capsys):
    assert cli.main(["render", "--help"]) == 0
    out = capsys.readouterr().out
    for option in ("--mode", "--size", "--shading", "-o"):
        assert option in out


def test_bad_scene_file_exits_2_and_names_the_key(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text('[mesh]\nbuiltin = "cube"\n[[light]]\ntype = "ambient"\n'
                   '[[light]]\ntype = "point"\nposition = [2.0, 2.0]\n')
    out = tmp_path / "out.png"
    assert cli.main(["render", str(bad), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1
    assert lines[0] == f"diffrast: error: {bad}: light[1].position: expected 3 numbers, got 2"
    assert not out.exists()


def test_unknown_key_and_missing_file_exit_2(tmp_path, capsys):
    bad = tmp_path / "typo.toml"
    bad.write_text('[mesh]\nbuiltin = "cube"\n[camera]\nfovy = 30\n')
    assert cli.main(["render", str(bad)]) == 2
    assert "camera.fovy: unknown key" in capsys.readouterr().err
    assert cli.main(["render", str(tmp_path / "missing.toml")]) == 2
    assert "missing.toml: scene file not found" in capsys.readouterr().err


# ---------------------------------------------------------------------------------------------
# Rendering (needs the renderer)
# ---------------------------------------------------------------------------------------------


def test_render_builtin(tmp_path, capsys):
    need_renderer()
    out = tmp_path / "out" / "default.png"
    rc = cli.main(["render", str(small_scene(tmp_path)), "-o", str(out)])
    assert rc == 0
    stdout = capsys.readouterr().out
    assert f"wrote {out}" in stdout and "rendered in" in stdout
    image = read_png(out)
    assert image.shape[:2] == (16, 24) and image.dtype.name == "uint8"
    assert image.max() > 0  # the object is visible on the black background
    assert [p.name for p in out.parent.iterdir()] == ["default.png"]  # atomic: no temp files


def test_render_mesh_file_with_size(tmp_path, capsys):
    need_renderer()
    out = tmp_path / "tetra.png"
    rc = cli.main(["render", str(EXAMPLES / "mesh_file.toml"), "-o", str(out), "--size", "20x12"])
    assert rc == 0
    assert "20x12" in capsys.readouterr().out
    image = read_png(out)
    assert image.shape[:2] == (12, 20)
    assert image.max() > 0


def test_render_soft_and_shading_overrides(tmp_path, capsys):
    need_renderer()
    scene = small_scene(tmp_path)
    hard, soft = tmp_path / "hard.png", tmp_path / "soft.png"
    assert cli.main(["render", str(scene), "-o", str(hard)]) == 0
    assert cli.main(["render", str(scene), "-o", str(soft), "--mode", "soft",
                     "--shading", "flat"]) == 0
    out = capsys.readouterr().out
    assert "soft, flat shading" in out
    assert read_png(soft).shape == read_png(hard).shape
    assert read_png(soft).shape[:2] == (16, 24)


def test_render_default_output_name(tmp_path, monkeypatch):
    need_renderer()
    scene = small_scene(tmp_path)
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    assert cli.main(["render", str(scene)]) == 0
    assert (work / "small.png").is_file()


@pytest.mark.slow
def test_demo(tmp_path, capsys):
    """The main job: fit pose, light and material back on the built-in object."""
    need_renderer()
    folder = tmp_path / "demo"
    assert cli.main(["demo", "-o", str(folder)]) == 0
    out = capsys.readouterr().out
    names = {p.name for p in folder.iterdir()}
    for name in ["result.json", "fitted.toml", "comparison.png", "loss.png", "progress.gif",
                 "target.png", "initial.toml"]:
        assert name in names
    assert str(folder) in out
    assert "recovered" in out and "transform.rotation_vector_deg[0]" in out
    result = json.loads((folder / "result.json").read_text())
    assert set(result["demo"]["errors"]) == {
        "rotation_error_deg", "translation_error_percent_of_size", "light_position_error",
        "material_max_relative_error"}
    assert sf.load_scene_file(folder / "fitted.toml").mesh.builtin == "default"
    sf.load_scene_file(folder / "initial.toml")


# ---------------------------------------------------------------------------------------------
# python -m diffrast
# ---------------------------------------------------------------------------------------------


def test_python_m_diffrast_version():
    env = dict(os.environ, JAX_PLATFORMS=os.environ.get("JAX_PLATFORMS", "cpu"))
    result = subprocess.run(
        [sys.executable, "-m", "diffrast", "--version"],
        capture_output=True, text=True, timeout=120, env=env,
    )
    assert result.returncode == 0, result.stderr
    assert result.stdout.startswith("diffrast ")
