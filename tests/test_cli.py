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
from fitting.app import cli as app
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
    assert app.main(["demo", "-o", str(folder)]) == 0
    out = capsys.readouterr().out
    names = {p.name for p in folder.iterdir()}
    for name in ["result.json", "fitted.toml", "comparison.png", "loss.png", "progress.gif",
                 "target.png", "initial.toml"]:
        assert name in names
    assert str(folder) in out
    assert "recovered" in out and "model.rotation_vector_deg[0]" in out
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


# ---------------------------------------------------------------------------------------------
# Robustness: one-line errors, outputs checked first, interrupts, --debug
# ---------------------------------------------------------------------------------------------


def one_line(err: str) -> str:
    lines = err.splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("diffrast: error: ") and "Traceback" not in err
    return lines[0]


@pytest.fixture
def no_render(monkeypatch):
    """Fail the test if the command gets as far as rendering."""
    def refuse(spec):
        raise AssertionError("rendered although the output path is unusable")
    monkeypatch.setattr(cli, "_render_spec", refuse)


@pytest.mark.parametrize("output, message", [
    ("out.xyz", "-o {tmp}/out.xyz: unknown image format '.xyz'; use .png (or .jpg, .bmp, "
                ".tif)"),
    ("out", "-o {tmp}/out: unknown image format '(no suffix)'; use .png (or .jpg, .bmp, .tif)"),
    ("folder", "-o {tmp}/folder: is a folder; give a file name such as {tmp}/folder/image.png"),
    ("afile/out.png", "-o {tmp}/afile/out.png: '{tmp}/afile' is not a folder"),
])
def test_bad_output_paths_are_refused_before_rendering(tmp_path, capsys, no_render, output,
                                                       message):
    (tmp_path / "folder").mkdir()
    (tmp_path / "afile").write_text("x")
    rc = cli.main(["render", str(EXAMPLES / "default.toml"), "-o", str(tmp_path / output)])
    assert rc == 2
    assert one_line(capsys.readouterr().err) == "diffrast: error: " + message.format(tmp=tmp_path)


def test_non_writable_output_folder_is_refused(tmp_path, capsys, no_render, monkeypatch):
    real_access = os.access
    monkeypatch.setattr(cli.os, "access", lambda p, mode: False if pathlib.Path(p) == tmp_path
                        else real_access(p, mode))
    rc = cli.main(["render", str(EXAMPLES / "default.toml"), "-o", str(tmp_path / "new/a.png")])
    assert rc == 2
    assert one_line(capsys.readouterr().err).endswith(f"folder '{tmp_path}' is not writable")


@pytest.mark.parametrize("args, message", [
    (["--learning-rate", "-1"], "argument --learning-rate: must be a finite number > 0, got -1"),
    (["--learning-rate", "0"], "argument --learning-rate: must be a finite number > 0, got 0"),
    (["--sigma", "inf"], "argument --sigma: must be a finite number > 0, got inf"),
    (["--gamma", "nan"], "argument --gamma: must be a finite number > 0, got nan"),
    (["--steps", "0"], "argument --steps: must be an integer >= 1, got 0"),
    (["--starts", "-2"], "argument --starts: must be an integer >= 1, got -2"),
    (["--keep", "0"], "argument --keep: must be an integer >= 1, got 0"),
    (["--pyramid", "0"], "argument --pyramid: must be an integer >= 1, got 0"),
    (["--steps", "ten"], "argument --steps: expected an integer, got 'ten'"),
])
def test_non_positive_numeric_fit_flags_exit_2(tmp_path, capsys, args, message):
    rc = app.main(["fit", str(EXAMPLES / "default.toml"), "--target", "t.png", "--free",
                   "material", *args, "-o", str(tmp_path / "o")])
    assert rc == 2
    assert one_line(capsys.readouterr().err) == (
        f"diffrast: error: {message} (see diffrast fit --help)")


@pytest.mark.parametrize("args, message", [
    (["--size", "4"], "argument --size: must be an integer >= 8 and <= 1024, got 4"),
    (["--steps", "0"], "argument --steps: must be an integer >= 1, got 0"),
])
def test_bad_demo_flags_exit_2(capsys, args, message):
    assert app.main(["demo", *args]) == 2
    assert one_line(capsys.readouterr().err) == (
        f"diffrast: error: {message} (see diffrast demo --help)")


def _png_targets(folder: pathlib.Path):
    """A truncated 16-bit PNG, a truncated 8-bit PNG and a PNG signature followed by junk."""
    import numpy as np
    from PIL import Image

    Image.fromarray(np.arange(64, dtype=np.uint16).reshape(8, 8) * 1000).save(folder / "g.png")
    data16 = (folder / "g.png").read_bytes()
    noise = np.random.default_rng(0).integers(0, 256, (8, 8, 3), dtype=np.uint8)
    Image.fromarray(noise).save(folder / "c.png")
    data8 = (folder / "c.png").read_bytes()
    files = {"trunc16.png": data16[: len(data16) // 2], "trunc8.png": data8[: len(data8) - 40],
             "junk.png": data8[:40] + bytes(range(256))}
    for name, data in files.items():
        (folder / name).write_bytes(data)
    return files


@pytest.mark.parametrize("name, message", [
    ("trunc16.png", "is a corrupt or truncated 16-bit PNG"),
    ("trunc8.png", "image file is truncated"),
    ("junk.png", "cannot identify image file"),
])
def test_corrupt_target_image_is_one_line(tmp_path, capsys, name, message):
    _png_targets(tmp_path)
    scene = tmp_path / "s.toml"
    scene.write_text('[mesh]\nbuiltin = "cube"\n[camera]\nwidth = 8\nheight = 8\n')
    rc = app.main(["fit", str(scene), "--target", str(tmp_path / name), "--free", "material",
                   "-o", str(tmp_path / "o")])
    assert rc == 2
    line = one_line(capsys.readouterr().err)
    assert f"{tmp_path / name}: cannot read target image" in line and message in line
    assert not (tmp_path / "o").exists()


def _overflowing_render(spec):
    """A real capacity overflow under jit: the eqx.error_if run-time check fires."""
    import jax

    scene, settings = sf.build_scene(spec)
    small = diffrast.RenderSettings(capacity=16, chunk=16)
    return jax.jit(lambda s: diffrast.render(s, small).rgb)(scene).block_until_ready(), 0.0


def test_capacity_overflow_under_jit_is_one_line(tmp_path, capsys, monkeypatch,
                                                raising_checks):
    need_renderer()
    scene = tmp_path / "s.toml"
    scene.write_text('[mesh]\nbuiltin = "cube"\n[camera]\nwidth = 8\nheight = 8\n')
    monkeypatch.setattr(cli, "_render_spec", _overflowing_render)
    rc = cli.main(["render", str(scene), "-o", str(tmp_path / "o.png")])
    assert rc == 1
    line = one_line(capsys.readouterr().err)
    assert line == ("diffrast: error: diffrast.render: the scene needs more fragment slots than "
                    "RenderSettings.capacity; call diffrast.plan_capacity(scene, settings) "
                    "outside jit/vmap and pass capacity= (run with --debug for the traceback)")
    assert list(tmp_path.iterdir()) == [scene]


def test_keyboard_interrupt_is_one_line_exit_130(tmp_path, capsys, monkeypatch):
    def interrupted(spec):
        raise KeyboardInterrupt
    monkeypatch.setattr(cli, "_render_spec", interrupted)
    rc = cli.main(["render", str(EXAMPLES / "default.toml"), "-o", str(tmp_path / "o.png")])
    assert rc == 130
    assert one_line(capsys.readouterr().err) == "diffrast: error: interrupted"
    with pytest.raises(KeyboardInterrupt):  # --debug lets it through
        cli.main(["render", "--debug", str(EXAMPLES / "default.toml"), "-o",
                  str(tmp_path / "o.png")])


def test_interrupted_write_leaves_no_files(tmp_path, capsys, monkeypatch):
    """Ctrl-C while the PNG is being written: no output and no hidden `.o.png.*.tmp.png`."""
    import numpy as np

    import diffrast.io as dio

    monkeypatch.setattr(cli, "_render_spec", lambda spec: (np.zeros((8, 8, 3)), 0.0))

    def fsync(fd):
        assert any(p.name.endswith(".tmp.png") for p in tmp_path.iterdir())  # mid-write
        raise KeyboardInterrupt
    monkeypatch.setattr(dio.os, "fsync", fsync)
    rc = cli.main(["render", str(EXAMPLES / "default.toml"), "-o", str(tmp_path / "o.png")])
    assert rc == 130 and one_line(capsys.readouterr().err) == "diffrast: error: interrupted"
    assert list(tmp_path.iterdir()) == []


def test_unexpected_error_is_one_line_and_debug_shows_the_traceback(tmp_path, capsys,
                                                                    monkeypatch):
    def broken(spec):
        raise RuntimeError("something inside broke\nsecond line")
    monkeypatch.setattr(cli, "_render_spec", broken)
    args = ["render", str(EXAMPLES / "default.toml"), "-o", str(tmp_path / "o.png")]
    assert cli.main(args) == 1
    assert one_line(capsys.readouterr().err) == (
        "diffrast: error: RuntimeError: something inside broke (run with --debug for the "
        "traceback)")
    with pytest.raises(RuntimeError, match="inside broke"):
        cli.main(["--debug", *args])


SIGNAL_SCRIPT = """
import os, signal, sys
import diffrast.io as dio
from diffrast import cli
import numpy as np
cli._render_spec = lambda spec: (np.zeros((8, 8, 3)), 0.0)
def fsync(fd):  # the signal arrives while the temporary PNG exists
    os.kill(os.getpid(), getattr(signal, sys.argv[1]))
dio.os.fsync = fsync
raise SystemExit(cli.main(["render", sys.argv[2], "-o", sys.argv[3]] + sys.argv[4:]))
"""


@pytest.mark.parametrize("sig, code, message", [("SIGINT", 130, "interrupted"),
                                                ("SIGTERM", 143, "terminated")])
def test_real_signal_during_write_is_one_line_and_leaves_no_files(tmp_path, sig, code, message):
    out = tmp_path / "out"
    out.mkdir()
    env = dict(os.environ, PYTHONPATH=str(pathlib.Path(diffrast.__file__).parents[1]))
    result = subprocess.run(
        [sys.executable, "-c", SIGNAL_SCRIPT, sig, str(EXAMPLES / "default.toml"),
         str(out / "o.png")], capture_output=True, text=True, env=env, timeout=120)
    assert result.returncode == code, result.stderr
    assert one_line(result.stderr) == f"diffrast: error: {message}"
    assert list(out.iterdir()) == []


def test_huge_size_is_refused_with_the_estimate(tmp_path, capsys):
    need_renderer()
    scene = tmp_path / "s.toml"
    scene.write_text('[mesh]\nbuiltin = "cube"\n')
    rc = cli.main(["render", str(scene), "--size", "16384x16384", "-o", str(tmp_path / "o.png")])
    assert rc == 2
    line = one_line(capsys.readouterr().err)
    assert line.startswith(f"diffrast: error: {scene}: render: image 16384x16384 needs an "
                           f"estimated ") and "GiB" in line
    assert list(tmp_path.iterdir()) == [scene]


COMPILE_SIGNAL_SCRIPT = """
import os, signal, sys
import jax
import diffrast as dr
from diffrast import cli
render = dr.render
import threading
def interrupted_render(scene, settings):  # Ctrl-C arrives while XLA compiles (seconds)
    threading.Timer(0.5, os.kill, (os.getpid(), signal.SIGINT)).start()
    out = render(scene, settings)
    jax.block_until_ready(out.rgb)
    return out
dr.render = interrupted_render
cli.run()
"""


@pytest.mark.slow
def test_ctrl_c_during_compilation_exits_130_without_a_crash(tmp_path):
    # A KeyboardInterrupt raised inside XLA used to end in a traceback and a segfault; the
    # first Ctrl-C is now deferred to the next safe point (diffrast._interrupt).
    out = tmp_path / "o.png"
    env = dict(os.environ, PYTHONPATH=str(pathlib.Path(diffrast.__file__).parents[1]))
    result = subprocess.run(
        [sys.executable, "-c", COMPILE_SIGNAL_SCRIPT, "render", str(EXAMPLES / "default.toml"),
         "-o", str(out), "--size", "64x64", "--mode", "soft"],
        capture_output=True, text=True, env=env, timeout=300)
    assert result.returncode == 130, (result.returncode, result.stderr)
    assert one_line(result.stderr) == "diffrast: error: interrupted"
    assert list(tmp_path.iterdir()) == []
