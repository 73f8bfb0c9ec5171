"""Recover the lights of a scene (ambient intensity, point-light position and intensity).

Geometry and material are known; the target is rendered in hard mode (shading gradients are
all a light fit needs). Positions are additive, intensities on a log scale. Prints each
value with its standard error from JᵀJ at the optimum.

    python examples/fit_light.py [--quick] [-o OUTDIR]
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
    parser.add_argument("-o", "--output", default="examples-out/fit_light", help="output folder")
    args = parser.parse_args(argv)
    start = time.perf_counter()
    size, steps = (32, 12) if args.quick else (96, 30)

    spec = sf.with_overrides(sf.default_scene(), width=size, height=size, mode="hard")
    lights = list(spec.lights)
    lights[1] = dataclasses.replace(lights[1], position=(2.0, 2.5, 2.5))
    true = dataclasses.replace(spec, lights=tuple(lights))
    base = ft.SceneBase.from_spec(true)
    space = ft.ParamSpace.create(base, "light")
    guess = {"light[0].intensity": 0.4, "light[1].position": np.array([1.0, 3.0, 3.5]),
             "light[1].intensity": 0.7}
    y_init = np.asarray(space.inverse(guess))

    settings = ft.settings_from_spec(true)
    objective = ft.Objective.create(space, None, settings, y=np.stack([space.y0(), y_init]))
    targets = ft.synthesize(objective, "lm", space.y0())
    objective = objective.with_targets(targets)
    result = ft.fit(objective, solver="lm", steps=steps, y0=y_init, patience=4,
                    uncertainty=True)

    truth = result.values(np.zeros(space.size))
    print(f"{'parameter':<22}{'true':>9}{'initial':>9}{'fitted':>12}{'std err':>10}")
    for label, value in result.values().items():
        print(f"{label:<22}{truth[label]:>9.4g}{result.initial_values()[label]:>9.4g}"
              f"{value:>12.6g}{result.stderr()[label]:>10.1e}")
    err = max(abs(result.values()[k] - truth[k]) for k in truth)
    print(f"{result.steps} steps ({result.stopped}); max error {err:.2e}")
    ft.outputs.write_outputs(args.output, result, true, targets)
    print(f"wrote {args.output}/ in {time.perf_counter() - start:.1f} s")
    return 0 if err < 1e-2 else 1


if __name__ == "__main__":
    raise SystemExit(main())
