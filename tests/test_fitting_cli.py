"""`diffrast fit` and `diffrast demo` end to end through `fitting.app.cli.main`."""

import dataclasses
import json

import numpy as np
import pytest

import diffrast as dr
from diffrast import scene_file as sf
from fitting.app import cli

SIZE = 24


def _scene(**material) -> sf.SceneSpec:
    spec = sf.with_overrides(sf.default_scene(), width=SIZE, height=SIZE, mode="hard")
    return dataclasses.replace(spec, material=dataclasses.replace(spec.material, **material))


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    folder = tmp_path_factory.mktemp("fit")
    true = _scene()
    scene, settings = sf.build_scene(true)
    rgb = np.asarray(dr.render(scene, settings).rgb)
    dr.save_image(folder / "target.png", rgb)
    sf.dump_scene_file(_scene(ka=0.2, kd=0.5, ks=0.25, shininess=20.0), folder / "initial.toml")
    return folder


@pytest.mark.slow
def test_fit_end_to_end(files, capsys):
    out = files / "out"
    code = cli.main(["fit", str(files / "initial.toml"), "--target", str(files / "target.png"),
                     "--free", "material", "--steps", "8", "-o", str(out)])
    captured = capsys.readouterr()
    err = captured.err
    assert code in (0, 3), err
    for name in ("result.json", "fitted.toml", "comparison.png", "loss.png", "progress.gif",
                 "fitted_view0.png", "initial_view0.png"):
        assert (out / name).is_file(), name
    result = json.loads((out / "result.json").read_text())
    assert result["solver"] == "lm" and result["iterations"] >= 1
    # Exit 0 only for a converged fit; 3 (with a one-line note) when the steps ran out.
    assert code == (0 if result["converged"] else 3), (code, result["stopped"])
    assert result["converged"] == (result["stopped"] in ("converged", "plateau"))
    assert ("did not converge" in err) == (code == 3)
    assert result["command_line"][:2] == ["diffrast", "fit"]
    assert result["versions"]["jax"] and result["seed"] == 0
    assert result["final_loss"] < result["initial_loss"]
    assert result["free"] == ["material.ka", "material.kd", "material.ks", "material.shininess"]
    ks = result["parameters"]["material.ks"]
    assert ks["initial"] == pytest.approx(0.25)
    assert result["warnings"] == [], result["warnings"]  # well posed, noise = rounding
    checks = result["standard_errors"]
    assert checks["rank"] == 4 and checks["unidentified"] == []
    assert set(ks) == {"initial", "value", "stderr", "unit", "stderr_spatial"}
    assert abs(ks["value"] - 0.4) < 0.02  # 8-bit target: close, not exact
    assert isinstance(result["wall_time_s"], float) and result["loss_history"]
    fitted = sf.load_scene_file(out / "fitted.toml")
    assert fitted.material.ks == pytest.approx(ks["value"])
    assert result["fitted"]["material"]["ks"] == pytest.approx(ks["value"])
    assert cli.main(["render", str(out / "fitted.toml"), "-o", str(out / "again.png")]) == 0
    assert dr.load_image(out / "comparison.png").shape[1] > 4 * SIZE
    stdout = captured.out + capsys.readouterr().out
    assert "material.ks" in stdout and str(out) in stdout


@pytest.mark.slow
def test_unidentifiable_parameters_are_reported_on_stderr_and_in_result_json(tmp_path, capsys):
    # ks = 0: kd and the point light's intensity only enter as their product.
    lambertian = _scene(ks=0.0)
    scene, settings = sf.build_scene(lambertian)
    dr.save_image(tmp_path / "target.png", np.asarray(dr.render(scene, settings).rgb))
    sf.dump_scene_file(_scene(ks=0.0, kd=0.5), tmp_path / "initial.toml")
    out = tmp_path / "out"
    code = cli.main(["fit", str(tmp_path / "initial.toml"), "--target",
                     str(tmp_path / "target.png"), "--free", "material.kd,light[1].intensity",
                     "--steps", "10", "-o", str(out)])
    err = capsys.readouterr().err
    assert code in (0, 3), err
    line = next(x for x in err.splitlines() if "not identifiable" in x)
    assert line.startswith("diffrast: warning: not identifiable")
    assert "material.kd" in line and "lights[1].intensity" in line
    result = json.loads((out / "result.json").read_text())
    assert [w["kind"] for w in result["warnings"]] == ["IdentifiabilityWarning"]
    assert sorted(result["standard_errors"]["unidentified"][0]) == ["lights[1].intensity",
                                                                    "material.kd"]
    assert result["standard_errors"]["rank"] == 1
    assert result["parameters"]["material.kd"]["stderr"] is None  # inf: unidentifiable


@pytest.mark.slow
def test_fit_writes_the_pose_back_into_transform(files, tmp_path):
    # With a pose prior (MAP): its residuals enter the fit, result.json records it.
    out = tmp_path / "pose"
    code = cli.main(["fit", str(files / "initial.toml"), "--target", str(files / "target.png"),
                     "--free", "pose.translation", "--steps", "1", "--mode", "hard",
                     "--prior-pose", "5,0.1", "--noise", "0.02", "-o", str(out)])
    fitted = sf.load_scene_file(out / "fitted.toml")
    result = json.loads((out / "result.json").read_text())
    assert code == 3 and result["stopped"] == "max_steps"  # one step: written, not converged
    assert result["prior"] == {"pose": {"rotation_deg": 5.0, "translation": 0.1},
                               "noise": 0.02}
    assert list(fitted.transform.translation) == pytest.approx(
        result["parameters"]["model.translation"]["value"], abs=1e-6)
    assert fitted.transform.scale == pytest.approx((1.0, 1.0, 1.0))


@pytest.mark.slow
def test_report_images_of_linear_data_are_visible_and_the_fit_is_unchanged(files, tmp_path):
    # A dark linear 16-bit target (10 % of the 8-bit one): by default its report images get
    # exposure auto and gamma 2.2; forced to (1, 1) they are dark. Residuals, values and
    # losses are the same either way.
    rgb = dr.load_image(files / "target.png")[..., :3] * 0.1
    dr.save_image(tmp_path / "dark.png", np.round(rgb * 65535).astype(np.uint16))
    runs = {}
    for name, flags in (("auto", []), ("plain", ["--display-exposure", "1",
                                                 "--display-gamma", "1"])):
        out = tmp_path / name
        code = cli.main(["fit", str(files / "initial.toml"), "--target",
                         str(tmp_path / "dark.png"), "--free", "material", "--steps", "8",
                         "-o", str(out), *flags])
        assert code in (0, 3)
        runs[name] = (json.loads((out / "result.json").read_text()),
                      dr.load_image(out / "comparison.png"),
                      dr.load_image(out / "fitted_view0.png"))
    (auto, auto_png, auto_view), (plain, plain_png, plain_view) = runs["auto"], runs["plain"]
    assert auto["display"]["gamma"] == 2.2 and plain["display"]["gamma"] == 1.0
    assert auto["display"]["exposure"] == pytest.approx(1 / np.percentile(rgb, 99), rel=0.02)
    assert plain["display"] == {**plain["display"], "exposure": 1.0, "exposure_rule": "given"}
    for key in ("parameters", "final_loss", "initial_loss", "loss_history", "iterations"):
        assert auto[key] == plain[key], key
    np.testing.assert_array_equal(auto_view, plain_view)  # renders are not display-mapped
    target_panel = lambda img, top: img[top:top + 128, :128].mean()  # noqa: E731
    assert target_panel(auto_png, 28) > 5 * target_panel(plain_png, 16)


def test_size_mismatch_is_a_usage_error(files, tmp_path, capsys):
    small = tmp_path / "small.png"
    dr.save_image(small, np.zeros((SIZE - 4, SIZE, 3)))
    code = cli.main(["fit", str(files / "initial.toml"), "--target", str(small), "--free",
                     "material", "-o", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert code == 2
    assert str(small) in err and f"{SIZE}x{SIZE - 4}" in err and f"{SIZE}x{SIZE}" in err


@pytest.mark.parametrize("args, message", [
    (["--free", "materal"], "did you mean 'material'"),
    (["--free", "light[5].position"], "light"),
    (["--free", "material", "--steps", "0"], "--steps"),
    (["--free", "material", "--rtol", "0"], "argument --rtol: must be a finite number > 0"),
    (["--free", "material", "--atol", "-1e-8"], "argument --atol"),
    (["--free", "material", "--atol", "nan"], "argument --atol"),
    (["--free", "material", "--min-improvement", "1.5"], "argument --min-improvement: must "
                                                          "be a finite number > 0 and < 1"),
    (["--free", "material", "--min-improvement", "x"], "argument --min-improvement"),
    (["--free", "material", "--display-exposure", "0"], "argument --display-exposure"),
    (["--free", "material", "--display-exposure", "bright"], "argument --display-exposure"),
    (["--free", "material", "--display-gamma", "-2.2"], "argument --display-gamma"),
    (["--free", "material", "--silhouette-weight", "-1"], "argument --silhouette-weight: "
                                                           "must be a finite number >= 0"),
    (["--free", "pose", "--prior-pose", "10", "--noise", "0.02"],
     "argument --prior-pose: expected DEG,UNITS"),
    (["--free", "pose", "--prior-pose", "10,0", "--noise", "0.02"], "argument --prior-pose"),
    (["--free", "pose", "--prior-pose", "10,0.1", "--noise", "-1"], "argument --noise"),
    (["--free", "pose", "--prior-pose", "10,0.1"], "--prior-pose needs --noise S"),
    (["--free", "pose", "--noise", "0.02"], "give --prior-pose DEG,UNITS too"),
    (["--free", "material", "--prior-pose", "10,0.1", "--noise", "0.02"],
     "--prior-pose needs the pose free"),
])
def test_bad_arguments_are_usage_errors(files, tmp_path, capsys, args, message):
    code = cli.main(["fit", str(files / "initial.toml"), "--target", str(files / "target.png"),
                     *args, "-o", str(tmp_path / "o")])
    assert code == 2
    assert message in capsys.readouterr().err


def test_a_free_coefficient_at_zero_is_a_usage_error(files, tmp_path, capsys):
    sf.dump_scene_file(_scene(ks=0.0), tmp_path / "lambertian.toml")
    code = cli.main(["fit", str(tmp_path / "lambertian.toml"), "--target",
                     str(files / "target.png"), "--free", "material", "-o", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1
    assert err.startswith("diffrast: error: material.ks: initial value 0 is on the bound 0")
    assert "keep it fixed" in err


def test_stopping_rules_reach_the_solver_and_the_loop(files, tmp_path, capsys, monkeypatch):
    import fitting as ft

    seen = {}

    class Stop(Exception):
        pass

    def fake_fit(scene, targets, free, solver, **kw):
        seen.update(kw, rtol=solver.rtol, atol=solver.atol,
                    silhouette_weight=float(kw["loss"].silhouette_weight),
                    fade=kw["loss"].fade)
        raise Stop("stop here")

    monkeypatch.setattr(ft, "fit", fake_fit)
    code = cli.main(["fit", str(files / "initial.toml"), "--target", str(files / "target.png"),
                     "--free", "material", "--rtol", "1e-3", "--atol", "2e-5",
                     "--min-improvement", "0.01", "--patience", "4",
                     "--silhouette-weight", "0", "--fade", "--starts", "4", "--keep", "2",
                     "--keep-first", "--start-scale", "2", "-o", str(tmp_path / "o")])
    assert code == 1 and "stop here" in capsys.readouterr().err
    assert (seen["starts"], seen["keep"], seen["start_scale"]) == (4, 2, 2)
    assert seen["keep_first"] is True
    assert (seen["rtol"], seen["atol"]) == (1e-3, 2e-5)
    assert (seen["min_improvement"], seen["patience"]) == (0.01, 4)
    assert seen["silhouette_weight"] == 0.0 and seen["fade"] is True
    seen.clear()
    cli.main(["fit", str(files / "initial.toml"), "--target", str(files / "target.png"),
              "--free", "material", "-o", str(tmp_path / "o")])
    capsys.readouterr()
    assert (seen["rtol"], seen["atol"], seen["min_improvement"]) == (1e-6, 1e-8, 1e-5)
    assert seen["silhouette_weight"] == pytest.approx(0.1) and seen["fade"] is False
    assert (seen["starts"], seen["keep"], seen["start_scale"]) == (None, 1, 1)
    assert seen["keep_first"] is False
    seen.clear()  # the pose's rotations spread over SO(3): fitting.starts.pose_starts' rows
    cli.main(["fit", str(files / "initial.toml"), "--target", str(files / "target.png"),
              "--free", "material,pose", "--starts", "5", "--rotation-starts",
              "-o", str(tmp_path / "o")])
    capsys.readouterr()
    ys = np.asarray(seen["starts"])
    assert ys.shape == (5, 10) and not ys[0].any()  # pose (ω, v) first, then the material
    np.testing.assert_allclose(ys[:, :3], ft.starts.rotation_starts(5))
    assert not ys[:, 3:].any()
    seen.clear()  # rounds: one value per round
    cli.main(["fit", str(files / "initial.toml"), "--target", str(files / "target.png"),
              "--free", "material", "--starts", "30", "--start-steps", "6,6",
              "--start-scale", "2,1", "--keep", "24,3", "-o", str(tmp_path / "o")])
    capsys.readouterr()
    assert (seen["start_steps"], seen["start_scale"], seen["keep"]) == ((6, 6), (2, 1), (24, 3))
    seen.clear()  # more finalists than starts: a one-line usage error before anything runs
    code = cli.main(["fit", str(files / "initial.toml"), "--target", str(files / "target.png"),
                     "--free", "material", "--starts", "2", "--keep", "3",
                     "-o", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert code == 2 and not seen and len(err.strip().splitlines()) == 1
    assert "--keep 3 needs at least as many --starts (got 2)" in err, err
    for extra, message in ((["--start-scale", "2"], "--start-scale 2 scales the first steps "
                            "of a multi-start: it needs --starts K"),
                           (["--starts", "2", "--start-scale", "7"], "which --start-scale 7 "
                            "does not divide"),
                           (["--rotation-starts"], "--rotation-starts spreads the starts of a "
                            "multi-start: it needs --starts K"),
                           (["--keep-first"], "--keep-first keeps the first start of a "
                            "multi-start: it needs --starts K"),
                           (["--starts", "3", "--rotation-starts"], "--rotation-starts needs "
                            "one free pose with its rotation (--free pose or pose.rotation)"),
                           (["--starts", "4", "--keep", "3,4"], "--keep 3,4: each round keeps "
                            "at most as many starts as the one before"),
                           (["--starts", "4", "--keep", "5,1"], "--keep 5,1 needs at least 5 "
                            "--starts (got 4)"),
                           (["--starts", "4", "--keep", "3,2", "--start-scale", "2,1,1"],
                            "--start-steps, --start-scale and --keep give one value per "
                            "multi-start round, as many each: got 3 for --start-scale, 2 for "
                            "--keep"),
                           (["--start-steps", "4"], "--start-steps 4 sets the first steps of a "
                            "multi-start: it needs --starts K"),
                           (["--starts", "2", "--start-scale", "2,7"], "which --start-scale 7 "
                            "does not divide"),
                           (["--starts", "2", "--keep", "1,0"], "argument --keep: must be an "
                            "integer >= 1, got 0")):
        code = cli.main(["fit", str(files / "initial.toml"), "--target",
                         str(files / "target.png"), "--free", "material", *extra,
                         "-o", str(tmp_path / "o")])
        err = capsys.readouterr().err
        assert code == 2 and not seen and len(err.strip().splitlines()) == 1, err
        assert message in err, err


@pytest.mark.parametrize("free, sigma", [
    ("pose,material", [np.radians(5) / 0.02] * 3 + [0.1 / 0.02] * 3),
    ("pose.rotation", [np.radians(5) / 0.02] * 3),
    ("pose.translation", [0.1 / 0.02] * 3),
])
def test_prior_pose_reaches_the_fit_as_a_prior_on_the_pose(files, tmp_path, monkeypatch,
                                                           free, sigma):
    import fitting as ft

    seen = {}

    class Stop(Exception):
        pass

    def fake_fit(scene, targets, free, solver, **kw):
        seen["free"] = free
        raise Stop("stop here")

    monkeypatch.setattr(ft, "fit", fake_fit)
    code = cli.main(["fit", str(files / "initial.toml"), "--target", str(files / "target.png"),
                     "--free", free, "--prior-pose", "5,0.1", "--noise", "0.02", "-o",
                     str(tmp_path / "o")])
    assert code == 1
    pose = [f for f in seen["free"] if f.kind is ft.Rigid]
    assert len(pose) == 1 and pose[0].prior is not None and pose[0].prior.mean is None
    np.testing.assert_allclose(pose[0].prior.sigma, sigma, rtol=1e-12)
    assert dict(pose[0].options)["mode"] == {"pose,material": "full"}.get(
        free, free.split(".")[-1])
    others = [f for f in seen["free"] if f.kind is not ft.Rigid]
    assert all(f.prior is None for f in others) and len(others) == (4 if "material" in free
                                                                    else 0)


def test_missing_target_and_camera_files(files, tmp_path, capsys):
    code = cli.main(["fit", str(files / "initial.toml"), "--target", str(tmp_path / "no.png"),
                     "--free", "material", "-o", str(tmp_path / "o")])
    assert code == 2 and "no.png" in capsys.readouterr().err
    code = cli.main(["fit", str(files / "initial.toml"), "--target", str(files / "target.png"),
                     "--camera", str(tmp_path / "cam.toml"), "--free", "material", "-o",
                     str(tmp_path / "o")])
    assert code == 2 and "cam.toml" in capsys.readouterr().err


@pytest.mark.slow
def test_ctrl_c_during_a_fit_exits_130_with_one_line_and_the_best_values(files, tmp_path):
    # As a user would: `diffrast fit` in a subprocess, SIGINT once a few steps are done.
    # (Tolerances of 1e-30: adam converges in ~1800 steps, which a warm compilation cache
    # can reach within the 8 s below: it steps after ~4 s; from a cold cache the signal may
    # come while the step compiles, the case test_cli's Ctrl-C-during-compilation test has.)
    import os
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "interrupted"
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(
        [sys.executable, "-m", "fitting.app", "fit", str(files / "initial.toml"), "--target",
         str(files / "target.png"), "--free", "material", "--steps", "100000000", "-o", str(out),
         "--solver", "adam", "--patience", "100000000", "--rtol", "1e-30",
         "--atol", "1e-30"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        # The announcement comes right before the fit; then it compiles and steps. Either
        # way Ctrl-C must end it cleanly with the best values so far (y0 before any step).
        line = proc.stdout.readline()
        assert line.startswith("fitting"), line
        time.sleep(8)
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        proc.kill()
    assert proc.returncode == 130, (stdout, stderr)
    lines = [x for x in stderr.splitlines() if x.strip()]
    assert len(lines) == 1 and lines[0].startswith("diffrast: error: interrupted"), stderr
    assert "Traceback" not in stderr
    result = json.loads((out / "result.json").read_text())  # written: the best values so far
    assert result["stopped"] == "interrupted" and not result["converged"]
    assert result["final_loss"] <= result["initial_loss"]


KILL_SCRIPT = """
import os, signal, sys
import fitting.app.outputs as outputs
def killed(*args, **kwargs):  # SIGKILL in the middle of writing the output folder
    os.kill(os.getpid(), signal.SIGKILL)
outputs.dr.save_gif = killed
from fitting.app import cli
cli.run()
"""


@pytest.mark.slow
def test_a_fit_killed_while_writing_leaves_no_partial_outputs(files, tmp_path, capsys):
    import os
    import subprocess
    import sys

    out = tmp_path / "killed"
    args = ["fit", str(files / "initial.toml"), "--target", str(files / "target.png"),
            "--free", "material", "--steps", "8", "-o", str(out)]
    result = subprocess.run([sys.executable, "-c", KILL_SCRIPT, *args], capture_output=True,
                            text=True, timeout=300, env=dict(os.environ))
    assert result.returncode == -9, result.stderr
    # The PNGs and fitted.toml were written before the kill, into the staging folder only.
    visible = [p.name for p in out.iterdir() if not p.name.startswith(".partial-")]
    assert visible == []
    assert len(list(out.iterdir())) == 1
    # The next fit into the same folder cleans the stale staging folder up.
    assert cli.main(args) in (0, 3)
    names = sorted(p.name for p in out.iterdir())
    assert "result.json" in names and not any(n.startswith(".") for n in names), names
    capsys.readouterr()
