"""Fit one pose to three target images seen by three different cameras.

Each view has its own camera (a `fitting.View`); the residuals of all views are
concatenated, so the single pose (6 parameters) must explain every image. The three
viewpoints pin down the depth that a single view resolves poorly.

    python examples/multiview_pose.py [--quick] [-o OUTDIR]
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np

import fitting as ft
from diffrast import scene_file as sf

EYES = [(2.0, 1.5, 2.5), (-2.6, 1.0, 1.6), (0.3, -2.0, -2.4)]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small images, few steps")
    parser.add_argument("-o", "--output", default="examples-out/multiview_pose")
    args = parser.parse_args(argv)
    start = time.perf_counter()
    size, steps = (24, 15) if args.quick else (64, 40)

    true = sf.with_overrides(sf.default_scene(), width=size, height=size, mode="soft")
    true = dataclasses.replace(true, render=dataclasses.replace(true.render, sigma=3e-4,
                                                                gamma=1e-3))
    cameras = [dataclasses.replace(true.camera, eye=eye, fov_y=40.0) for eye in EYES]
    base = ft.SceneBase.from_spec(true, views=cameras)
    space = ft.ParamSpace.create(base, "pose")
    pose_true = np.asarray(base.pose)
    pose_init = ft.synthetic.perturb_pose(pose_true, 15.0, axis=(0.2, 1.0, -0.4),
                                          shift=(-0.1, 0.12, 0.08))
    y_init = np.asarray(space.inverse({"pose": pose_init}))

    settings = ft.settings_from_spec(true)
    objective = ft.Objective.create(space, None, settings, y=np.stack([space.y0(), y_init]),
                                    pyramid_levels=2)
    targets = ft.synthesize(objective, "lm", space.y0())  # RGBA: alpha = mask
    objective = objective.with_targets(targets)
    result = ft.fit(objective, solver="lm", steps=steps, y0=y_init, patience=4,
                    uncertainty=not args.quick)

    deg, dist = ft.synthetic.pose_error(np.asarray(space.values(result.y)["pose"]), pose_true)
    print(f"{len(EYES)} views, {objective.num_residuals} residuals; {result.steps} steps "
          f"({result.stopped}); pose error {deg:.2e} deg, {dist:.2e} units")
    ft.outputs.write_outputs(args.output, result, true, targets, cameras=cameras)
    print(f"wrote {args.output}/ in {time.perf_counter() - start:.1f} s")
    return 0 if deg < 1.0 else 1


if __name__ == "__main__":
    raise SystemExit(main())
