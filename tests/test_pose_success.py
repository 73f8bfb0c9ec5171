"""`benchmarks/pose_success.py`: the trials' perturbations are what they claim, and a tiny run
writes its table, JSON and plot (no timing asserted)."""

import json

import numpy as np
import pytest

import fitting as ft
from benchmarks import pose_methods as pm
from benchmarks import pose_success as ps


@pytest.mark.parametrize("level", ["15", "30", "60", "90"])
def test_trial_perturbations_have_the_level_s_angle(level):
    for seed in range(5):
        target, initial = ps.trial_poses(level, seed)
        deg, dist = ft.synthetic.pose_error(initial, target)
        np.testing.assert_allclose(deg, float(level), atol=1e-3)
        np.testing.assert_allclose(dist, 0.05 * ps.DIAMETER, rtol=1e-5)
        np.testing.assert_allclose(target[:3, :3] @ target[:3, :3].T, np.eye(3), atol=1e-6)
    # Fixed seeds: the same trial twice.
    np.testing.assert_array_equal(ps.trial_poses(level, 3)[1], ps.trial_poses(level, 3)[1])


def test_uniform_level_spreads_over_rotations():
    angles = [ft.synthetic.pose_error(*ps.trial_poses("uniform", s)[::-1])[0] for s in range(60)]
    assert min(angles) < 60 and max(angles) > 120  # uniform on SO(3): median ≈ 126°


def test_cube_starts_are_distinct_rotations():
    from scipy.spatial.transform import Rotation

    R = Rotation.from_rotvec(pm.cube_starts()).as_matrix()
    gaps = [np.linalg.norm(a - b) for i, a in enumerate(R) for b in R[i + 1:]]
    assert min(gaps) > 1.0


def test_cube_group_covers_every_rotation_within_62_degrees():
    """The 24 starts of `multistart24` are the cube's rotations (signed permutation matrices
    of determinant 1), and every rotation lies within 62° of one of them (the 8 cube starts
    leave rotations 120° away)."""
    from scipy.spatial.transform import Rotation

    R = Rotation.from_rotvec(pm.cube_group()).as_matrix()
    assert len(R) == 24
    np.testing.assert_allclose(np.abs(R).sum(axis=1), 1.0, atol=1e-12)  # one ±1 per row
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)
    assert len({tuple(np.round(r, 6).ravel()) for r in R}) == 24
    samples = Rotation.random(3000, random_state=0).as_matrix()

    def nearest(starts):  # the angle to the nearest start: arccos((trace(S^T R) - 1) / 2)
        tr = np.einsum("sij,nij->ns", starts, samples)
        return np.degrees(np.arccos(np.clip((tr.max(axis=1) - 1) / 2, -1, 1)))

    assert nearest(R).max() < 62.8  # the octahedral group's covering radius is 62.8°
    # `--start-coverage` (start_coverage) measures the same distances on the same draws
    c = ps.start_coverage(pm.cube_group(), samples=3000, seed=0)
    assert c["max"] == pytest.approx(nearest(R).max(), abs=1e-4)
    for limit in (30, 60):  # one draw's slack: a draw at the limit may round either way
        assert c[f"within{limit}"] == pytest.approx(np.mean(nearest(R) < limit), abs=1.5 / 3000)
    cube8 = Rotation.from_rotvec(pm.cube_starts()).as_matrix()
    assert nearest(cube8).max() > 110


@pytest.mark.slow
def test_tiny_run_writes_table_json_and_plot(tmp_path):
    code = ps.main(["--trials", "1", "--levels", "15", "--methods", "lm-soft", "--meshes",
                    "builtin", "--size", "24", "-o", str(tmp_path)])
    assert code == 0
    data = json.loads((tmp_path / "pose_success.json").read_text())
    (row,) = data["rows"]
    assert row["mesh"] == "builtin" and row["level"] == "15" and row["renders"] > 0
    assert isinstance(row["success"], bool)
    assert "| builtin | lm-soft |" in (tmp_path / "pose_success.md").read_text()
    assert (tmp_path / "pose_success.png").stat().st_size > 1000


@pytest.mark.parametrize(("flag", "value"), [
    ("--meshes", "lmo"), ("--meshes", "lmox"), ("--meshes", "lmo1@"), ("--meshes", "lmo1@3"),
    ("--meshes", "lmo1@many"), ("--meshes", "cube"), ("--methods", "lm-soft+blur"),
    ("--methods", "magic+fade")])
def test_bad_mesh_and_method_names_are_refused(flag, value, capsys, tmp_path):
    with pytest.raises(SystemExit) as e:
        ps.main(["--trials", "0", flag, value, "-o", str(tmp_path)])
    assert e.value.code == 2
    assert flag in capsys.readouterr().err


def _run_file(path, rows, size=64, seed=0):
    path.write_text(json.dumps({"trials": len(rows), "size": size, "seed": seed, "rows": rows,
                                "seconds": 10.0, "devices": {"count": 1, "platform": "cpu"}}))
    return str(path)


def _row(level, seed, success, method="lm-soft", mesh="builtin"):
    return dict(mesh=mesh, level=level, method=method, seed=seed, success=success,
                rotation_deg=0.0 if success else 40.0, translation=0.0, renders=100 + seed,
                seconds=1.0, winner=None)


def test_merge_writes_the_outputs_of_several_runs(tmp_path, capsys):
    """`--merge`: two halves of a run (one trial in both) give one table, JSON and plot."""
    a = _run_file(tmp_path / "a.json", [_row("uniform", 4000, True), _row("30", 1000, True),
                                        _row("30", 1001, False)])
    b = _run_file(tmp_path / "b.json", [_row("30", 1001, False), _row("30", 1002, True),
                                        _row("uniform", 4001, False)], seed=2)
    out = tmp_path / "merged"
    assert ps.main(["--merge", a, b, "-o", str(out)]) == 0
    data = json.loads((out / "pose_success.json").read_text())
    assert [r["seed"] for r in data["rows"]] == [4000, 1000, 1001, 1002, 4001]
    assert data["levels"] == ["30", "uniform"] and data["trials"] == 3 and data["seed"] == 0
    assert data["seconds"] == 20.0 and data["devices"] == {"count": 1, "platform": "cpu"}
    table = (out / "pose_success.md").read_text()
    assert "| builtin | lm-soft | 67 % (3) | 50 % (2) | 1102 |" in table, table
    # under it, per cell: the Clopper–Pearson interval (scipy's beta quantiles: 2 of 3 ->
    # 9.4–99.2 %), the failures' final errors, the medians
    assert ("- builtin lm-soft 30: 2/3, 95 % Clopper–Pearson 9–99 %; failures end 40–40° "
            "away; median 1101 renders, 1 s per fit") in table, table
    assert (out / "pose_success.png").stat().st_size > 1000
    assert "67 % (3)" in capsys.readouterr().out


@pytest.mark.parametrize("case, message", [
    ("differs", "differs from an earlier file's"), ("size", "different image sizes"),
    ("missing", "not a pose_success.json"), ("garbage", "not a pose_success.json")])
def test_merge_refuses_runs_that_do_not_fit_together(tmp_path, capsys, case, message):
    a = _run_file(tmp_path / "a.json", [_row("30", 1000, True)])
    b = tmp_path / "b.json"
    if case == "differs":
        _run_file(b, [_row("30", 1000, False)])
    elif case == "size":
        _run_file(b, [_row("30", 1001, True)], size=32)
    elif case == "garbage":
        b.write_text("{not json")
    with pytest.raises(SystemExit) as e:
        ps.main(["--merge", a, str(b), "-o", str(tmp_path / "out")])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "--merge" in err and message in err, err
    assert not (tmp_path / "out").exists()


def test_decimated_lmo_mesh_keeps_size_and_colours():
    """`lmo1@2000`: the ape decimated to 2,000 faces, centred, of the benchmark's diameter,
    its colours those of the nearest scan vertex (so in the scan's range) and unit normals."""
    full = ps.mesh("lmo1")
    if full is None:
        pytest.skip(f"LM-O data absent ({ps.DATA})")
    small = ps.mesh("lmo1@2000")
    v = np.asarray(small.vertices, np.float64)
    assert abs(len(small.faces) - 2000) <= 20 and len(full.faces) > 10000
    np.testing.assert_allclose(np.linalg.norm(v, axis=1).max(), ps.DIAMETER / 2, rtol=1e-5)
    np.testing.assert_allclose((v.max(0) + v.min(0)) / 2, 0.0, atol=1e-6)
    c, c_full = np.asarray(small.colors), np.asarray(full.colors)
    assert c.shape == v.shape and c.min() >= c_full.min() and c.max() <= c_full.max()
    np.testing.assert_allclose(c.mean(0), c_full.mean(0), atol=0.05)
    np.testing.assert_allclose(np.linalg.norm(np.asarray(small.normals), axis=1), 1.0,
                               rtol=1e-5)


def test_each_method_fits_as_documented(monkeypatch):
    """`run_trial`'s methods reach `fitting.fit` with their documented configuration (the fit
    itself stubbed: it returns the target pose after 5 steps): σ annealing and the pyramid
    where the method says so, the starts of the multi-starts, and the render count."""
    import dataclasses
    import types

    from scipy.spatial.transform import Rotation

    import diffrast as dr

    calls = {}

    def fake_fit(initial, targets, free, solver, **kw):
        calls[method] = dict(kw, target=targets[0])
        keep = np.atleast_1d(kw.get("keep", 1))
        finalists = tuple(ft.Finalist(i, 0.0, 5, "converged") for i in range(keep[-1]))
        count = len(kw.get("starts", ()))
        # each round's losses: the survivors of the round before (and the first start)
        rounds = [np.zeros(count)] + [np.where(np.arange(count) < k + kw["keep_first"], 0.0,
                                               np.nan) for k in keep[:-1]]
        return types.SimpleNamespace(scene=dataclasses.replace(initial, model=target_pose),
                                     steps=5, finalists=finalists if count else (),
                                     round_losses=tuple(rounds) if count else (),
                                     winner=0 if count else None)

    monkeypatch.setattr(ft, "fit", fake_fit)
    scene = ps.scene_for(ps.mesh("builtin"), 16)
    target_pose, initial_pose = ps.trial_poses("30", 0)
    renders = {}
    for method in ps.METHODS + tuple(m + "+fade" for m in ps.METHODS):
        ok, deg, dist, renders[method], _, winner = ps.run_trial(scene, target_pose,
                                                                 initial_pose, method)
        assert ok and deg < 1e-3 and dist < 1e-6, method
        assert winner == (0 if method.startswith("multistart") else None), method
    for bad in ("lm-magic", "lm-soft+blur"):
        with pytest.raises(ValueError, match="unknown method"):
            ps.run_trial(scene, target_pose, initial_pose, bad)
    # +fade: every loss fades, and so does the target (below half coverage it differs).
    plain, faded = calls["lm-soft"]["target"], calls["lm-soft+fade"]["target"]
    np.testing.assert_array_equal(plain.mask, faded.mask)
    np.testing.assert_allclose(faded.rgb, ft.losses.fade_to_background(
        plain.rgb, plain.mask, dr.RenderSettings().background), atol=1e-12)
    assert float(np.abs(np.asarray(faded.rgb) - np.asarray(plain.rgb)).max()) > 1e-3
    assert all(kw["loss"].fade == m.endswith("+fade") for m, kw in calls.items())
    calls = {m: kw for m, kw in calls.items() if not m.endswith("+fade")}
    pyramid = {m: kw["loss"].pyramid_levels for m, kw in calls.items()}
    annealed = {m for m, kw in calls.items() if kw.get("schedule")}
    multi = {"multistart", "multistart24", "multistart24-keep3", "multistart60-keep3",
             "multistart60-keep3-s4", "multistart240-keep3-s4", "multistart240-keep3-first-s4",
             "multistart240-r24-keep3-first-s4"}
    assert annealed == {"lm-anneal", "lm-sigma", "adam"} | multi
    assert {m for m, n in pyramid.items() if n > 1} == {"lm-anneal", "lm-pyramid", "adam"} | multi
    assert calls["lm-hard"]["settings"].mode == "hard"
    assert len(calls["multistart"]["starts"]) == 8 and len(calls["multistart24"]["starts"]) == 24
    np.testing.assert_array_equal(calls["multistart24-keep3"]["starts"],
                                  calls["multistart24"]["starts"])
    ico = Rotation.from_rotvec(calls["multistart60-keep3"]["starts"][:, :3]).as_matrix()
    assert len({tuple(np.round(r, 6).ravel()) for r in ico}) == 60  # 60 distinct rotations
    np.testing.assert_array_equal(calls["multistart60-keep3-s4"]["starts"],
                                  calls["multistart60-keep3"]["starts"])
    spread = calls["multistart240-keep3-s4"]["starts"]  # the pose rotated, not moved
    np.testing.assert_array_equal(spread[:, :3], ft.starts.rotation_starts(240))
    assert spread.shape == (240, 6) and not spread[:, 3:].any()
    np.testing.assert_array_equal(calls["multistart240-keep3-first-s4"]["starts"], spread)
    np.testing.assert_array_equal(calls["multistart240-r24-keep3-first-s4"]["starts"], spread)
    assert {m: kw.get("keep") for m, kw in calls.items() if m in multi} == {
        "multistart": 1, "multistart24": 1, "multistart24-keep3": 3, "multistart60-keep3": 3,
        "multistart60-keep3-s4": 3, "multistart240-keep3-s4": 3,
        "multistart240-keep3-first-s4": 3, "multistart240-r24-keep3-first-s4": (24, 3)}
    assert {m for m, kw in calls.items() if kw.get("keep_first")} == {
        "multistart240-keep3-first-s4", "multistart240-r24-keep3-first-s4"}
    assert {m: kw.get("start_scale") for m, kw in calls.items() if m in multi} == {
        "multistart": 1, "multistart24": 1, "multistart24-keep3": 1, "multistart60-keep3": 1,
        "multistart60-keep3-s4": 4, "multistart240-keep3-s4": 4,
        "multistart240-keep3-first-s4": 4, "multistart240-r24-keep3-first-s4": (4, 2)}
    assert {m: kw["start_steps"] for m, kw in calls.items() if m in multi} == {
        m: (6, 6) if "-r24" in m else 6 for m in multi}
    assert renders["lm-soft"] == 35 and renders["adam"] == 15
    assert renders["multistart24"] == 35 + 24 * 6 * 7
    assert renders["multistart24-keep3"] == 3 * 35 + 24 * 6 * 7
    assert renders["multistart60-keep3"] == 3 * 35 + 60 * 6 * 7
    assert renders["multistart60-keep3-s4"] == renders["multistart60-keep3"]  # 16x smaller
    assert renders["multistart240-keep3-s4"] == 3 * 35 + 240 * 6 * 7
    # the second round: the 24 best and the first start, 6 steps each
    assert renders["multistart240-r24-keep3-first-s4"] == 3 * 35 + (240 + 25) * 6 * 7
    # each round's own step count: 2 steps for the 240, 5 for the 25
    options = pm.multistart_options
    monkeypatch.setattr(pm, "multistart_options",
                        lambda m: dict(options(m), start_steps=(2, 5)))
    method = "multistart240-r24-keep3-first-s4"
    _, count = pm.fit_pose(scene, target_pose, initial_pose, method)
    assert count == 3 * 35 + 240 * 2 * 7 + 25 * 5 * 7


def test_loss_jump_probe_compares_the_loss_with_its_linearisation(tmp_path, capsys):
    """`benchmarks.loss_jump` (the probe behind RESULTS.md's "the loss jumps"): on a tiny
    built-in trial its smallest step matches the gradient's prediction, it writes its JSON, and
    an unknown mesh is a one-line usage error."""
    from benchmarks import loss_jump

    out = tmp_path / "jump.json"
    assert loss_jump.main(["--mesh", "builtin", "--size", "16", "--seed", "1000",
                           "-o", str(out)]) == 0
    r = json.loads(out.read_text())
    assert [row["step"] for row in r["rows"]] == list(loss_jump.STEPS)
    first = r["rows"][0]
    assert first["linear"] < 0 and first["change"] == pytest.approx(first["linear"], rel=1e-2)
    assert len(r["pixels"]) == 4 and "largest gap" in capsys.readouterr().out
    with pytest.raises(SystemExit) as e:
        loss_jump.main(["--mesh", "cube"])
    assert e.value.code == 2 and "--meshes: unknown mesh" in capsys.readouterr().err
