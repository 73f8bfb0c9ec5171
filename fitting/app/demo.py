"""`diffrast demo`: recover a known pose, light and material of the built-in object.

The target is the built-in default scene (`diffrast.scene_file.default_scene`: the asymmetric
`default_object`, an ambient and a point light, Phong shading) rendered at 64x64 in soft
mode. The initial guess perturbs all three groups — the pose by an 18° rotation and a
translation of 10 % of the object's size, the point light moved by about a metre, every
material coefficient changed — and Levenberg–Marquardt fits 13 parameters back (pose 6,
light position 3, ka/kd/ks/shininess 4) from the RGBA target (colour, silhouette weight 0.1,
a 3-level Gaussian pyramid of the colour residuals). `run_demo` returns the fit and a table
of true / initial / recovered / error, and writes the usual fit outputs plus `target.png`
and `initial.toml` (the perturbed scene: `diffrast fit initial.toml --target target.png
--free pose,light[1].position,material` repeats the fit from the files).

The fit goes through `fitting.Objective` rather than `fitting.fit` for one reason: the
target is rendered by the solver's own compiled step (`fitting.synthesize`), which saves
compiling a separate render.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import jax.numpy as jnp
import numpy as np

import diffrast as dr
import fitting as ft
from diffrast import scene_file as sf

from .free import parse_free
from .outputs import write_outputs
from .scenes import scene_from_spec

__all__ = ["DEMO_FREE", "demo_specs", "run_demo", "format_table"]

DEMO_FREE = "pose,light[1].position,material"
SIZE = 64
SIGMA, GAMMA = 1e-4, 1e-3
PYRAMID, SILHOUETTE_WEIGHT = 3, 0.1
ROTATION_DEG = 18.0
ROTATION_AXIS = (0.6, -0.5, 0.62)
TRANSLATION_FRACTION = 0.10
LIGHT_INITIAL = (2.0, 4.5, 3.8)
MATERIAL_INITIAL = dict(ka=0.2, kd=0.5, ks=0.25, shininess=16.0)
OBJECT_SIZE = 1.9  # diameter of the default object (its farthest vertex is at 0.95)


def demo_specs(size: int = SIZE) -> tuple[sf.SceneSpec, sf.SceneSpec]:
    """`(true, initial)` scene specs of the demo (see the module docstring)."""
    true = sf.with_overrides(sf.default_scene(), width=size, height=size, mode="soft")
    true = dataclasses.replace(true, render=dataclasses.replace(true.render, sigma=SIGMA,
                                                                gamma=GAMMA))
    axis = np.asarray(ROTATION_AXIS) / np.linalg.norm(ROTATION_AXIS)
    shift = TRANSLATION_FRACTION * OBJECT_SIZE * np.array([0.7, -0.5, 0.5]) / math.sqrt(0.99)
    lights = list(true.lights)
    lights[1] = dataclasses.replace(lights[1], position=LIGHT_INITIAL)
    initial = dataclasses.replace(
        true,
        transform=sf.TransformSpec(rotation=(*axis.tolist(), ROTATION_DEG),
                                   translation=tuple(shift.tolist())),
        lights=tuple(lights),
        material=dataclasses.replace(true.material, **MATERIAL_INITIAL))
    return true, initial


def format_table(result: ft.FitResult, y_true) -> tuple[str, dict]:
    """The true / initial / recovered / error table, and a summary of the errors: rotation
    (degrees, geodesic), translation (% of the object size), light position (world units),
    material (largest relative error)."""
    true, init, fitted = result.values(y_true), result.initial_values(), result.values()
    se = result.stderr()
    lines = [f"{'parameter':<33} {'true':>10} {'initial':>10} {'recovered':>11} {'error':>9} "
             f"{'std err':>8}"]
    for lab in fitted:
        err = fitted[lab] - true[lab]
        s = se.get(lab, float("nan"))
        t = 0.0 if abs(true[lab]) < 1e-6 else true[lab]  # float32 round-off of zeros
        lines.append(f"{lab:<33} {t:>10.5g} {init[lab]:>10.5g} {fitted[lab]:>11.6g} "
                     f"{err:>9.1e} {s:>8.1e}")
    params = result.params
    v_fit = params.values(jnp.asarray(result.y, params.dtype))
    v_true = params.values(jnp.asarray(y_true, params.dtype))
    rot_err, t_err = ft.synthetic.pose_error(v_fit["model"], v_true["model"])
    light_err = float(np.linalg.norm(np.asarray(v_fit["lights[1].position"])
                                     - np.asarray(v_true["lights[1].position"])))
    mat_err = max(abs(fitted[k] - true[k]) / abs(true[k]) for k in
                  ("material.ka", "material.kd", "material.ks", "material.shininess"))
    summary = {"rotation_error_deg": rot_err,
               "translation_error_percent_of_size": 100 * t_err / OBJECT_SIZE,
               "light_position_error": light_err, "material_max_relative_error": mat_err}
    lines.append("")
    lines.append(f"rotation error {rot_err:.2e} deg, translation error "
                 f"{100 * t_err / OBJECT_SIZE:.2e} % of the object size, light position error "
                 f"{light_err:.2e}, material max relative error {mat_err:.2e}")
    return "\n".join(lines), summary


def run_demo(folder="diffrast-demo", *, size: int = SIZE, steps: int = 30,
             progress: bool | None = None) -> tuple[ft.FitResult, str, dict]:
    """Run the demo and write its outputs to `folder`; returns `(result, table, paths)`."""
    true, initial = demo_specs(size)
    scene, settings = scene_from_spec(initial)
    scene, free = parse_free(DEMO_FREE, scene)
    params = ft.Params.create(scene, free)
    y_true = np.asarray(params.inverse(params.read(scene_from_spec(true)[0])))
    objective = ft.Objective.create(params, None, settings, y=np.stack([y_true, params.y0()]),
                                    pyramid_levels=PYRAMID, silhouette_weight=SILHOUETTE_WEIGHT)
    solver = ft.make_solver("lm", rtol=1e-5, atol=1e-7)
    # The target comes out of the (compiled) solver step itself: no separate render compile.
    target = ft.synthesize(objective, solver, y_true)
    objective = objective.with_targets(target)
    result = ft.fit_objective(objective, solver=solver, steps=steps, patience=5,
                              loss_rtol=1e-9, progress=progress)
    table, summary = format_table(result, y_true)
    folder = Path(folder)
    with dr.interrupt.shielded():  # a Ctrl-C now must not lose the fitted values
        paths = write_outputs(folder, result, target, spec=initial, target_files=["target.png"],
                              extra={"demo": {"true_scene": true.to_dict(), "errors": summary,
                                              "true_values": result.values(y_true)}})
        dr.save_image(folder / "target.png", np.clip(target[0], 0, 1))
        sf.dump_scene_file(initial, folder / "initial.toml")
    paths["target"] = folder / "target.png"
    paths["initial_scene"] = folder / "initial.toml"
    return result, table, paths
