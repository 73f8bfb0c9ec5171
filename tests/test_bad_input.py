"""The bad-input table of docs/BAD_INPUT.md, one test per CLI row, run as a user would.

Each row runs the ``diffrast`` command (``python -m fitting.app ...``) in a process of its own
(an 8x8 image at most, so no row compiles much) and checks the exit code, that stderr is
exactly one line ``diffrast: error: ...`` (the text in the table) without a traceback, and
that nothing is left behind: no output file, no hidden temporary file. So that the rows do not
each pay Python's and JAX's imports (seconds per row), one server process per test worker does
the imports of ``python -m fitting.app`` once (JAX not yet initialised, one thread), checks
that they printed nothing, and forks a fresh child per row, which runs ``fitting.app`` as
``__main__`` in the row's folder with its own stdin, stdout and stderr and exits as the command
would; `test_cli_row_as_a_separate_process` runs rows through a real ``python -m
fitting.app`` too, with the same checks. Rows of the table that are
about the Python API name the existing test that checks them; `test_table_names_every_row`
keeps the table and this file in step.
"""

from __future__ import annotations

import io
import os
import pathlib
import json
import re
import select
import signal
import subprocess
import sys

import numpy as np
import pytest
from PIL import Image

import diffrast

ROOT = pathlib.Path(__file__).resolve().parents[1]
TABLE = ROOT / "docs" / "BAD_INPUT.md"

CUBE = '[mesh]\nbuiltin = "cube"\n[camera]\nwidth = 8\nheight = 8\n'
TRI = "v 0 0 0\nv 1 0 0\nv 0 1 0\n"


def scene(extra: str = "", mesh: str | None = None) -> str:
    """The 8x8 cube scene, or one with `mesh.path = mesh`, plus more TOML."""
    head = f'[mesh]\npath = "{mesh}"\n' if mesh else '[mesh]\nbuiltin = "cube"\n'
    if "[camera]" in extra:
        return head + extra.replace("[camera]\n", "[camera]\nwidth = 8\nheight = 8\n", 1)
    return head + "[camera]\nwidth = 8\nheight = 8\n" + extra


def png(shape=(8, 8, 3), dtype=np.uint8) -> bytes:
    data = np.random.default_rng(0).integers(0, np.iinfo(dtype).max, shape, dtype=dtype)
    buffer = io.BytesIO()
    Image.fromarray(data).save(buffer, format="PNG")
    return buffer.getvalue()


def png16_truncated() -> bytes:
    data = png((8, 8), np.uint16)
    assert data[24] == 16  # a 16-bit PNG, decoded by diffrast's own reader
    return data[: len(data) * 2 // 3]


FIT = ["fit", "{tmp}/s.toml", "--target", "{tmp}/t.png", "--free", "material"]

# id: (files to create, argv, exit code, stderr line; a trailing "..." matches a prefix)
CLI_ROWS = {
    # --- the command line itself
    "no-command": ({}, [], 2,
                   "diffrast: error: a command is required (render, fit, demo, lights); see diffrast --help"),
    "unknown-command": ({}, ["frobnicate"], 2,
                        "diffrast: error: argument COMMAND: invalid choice: 'frobnicate' (choose "
                        "from 'render', 'fit', 'demo', 'lights') (see diffrast --help)"),
    "bad-mode-option": ({"s.toml": CUBE}, ["render", "{tmp}/s.toml", "--mode", "medium"], 2,
                        "diffrast: error: argument --mode: invalid choice: 'medium' (choose from "
                        "'hard', 'soft') (see diffrast render --help)"),
    "size-zero": ({"s.toml": CUBE}, ["render", "{tmp}/s.toml", "--size", "0x64"], 2,
                  "diffrast: error: argument --size: width must be in [1, 16384], got 0 (see "
                  "diffrast render --help)"),
    "size-huge": ({"s.toml": CUBE}, ["render", "{tmp}/s.toml", "--size", "16384x16384", "-o",
                                     "{tmp}/o.png"], 2,
                  "diffrast: error: {tmp}/s.toml: render: image 16384x16384 needs an estimated "
                  "..."),
    # --- scene files
    "scene-missing": ({}, ["render", "{tmp}/none.toml", "-o", "{tmp}/o.png"], 2,
                      "diffrast: error: {tmp}/none.toml: scene file not found"),
    "toml-syntax": ({"s.toml": "[mesh\n"}, ["render", "{tmp}/s.toml", "-o", "{tmp}/o.png"], 2,
                    "diffrast: error: {tmp}/s.toml: invalid TOML: Expected ']' at the end of a "
                    "table declaration (at line 1, column 6)"),
    "unknown-key": ({"s.toml": scene("[camera]\nfovy = 30\n")},
                    ["render", "{tmp}/s.toml", "-o", "{tmp}/o.png"], 2,
                    "diffrast: error: {tmp}/s.toml: camera.fovy: unknown key (did you mean "
                    "'fov_y'? ..."),
    "unknown-table": ({"s.toml": CUBE + "[cameras]\n"},
                      ["render", "{tmp}/s.toml", "-o", "{tmp}/o.png"], 2,
                      "diffrast: error: {tmp}/s.toml: cameras: unknown top-level table or key "
                      "(did you mean 'camera'? ..."),
    "wrong-type": ({"s.toml": '[mesh]\nbuiltin = "cube"\n[camera]\nwidth = "big"\n'},
                   ["render", "{tmp}/s.toml", "-o", "{tmp}/o.png"], 2,
                   "diffrast: error: {tmp}/s.toml: camera.width: expected an integer, got a "
                   "string ('big')"),
    "near-zero": ({"s.toml": scene("[camera]\nnear = 0\n")},
                  ["render", "{tmp}/s.toml", "-o", "{tmp}/o.png"], 2,
                  "diffrast: error: {tmp}/s.toml: camera.near: expected a number > 0, got 0"),
    "near-not-below-far": ({"s.toml": scene("[camera]\nnear = 5\nfar = 5\n")},
                           ["render", "{tmp}/s.toml", "-o", "{tmp}/o.png"], 2,
                           "diffrast: error: {tmp}/s.toml: camera.far: must be greater than "
                           "camera.near (5), got 5"),
    "fov-180": ({"s.toml": scene("[camera]\nfov_y = 180\n")},
                ["render", "{tmp}/s.toml", "-o", "{tmp}/o.png"], 2,
                "diffrast: error: {tmp}/s.toml: camera.fov_y: expected a number > 0 and < 180, "
                "got 180"),
    "eye-is-target": ({"s.toml": scene("[camera]\neye = [1, 1, 1]\ntarget = [1, 1, 1]\n")},
                      ["render", "{tmp}/s.toml", "-o", "{tmp}/o.png"], 2,
                      "diffrast: error: {tmp}/s.toml: camera.target: must differ from "
                      "camera.eye, both are [1, 1, 1]"),
    "up-zero": ({"s.toml": scene("[camera]\nup = [0, 0, 0]\n")},
                ["render", "{tmp}/s.toml", "-o", "{tmp}/o.png"], 2,
                "diffrast: error: {tmp}/s.toml: camera.up: must not be all zero, got [0, 0, 0]"),
    "width-zero": ({"s.toml": '[mesh]\nbuiltin = "cube"\n[camera]\nwidth = 0\n'},
                   ["render", "{tmp}/s.toml", "-o", "{tmp}/o.png"], 2,
                   "diffrast: error: {tmp}/s.toml: camera.width: expected an integer in [1, "
                   "16384], got 0"),
    "scale-zero": ({"s.toml": scene("[transform]\nscale = [0, 1, 1]\n")},
                   ["render", "{tmp}/s.toml", "-o", "{tmp}/o.png"], 2,
                   "diffrast: error: {tmp}/s.toml: transform.scale[0]: must not be 0 "
                   "(degenerate model matrix)"),
    "shininess-zero": ({"s.toml": scene("[material]\nshininess = 0\n")},
                       ["render", "{tmp}/s.toml", "-o", "{tmp}/o.png"], 2,
                       "diffrast: error: {tmp}/s.toml: material.shininess: expected a number > "
                       "0, got 0"),
    "attenuation-zero": ({"s.toml": scene('[[light]]\ntype = "point"\nposition = [1, 1, 1]\n'
                                          'attenuation = [0, 0, 0]\n')},
                         ["render", "{tmp}/s.toml", "-o", "{tmp}/o.png"], 2,
                         "diffrast: error: {tmp}/s.toml: light[0].attenuation: must not be all "
                         "zero, got [0, 0, 0]"),
    "intensity-negative": ({"s.toml": scene('[[light]]\ntype = "ambient"\nintensity = -1\n')},
                           ["render", "{tmp}/s.toml", "-o", "{tmp}/o.png"], 2,
                           "diffrast: error: {tmp}/s.toml: light[0].intensity: expected a "
                           "number >= 0, got -1"),
    "sigma-inf": ({"s.toml": scene("[render]\nsigma = inf\n")},
                  ["render", "{tmp}/s.toml", "-o", "{tmp}/o.png"], 2,
                  "diffrast: error: {tmp}/s.toml: render.sigma: expected a finite number, got "
                  "inf"),
    # --- meshes
    "mesh-missing": ({"s.toml": scene(mesh="none.obj")},
                     ["render", "{tmp}/s.toml", "-o", "{tmp}/o.png"], 2,
                     "diffrast: error: {tmp}/s.toml: mesh.path: mesh file not found: "
                     "{tmp}/none.obj"),
    "mesh-empty": ({"s.toml": scene(mesh="m.obj"), "m.obj": ""},
                   ["render", "{tmp}/s.toml", "-o", "{tmp}/o.png"], 2,
                   "diffrast: error: {tmp}/s.toml: mesh.path: cannot load mesh {tmp}/m.obj: "
                   "load_mesh: '{tmp}/m.obj' contains no triangles"),
    "mesh-corrupt": ({"s.toml": scene(mesh="m.ply"), "m.ply": b"ply\nnot really\x00\x01\x02"},
                     ["render", "{tmp}/s.toml", "-o", "{tmp}/o.png"], 2,
                     "diffrast: error: {tmp}/s.toml: mesh.path: cannot load mesh {tmp}/m.ply: "
                     "load_mesh: trimesh could not read '{tmp}/m.ply': ..."),
    "mesh-nan-vertex": ({"s.toml": scene(mesh="m.obj"),
                         "m.obj": "v 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n"},
                        ["render", "{tmp}/s.toml", "-o", "{tmp}/o.png"], 2,
                        "diffrast: error: {tmp}/s.toml: mesh.path: cannot load mesh {tmp}/m.obj:"
                        " load_mesh: '{tmp}/m.obj': Mesh(vertices=...) must be finite; got "
                        "NaN/inf at 1 vertex, the first at vertex 1: [nan, 0.0, 0.0]"),
    "obj-index-zero": ({"s.toml": scene(mesh="m.obj"), "m.obj": TRI + "f 0 1 2\n"},
                       ["render", "{tmp}/s.toml", "-o", "{tmp}/o.png"], 2,
                       "diffrast: error: {tmp}/s.toml: mesh.path: cannot load mesh {tmp}/m.obj: "
                       "load_mesh: '{tmp}/m.obj' line 4: face index 0 is invalid (OBJ indices "
                       "start at 1; negative ones count back from the last vertex)"),
    "obj-index-out-of-range": ({"s.toml": scene(mesh="m.obj"), "m.obj": TRI + "f 1 2 4\n"},
                               ["render", "{tmp}/s.toml", "-o", "{tmp}/o.png"], 2,
                               "diffrast: error: {tmp}/s.toml: mesh.path: cannot load mesh "
                               "{tmp}/m.obj: load_mesh: '{tmp}/m.obj' line 4: face index 4 is "
                               "out of range (the file has 3 vertices)"),
    "obj-quad": ({"s.toml": scene(mesh="m.obj"),
                  "m.obj": "v -1 -1 0\nv 1 -1 0\nv 1 1 0\nv -1 1 0\nf 1 2 3 4\n"},
                 ["render", "{tmp}/s.toml", "-o", "{tmp}/o.png"], 0, None),
    "up-parallel-to-view": ({"s.toml": scene("[camera]\neye = [0, 3, 0]\nup = [0, 1, 0]\n")},
                            ["render", "{tmp}/s.toml", "-o", "{tmp}/o.png"], 0, None),
    # --- output paths (refused before anything is loaded or rendered)
    "output-unknown-suffix": ({"s.toml": CUBE}, ["render", "{tmp}/s.toml", "-o", "{tmp}/o.xyz"],
                              2, "diffrast: error: -o {tmp}/o.xyz: unknown image format '.xyz'; "
                                 "use .png (or .jpg, .bmp, .tif)"),
    "output-is-a-folder": ({"s.toml": CUBE, "d/keep.txt": ""},
                           ["render", "{tmp}/s.toml", "-o", "{tmp}/d"], 2,
                           "diffrast: error: -o {tmp}/d: is a folder; give a file name such as "
                           "{tmp}/d/image.png"),
    "output-parent-is-a-file": ({"s.toml": CUBE}, ["render", "{tmp}/s.toml", "-o",
                                                   "{tmp}/s.toml/o.png"], 2,
                                "diffrast: error: -o {tmp}/s.toml/o.png: '{tmp}/s.toml' is not "
                                "a folder"),
    # --- fit
    "target-missing": ({"s.toml": CUBE}, FIT + ["-o", "{tmp}/out"], 2,
                       "diffrast: error: {tmp}/t.png: cannot read target image: load_image: no "
                       "such file: '{tmp}/t.png'"),
    "target-truncated-16-bit": ({"s.toml": CUBE, "t.png": png16_truncated()},
                                FIT + ["-o", "{tmp}/out"], 2,
                                "diffrast: error: {tmp}/t.png: cannot read target image: "
                                "load_image: '{tmp}/t.png' is a corrupt or truncated 16-bit PNG "
                                "(ChunkError: Chunk b'IDAT' too short for required 147 "
                                "octets.)"),
    "target-not-an-image": ({"s.toml": CUBE, "t.png": b"\x89PNG\r\n\x1a\njunk"},
                            FIT + ["-o", "{tmp}/out"], 2,
                            "diffrast: error: {tmp}/t.png: cannot read target image: load_image: "
                            "cannot read '{tmp}/t.png' as an image: cannot identify image file "
                            "'{tmp}/t.png'"),
    "target-size-mismatch": ({"s.toml": CUBE, "t.png": png((6, 8, 3))},
                             FIT + ["-o", "{tmp}/out"], 2,
                             "diffrast: error: {tmp}/t.png: target image is 8x6 but its camera "
                             "({tmp}/s.toml) renders 8x8; the sizes must match"),
    "camera-count-mismatch": ({"s.toml": CUBE, "t.png": png(), "c.toml": "[camera]\n"},
                              FIT + ["--camera", "{tmp}/c.toml", "--camera", "{tmp}/c.toml", "-o",
                                     "{tmp}/out"], 2,
                              "diffrast: error: give one --camera per --target (1 targets, 2 "
                              "cameras), or none"),
    "free-name-unknown": ({"s.toml": CUBE, "t.png": png()},
                          ["fit", "{tmp}/s.toml", "--target", "{tmp}/t.png", "--free", "materal",
                           "-o", "{tmp}/out"], 2,
                          "diffrast: error: free: unknown parameter 'materal' (did you mean "
                          "'material'?); use groups pose, camera, light, material, colors, "
                          "texture or dotted names such as pose.rotation, camera.eye, "
                          "camera.fov_y, light[1].position, light[1].color, material.ks"),
    "learning-rate-negative": ({"s.toml": CUBE}, FIT + ["--learning-rate", "-1", "-o",
                                                        "{tmp}/out"], 2,
                               "diffrast: error: argument --learning-rate: must be a finite "
                               "number > 0, got -1 (see diffrast fit --help)"),
    "steps-zero": ({"s.toml": CUBE}, FIT + ["--steps", "0", "-o", "{tmp}/out"], 2,
                   "diffrast: error: argument --steps: must be an integer >= 1, got 0 (see "
                   "diffrast fit --help)"),
    "fit-output-is-a-file": ({"s.toml": CUBE, "t.png": png()}, FIT + ["-o", "{tmp}/s.toml"], 2,
                             "diffrast: error: -o {tmp}/s.toml: exists and is not a folder"),
}  # fmt: skip


def _write(folder: pathlib.Path, files: dict) -> None:
    for name, content in files.items():
        path = folder / name
        path.parent.mkdir(parents=True, exist_ok=True)
        if isinstance(content, bytes):
            path.write_bytes(content)
        else:
            path.write_text(content)


def _all_files(folder: pathlib.Path) -> set[str]:
    return {str(p.relative_to(folder)) for p in folder.rglob("*")}


def _env() -> dict:
    return dict(os.environ, PYTHONPATH=str(pathlib.Path(diffrast.__file__).parents[1]),
                JAX_PLATFORMS="cpu")


def run_cli(args: list[str], cwd: pathlib.Path) -> subprocess.CompletedProcess:
    """`python -m fitting.app ARGS` in `cwd`, a real process of its own."""
    return subprocess.run([sys.executable, "-m", "fitting.app", *args], capture_output=True,
                          text=True, env=_env(), cwd=cwd, timeout=120)


# The fork server: the imports of `python -m fitting.app` (fitting/app/__main__.py), then one
# forked child per request line {"argv", "cwd", "stdout", "stderr"}; the answer is the
# child's wait status. The child leaves the loop and runs the command at the top level, so
# it exits through the interpreter exactly as `python -m fitting.app` does.
SERVER = r"""
import json, os, sys
from fitting.app.cli import run  # noqa: F401  (what fitting/app/__main__.py imports)
print("ready", flush=True)
request = None
for line in sys.stdin:
    request = json.loads(line)
    pid = os.fork()
    if pid == 0:
        break
    request = None
    print(json.dumps(os.waitpid(pid, 0)[1]), flush=True)
if request is None:
    raise SystemExit(0)
os.chdir(request["cwd"])
for fd, path, flags in ((0, os.devnull, os.O_RDONLY),
                        (1, request["stdout"], os.O_WRONLY | os.O_CREAT | os.O_TRUNC),
                        (2, request["stderr"], os.O_WRONLY | os.O_CREAT | os.O_TRUNC)):
    new = os.open(path, flags, 0o600)
    os.dup2(new, fd)
    os.close(new)
sys.argv = ["fitting.app", *request["argv"]]
import runpy
runpy.run_module("fitting.app", run_name="__main__", alter_sys=True)
"""


class _ForkServer:
    def __init__(self, folder: pathlib.Path):
        self.folder = folder
        self.count = 0
        self.log = folder / "server.err"
        with open(self.log, "w") as err:
            self.proc = subprocess.Popen([sys.executable, "-c", SERVER], stdin=subprocess.PIPE,
                                         stdout=subprocess.PIPE, stderr=err, text=True,
                                         env=_env(), cwd=folder, start_new_session=True)
        assert self._answer(120) == "ready"
        # Whatever the imports print would be on every row's stderr in a real process.
        assert self.log.read_text() == "", self.log.read_text()

    def _answer(self, timeout: float) -> str:
        ready, _, _ = select.select([self.proc.stdout], [], [], timeout)
        if not ready:
            self.close()
            raise subprocess.TimeoutExpired("fork server", timeout)
        return self.proc.stdout.readline().strip()

    def run(self, args: list[str], cwd: pathlib.Path) -> subprocess.CompletedProcess:
        self.count += 1
        out, err = (self.folder / f"{self.count}.{name}" for name in ("out", "err"))
        request = dict(argv=args, cwd=str(cwd), stdout=str(out), stderr=str(err))
        self.proc.stdin.write(json.dumps(request) + "\n")
        self.proc.stdin.flush()
        status = int(self._answer(120))
        return subprocess.CompletedProcess(args, os.waitstatus_to_exitcode(status),
                                           out.read_text(), err.read_text())

    def close(self):
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGKILL)
        self.proc.wait()


@pytest.fixture(scope="module")
def fork_server(tmp_path_factory):
    server = _ForkServer(tmp_path_factory.mktemp("fork_server"))
    yield server
    server.close()


def _check_row(row, tmp_path, run):
    files, argv, code, expected = CLI_ROWS[row]
    _write(tmp_path, files)
    before = _all_files(tmp_path)
    result = run([a.format(tmp=tmp_path) for a in argv], cwd=tmp_path)
    assert result.returncode == code, result.stderr
    assert "Traceback" not in result.stderr
    if code == 0:
        assert result.stderr == "" and result.stdout.startswith(f"wrote {tmp_path}/o.png")
        assert _all_files(tmp_path) == before | {"o.png"}
        image = np.asarray(Image.open(tmp_path / "o.png"))
        assert image.shape == (8, 8, 3) and image.max() > 0  # something was drawn
        return
    lines = result.stderr.splitlines()
    assert len(lines) == 1, result.stderr
    expected = expected.format(tmp=tmp_path)
    if expected.endswith("..."):
        assert lines[0].startswith(expected[:-3]), lines[0]
    else:
        assert lines[0] == expected
    assert _all_files(tmp_path) == before  # no output, no hidden temporary file


@pytest.mark.parametrize("row", CLI_ROWS)
def test_cli_row(tmp_path, fork_server, row):
    _check_row(row, tmp_path, fork_server.run)


@pytest.mark.parametrize("row", ["unknown-key", pytest.param("obj-quad",
                                                             marks=pytest.mark.slow)])
def test_cli_row_as_a_separate_process(tmp_path, row):
    """Rows through a real `python -m fitting.app` (the fork server's shortcut aside)."""
    _check_row(row, tmp_path, run_cli)


def test_table_names_every_row():
    """Every CLI row is in docs/BAD_INPUT.md, and every test the table names exists."""
    text = TABLE.read_text(encoding="utf-8")
    for row in CLI_ROWS:
        assert f"test_cli_row[{row}]" in text, row
    rows = [line for line in text.splitlines() if line.startswith("| ") and "`tests/" in line]
    assert len(rows) >= 30
    for path, name in re.findall(r"`(tests/test_\w+\.py)::(test_\w+)", text):
        source = (ROOT / path).read_text(encoding="utf-8")
        assert f"def {name}(" in source, f"{path}::{name}"
