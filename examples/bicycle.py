"""Recover the wheel angle and frame position of the scene-graph bicycle (`diffrast.bicycle`).

The bicycle is `diffrast.bicycle(wheel_angle, frame_position)`: a root node translated by the
frame position, two wheels rotated about their hubs, and the frame. Its two parameters are
free leaves of the fit's tree `{"scene", "wheel_angle", "frame_position"}`; `build` rebuilds
the mesh with `diffrast.flatten` from them at every evaluation, so gradients flow through the
scene graph's matrices. The wheels here have a single thick spoke, so the angle is visible at
low resolution and has no symmetry (the default crossed spokes repeat every 90°).

    python examples/bicycle.py [--quick] [-o OUTDIR]
"""

from __future__ import annotations

import dataclasses
import functools
import time

import jax.numpy as jnp

import diffrast as dr
import fitting as ft
from common import parse_args, report
from fitting.app.outputs import write_outputs

ANGLE_TRUE, POSITION_TRUE = 0.5, (0.05, 0.0, -0.1)
ANGLE_INIT, POSITION_INIT = 0.2, (-0.05, 0.05, 0.0)
WHEEL_RADIUS = 0.35


@functools.cache
def one_spoke_wheel() -> dr.Mesh:
    """A dark tyre (torus, axle along z) with one thick yellow spoke from the hub along +x:
    unlike the default crossed spokes, it makes the wheel angle unique. Built once, outside
    any trace (the hook then closes over concrete arrays)."""
    tyre = dr.torus(WHEEL_RADIUS, 0.05, 64, 8)
    tyre = dataclasses.replace(tyre, colors=jnp.full(tyre.vertices.shape, 0.15, jnp.float32))
    bar = dr.transform_mesh(dr.cube(1.0), dr.transforms.trs(
        jnp.array([WHEEL_RADIUS / 2, 0.0, 0.0]), jnp.eye(4),
        jnp.array([WHEEL_RADIUS, 0.08, 0.08])))
    bar = dataclasses.replace(bar, colors=jnp.broadcast_to(jnp.array([0.95, 0.8, 0.1]),
                                                           bar.vertices.shape))
    return dr.merge_meshes([tyre, bar])


def bike(angle, position) -> dr.Mesh:
    return dr.flatten(dr.bicycle(angle, position, wheel_radius=WHEEL_RADIUS,
                                 wheel_mesh=one_spoke_wheel()))


def bike_scene(tree: dict) -> dr.Scene:
    """The fit's tree → its scene: the mesh rebuilt from the scene-graph parameters (a
    module-level function: `build` is static)."""
    mesh = bike(tree["wheel_angle"], tree["frame_position"])
    return dataclasses.replace(tree["scene"], mesh=mesh)


def main(argv=None) -> int:
    args = parse_args(__doc__, "examples-out/bicycle", argv)
    start = time.perf_counter()
    size, steps = (48, 15) if args.quick else (96, 40)
    one_spoke_wheel()  # build the wheel once, before any tracing
    camera = dr.PerspectiveCamera((1.1, 1.2, 2.3), (0.0, 0.35, 0.0), fov_y=42.0, width=size,
                                  height=size)
    lights = (dr.AmbientLight(intensity=0.35), dr.PointLight((2.0, 3.0, 3.0), intensity=0.9))
    scene = dr.Scene(bike(ANGLE_INIT, POSITION_INIT), camera, lights, dr.Material())
    settings = dr.RenderSettings(mode="soft", shading="phong", sigma=3e-4, gamma=1e-3,
                                 background=(1.0, 1.0, 1.0), cull_backfaces=True)
    true = {"scene": scene, "wheel_angle": jnp.asarray(ANGLE_TRUE),
            "frame_position": jnp.asarray(POSITION_TRUE)}
    # fade=True: continuous colours at the silhouettes of the thin bars against the white
    # background (see fitting.LossConfig); the target is formed the same way.
    loss = ft.LossConfig(pyramid_levels=3, fade=True)
    out = dr.render(bike_scene(true), settings)
    target = ft.Target(ft.losses.fade_to_background(out.rgb, out.alpha, settings.background),
                       mask=out.alpha)

    initial = dict(true, wheel_angle=jnp.asarray(ANGLE_INIT),
                   frame_position=jnp.asarray(POSITION_INIT))
    free = [ft.Free(lambda t: t["wheel_angle"]), ft.Free(lambda t: t["frame_position"])]
    result = ft.fit(initial, [target], free, ft.solvers.LevenbergMarquardt(rtol=1e-6, atol=1e-8),
                    settings=settings, loss=loss, build=bike_scene, steps=steps, patience=4,
                    uncertainty=not args.quick)

    err = report(result, true)
    write_outputs(args.output, result, [target])
    print(f"wrote {args.output}/ in {time.perf_counter() - start:.1f} s")
    return 0 if err < 1e-2 else 1


if __name__ == "__main__":
    raise SystemExit(main())
