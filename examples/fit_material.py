"""Recover the Phong material (ka, kd, ks, shininess) of the built-in object.

ka, kd, ks live in (0, 1) through a logit, the shininess on a log scale. The target is
rendered in hard mode; `--solver` picks any of lm, gn, dogleg, bfgs, adam, and `--robust`
a Huber or Cauchy loss (try `--outliers` to paint a few wrong pixels into the target).

    python examples/fit_material.py [--quick] [--solver lm] [--robust l2] [--outliers]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import fitting as ft
from diffrast import scene_file as sf


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small image, few steps")
    parser.add_argument("--solver", choices=ft.SOLVERS, default="lm")
    parser.add_argument("--robust", choices=("l2", "huber", "cauchy"), default="l2")
    parser.add_argument("--outliers", action="store_true", help="corrupt 2 % of the pixels")
    parser.add_argument("-o", "--output", default="examples-out/fit_material")
    args = parser.parse_args(argv)
    start = time.perf_counter()
    size = 32 if args.quick else 96
    steps = (12 if args.quick else 30) if args.solver in ("lm", "gn", "dogleg") else (
        40 if args.quick else 300)

    true = sf.with_overrides(sf.default_scene(), width=size, height=size, mode="hard")
    base = ft.SceneBase.from_spec(true)
    space = ft.ParamSpace.create(base, "material")
    y_init = np.asarray(space.inverse({"material.ka": 0.25, "material.kd": 0.45,
                                       "material.ks": 0.15, "material.shininess": 12.0}))

    settings = ft.settings_from_spec(true)
    objective = ft.Objective.create(space, None, settings, y=np.stack([space.y0(), y_init]),
                                    robust=args.robust, robust_scale=0.05)
    solver = ft.make_solver(args.solver, learning_rate=0.05)
    targets = ft.synthesize(objective, solver, space.y0())
    if args.outliers:
        rng = np.random.default_rng(0)
        bad = rng.random(targets[0].shape[:2]) < 0.02
        targets[0][bad, :3] = rng.random((int(bad.sum()), 3))
    objective = objective.with_targets(targets)
    result = ft.fit(objective, solver=solver, steps=steps, y0=y_init, patience=8,
                    uncertainty=not args.quick)

    truth = result.values(np.zeros(space.size))
    rel = {k: abs(v - truth[k]) / truth[k] for k, v in result.values().items()}
    for k, v in result.values().items():
        print(f"{k:<20} true {truth[k]:<8.4g} initial {result.initial_values()[k]:<8.4g} "
              f"fitted {v:<10.6g} rel. error {rel[k]:.1e}")
    print(f"{args.solver}: {result.steps} steps ({result.stopped}), loss "
          f"{result.initial_loss:.4g} -> {result.loss:.3g}")
    ft.outputs.write_outputs(args.output, result, true, targets)
    print(f"wrote {args.output}/ in {time.perf_counter() - start:.1f} s")
    return 0 if max(rel.values()) < 0.05 else 1


if __name__ == "__main__":
    raise SystemExit(main())
