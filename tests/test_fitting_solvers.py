"""Every solver on a hard-mode light + material fit (float64, 32x32), and robust losses."""

import json

import jax.numpy as jnp
import numpy as np
import pytest

import diffrast as dr
import fitting as ft
from fitting.app.outputs import write_outputs
from fitting.app.scenes import scene_from_spec
from helpers import params_for
from diffrast import scene_file as sf

SIZE = 32
FREE = "light[1].position,material"


@pytest.fixture(scope="module")
def problem():
    spec = sf.with_overrides(sf.default_scene(), width=SIZE, height=SIZE, mode="hard")
    params, _, base = params_for(spec, FREE, dtype=jnp.float64)
    y_init = np.asarray(params.inverse({
        "lights[1].position": np.array([2.4, 4.6, 3.5]), "material.ka": 0.15,
        "material.kd": 0.55, "material.ks": 0.3, "material.shininess": 24.0}))
    settings = dr.RenderSettings(mode="hard", shading="phong")
    objective = ft.Objective.create(params, [np.zeros((SIZE, SIZE, 3))], settings,
                                    y=np.stack([params.y0(), y_init]))
    target = ft.synthesize(objective, None, params.y0())[0][..., :3]
    return params, objective.with_targets([target]), y_init, target


def test_lm_recovers_light_position_and_material_in_hard_mode(problem):
    params, objective, y_init, _ = problem
    result = ft.fit_objective(objective, steps=30, y0=y_init, patience=6,
                              loss_rtol=1e-16,
                    uncertainty=False, progress=False)
    got, true = result.values(), result.values(np.zeros(params.size))
    light = np.linalg.norm([got[f"lights[1].position[{i}]"] - true[f"lights[1].position[{i}]"]
                            for i in range(3)])
    assert light < 1e-3 * 1.9
    for k in ("material.ka", "material.kd", "material.ks", "material.shininess"):
        assert abs(got[k] - true[k]) < 0.01 * true[k], (k, got[k], true[k])


@pytest.mark.parametrize("solver, steps, factor", [
    ("gn", 8, 1e-4), *(pytest.param(*case, marks=pytest.mark.slow) for case in [
        ("dogleg", 10, 1e-4), ("bfgs", 25, 0.2), ("adam", 30, 0.5)])])
def test_every_solver_reduces_the_loss(problem, solver, steps, factor):
    _, objective, y_init, _ = problem
    result = ft.fit_objective(objective, solver=ft.make_solver(solver, learning_rate=0.05),
                              steps=steps, y0=y_init, patience=steps,
                    uncertainty=False, progress=False)
    assert result.solver == type(ft.make_solver(solver)).__name__
    assert np.isfinite(result.loss)
    assert result.loss < factor * result.initial_loss, result.losses


@pytest.mark.slow
def test_huber_resists_outliers(problem):
    params, objective, _, target = problem
    rng = np.random.default_rng(0)
    corrupted = np.array(target)
    bad = rng.random(corrupted.shape[:2]) < 0.03
    corrupted[bad] = rng.random((int(bad.sum()), 3))
    y0 = np.zeros(params.size)

    def error(obj):
        r = ft.fit_objective(obj, steps=12, patience=4, uncertainty=False,
                             progress=False)
        return max(abs(a - b) for a, b in zip(r.values().values(), r.values(y0).values()))

    huber = ft.Objective(objective.params, objective.with_targets([corrupted]).targets,
                         objective.settings, ft.LossConfig(robust="huber", robust_scale=0.02,
                                                           dtype=jnp.float64))
    assert error(huber) < 0.5 * error(objective.with_targets([corrupted]))


@pytest.mark.slow
def test_multistart_keeps_the_best_start(problem):
    params, objective, y_init, _ = problem
    rng = np.random.default_rng(0)
    starts = np.stack([y_init, np.zeros(params.size),
                       y_init + 0.05 * rng.standard_normal(params.size)])
    result = ft.fit_objective(objective, starts=starts, start_steps=2, steps=2, uncertainty=False,
                    progress=False)
    assert result.start_losses.shape == (3,)
    assert int(np.argmin(result.start_losses)) == 1  # the start at the truth wins
    assert result.loss <= result.start_losses.min() + 1e-12
    # the initial render is the user's y0 (zeros here), not the best start
    assert result.initial_loss == pytest.approx(0.0, abs=1e-20)


def test_keep_carries_the_best_starts_through_and_the_lowest_final_loss_wins(problem,
                                                                               monkeypatch,
                                                                               tmp_path):
    params, objective, y_init, target = problem
    rng = np.random.default_rng(1)
    starts = np.stack([y_init, y_init + 0.05 * rng.standard_normal(params.size),
                       np.zeros(params.size), y_init + 0.1 * rng.standard_normal(params.size)])
    real, calls = ft.fitter._run_stages, []

    def spoil_the_best_start(obj, solver, y, *args):
        # The best start continues from a poor point, so the runner-up must win.
        calls.append(np.asarray(y))
        return real(obj, solver, y_init if len(calls) == 1 else y, *args)

    monkeypatch.setattr(ft.fitter, "_run_stages", spoil_the_best_start)
    result = ft.fit_objective(objective, starts=starts, start_steps=1, keep=3, steps=2,
                              patience=2, uncertainty=False, progress=False)
    order = np.argsort(result.start_losses)
    assert [f.start for f in result.finalists] == order[:3].tolist()
    assert len(calls) == 3
    losses = [f.loss for f in result.finalists]
    assert losses[0] > min(losses[1:])  # spoiled
    best = int(np.argmin(losses))
    assert best != 0 and result.loss == losses[best]
    assert result.winner == best
    assert result.steps == result.finalists[best].steps
    # the history is the winner's: it starts at the winner's start point and loss
    assert result.losses[0] == pytest.approx(result.start_losses[order[best]], rel=1e-9)
    assert result.loss <= min(result.losses)
    # result.json (the CLI's) records the finalists
    written = json.loads(write_outputs(tmp_path, result, [target])["result"].read_text())
    assert [(f["start"], f["steps"]) for f in written["multistart_finalists"]] == [
        (f.start, f.steps) for f in result.finalists]
    assert written["multistart_finalists"][best]["loss"] == pytest.approx(result.loss)
    # keep=1 (the default): one finalist, the best start
    single = ft.fit_objective(objective, starts=starts, start_steps=1, steps=1,
                              uncertainty=False, progress=False)
    assert [f.start for f in single.finalists] == [int(order[0])] and single.winner == 0
    # keep_first: the first start (the initial guess) carried through too, last, when it is
    # not among the `keep` best; here the first is the worst start, and the best wins.
    worst_first = starts[order[::-1]]
    both = ft.fit_objective(objective, starts=worst_first, start_steps=1, steps=1,
                            keep_first=True, uncertainty=False, progress=False)
    assert [f.start for f in both.finalists] == [len(starts) - 1, 0]
    assert both.start_losses[0] == max(both.start_losses)
    assert both.loss == min(f.loss for f in both.finalists)
    kept = ft.fit_objective(objective, starts=starts[order], start_steps=1, steps=1,
                            keep_first=True, uncertainty=False, progress=False)
    assert [f.start for f in kept.finalists] == [0]  # the first is the best: no duplicate


def test_rounds_run_the_survivors_on_and_keep_the_best(problem, monkeypatch, tmp_path):
    """`start_steps=(1, 1), start_scale=(1, 2), keep=(2, 1)`: all four starts one step at full
    size, the two best one more step on the 2× coarser grid from where they stopped, the best
    of those the finalist; `keep_first` carries the first start through every round."""
    params, objective, y_init, target = problem
    rng = np.random.default_rng(1)
    starts = np.stack([y_init, y_init + 0.05 * rng.standard_normal(params.size),
                       np.zeros(params.size), y_init + 0.1 * rng.standard_normal(params.size)])
    calls, real = [], ft.driver.run_batch
    planned_at = {"downscaled": [], "replan": []}
    real_downscaled, real_replan = ft.Objective.downscaled, ft.Objective.replan

    def downscaled(self, factor, *, margin=1.25, y=None):
        planned_at["downscaled"].append(np.asarray(y))
        return real_downscaled(self, factor, margin=margin, y=y)

    def replan(self, ys, margin=1.25, *, grow_only=False):
        if grow_only:  # the fit's own planning (a downscaled objective's is not)
            planned_at["replan"].append(np.asarray(ys))
        return real_replan(self, ys, margin, grow_only=grow_only)

    monkeypatch.setattr(ft.Objective, "downscaled", downscaled)
    monkeypatch.setattr(ft.Objective, "replan", replan)

    def spy(obj, solver, ys, **kw):
        out = real(obj, solver, ys, **kw)
        calls.append((obj.params.view_cameras()[0].width, np.asarray(ys), kw["max_steps"],
                      out))
        return out

    monkeypatch.setattr(ft.driver, "run_batch", spy)
    options = dict(starts=starts, start_steps=(1, 1), start_scale=(1, 2), steps=1,
                   uncertainty=False, progress=False)
    result = ft.fit_objective(objective, keep=(2, 1), **options)
    (w1, ys1, n1, b1), (w2, ys2, n2, b2) = calls
    assert (w1, n1, w2, n2) == (SIZE, 1, SIZE // 2, 1)
    np.testing.assert_array_equal(ys1, starts)
    best2 = np.argsort(b1.loss)[:2]
    np.testing.assert_array_equal(ys2, np.asarray(b1.y)[best2])  # on from where they stopped
    np.testing.assert_array_equal(result.start_losses, b1.loss)
    first, second = result.round_losses
    np.testing.assert_array_equal(first, result.start_losses)
    assert np.isnan(second).sum() == 2 and np.all(np.isfinite(second[best2]))
    np.testing.assert_array_equal(second[best2], b2.loss)
    assert [f.start for f in result.finalists] == [int(best2[np.argmin(b2.loss)])]
    # each round's capacity is planned at its own points (the coarse round at its 2
    # survivors, not at all 4 starts), the finalists' at theirs
    assert [np.asarray(a).shape[0] for a in planned_at["downscaled"]] == [2]
    np.testing.assert_array_equal(planned_at["downscaled"][0], ys2)
    assert [np.atleast_2d(a).shape[0] for a in planned_at["replan"]] == [4, 1]
    np.testing.assert_array_equal(planned_at["replan"][0], starts)
    np.testing.assert_array_equal(planned_at["replan"][1][0],
                                  np.asarray(b2.y)[np.argmin(b2.loss)])
    # result.json (the CLI's): every round's losses, null where a start did not take part
    written = json.loads(write_outputs(tmp_path, result, [target])["result"].read_text())
    rounds = written["multistart_round_losses"]
    assert rounds[0] == pytest.approx(first.tolist(), rel=1e-12)
    assert [v is None for v in rounds[1]] == np.isnan(second).tolist()
    # keep_first: the first start is the worst here; it survives both rounds, last
    calls.clear()
    order = np.argsort(b1.loss)
    kept = ft.fit_objective(objective, keep=(2, 1), keep_first=True,
                            **{**options, "starts": starts[order[::-1]]})
    assert len(calls[1][1]) == 3 and len(kept.finalists) == 2
    assert kept.finalists[-1].start == 0 and np.isfinite(kept.round_losses[1][0])


@pytest.mark.parametrize("options, message", [
    (dict(start_steps=(1, 1), keep=(2, 1, 1)),
     "must have the same length; got start_steps 2, keep 3"),
    (dict(start_steps=(1, 0), keep=(2, 1)), r"start_steps=...\) must be a positive int"),
    (dict(keep=()), r"keep=...\) must be a positive int \(or a non-empty tuple"),
    (dict(start_steps=(1, 1), keep=(2, 3)),
     "round 2 would keep 3 of the 2 starts round 1 kept"),
    (dict(keep=(5, 1), start_steps=(1, 1)), r"keep=\(5, 1\)\) needs at least 5 starts; got 4"),
    (dict(starts=None, start_steps=(1, 1)), "gives 2 multi-start rounds: they need starts")])
def test_rounds_are_validated(problem, options, message):
    _, objective, _, _ = problem
    with pytest.raises(ValueError, match=message):
        ft.fit_objective(objective, **{"starts": 4, "steps": 1, "progress": False, **options})


@pytest.mark.parametrize("keep, starts, message", [
    (0, 2, "must be a positive int"), (True, 2, "must be a positive int"),
    (3, 2, r"keep=3\) needs at least 3 starts; got 2"), (2, None, "got none")])
def test_keep_is_validated(problem, keep, starts, message):
    _, objective, _, _ = problem
    with pytest.raises(ValueError, match=message):
        ft.fit_objective(objective, starts=starts, keep=keep, steps=1, progress=False)


def test_keep_first_needs_starts(problem):
    _, objective, _, _ = problem  # (a non-bool is refused by the annotation, or a ValueError)
    with pytest.raises(ValueError, match=r"fit\(keep_first=True\) keeps a multi-start's "
                                         r"first start: it needs starts"):
        ft.fit_objective(objective, keep_first=True, steps=1, progress=False)


def test_start_scale_runs_the_first_steps_on_a_coarser_grid(problem, monkeypatch):
    """`start_scale=2`: the starts' first steps see 16² block means of the 32² target through
    cameras downscaled by 2; the finalist continues at full size; the start at the truth
    still wins."""
    params, objective, y_init, target = problem
    seen, real = {}, ft.driver.run_batch

    def spy(obj, *args, **kw):
        seen["batch"] = obj
        return real(obj, *args, **kw)

    monkeypatch.setattr(ft.driver, "run_batch", spy)
    starts = np.stack([y_init, np.zeros(params.size)])
    result = ft.fit_objective(objective, starts=starts, start_steps=2, steps=2,
                              start_scale=2, uncertainty=False, progress=False)
    coarse = seen["batch"]
    means = np.asarray(target).reshape(16, 2, 16, 2, 3).mean(axis=(1, 3))  # numpy's block means
    np.testing.assert_allclose(coarse.targets[0].rgb, means, atol=1e-15)
    assert [(c.width, c.height) for c in coarse.params.view_cameras()] == [(16, 16)]
    assert coarse.settings.capacity <= objective.settings.capacity  # planned for 16²
    assert int(np.argmin(result.start_losses)) == 1
    assert [r.shape for r in result.renders] == [(SIZE, SIZE, 3)]  # the finalist: full size
    assert result.loss <= 1e-20


def test_downscaled_objective_keeps_the_loss_but_the_pyramid_levels(problem):
    """`Objective.downscaled`: block-mean masks, quantisation dropped, the pyramid's coarsest
    level kept (levels lowered by log2 of the factor, at least 1), every other loss field
    equal."""
    import dataclasses

    params, objective, _, target = problem
    mask = (np.arange(SIZE * SIZE).reshape(SIZE, SIZE) % 3 == 0).astype(float)
    loss = ft.LossConfig(0.7, 0.3, pyramid_levels=3, robust="huber", robust_scale=0.05,
                         fade=True, dtype=jnp.float64)
    quantised = ft.Target(np.round(np.asarray(target) * 255).astype(np.uint8), mask)
    obj = ft.Objective(params, [quantised], objective.settings, loss)
    for factor, levels in ((2, 2), (4, 1), (8, 1)):
        small = obj.downscaled(factor)
        n = SIZE // factor
        want = mask.reshape(n, factor, n, factor).mean(axis=(1, 3))
        np.testing.assert_allclose(small.targets[0].mask, want, atol=1e-15)
        assert float(small.targets[0].step) == 0.0 and float(obj.targets[0].step) > 0
        assert small.loss.pyramid_levels == levels
        for f in dataclasses.fields(ft.LossConfig):
            if f.name != "pyramid_levels":
                assert np.all(np.asarray(getattr(small.loss, f.name))
                              == np.asarray(getattr(loss, f.name))), f.name
        assert small.num_residuals == 3 * sum((-(-n // 2**k)) ** 2 for k in range(levels)) \
            + n * n


@pytest.mark.parametrize("scale, starts, message", [
    (0, 2, "must be a positive int"), (True, 2, "must be a positive int"),
    (3, 2, "32x32 is not divisible by 3"), (2, None, "needs starts")])
def test_start_scale_is_validated(problem, scale, starts, message):
    _, objective, _, _ = problem
    with pytest.raises(ValueError, match=message):
        ft.fit_objective(objective, starts=starts, start_scale=scale, steps=1, progress=False)


@pytest.mark.slow
def test_random_starts_are_seeded(problem):
    _, objective, y_init, _ = problem
    a = ft.fit_objective(objective, starts=2, seed=5, start_steps=1, steps=1, y0=y_init,
               uncertainty=False, progress=False)
    b = ft.fit_objective(objective, starts=2, seed=5, start_steps=1, steps=1, y0=y_init,
               uncertainty=False, progress=False)
    np.testing.assert_array_equal(a.start_losses, b.start_losses)


def test_solver_names_are_validated():
    with pytest.raises(ValueError, match="solver must be one of"):
        ft.make_solver("newton")
    with pytest.raises(ValueError, match="learning_rate"):
        ft.make_solver("adam", learning_rate=0.0)


@pytest.mark.slow
def test_per_vertex_colours_with_adam(tmp_path):
    spec = sf.SceneSpec(mesh=sf.MeshSpec(builtin="icosphere", subdivisions=1),
                        camera=sf.CameraSpec(eye=(0.0, 0.5, 3.0), width=20, height=20),
                        render=sf.RenderSpec(mode="hard", shading="gouraud"))
    params, _, base = params_for(spec, "colors", dtype=jnp.float64)
    assert params.size == 3 * base.mesh.vertices.shape[0]
    rng = np.random.default_rng(0)
    y_true = rng.standard_normal(params.size)
    objective = ft.Objective.create(params, [np.zeros((20, 20, 3))],
                                    scene_from_spec(spec, dtype=jnp.float64)[1])
    target = ft.synthesize(objective, ft.make_solver("adam", learning_rate=0.1), y_true)[0][..., :3]
    objective = objective.with_targets([target])
    result = ft.fit_objective(objective, solver=ft.make_solver("adam", learning_rate=0.1),
                              steps=60, patience=60,
                    uncertainty=False, progress=False)
    assert result.loss < 0.1 * result.initial_loss
    paths = write_outputs(tmp_path, result, [target], spec=spec)
    fitted = sf.load_scene_file(paths["scene"])
    assert fitted.mesh.path is not None and fitted.mesh.path.endswith("fitted_mesh.ply")
    mesh = dr.load_mesh(fitted.mesh.path)
    assert mesh.colors is not None and mesh.vertices.shape == base.mesh.vertices.shape
