"""Recover the Phong material (ka, kd, ks, shininess) of the built-in object.

ka, kd, ks live in (0, 1) through a logit, the shininess on a log scale. The target is
rendered in hard mode. `--solver` picks Levenberg–Marquardt (`lm`), Gauss–Newton, dogleg,
BFGS or Adam (an optax optimiser, passed to `fitting.fit` as is), and `--robust` a Huber or
Cauchy loss (try `--outliers` to paint a few wrong pixels into the target).

    python examples/fit_material.py [--quick] [--solver lm] [--robust l2] [--outliers]
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import optax
import optimistix as optx

import diffrast as dr
import fitting as ft
from common import built_in_scene, parse_args, render_target
from fitting.app.outputs import write_outputs

SOLVERS = {"lm": lambda: ft.solvers.LevenbergMarquardt(rtol=1e-6, atol=1e-8),
           "gn": lambda: optx.GaussNewton(rtol=1e-6, atol=1e-8),
           "dogleg": lambda: ft.solvers.Dogleg(rtol=1e-6, atol=1e-8),
           "bfgs": lambda: optx.BFGS(rtol=1e-6, atol=1e-8),
           "adam": lambda: optax.adam(0.05)}


def _options(p):
    p.add_argument("--solver", choices=tuple(SOLVERS), default="lm")
    p.add_argument("--robust", choices=("l2", "huber", "cauchy"), default="l2")
    p.add_argument("--outliers", action="store_true", help="corrupt 2 % of the pixels")


def main(argv=None) -> int:
    args = parse_args(__doc__, "examples-out/fit_material", argv, _options)
    start = time.perf_counter()
    size = 32 if args.quick else 96
    steps = (12 if args.quick else 30) if args.solver in ("lm", "gn", "dogleg") else (
        40 if args.quick else 300)
    true = built_in_scene(size)
    settings = dr.RenderSettings(mode="hard")
    target = render_target(true, settings)
    if args.outliers:
        rng = np.random.default_rng(0)
        rgb = np.array(target.rgb)
        bad = rng.random(rgb.shape[:2]) < 0.02
        rgb[bad] = rng.random((int(bad.sum()), 3))
        target = ft.Target(rgb, mask=target.mask)

    initial = dataclasses.replace(true, material=dataclasses.replace(
        true.material, ka=0.25, kd=0.45, ks=0.15, shininess=12.0))
    free = [ft.Free(lambda s: s.material.ka, ft.Logit), ft.Free(lambda s: s.material.kd, ft.Logit),
            ft.Free(lambda s: s.material.ks, ft.Logit),
            ft.Free(lambda s: s.material.shininess, ft.LogScale)]
    result = ft.fit(initial, [target], free, SOLVERS[args.solver](), settings=settings,
                    loss=ft.LossConfig(robust=args.robust, robust_scale=0.05), steps=steps,
                    patience=8, uncertainty=not args.quick)

    truth = result.params.read(true)
    rel = {k: abs(float(e.value) - float(truth[k])) / float(truth[k])
           for k, e in result.estimates.items()}
    for k, e in result.estimates.items():
        print(f"{k:<20} true {float(truth[k]):<8.4g} fitted {float(e.value):<10.6g} "
              f"± {float(e.stderr[0]):<8.2g} rel. error {rel[k]:.1e}")
    print(f"{args.solver}: {result.steps} steps ({result.stopped}), loss "
          f"{result.initial_loss:.4g} -> {result.loss:.3g}")
    write_outputs(args.output, result, [target])
    print(f"wrote {args.output}/ in {time.perf_counter() - start:.1f} s")
    return 0 if max(rel.values()) < 0.05 else 1


if __name__ == "__main__":
    raise SystemExit(main())
