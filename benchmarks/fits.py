"""The main job, timed: a 6-DoF pose fit and a light+material fit through the fitting package.

`fit_benchmarks` runs both fits with `fitting.fit` as a user would (the scene from the
default scene file, targets rendered with `diffrast.render`, capacity planned inside), and
records the wall time including compilation, the warm time of a second fit of the same
objective, the trace counts and whether the fit converged.
"""

from __future__ import annotations

import math
import time
import traceback

import numpy as np

FIT_MAX_STEPS = 40

# The fitting package's own pose problem (examples/fit_pose.py), at the benchmark's size.
FIT_POSE_DEGREES = 20.0
FIT_POSE_SHIFT = (0.13, -0.09, 0.09)
FIT_SOFT = (3e-4, 1e-3)  # σ, γ of examples/fit_pose.py


def _compile_summary(records: list) -> dict:
    """Total XLA compile seconds, the solver step's (`_step`) and the largest program's."""
    total = sum(d for _, d in records)
    step = sum(d for n, d in records if n.strip("jit()") == "_step")
    name, longest = max(records, key=lambda r: r[1]) if records else ("-", 0.0)
    return {"compile_total_s": total, "step_compile_s": step, "longest_compile": [name, longest],
            "compiles": len(records)}


def fit_benchmarks(log=print, size: int = 128, steps: int | None = None) -> dict:
    """Time the pose fit and the light+material fit at `size`² (at most `steps` LM steps),
    through the public `fitting.fit` (scene, targets, `Free` selections, a solver object)."""
    import fitting

    steps = FIT_MAX_STEPS if steps is None else steps
    res = _fit_with_package(fitting, size, steps, log)
    try:
        res["jacobian"] = jacobian_strategies(size)
        j = res["jacobian"]
        log(f"  pose Jacobian at {size}²: jacfwd (vmap) {j['jacfwd_vmap']['min_s'] * 1e3:.0f} ms "
            f"(compile {j['jacfwd_vmap']['compile_s']:.1f} s), one jvp per column (map) "
            f"{j['columns_map']['min_s'] * 1e3:.0f} ms (compile "
            f"{j['columns_map']['compile_s']:.1f} s), residuals "
            f"{j['residuals']['min_s'] * 1e3:.0f} ms")
    except Exception as exc:  # noqa: BLE001 - recorded
        res["jacobian"] = _failure(exc, "Jacobian strategies", log)
    return res


def _failure(exc: Exception, what: str, log) -> dict:
    log(f"  {what} failed: {exc!r}"[:300])
    return {"error": f"{type(exc).__name__}: {exc}"[:2000],
            "traceback": traceback.format_exc()[-3000:]}


def _target(dr, ft, scene, settings):
    out = dr.render(scene, settings)
    return ft.Target(out.rgb, mask=out.alpha)


def pose_problem(size: int) -> dict:
    """The pose fit's inputs: the default scene at `size`² in soft mode, its render as the
    target, the model matrix perturbed by `FIT_POSE_DEGREES` and `FIT_POSE_SHIFT`."""
    import dataclasses

    import jax.numpy as jnp

    import diffrast as dr
    import fitting as ft
    from diffrast import scene_file as sf
    from fitting.app.scenes import scene_from_spec

    spec = sf.with_overrides(sf.default_scene(), width=size, height=size, mode="soft")
    spec = dataclasses.replace(spec, render=dataclasses.replace(
        spec.render, sigma=FIT_SOFT[0], gamma=FIT_SOFT[1]))
    scene, settings = scene_from_spec(spec)
    pose_true = np.asarray(scene.model)
    pose_init = ft.synthetic.perturb_pose(pose_true, FIT_POSE_DEGREES, shift=FIT_POSE_SHIFT)
    initial = dataclasses.replace(scene, model=jnp.asarray(pose_init, scene.model.dtype))
    return {"initial": initial, "targets": [_target(dr, ft, scene, settings)],
            "settings": settings, "pose_true": pose_true, "pose_init": pose_init}


def run_pose_fit(problem: dict, steps: int = FIT_MAX_STEPS):
    """`(result, rotation error °, translation error)` of the pose fit of `problem`."""
    import fitting as ft

    result = ft.fit(problem["initial"], problem["targets"], ft.Free(lambda s: s.model, ft.Rigid),
                    ft.make_solver("lm"), settings=problem["settings"], steps=steps,
                    loss=ft.LossConfig(pyramid_levels=3), patience=4, uncertainty=False,
                    progress=False, frame_every=0)
    deg, dist = ft.synthetic.pose_error(np.asarray(result.scene.model), problem["pose_true"])
    return result, deg, dist


def jacobian_strategies(size: int = 128, repeats: int = 5) -> dict:
    """Compile and run time of the pose fit's Jacobian (`[m 6]`, forward mode) two ways:
    `jax.jacfwd` (a `vmap` over the basis) and `fitting.objective.jacobian_columns` (one `jvp`
    per column, `jax.lax.map`; what the fits use on CPU)."""
    import jax

    import fitting as ft
    from fitting.objective import jacobian_columns, residual_fn

    from .harness import compile_fn, time_compiled

    problem = pose_problem(size)
    params = ft.Params.create(problem["initial"], ft.Free(lambda s: s.model, ft.Rigid))
    objective = ft.Objective.create(params, problem["targets"], problem["settings"],
                                    pyramid_levels=3)
    y = params.y0()

    def residuals(y):
        return residual_fn(y, objective)[0]

    out = {}
    for name, fn in (("jacfwd_vmap", jax.jacfwd(residuals)),
                     ("columns_map", lambda y: jacobian_columns(
                         lambda y: residual_fn(y, objective), y)[1]),
                     ("residuals", residuals)):
        compiled, comp = compile_fn(fn, (y,))
        t, _ = time_compiled(compiled, (y,), repeats)
        out[name] = {"compile_s": comp["compile_s"], "min_s": t["min_s"],
                     "median_s": t["median_s"]}
    return out


def _fit_with_package(ft, size: int, steps: int, log) -> dict:
    import dataclasses

    import jax.numpy as jnp

    import diffrast as dr
    from diffrast import scene_file as sf
    from fitting.app.scenes import scene_from_spec

    from .harness import COMPILE_EVENT, jax_events

    res = {}

    def run_fit(scene, targets, free, settings, **kw):
        t0 = time.perf_counter()
        result = ft.fit(scene, targets, free, ft.make_solver("lm"), settings=settings,
                        steps=steps, uncertainty=False, progress=False, frame_every=0, **kw)
        return result, time.perf_counter() - t0

    # --- pose: ft.Free(model, Rigid) (SE(3), M = P0·exp(δ)·S), soft ---------------------------
    try:
        t_start = time.perf_counter()
        traces0 = ft.trace_count()
        problem = pose_problem(size)
        setup_s = time.perf_counter() - t_start
        t_fit = time.perf_counter()
        with jax_events() as events:
            result, deg, dist = run_pose_fit(problem, steps)
        fit_s = time.perf_counter() - t_fit
        compiles = _compile_summary([(n, d) for e, n, d in events if e == COMPILE_EVENT])
        wall = time.perf_counter() - t_start
        traces1 = ft.trace_count()
        t_warm = time.perf_counter()
        result2, _, _ = run_pose_fit(problem, steps)
        warm = time.perf_counter() - t_warm
        deg0, dist0 = ft.synthetic.pose_error(problem["pose_init"], problem["pose_true"])
        res["pose"] = {
            "what": f"fitting.fit(LM) of Free(model, Rigid) (6-DoF on SE(3)), "
                    f"default scene at {size}², soft σ={FIT_SOFT[0]:g} γ={FIT_SOFT[1]:g}, "
                    f"pyramid 3, start {FIT_POSE_DEGREES:g}° + shift {FIT_POSE_SHIFT}, "
                    f"max {steps} steps (examples/fit_pose.py's problem)",
            "wall_s_including_compile": wall, "setup_s": setup_s, "fit_s": fit_s,
            "warm_wall_s": warm, "steps": int(result.steps),
            "warm_s_per_step": warm / max(int(result2.steps), 1),
            "stopped": result.stopped, "result": str(result.result),
            "traces_first_fit": traces1 - traces0,
            "traces_warm_fit": ft.trace_count() - traces1,
            "initial_rotation_error_deg": deg0, "initial_translation_error": dist0,
            "final_rotation_error_deg": deg, "final_translation_error": dist,
            "final_rotation_error_rad": math.radians(deg),
            "converged": bool(deg < 1.0 and dist < 0.01),
            "capacity": result.objective.settings.capacity, **compiles}
        log(f"  pose fit (fitting): {wall:.2f} s incl. compile, {warm:.2f} s warm, "
            f"{result.steps} steps, error {deg:.2g}° / {dist:.2g}; LM step compile "
            f"{compiles['step_compile_s']:.2f} s of {compiles['compile_total_s']:.2f} s")
    except Exception as exc:  # noqa: BLE001 - recorded, the other fit still runs
        res["pose"] = _failure(exc, "pose fit", log)

    # --- light + material: point-light position + ka, kd, ks, shininess, hard --------------
    try:
        t_start = time.perf_counter()
        spec = sf.with_overrides(sf.default_scene(), width=size, height=size, mode="hard")
        scene, settings = scene_from_spec(spec)
        targets = [_target(dr, ft, scene, settings)]
        light = dataclasses.replace(scene.lights[1], position=jnp.array([2.0, 3.0, 4.0]))
        material = dataclasses.replace(scene.material, ka=0.25, kd=0.45, ks=0.15,
                                       shininess=12.0)
        initial = dataclasses.replace(scene, lights=(scene.lights[0], light),
                                      material=material)
        free = [ft.Free(lambda s: s.lights[1].position)] + [
            ft.Free(lambda s, f=f: getattr(s.material, f), ft.Logit) for f in ("ka", "kd", "ks")
        ] + [ft.Free(lambda s: s.material.shininess, ft.LogScale)]
        result, fit_s = run_fit(initial, targets, free, settings, patience=8)
        wall = time.perf_counter() - t_start
        _, warm = run_fit(initial, targets, free, settings, patience=8)
        truth = result.params.read(scene)
        errs = {k: float(np.max(np.abs(np.asarray(e.value) - np.asarray(truth[k]))
                                / np.maximum(np.abs(np.asarray(truth[k])), 1e-12)))
                for k, e in result.estimates.items()}
        res["light_material"] = {
            "what": f"fitting.fit(LM) of lights[1].position + material ka, kd, ks, shininess "
                    f"(7 parameters), default scene at {size}², hard, max {steps} steps",
            "wall_s_including_compile": wall, "fit_s": fit_s, "warm_wall_s": warm,
            "steps": int(result.steps), "stopped": result.stopped,
            "result": str(result.result), "final_rel_errors": errs,
            "converged": bool(max(errs.values()) < 1e-3)}
        log(f"  light+material fit (fitting): {wall:.2f} s incl. compile, {warm:.2f} s warm, "
            f"{result.steps} steps")
    except Exception as exc:  # noqa: BLE001 - recorded
        res["light_material"] = _failure(exc, "light+material fit", log)
    return res
