"""Recover the pose of the built-in asymmetric object from one rendered image.

The target is the default object at a known pose; the initial guess is rotated by 20° and
moved by 10 % of the object's size. Only the pose is free (6 parameters on SE(3),
M = M0·exp(δ)); soft rendering gives the silhouette gradients, Levenberg–Marquardt fits.

    python examples/fit_pose.py [--quick] [-o OUTDIR] [--starts K]
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np

import fitting as ft
from diffrast import scene_file as sf


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small image, few steps")
    parser.add_argument("-o", "--output", default="examples-out/fit_pose", help="output folder")
    parser.add_argument("--starts", type=int, default=1, help="multi-start: K starts run together")
    args = parser.parse_args(argv)
    start = time.perf_counter()
    size, steps = (32, 15) if args.quick else (64, 40)

    true = sf.with_overrides(sf.default_scene(), width=size, height=size, mode="soft")
    true = dataclasses.replace(true, render=dataclasses.replace(true.render, sigma=3e-4,
                                                                gamma=1e-3))
    base = ft.SceneBase.from_spec(true)
    space = ft.ParamSpace.create(base, "pose")
    pose_true = np.asarray(base.pose)
    pose_init = ft.synthetic.perturb_pose(pose_true, 20.0, shift=(0.13, -0.09, 0.09))
    y_init = np.asarray(space.inverse({"pose": pose_init}))

    settings = ft.settings_from_spec(true)
    # Plan the fragment capacity for both ends, render the target (the truth is the base
    # scene, y = 0) through the solver's own compiled step, then fit from y_init.
    objective = ft.Objective.create(space, None, settings, y=np.stack([space.y0(), y_init]),
                                    pyramid_levels=3)
    targets = ft.synthesize(objective, "lm", space.y0())
    objective = objective.with_targets(targets)
    result = ft.fit(objective, solver="lm", steps=steps, y0=y_init, patience=4,
                    starts=args.starts if args.starts > 1 else None, spread=0.05,
                    uncertainty=not args.quick)

    fitted = np.asarray(space.values(result.y)["pose"])
    deg, dist = ft.synthetic.pose_error(fitted, pose_true)
    deg0, dist0 = ft.synthetic.pose_error(pose_init, pose_true)
    print(f"initial error: {deg0:.2f} deg, {dist0:.4f} units; fitted: {deg:.2e} deg, "
          f"{dist:.2e} units ({100 * dist / 1.9:.2e} % of the object size)")
    print(f"{result.steps} steps ({result.stopped}), loss {result.initial_loss:.4g} -> "
          f"{result.loss:.3g}")
    ft.outputs.write_outputs(args.output, result, true, targets)
    print(f"wrote {args.output}/ in {time.perf_counter() - start:.1f} s")
    return 0 if deg < 1.0 else 1


if __name__ == "__main__":
    raise SystemExit(main())
