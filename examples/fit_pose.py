"""Recover the pose of the built-in asymmetric object from one rendered image.

The target is the default object at a known pose; the initial guess is rotated by 20° and
moved by 10 % of the object's size. Only the pose is free (6 parameters on SE(3),
M = P0·exp(δ)·S); soft rendering gives the silhouette gradients, Levenberg–Marquardt fits.

    python examples/fit_pose.py [--quick] [-o OUTDIR] [--starts K]
"""

from __future__ import annotations

import dataclasses
import time

import diffrast as dr
import fitting as ft
from common import built_in_scene, parse_args, render_target
from fitting.app.outputs import write_outputs


def main(argv=None) -> int:
    args = parse_args(__doc__, "examples-out/fit_pose", argv, lambda p: p.add_argument(
        "--starts", type=int, default=1, help="multi-start: K starts run together"))
    start = time.perf_counter()
    size, steps = (32, 15) if args.quick else (64, 40)
    true = built_in_scene(size)
    settings = dr.RenderSettings(mode="soft", sigma=3e-4, gamma=1e-3)
    target = render_target(true, settings)

    # The fit: an initial scene, the targets, what is free and a solver object.
    model = ft.synthetic.perturb_pose(true.model, 20.0, shift=(0.13, -0.09, 0.09))
    initial = dataclasses.replace(true, model=model)
    result = ft.fit(initial, [target], ft.Free(lambda s: s.model, ft.Rigid),
                    ft.solvers.LevenbergMarquardt(rtol=1e-6, atol=1e-8), settings=settings,
                    loss=ft.LossConfig(pyramid_levels=3), steps=steps, patience=4,
                    starts=args.starts if args.starts > 1 else None, spread=0.05,
                    uncertainty=not args.quick)
    deg, dist = ft.synthetic.pose_error(result.scene.model, true.model)
    deg0, dist0 = ft.synthetic.pose_error(initial.model, true.model)

    print(f"initial error: {deg0:.2f} deg, {dist0:.4f} units; fitted: {deg:.2e} deg, "
          f"{dist:.2e} units ({100 * dist / 1.9:.2e} % of the object size)")
    print(f"{result.steps} steps ({result.stopped}), loss {result.initial_loss:.4g} -> "
          f"{result.loss:.3g}")
    write_outputs(args.output, result, [target])
    print(f"wrote {args.output}/ in {time.perf_counter() - start:.1f} s")
    return 0 if deg < 1.0 else 1


if __name__ == "__main__":
    raise SystemExit(main())
