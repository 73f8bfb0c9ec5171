"""What every example shares: its command line, the built-in scene, targets and a report.

    args = parse_args(__doc__, "examples-out/fit_pose")       # --quick, -o OUTDIR
    scene = built_in_scene(64)                               # diffrast.Scene
    target = render_target(scene, settings)                  # fitting.Target (mask = alpha)
    error = report(result, scene)                            # prints the fitted leaves
"""

from __future__ import annotations

import argparse

import diffrast as dr


def parse_args(doc: str, output: str, argv=None, extra=None) -> argparse.Namespace:
    """`--quick` (small images, few steps), `-o OUTDIR` and `--no-compile-cache`, plus what
    `extra(parser)` adds; turns on the persistent compilation cache unless told not to."""
    parser = argparse.ArgumentParser(description=doc.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small image, few steps")
    parser.add_argument("-o", "--output", default=output, help=f"output folder ({output})")
    parser.add_argument("--no-compile-cache", action="store_true",
                        help="do not use the persistent compilation cache")
    if extra is not None:
        extra(parser)
    args = parser.parse_args(argv)
    if not args.no_compile_cache:
        dr.enable_compile_cache()
    return args


def built_in_scene(size: int, *, eye=(2.0, 1.5, 2.5), fov_y=40.0) -> dr.Scene:
    """The built-in asymmetric object seen from a 3/4 view, lit by an ambient light (0.25)
    and a point light at (3, 4, 3): the scene of `diffrast demo`, at `size`²."""
    camera = dr.PerspectiveCamera(eye, (0.0, 0.0, 0.0), fov_y=fov_y, width=size, height=size)
    lights = (dr.AmbientLight(intensity=0.25), dr.PointLight((3.0, 4.0, 3.0)))
    return dr.Scene(dr.default_object(), camera, lights, dr.Material(color=(0.7, 0.5, 0.3)))


def render_target(scene: dr.Scene, settings: dr.RenderSettings, camera=None):
    """The render of `scene` (seen by `camera`, default its own) as a `fitting.Target`
    with the coverage as mask."""
    import dataclasses

    import fitting as ft

    if camera is not None:
        scene = dataclasses.replace(scene, camera=camera)
    out = dr.render(scene, settings)
    return ft.Target(out.rgb, mask=out.alpha, camera=camera)


def report(result, true) -> float:
    """Print every free leaf's true and fitted value with its standard error, and the steps;
    returns the largest absolute error (`true`: the scene the target was rendered from)."""
    import numpy as np

    truth, err = result.params.read(true), 0.0
    print(f"{'parameter':<22}{'true':>24}{'fitted':>26}{'std err':>24}")
    for name, est in result.estimates.items():
        t = np.asarray(truth[name])
        err = max(err, float(np.max(np.abs(est.value - t))))
        print(f"{name:<22}{np.array2string(t, precision=4):>24}"
              f"{np.array2string(est.value, precision=6):>26}"
              f"{np.array2string(est.stderr, precision=1):>24}")
    print(f"{result.steps} steps ({result.stopped}); max error {err:.2e}")
    return err
