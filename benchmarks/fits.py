"""The main job, timed: a 6-DoF pose fit and a light+material fit through the fitting package.

`fit_benchmarks` runs both fits with `fitting.fit(solver="lm")` as a user would (building the
scene from the default scene file, synthesising the targets, planning capacity, compiling), and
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
FITTING_API = ("SceneBase", "ParamSpace", "Objective", "fit", "render_views", "synthetic",
               "trace_count")


def fit_benchmarks(log=print, size: int = 128, steps: int | None = None) -> dict:
    """Time the pose fit and the light+material fit at `size`² (at most `steps` LM steps).

    The fits need the `fitting` package's `FITTING_API`; when it cannot be imported or lacks
    a name, the result is `{"error": ..., "fitting_package": ...}` and no fit runs.
    """
    steps = FIT_MAX_STEPS if steps is None else steps
    try:
        import fitting
    except Exception as exc:  # noqa: BLE001
        info = {"importable": False, "error": repr(exc), "missing": None, "used": False}
        return {"error": f"cannot import the fitting package: {exc!r}", "fitting_package": info}
    missing = [n for n in FITTING_API if not hasattr(fitting, n)]
    info = {"importable": True, "public_api": sorted(n for n in dir(fitting)
                                                     if not n.startswith("_")),
            "missing": missing, "used": not missing}
    if missing:
        return {"error": f"the fitting package lacks {missing}", "fitting_package": info}
    res = _fit_with_package(fitting, size, steps, log)
    res["fitting_package"] = info
    return res


def _fit_with_package(ft, size: int, steps: int, log) -> dict:
    import dataclasses

    from diffrast import scene_file as sf

    res = {}

    def run_fit(objective, y_init, **kw):
        t0 = time.perf_counter()
        result = ft.fit(objective, solver="lm", steps=steps, y0=y_init, uncertainty=False,
                        progress=False, frame_every=0, **kw)
        return result, time.perf_counter() - t0

    # --- pose: fitting.ParamSpace "pose" (SE(3), M = M0·exp(δ)), soft -----------------------
    try:
        t_start = time.perf_counter()
        traces0 = ft.trace_count()
        spec = sf.with_overrides(sf.default_scene(), width=size, height=size, mode="soft")
        spec = dataclasses.replace(spec, render=dataclasses.replace(
            spec.render, sigma=FIT_SOFT[0], gamma=FIT_SOFT[1]))
        base = ft.SceneBase.from_spec(spec)
        space = ft.ParamSpace.create(base, "pose")
        pose_true = np.asarray(base.pose)
        pose_init = ft.synthetic.perturb_pose(pose_true, FIT_POSE_DEGREES, shift=FIT_POSE_SHIFT)
        y_init = np.asarray(space.inverse({"pose": pose_init}))
        _, settings = sf.build_scene(spec)
        objective = ft.Objective.create(space, None, settings, pyramid_levels=3)
        targets = ft.render_views(objective, space.y0())
        objective = objective.with_targets(targets).replan(np.stack([space.y0(), y_init]))
        setup_s = time.perf_counter() - t_start
        result, fit_s = run_fit(objective, y_init, patience=4)
        wall = time.perf_counter() - t_start
        traces1 = ft.trace_count()
        result2, warm = run_fit(objective, y_init, patience=4)
        deg, dist = ft.synthetic.pose_error(np.asarray(space.values(result.y)["pose"]),
                                            pose_true)
        deg0, dist0 = ft.synthetic.pose_error(pose_init, pose_true)
        res["pose"] = {
            "what": f"fitting.fit(solver='lm') of ParamSpace 'pose' (6-DoF, M = M0·exp(δ)), "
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
            "capacity": objective.settings.capacity}
        log(f"  pose fit (fitting): {wall:.2f} s incl. compile, {warm:.2f} s warm, "
            f"{result.steps} steps, error {deg:.2g}° / {dist:.2g}")
    except Exception as exc:  # noqa: BLE001
        res["pose"] = {"error": f"{type(exc).__name__}: {exc}"[:2000],
                       "traceback": traceback.format_exc()[-3000:]}
        log(f"  pose fit failed: {exc!r}"[:300])

    # --- light + material: point-light position + ka, kd, ks, shininess, hard --------------
    try:
        t_start = time.perf_counter()
        spec = sf.with_overrides(sf.default_scene(), width=size, height=size, mode="hard")
        base = ft.SceneBase.from_spec(spec)
        space = ft.ParamSpace.create(base, "light[1].position,material")
        init = {"light[1].position": (2.0, 3.0, 4.0), "material.ka": 0.25,
                "material.kd": 0.45, "material.ks": 0.15, "material.shininess": 12.0}
        y_init = np.asarray(space.inverse(init))
        _, settings = sf.build_scene(spec)
        objective = ft.Objective.create(space, None, settings)
        targets = ft.render_views(objective, space.y0())
        objective = objective.with_targets(targets).replan(np.stack([space.y0(), y_init]))
        result, fit_s = run_fit(objective, y_init, patience=8)
        wall = time.perf_counter() - t_start
        _, warm = run_fit(objective, y_init, patience=8)
        truth = result.values(np.zeros(space.size))
        errs = {k: abs(v - truth[k]) / max(abs(truth[k]), 1e-12)
                for k, v in result.values().items()}
        res["light_material"] = {
            "what": f"fitting.fit(solver='lm') of 'light[1].position,material' (7 parameters), "
                    f"default scene at {size}², hard, max {steps} steps",
            "wall_s_including_compile": wall, "fit_s": fit_s, "warm_wall_s": warm,
            "steps": int(result.steps), "stopped": result.stopped,
            "result": str(result.result), "final_rel_errors": errs,
            "converged": bool(max(errs.values()) < 1e-3)}
        log(f"  light+material fit (fitting): {wall:.2f} s incl. compile, {warm:.2f} s warm, "
            f"{result.steps} steps")
    except Exception as exc:  # noqa: BLE001
        res["light_material"] = {"error": f"{type(exc).__name__}: {exc}"[:2000],
                                 "traceback": traceback.format_exc()[-3000:]}
        log(f"  light+material fit failed: {exc!r}"[:300])
    return res
