"""Tiny scenes and fit problems shared by the test files (one compiled program per worker).

Every builder is cached, so the tests that share a problem share its compiled solver step.
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
from jax.test_util import check_jvp, check_vjp

import diffrast as dr
import fitting as ft
from diffrast import scene_file as sf
from fitting.app.free import parse_free
from fitting.app.scenes import scene_from_spec

OBJECT_SIZE = 1.9  # the default object's diameter (its farthest vertex is at 0.95)


def default_spec(size: int = 32, mode: str = "hard", **render) -> sf.SceneSpec:
    """The built-in scene file at `size`² in `mode` (`render` overrides `[render]` keys)."""
    spec = sf.with_overrides(sf.default_scene(), width=size, height=size, mode=mode)
    if render:
        import dataclasses

        spec = dataclasses.replace(spec, render=dataclasses.replace(spec.render, **render))
    return spec


def params_for(spec: sf.SceneSpec, free: str, *, dtype=None, cameras=None):
    """`(params, settings, scene)` for the `--free` names `free` over a scene file."""
    scene, settings = scene_from_spec(spec, dtype=dtype)
    scene, frees = parse_free(free, scene)
    return ft.Params.create(scene, frees, cameras=cameras), settings, scene


def dr_lights(lights) -> tuple:
    """diffrast lights from the numpy/OpenGL references' light dicts (`numpy_reference`)."""
    out = []
    for light in lights:
        if light["type"] == "ambient":
            out.append(dr.AmbientLight(light["color"], light["intensity"]))
        elif light["type"] == "point":
            out.append(dr.PointLight(light["position"], light["color"], light["intensity"],
                                     light.get("attenuation", (1.0, 0.0, 0.0))))
        else:
            out.append(dr.DirectionalLight(light["direction"], light["color"],
                                           light["intensity"]))
    return tuple(out)


@functools.lru_cache(maxsize=None)
def light_problem(size: int = 32):
    """`(params, objective)`: the built-in scene in hard mode, JAX's default float (float64 in
    the tests), `size`², free = the
    ambient intensity and the point light's position and intensity (5 values); the target
    is a black RGB placeholder (replace it with `objective.with_targets`)."""
    params, settings, _ = params_for(default_spec(size, "hard"), "light")
    objective = ft.Objective.create(params, [np.zeros((size, size, 3))], settings)
    return params, objective


def light_fit_problem(size: int = 32, value: float = 0.1):
    """`(params, objective, y_true)`: `light_problem(size)` with its target rendered at
    `y_true`, every free value `value`."""
    params, objective = light_problem(size)
    y_true = np.full(params.size, value)
    target = ft.render_views(objective, y_true)[0][..., :3]
    return params, objective.with_targets([target]), y_true


def check_grads_in_groups(f, args, groups, *, atol, rtol, eps):
    """`check_grads(order=1, modes=("fwd", "rev"))` of `f` restricted to each group of
    argument indices in turn (the other arguments held at `args`), every group through one
    set of compiled programs.

    Each group's check is exactly `check_grads(g, [args[i] for i in group], ...)` for `g` the
    restriction of `f` (the same random directions, tolerances and finite differences), but
    the derivatives are taken of `f` in all its arguments, with dense zero tangents outside
    the group (and the group's part of the full cotangent), so JAX traces and XLA compiles
    one jvp and one vjp program for all groups instead of one per group (a symbolic-zero
    tangent would change the program).
    """
    args = tuple(args)

    def full(values, group):
        out = list(args)
        for i, x in zip(group, values):
            out[i] = x
        return tuple(out)

    for group in groups:
        group = tuple(group)

        def sub(*values, group=group):
            return f(*full(values, group))

        def sub_jvp(primals, tangents, group=group):
            dense = list(jnp.zeros_like(a) for a in args)
            for i, t in zip(group, tangents):
                dense[i] = t
            return jax.jvp(f, full(primals, group), tuple(dense))

        def sub_vjp(*values, group=group):
            out, vjp = jax.vjp(f, *full(values, group))
            return out, lambda ct: tuple(vjp(ct)[i] for i in group)

        sub_args = tuple(args[i] for i in group)
        check_jvp(sub, sub_jvp, sub_args, atol=atol, rtol=rtol, eps=eps,
                  err_msg=f"JVP of arguments {group}")
        check_vjp(sub, sub_vjp, sub_args, atol=atol, rtol=rtol, eps=eps,
                  err_msg=f"VJP of arguments {group}")


def textured_cube(size_px: int = 8, seed: int = 0) -> dr.Mesh:
    """A unit cube with per-vertex uvs (x, y of each vertex + 0.5) and a random
    `size_px`² texture in [0.2, 0.8] (float32)."""
    cube = dr.cube(1.0)
    uvs = np.asarray(cube.vertices)[:, :2] + 0.5
    texture = np.random.default_rng(seed).uniform(0.2, 0.8, (size_px, size_px, 3))
    return dr.Mesh(cube.vertices, cube.faces, uvs=uvs.astype(np.float32),
                   texture=texture.astype(np.float32))


# =============================================================================================
# Scene-file test helpers (tests/test_scene_file.py, tests/test_scene_file_errors.py)
# =============================================================================================

import pathlib  # noqa: E402
import textwrap  # noqa: E402

MINIMAL = '[mesh]\nbuiltin = "cube"\n'


def write_scene(folder: pathlib.Path, text: str, name: str = "scene.toml") -> pathlib.Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / name
    path.write_text(textwrap.dedent(text), encoding="utf-8")
    return path


def parse_text(text: str, base_dir=".") -> sf.SceneSpec:
    import tomllib

    return sf.parse_scene(tomllib.loads(textwrap.dedent(text)), base_dir)


# --------------------------------------------------------------------------------------------
# Ill-typed input on purpose (appended by the jaxtyping-hook work).

import contextlib  # noqa: E402

import jaxtyping  # noqa: E402


@contextlib.contextmanager
def unchecked():
    """Run the block with jaxtyping's checks off.

    Only for calls that pass input of the wrong shape or type *on purpose*, to test diffrast's
    own error (the `ValueError` naming the argument that a user sees without the pytest hook
    of pyproject.toml, which would otherwise reject the call first).
    """
    before = jaxtyping.config.jaxtyping_disable
    jaxtyping.config.update("jaxtyping_disable", True)
    try:
        yield
    finally:
        jaxtyping.config.update("jaxtyping_disable", before)
