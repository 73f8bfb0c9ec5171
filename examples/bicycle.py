"""Recover the wheel angle and frame position of the lecture's bicycle (a scene graph).

The bicycle is `diffrast.bicycle(wheel_angle, frame_position)`: a root node translated by the
frame position, two wheels rotated about their hubs, and the frame. Its two parameters are
*custom* free parameters of the fit; a hook rebuilds the mesh with `diffrast.flatten` from
them at every evaluation, so gradients flow through the scene graph's matrices. The crossed
wheels here have a single thick spoke, so the angle is visible at low resolution and has no
symmetry (the lecture's crossed spokes repeat every 90°).

    python examples/bicycle.py [--quick] [-o OUTDIR]
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import time

import jax.numpy as jnp
import numpy as np

import diffrast as dr
import fitting as ft
from diffrast import scene_file as sf

ANGLE_TRUE, POSITION_TRUE = 0.5, (0.05, 0.0, -0.1)
ANGLE_INIT, POSITION_INIT = 0.2, (-0.05, 0.05, 0.0)
WHEEL_RADIUS = 0.35


@functools.cache
def one_spoke_wheel() -> dr.Mesh:
    """A dark tyre (torus, axle along z) with one thick yellow spoke from the hub along +x:
    unlike the lecture's crossed spokes, it makes the wheel angle unique. Built once, outside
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


def bike_hook(scene: dr.Scene, values: dict) -> dr.Scene:
    """Rebuild the mesh from the scene-graph parameters (module level: a static hook)."""
    mesh = bike(values["bike.wheel_angle"], values["bike.frame_position"])
    return dataclasses.replace(scene, mesh=mesh)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small image, few steps")
    parser.add_argument("-o", "--output", default="examples-out/bicycle")
    args = parser.parse_args(argv)
    start = time.perf_counter()
    size, steps = (48, 15) if args.quick else (96, 40)

    spec = sf.SceneSpec(
        mesh=sf.MeshSpec(builtin="cube"),  # replaced by the hook
        camera=sf.CameraSpec(eye=(1.1, 1.2, 2.3), target=(0.0, 0.35, 0.0), fov_y=42.0,
                             width=size, height=size),
        lights=(sf.LightSpec(type="ambient", intensity=0.35),
                sf.LightSpec(type="point", position=(2.0, 3.0, 3.0), intensity=0.9,
                             attenuation=(1.0, 0.0, 0.0))),
        render=sf.RenderSpec(mode="soft", shading="phong", sigma=3e-4, gamma=1e-3,
                             background=(1.0, 1.0, 1.0), cull_backfaces=True))
    base = ft.SceneBase.from_spec(spec)
    one_spoke_wheel()  # build the wheel once, before any tracing
    base = dataclasses.replace(base, mesh=bike(ANGLE_INIT, POSITION_INIT))
    custom = {"bike.wheel_angle": ft.Additive(jnp.asarray(ANGLE_INIT)),
              "bike.frame_position": ft.Additive(jnp.asarray(POSITION_INIT))}
    space = ft.ParamSpace.create(base, "bike.wheel_angle,bike.frame_position", custom=custom,
                                 hook=bike_hook)
    y_true = np.asarray(space.inverse({"bike.wheel_angle": jnp.asarray(ANGLE_TRUE),
                                       "bike.frame_position": jnp.asarray(POSITION_TRUE)}))

    settings = ft.settings_from_spec(spec)
    # fade=True: continuous colours at the silhouettes of the thin bars against the white
    # background (see fitting.LossConfig); the target is formed the same way below.
    objective = ft.Objective.create(space, None, settings, y=np.stack([space.y0(), y_true]),
                                    pyramid_levels=3, fade=True)
    targets = ft.synthesize(objective, "lm", y_true)
    objective = objective.with_targets(targets)
    result = ft.fit(objective, solver="lm", steps=steps, patience=4,
                    uncertainty=not args.quick)

    values, truth = result.values(), result.values(y_true)
    for k in values:
        print(f"{k:<24} true {truth[k]: .4f}  initial {result.initial_values()[k]: .4f}  "
              f"fitted {values[k]: .6f}")
    err = max(abs(values[k] - truth[k]) for k in values)
    print(f"{result.steps} steps ({result.stopped}); max error {err:.2e}")
    ft.outputs.write_outputs(args.output, result, spec, targets)
    print(f"wrote {args.output}/ in {time.perf_counter() - start:.1f} s")
    return 0 if err < 1e-2 else 1


if __name__ == "__main__":
    raise SystemExit(main())
