"""Recover the lights of a scene (ambient intensity, point-light position and intensity).

Geometry and material are known; the target is rendered in hard mode (shading gradients are
all a light fit needs). The position is additive, the intensities on a log scale. Prints each
value with its standard error from JᵀJ at the optimum.

    python examples/fit_light.py [--quick] [-o OUTDIR]
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

import diffrast as dr
import fitting as ft
from common import built_in_scene, parse_args, render_target, report
from fitting.app.outputs import write_outputs


def main(argv=None) -> int:
    args = parse_args(__doc__, "examples-out/fit_light", argv)
    start = time.perf_counter()
    size, steps = (32, 12) if args.quick else (96, 30)
    scene = built_in_scene(size)
    ambient, point = scene.lights
    true = dataclasses.replace(scene, lights=(ambient, dataclasses.replace(
        point, position=np.array([2.0, 2.5, 2.5], np.float32))))
    settings = dr.RenderSettings(mode="hard")
    target = render_target(true, settings)

    initial = dataclasses.replace(true, lights=(
        dataclasses.replace(ambient, intensity=np.float32(0.4)),
        dataclasses.replace(point, position=np.array([1.0, 3.0, 3.5], np.float32),
                            intensity=np.float32(0.7))))
    free = [ft.Free(lambda s: s.lights[0].intensity, ft.LogScale),
            ft.Free(lambda s: s.lights[1].position),
            ft.Free(lambda s: s.lights[1].intensity, ft.LogScale)]
    result = ft.fit(initial, [target], free, ft.solvers.LevenbergMarquardt(rtol=1e-6, atol=1e-8),
                    settings=settings, steps=steps, patience=4)

    err = report(result, true)
    write_outputs(args.output, result, [target])
    print(f"wrote {args.output}/ in {time.perf_counter() - start:.1f} s")
    return 0 if err < 1e-2 else 1


if __name__ == "__main__":
    raise SystemExit(main())
