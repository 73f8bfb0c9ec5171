"""Recover the pose of the built-in object from three calibrated views at once.

One scene, three targets, each with its own (fixed) camera: the residuals of all views are
stacked, so the pose is pinned down from every side. Soft mode, Levenberg–Marquardt.

    python examples/multiview_pose.py [--quick] [-o OUTDIR]
"""

from __future__ import annotations

import dataclasses
import time

import diffrast as dr
import fitting as ft
from common import built_in_scene, parse_args, render_target
from fitting.app.outputs import write_outputs

EYES = [(2.0, 1.5, 2.5), (-2.6, 1.0, 1.6), (0.3, -2.0, -2.4)]


def main(argv=None) -> int:
    args = parse_args(__doc__, "examples-out/multiview_pose", argv)
    start = time.perf_counter()
    size, steps = (24, 15) if args.quick else (64, 40)
    true = built_in_scene(size)
    settings = dr.RenderSettings(mode="soft", sigma=3e-4, gamma=1e-3)
    cameras = [dr.PerspectiveCamera(eye, (0.0, 0.0, 0.0), fov_y=40.0, width=size,
                                    height=size) for eye in EYES]
    targets = [render_target(true, settings, camera) for camera in cameras]

    model = ft.synthetic.perturb_pose(true.model, 15.0, axis=(0.2, 1.0, -0.4),
                                      shift=(-0.1, 0.12, 0.08))
    result = ft.fit(dataclasses.replace(true, model=model), targets,
                    ft.Free(lambda s: s.model, ft.Rigid),
                    ft.solvers.LevenbergMarquardt(rtol=1e-6, atol=1e-8), settings=settings,
                    loss=ft.LossConfig(pyramid_levels=2), steps=steps, patience=4,
                    uncertainty=not args.quick)

    deg, dist = ft.synthetic.pose_error(result.scene.model, true.model)
    print(f"{len(EYES)} views, {result.objective.num_residuals} residuals; {result.steps} "
          f"steps ({result.stopped}); pose error {deg:.2e} deg, {dist:.2e} units")
    write_outputs(args.output, result, targets)
    print(f"wrote {args.output}/ in {time.perf_counter() - start:.1f} s")
    return 0 if deg < 1.0 else 1


if __name__ == "__main__":
    raise SystemExit(main())
