"""Every example runs in quick mode (a subprocess each, as a user would run it)."""

import os
import pathlib
import subprocess
import sys
import time

import pytest

EXAMPLES = pathlib.Path(__file__).resolve().parents[1] / "examples"
NAMES = ["fit_pose", "fit_light", "fit_material", "multiview_pose", "bicycle"]


@pytest.mark.slow
@pytest.mark.parametrize("name", NAMES)
def test_example_quick(name, tmp_path):
    env = dict(os.environ, JAX_PLATFORMS=os.environ.get("JAX_PLATFORMS", "cpu"))
    start = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, str(EXAMPLES / f"{name}.py"), "--quick", "-o", str(tmp_path / name)],
        capture_output=True, text=True, timeout=300, env=env, cwd=tmp_path)
    seconds = time.perf_counter() - start
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-4000:]
    assert (tmp_path / name / "result.json").is_file()
    assert (tmp_path / name / "comparison.png").is_file()
    print(f"{name}: {seconds:.1f} s")


def test_the_fitting_examples_exist():
    assert all((EXAMPLES / f"{name}.py").is_file() for name in NAMES)


@pytest.mark.slow
def test_bicycle_scene_example_quick(tmp_path):
    """The lecture's bicycle scene graph example (issue 2) renders in quick mode."""
    env = dict(os.environ, JAX_PLATFORMS=os.environ.get("JAX_PLATFORMS", "cpu"))
    out = tmp_path / "bike.png"
    proc = subprocess.run(
        [sys.executable, str(EXAMPLES / "bicycle_scene.py"), "--quick", "--out", str(out)],
        capture_output=True, text=True, timeout=300, env=env, cwd=tmp_path)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-4000:]
    assert out.is_file()
