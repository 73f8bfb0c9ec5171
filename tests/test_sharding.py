"""Batches over devices (`diffrast.sharding`, the multi-start of `fitting`).

The multi-device checks run `tests/sharding_check.py` in a subprocess with 4 CPU host devices
(XLA_FLAGS must be set before JAX starts) and compare, there, the sharded results with the
same items computed one after another on one device. The rest runs here, on the one device
of the test process: argument checks, padding and pass-through, the overflow check.
"""

import os
import pathlib
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.sharding import AxisType, Mesh
from jax.sharding import PartitionSpec as P

import diffrast as dr

HERE = pathlib.Path(__file__).resolve().parent


def _run_check(what: str, tmp_path) -> dict:
    out = tmp_path / f"{what}.npz"
    env = dict(os.environ, PYTHONPATH=str(HERE.parent), JAX_PLATFORMS="cpu")
    # The check sets its own device count; other flags (conftest's compile flag) are kept.
    env["XLA_FLAGS"] = " ".join(f for f in env.get("XLA_FLAGS", "").split()
                                if "xla_force_host_platform_device_count" not in f)
    proc = subprocess.run([sys.executable, str(HERE / "sharding_check.py"), what, str(out)],
                          env=env, capture_output=True, text=True, timeout=1500)
    assert proc.returncode == 0, proc.stderr[-4000:]
    return dict(np.load(out))


def _close(got, ref, name):
    scale = max(float(np.max(np.abs(ref))), 1.0)
    np.testing.assert_allclose(got, ref, rtol=1e-10, atol=1e-10 * scale, err_msg=name)


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["hard", "soft"])
def test_sharded_renders_equal_one_device(mode, tmp_path, request):
    if mode == "hard":  # the library's raising checks under shard_map, jvp and grad; soft
        request.getfixturevalue("raising_checks")  # runs the suite's "nan" mode
    r = _run_check(mode, tmp_path)
    assert int(r["devices"]) == 4
    assert int(r["jit_devices"]) == 4  # jit(vmap) on NamedSharding inputs: a sharded result
    for way in ("jit", "shard_map", "sharded_map"):
        n = len(r[f"{way}_value"])
        assert n == (6 if way == "sharded_map" else 8)  # 6: padded to 8 and unpadded
        for key in ("value", "rgb", "grad"):
            _close(r[f"{way}_{key}"], r[f"ref_{key}"][:n], f"{mode} {way} {key}")
        np.testing.assert_array_equal(r[f"{way}_face"], r["ref_face"][:n])
    _close(r["shard_map_jvp"], r["ref_jvp"], f"{mode} shard_map jvp")  # forward mode
    assert np.count_nonzero(r["ref_grad"][:, 1]) == 8  # the gradients are not 0
    if mode == "hard":  # the poses differ: so do the face ids
        assert len({r["ref_face"][i].tobytes() for i in range(8)}) == 8


@pytest.mark.slow
def test_multistart_fit_equals_one_device(tmp_path):
    r = _run_check("fit", tmp_path)
    assert int(r["devices"]) == 4
    assert r["start_losses"].shape == (5,)
    assert len(set(np.round(r["ref_start_losses"], 12))) == 5  # five different starts
    _close(r["start_losses"], r["ref_start_losses"], "start losses")
    _close(r["y"], r["ref_y"], "fitted y")
    _close(r["loss"], r["ref_loss"], "final loss")


# ---- one device, in this process ----

def test_sharded_map_equals_a_loop_and_passes_non_arrays_through():
    xs = {"a": jnp.arange(5.0), "b": jnp.arange(10.0).reshape(5, 2)}

    def f(x, scale, label):
        assert label == "tag"  # a non-array argument reaches every call unchanged
        return {"sum": scale * (x["a"] + x["b"].sum()), "name": label}

    for inner in ("map", "vmap"):
        out = dr.sharded_map(f, xs, 2.0, "tag", inner=inner)
        loop = np.array([2.0 * (float(xs["a"][i]) + float(xs["b"][i].sum())) for i in range(5)])
        np.testing.assert_array_equal(out["sum"], loop)
        assert out["name"] == "tag"
    jitted = jax.jit(lambda x: dr.sharded_map(lambda v: jnp.sin(v) * 2, x))(jnp.arange(3.0))
    np.testing.assert_array_equal(jitted, np.sin(np.arange(3.0)) * 2)
    with jax.set_mesh(dr.batch_mesh()):
        np.testing.assert_array_equal(dr.sharded_map(jnp.cos, jnp.arange(3.0)),
                                      np.cos(np.arange(3.0)))


def test_shard_batch_places_the_leading_axis():
    mesh = dr.batch_mesh()
    assert mesh.axis_names == ("batch",) and mesh.size == jax.device_count()
    placed = dr.shard_batch({"x": jnp.ones((4, 2)), "k": "kept"}, mesh)
    assert placed["k"] == "kept"
    assert placed["x"].sharding.spec == P("batch")
    np.testing.assert_array_equal(placed["x"], np.ones((4, 2)))


@pytest.mark.parametrize("call, error, match", [
    (lambda: dr.batch_mesh([]), ValueError, r"batch_mesh\(devices=...\) must not be empty"),
    (lambda: dr.batch_mesh("cpu"), TypeError, r"batch_mesh\(devices=...\)"),
    (lambda: dr.batch_mesh([0]), TypeError, r"must hold jax devices; got int"),
    (lambda: dr.batch_mesh(jax.devices() * 2), ValueError, "lists a device twice"),
    (lambda: dr.batch_mesh(axis_name=""), TypeError, r"axis_name=...\) must be a non-empty"),
    (lambda: dr.sharded_map(3, jnp.ones(2)), TypeError, r"sharded_map\(f=...\) must be callable"),
    (lambda: dr.sharded_map(jnp.sin, jnp.ones(2), inner="pmap"), ValueError,
     r"sharded_map\(inner=...\) must be one of"),
    (lambda: dr.sharded_map(jnp.sin, jnp.ones(2), check_vma=1), TypeError,
     r"check_vma=...\) must be a bool"),
    (lambda: dr.sharded_map(jnp.sin), ValueError, "at least one batched argument"),
    (lambda: dr.sharded_map(jnp.sin, "text"), ValueError, "holds no array"),
    (lambda: dr.sharded_map(jnp.sin, jnp.asarray(1.0)), ValueError,
     r"xs\[0\] is a scalar"),
    (lambda: dr.sharded_map(lambda a, b: a, jnp.ones(3), jnp.ones(4)), ValueError,
     r"leading \(batch\) axes differ: xs\[0\] has 3, xs\[1\] has 4"),
    (lambda: dr.sharded_map(jnp.sin, jnp.ones((0, 2))), ValueError, "empty batch"),
    (lambda: dr.sharded_map(jnp.sin, jnp.ones(2), mesh="cpu"), TypeError,
     r"sharded_map\(mesh=...\) must be a jax.sharding.Mesh"),
    (lambda: dr.sharded_map(jnp.sin, jnp.ones(2), mesh=Mesh(np.array(jax.devices()).reshape(
        1, -1), ("a", "b"))), ValueError, r"must have one axis .* got axes \('a', 'b'\)"),
    (lambda: dr.sharded_map(jnp.sin, jnp.ones(2), mesh=jax.make_mesh(
        (1,), ("batch",), axis_types=(AxisType.Explicit,))), ValueError, "must have an Auto axis"),
    (lambda: dr.shard_batch(jnp.ones(2), mesh=dr.batch_mesh().abstract_mesh), TypeError,
     r"shard_batch\(mesh=...\) must be a jax.sharding.Mesh"),
    (lambda: dr.plan_batch_capacity(None, jnp.ones(2), settings=dr.RenderSettings()), TypeError,
     r"plan_batch_capacity\(scene_fn=...\) must be callable"),
])
def test_arguments_are_checked(call, error, match):
    with pytest.raises(error, match=match):
        call()


def test_sharded_map_cannot_be_nested_in_shard_map():
    mesh = dr.batch_mesh()
    inner = lambda x: dr.sharded_map(jnp.sin, x)  # noqa: E731
    with pytest.raises(ValueError, match="cannot be nested inside shard_map"):
        jax.shard_map(inner, mesh=mesh, in_specs=P("batch"), out_specs=P("batch"))(jnp.ones(2))


def _scene(x, size=8):
    camera = dr.PerspectiveCamera(jnp.array([0.0, 0.0, 3.0]), jnp.zeros(3),
                                  jnp.array([0.0, 1.0, 0.0]), fov_y=40.0, width=size,
                                  height=size)
    model = dr.transforms.translate(jnp.stack([x, 0.0, 0.0]))
    lights = (dr.AmbientLight(color=jnp.ones(3), intensity=jnp.asarray(0.3)),)
    material = dr.Material(color=jnp.array([0.7, 0.5, 0.3]))
    return dr.Scene(mesh=dr.cube(dtype=jnp.float64), camera=camera, lights=lights,
                    material=material, model=model)


def test_plan_batch_capacity_is_the_largest_item_plan():
    settings = dr.RenderSettings(mode="soft", sigma=1e-3)
    xs = jnp.array([0.0, 0.4, 5.0])  # the last cube is out of view: it needs fewer slots
    plans = [dr.plan_capacity(_scene(x, 32), settings) for x in xs]
    assert len(set(plans)) > 1
    assert dr.plan_batch_capacity(lambda x: _scene(x, 32), xs, settings=settings) == max(plans)


def test_a_capacity_overflow_inside_sharded_map_raises(raising_checks):
    settings = dr.RenderSettings(mode="hard", capacity=8, chunk=8)  # far too few slots
    render = lambda x: dr.render(_scene(x), settings).rgb  # noqa: E731
    with pytest.raises(Exception, match="more fragment slots than RenderSettings.capacity"):
        jax.block_until_ready(dr.sharded_map(render, jnp.array([0.0, 0.1])))
