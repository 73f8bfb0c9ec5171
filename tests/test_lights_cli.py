"""`diffrast lights` end to end through `fitting.app.cli.main`: 16-bit photos of a sphere
rendered by diffrast, the outputs, and usage errors."""

import json

import numpy as np
import pytest

import diffrast as dr
from fitting.app import cli

SIZE, CX, CY, R = 36, 17.4, 18.2, 13.0
DIRS = np.array([[0.2, 0.3, 0.93], [-0.4, 0.1, 0.91], [0.1, -0.5, 0.86], [0.5, 0.4, 0.77]])
DIRS = DIRS / np.linalg.norm(DIRS, axis=1, keepdims=True)


@pytest.fixture(scope="module")
def photos(tmp_path_factory):
    folder = tmp_path_factory.mktemp("lights")
    cam = dr.OrthographicCamera.in_pixels(SIZE, SIZE, principal=(CX, CY), depth=2 * R)
    mat = dr.Material(color=(0.8, 0.6, 0.5), ka=0.0, kd=1.0, ks=0.2, shininess=30.0)
    paths = []
    for k, d in enumerate(DIRS):
        scene = dr.Scene(dr.icosphere(5, radius=R), cam,
                         (dr.DirectionalLight(direction=d, color=(0.7, 0.6, 0.5)),), mat)
        rgb = np.asarray(dr.render(scene, dr.RenderSettings(shading="phong")).rgb, np.float64)
        path = folder / f"{k:03d}.png"
        dr.save_image(path, np.round(rgb * 65535).astype(np.uint16))
        paths.append(str(path))
    mask = np.zeros((SIZE, SIZE, 3), np.uint8)
    mask[2:-2, 2:-2] = 255
    dr.save_image(folder / "mask.png", mask)
    return folder, paths


def test_lights_end_to_end(photos, tmp_path, capsys):
    folder, paths = photos
    out = tmp_path / "out"
    code = cli.main(["lights", *paths, "--mask", str(folder / "mask.png"), "--sphere",
                     f"{CX},{CY},{R}", "-o", str(out)])
    assert code == 0, capsys.readouterr().err
    dirs = np.loadtxt(out / "light_directions.txt")
    ints = np.loadtxt(out / "light_intensities.txt")
    assert dirs.shape == ints.shape == (4, 3)
    err = np.degrees(np.arccos(np.clip(np.sum(dirs * DIRS, 1), -1, 1)))
    assert err.max() < 0.05  # 16-bit rounding and the mesh are the only differences
    data = json.loads((out / "lights.json").read_text())
    assert data["converged"] and data["files"] == paths
    np.testing.assert_allclose(data["material"]["shininess"], 30.0, rtol=0.02)
    # Intensities: (0.7, 0.6, 0.5) times max(colour) = 0.8 (colour reported with max 1).
    np.testing.assert_allclose(ints, np.tile([0.56, 0.48, 0.40], (4, 1)), rtol=0.01)
    assert "wrote" in capsys.readouterr().out


@pytest.mark.parametrize("extra,message", [
    (["--sphere", "1,2"], "CX,CY,R"),
    (["--sphere", "1,2,-3"], "R > 0"),
    (["--sphere", "1,2,3", "--steps", "0"], "--steps"),
    (["--sphere", "1,2,3", "--specular", "cook"], "--specular"),
])
def test_bad_arguments_are_one_line_usage_errors(photos, tmp_path, capsys, extra, message):
    _, paths = photos
    code = cli.main(["lights", *paths[:2], *extra, "-o", str(tmp_path / "o")])
    assert code == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1


def test_bad_files_are_usage_errors(photos, tmp_path, capsys):
    folder, paths = photos
    small = tmp_path / "small.png"
    dr.save_image(small, np.zeros((8, 8, 3), np.uint16))
    cases = [
        ([paths[0], str(tmp_path / "missing.png"), "--sphere", "1,2,3"], "cannot read photo"),
        ([paths[0], str(small), "--sphere", "1,2,3"], "one size"),
        ([paths[0], "--mask", str(small), "--sphere", "1,2,3"], "mask is 8x8"),
        ([paths[0], "--scene", str(tmp_path / "none.toml")], "not found"),
        ([paths[0], "--sphere", "500,500,3"], "pixels"),
    ]
    for args, message in cases:
        code = cli.main(["lights", *args, "-o", str(tmp_path / "o")])
        err = capsys.readouterr().err.strip()
        assert code == 2 and message in err and len(err.splitlines()) == 1, (args, err)
    assert not (tmp_path / "o").exists()
