"""Compile once per machine: diffrast's programs have no host callbacks, so JAX's persistent
compilation cache stores them, and the command line turns that cache on by default.

- `traced_checks`: a failing run-time check raises (`eqx.error_if`) or makes the output NaN;
- the programs `render` (on concrete inputs), `plan_capacity` and the fitting objective compile
  contain no host callback (a callback keeps XLA from serialising a program);
- a second process loads the render program from the cache instead of compiling it;
- `enable_compile_cache`: `DIFFRAST_CACHE_DIR`, the opt-out `DIFFRAST_NO_COMPILE_CACHE=1`,
  `--no-compile-cache`.
"""

import dataclasses
import json
import os
import pathlib
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import diffrast as dr
import fitting as ft
from fitting.objective import lsq_fn

from helpers import light_problem

CALLBACKS = ("pure_callback", "io_callback", "debug_callback")


def _has_callback(jaxpr) -> bool:
    text = str(jaxpr)
    return any(name in text for name in CALLBACKS)


def _perspective(fov):
    return dr.transforms.perspective(fov, 1.0, 0.1, 10.0)


def test_traced_checks_raise_by_default_and_nan_inside_the_context(monkeypatch):
    monkeypatch.delenv("DIFFRAST_TRACED_CHECKS", raising=False)  # conftest sets "nan"
    assert dr.checks.traced_checks_mode() == "raise"
    f = jax.jit(_perspective)
    np.testing.assert_allclose(f(1.0)[1, 1], 1 / np.tan(0.5), rtol=1e-12)
    with pytest.raises(Exception, match="fov_y"):
        jax.block_until_ready(f(4.0))
    with dr.traced_checks("nan"):
        g = jax.jit(lambda fov: _perspective(fov))  # traced inside the context
        bad, good = g(4.0), g(1.0)
    assert np.all(np.isnan(np.asarray(bad)))
    np.testing.assert_allclose(good[1, 1], 1 / np.tan(0.5), rtol=1e-12)
    assert dr.checks.traced_checks_mode() == "raise"  # the context restores the mode
    with pytest.raises(ValueError, match="traced_checks"):
        with dr.traced_checks("warn"):
            pass


def test_the_environment_sets_the_mode_outside_the_context(monkeypatch):
    monkeypatch.setenv("DIFFRAST_TRACED_CHECKS", " NaN ")
    assert dr.checks.traced_checks_mode() == "nan"
    bad = jax.jit(lambda fov: _perspective(fov))(4.0)  # traced with the environment's mode
    assert np.all(np.isnan(np.asarray(bad)))
    with dr.traced_checks("raise"):  # the context wins over the environment
        assert dr.checks.traced_checks_mode() == "raise"
        with pytest.raises(Exception, match="fov_y"):
            jax.block_until_ready(jax.jit(lambda fov: _perspective(fov))(4.0))
    monkeypatch.setenv("DIFFRAST_TRACED_CHECKS", "")
    assert dr.checks.traced_checks_mode() == "raise"
    monkeypatch.setenv("DIFFRAST_TRACED_CHECKS", "warn")
    with pytest.raises(ValueError, match="DIFFRAST_TRACED_CHECKS must be one of"):
        dr.checks.traced_checks_mode()


def test_a_users_jitted_render_is_cacheable_in_nan_mode():
    """A render inside the user's own `jit`: a host callback (`eqx.error_if`) in mode "raise",
    none in mode "nan", so only the latter can be stored in the persistent cache."""
    scene = _scene(8)

    def loss():  # a new function each time: JAX caches a function's trace, whatever the mode
        def f(fov):
            cam = dataclasses.replace(scene.camera, fov_y=fov)
            return dr.render(dataclasses.replace(scene, camera=cam)).rgb.sum()
        return f

    with dr.traced_checks("raise"):
        assert _has_callback(jax.make_jaxpr(loss())(40.0))
    with dr.traced_checks("nan"):
        assert not _has_callback(jax.make_jaxpr(loss())(40.0))


def test_nan_checks_keep_gradients_of_valid_values():
    with dr.traced_checks("nan"):
        grad = jax.grad(lambda fov: _perspective(fov)[1, 1])(1.0)
    np.testing.assert_allclose(grad, -0.5 / np.sin(0.5) ** 2, rtol=1e-12)


def _scene(size=16, camera=None):
    camera = camera or dr.PerspectiveCamera(jnp.array([0.5, 0.4, 3.0]), jnp.zeros(3),
                                            fov_y=40.0, width=size, height=size)
    return dr.Scene(dr.default_object(), camera,
                    (dr.AmbientLight(intensity=0.2), dr.PointLight(position=(2.0, 2.0, 2.0))),
                    dr.Material())


@pytest.mark.parametrize("mode", ["hard", "soft"])
def test_render_and_capacity_programs_have_no_host_callbacks(mode, raising_checks):
    render_module = sys.modules["diffrast.render"]
    capacity_module = sys.modules["diffrast.capacity"]
    scene, settings = _scene(), dr.RenderSettings(mode=mode)
    capacity = dr.plan_capacity(scene, settings)
    jaxpr = jax.make_jaxpr(
        lambda s: render_module._render(s, settings, capacity, 1024, "nan"))(scene)
    assert not _has_callback(jaxpr)
    assert not _has_callback(jax.make_jaxpr(
        lambda s: capacity_module._fragments_needed(s, settings))(scene))
    # Under a user's own jit the default stays a raising check (a host callback).
    assert _has_callback(jax.make_jaxpr(lambda s: dr.render(s, settings).rgb)(scene))


def test_fit_objective_has_no_host_callbacks_in_value_or_jacobian():
    # Free camera parameters are where traced checks sit (perspective, look_at).
    scene = _scene(camera=dr.PerspectiveCamera(jnp.array([0.5, 0.4, 3.0]), jnp.zeros(3),
                                               fov_y=jnp.asarray(40.0), width=16, height=16))
    free = [ft.Free(lambda s: s.camera.fov_y, ft.LogScale),
            ft.Free(lambda s: s.camera.eye, ft.Additive)]
    params = ft.Params.create(scene, free)
    objective = ft.Objective.create(params, [np.zeros((16, 16, 3))], dr.RenderSettings())
    y = params.y0()
    def fn(y):
        return lsq_fn(y, objective)

    assert not _has_callback(jax.make_jaxpr(fn)(y))
    assert not _has_callback(jax.make_jaxpr(lambda y: jax.jvp(fn, (y,), (y,)))(y))
    _, light_objective = light_problem()
    y = light_objective.params.y0()
    assert not _has_callback(jax.make_jaxpr(
        lambda y: jax.jvp(lambda y: lsq_fn(y, light_objective), (y,), (y,)))(y))


def test_an_eager_render_checks_on_the_host():
    import equinox as eqx

    scene = _scene()
    bad = eqx.tree_at(lambda s: s.camera.fov_y, scene, jnp.asarray(200.0))  # skips __init__
    with pytest.raises(ValueError, match="fov_y"):
        dr.render(bad)
    with pytest.raises(ValueError, match="fov_y"):
        dr.plan_capacity(bad, dr.RenderSettings())
    with pytest.raises(RuntimeError, match="plan_capacity"):
        dr.render(scene, dr.RenderSettings(capacity=64, chunk=64))
    flagged = dr.render(scene, dr.RenderSettings(capacity=64, chunk=64, on_overflow="flag"))
    assert bool(flagged.overflow)


_CHILD = r"""
import json, sys, jax
events = []
jax.monitoring.register_event_listener(lambda name, **kw: events.append(name))
import diffrast as dr
path = dr.enable_compile_cache()
scene = dr.Scene(dr.default_object(),
                 dr.PerspectiveCamera((0.5, 0.4, 3.0), (0.0, 0.0, 0.0), width=16, height=16),
                 (dr.PointLight(position=(2.0, 2.0, 2.0)),), dr.Material())
rgb = dr.render(scene, dr.RenderSettings(mode=sys.argv[1])).rgb
print(json.dumps({"path": None if path is None else str(path),
                  "hits": events.count("/jax/compilation_cache/cache_hits"),
                  "mean": float(rgb.mean())}))
"""


def _child(env_extra, mode="hard"):
    env = {k: v for k, v in os.environ.items()
           if not k.startswith(("DIFFRAST_", "JAX_COMPILATION_CACHE"))}
    env.update(JAX_PLATFORMS="cpu", **env_extra)
    out = subprocess.run([sys.executable, "-c", _CHILD, mode], env=env, capture_output=True,
                         text=True, timeout=300, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_a_second_process_loads_the_render_program_from_the_cache(tmp_path):
    cache = tmp_path / "cache"
    first = _child({"DIFFRAST_CACHE_DIR": str(cache)})
    assert first["path"] == str(cache)
    stored = sorted(p.name for p in cache.iterdir() if p.name.endswith("-cache"))
    assert stored, "nothing was written to the persistent cache"
    second = _child({"DIFFRAST_CACHE_DIR": str(cache)})
    assert second["hits"] >= 1 and second["mean"] == first["mean"]
    off = _child({"DIFFRAST_CACHE_DIR": str(tmp_path / "off"), "DIFFRAST_NO_COMPILE_CACHE": "1"})
    assert off["path"] is None and off["hits"] == 0 and not (tmp_path / "off").exists()


def test_the_command_line_flag_turns_the_cache_off(tmp_path, monkeypatch):
    from diffrast import cli

    calls = []
    monkeypatch.setattr(dr.compile_cache, "enable_compile_cache", lambda: calls.append(1))
    monkeypatch.setattr(cli, "cmd_render", lambda args: 0)
    assert cli.main(["render", "x.toml", "--no-compile-cache"]) == 0
    assert cli.main(["--no-compile-cache", "render", "x.toml"]) == 0
    assert calls == []
    assert cli.main(["render", "x.toml"]) == 0
    assert calls == [1]


def test_default_cache_dir_follows_the_environment(monkeypatch, tmp_path):
    monkeypatch.setenv("DIFFRAST_CACHE_DIR", str(tmp_path / "c"))
    assert dr.compile_cache.default_cache_dir() == tmp_path / "c"
    monkeypatch.delenv("DIFFRAST_CACHE_DIR")
    import platformdirs

    expected = pathlib.Path(platformdirs.user_cache_dir("diffrast")) / "jax"
    assert dr.compile_cache.default_cache_dir() == expected


def test_the_suite_compiles_without_llvm_optimisations():
    """tests/conftest.py: the suite's programs (and its subprocesses', xdist workers
    included, which inherit the variable) compile at LLVM level 0, unless the environment
    chose another level. The variable counts only if set before jax was imported."""
    if os.environ.get("JAX_DISABLE_MOST_OPTIMIZATIONS") != "1":
        pytest.skip("the environment chose the optimisation level")
    assert jax.config.values["jax_disable_most_optimizations"] is True


@pytest.mark.optimized
def test_an_optimized_test_compiles_with_llvm_optimisations():
    assert jax.config.values["jax_disable_most_optimizations"] is False
    assert os.environ["JAX_DISABLE_MOST_OPTIMIZATIONS"] == "0"  # for its subprocesses
