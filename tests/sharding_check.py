"""Multi-device runs for tests/test_sharding.py, in a process of its own (XLA_FLAGS must be
set before JAX starts; the test process has imported it).

    python tests/sharding_check.py {hard,soft,fit} OUT.npz [DEVICES]

Forces `DEVICES` (4) CPU host devices, float64, and writes to `OUT.npz` the results of the
same batch computed one item after another on one device (`ref_*`) and across the devices
(the other arrays); the test compares them. Images are 16² of a small icosphere so the run
is dominated by a handful of compilations.

- `hard`, `soft`: a batch of 8 poses (a rotation angle and a translation each), the value,
  the image, the face ids and the gradient with respect to both pose parameters of a
  weighted image sum, computed (a) by `jax.jit(jax.vmap(f))` on inputs placed with
  `NamedSharding(mesh, P("batch"))` (`dr.shard_batch`), (b) by
  `jax.jit(jax.shard_map(jax.vmap(f)))` with its default `check_vma=True` (and a `jvp`
  along (1, 1) the same way, against the gradient's sum), (c) by
  `dr.sharded_map(f)` on the first 6 items (padded to 8), `jax.lax.map` inside each device
  in hard mode and `jax.vmap` in soft mode. The reference and (a) are traced with
  `traced_checks("nan")`, so the persistent cache can store them; (b) and (c) with the
  environment's mode (`DIFFRAST_TRACED_CHECKS`: the test runs `hard` with the raising checks
  of `diffrast.checks._check_manual`, `soft` with the suite's `nan`).
- `fit`: a multi-start fit (`fitting.fit_objective(starts=5)`, LM, hard mode, the light's
  position free, 2 + 1 steps) on a 1-device mesh (`ref_*`, `jax.set_mesh`) and on all.
"""

import os
import sys

DEVICES = int(sys.argv[3]) if len(sys.argv) > 3 else 4
os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "")
                           + f" --xla_force_host_platform_device_count={DEVICES}")
os.environ["JAX_PLATFORMS"] = "cpu"

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from jax.sharding import PartitionSpec as P  # noqa: E402

import diffrast as dr  # noqa: E402

SIZE = 16


def scene_for(x):
    """The scene of one batch item `x = (angle about y, translation along x)`."""
    dtype = jnp.float64
    mesh = dr.icosphere(1, dtype=dtype)
    camera = dr.PerspectiveCamera(jnp.array([0.4, 0.3, 3.0]), jnp.zeros(3),
                                  jnp.array([0.0, 1.0, 0.0]), fov_y=40.0, width=SIZE,
                                  height=SIZE)
    lights = (dr.AmbientLight(color=jnp.ones(3), intensity=jnp.asarray(0.2)),
              dr.PointLight(position=jnp.array([3.0, 4.0, 3.0]), color=jnp.ones(3),
                            intensity=jnp.asarray(1.0), attenuation=jnp.array([1.0, 0.0, 0.0])))
    material = dr.Material(color=jnp.array([0.7, 0.5, 0.3]), ka=jnp.asarray(0.1),
                           kd=jnp.asarray(0.7), ks=jnp.asarray(0.4),
                           shininess=jnp.asarray(32.0), specular="blinn")
    model = dr.transforms.compose(dr.transforms.translate(jnp.stack([x[1], 0.0, 0.0])),
                                  dr.transforms.rotate_y(x[0]))
    return dr.Scene(mesh=mesh, camera=camera, lights=lights, material=material, model=model)


def renders(mode: str, out: str) -> None:
    xs = jnp.stack([jnp.linspace(-0.6, 0.7, 8), jnp.linspace(-0.3, 0.25, 8)], axis=1)
    base = dr.RenderSettings(mode=mode, sigma=1e-3, gamma=1e-3)
    capacity = dr.plan_batch_capacity(scene_for, xs, settings=base)
    settings = dr.RenderSettings(mode=mode, sigma=1e-3, gamma=1e-3, capacity=capacity)
    weights = jnp.asarray(np.random.default_rng(0).uniform(size=(SIZE, SIZE, 3)))

    def loss(x):
        image = dr.render(scene_for(x), settings)
        return jnp.sum(weights * image.rgb), (image.rgb, image.face)

    f = jax.value_and_grad(loss, has_aux=True)
    one = jax.jit(f)
    with dr.traced_checks("nan"):  # cacheable; the shard_map programs below keep the
        ref = [one(x) for x in xs]  # environment's mode (the test runs hard with "raise")
    ref = jax.tree.map(lambda *a: np.stack(a), *ref)
    result = {}

    def keep(name, tree):
        (value, (rgb, face)), grad = tree
        for key, a in (("value", value), ("rgb", rgb), ("face", face), ("grad", grad)):
            result[f"{name}_{key}"] = np.asarray(a)

    keep("ref", ref)
    mesh = dr.batch_mesh()
    placed = dr.shard_batch(xs, mesh)
    with dr.traced_checks("nan"):
        a = jax.jit(jax.vmap(f))(placed)
    result["jit_devices"] = np.asarray(len(a[1].sharding.device_set))
    keep("jit", a)
    spec = P("batch")
    keep("shard_map", jax.jit(jax.shard_map(jax.vmap(f), mesh=mesh, in_specs=spec,
                                            out_specs=spec))(xs))
    # Forward mode under shard_map: the directional derivative along (1, 1) (the tangent
    # built from the primal, so that it varies over the devices like the primal does).
    jvp = jax.vmap(lambda x: jax.jvp(lambda x: loss(x)[0], (x,), (jnp.ones_like(x),))[1])
    result["shard_map_jvp"] = np.asarray(jax.jit(jax.shard_map(
        jvp, mesh=mesh, in_specs=spec, out_specs=spec))(xs))
    result["ref_jvp"] = ref[1].sum(axis=1)
    inner = "map" if mode == "hard" else "vmap"
    keep("sharded_map", jax.jit(lambda x: dr.sharded_map(f, x, inner=inner))(xs[:6]))
    result["devices"] = np.asarray(jax.device_count())
    np.savez(out, **result)


def fit(out: str) -> None:
    from helpers import light_problem

    import fitting as ft

    params, objective = light_problem(SIZE)
    target = dr.render(params.scene_at(params.y0()), objective.settings).rgb
    objective = objective.with_targets([target])
    y0 = np.asarray(params.y0())
    rng = np.random.default_rng(1)
    starts = y0 + 0.2 * rng.standard_normal((5, y0.size))  # 5: padded to 8 on 4 devices

    def run():
        r = ft.fit_objective(objective, starts=starts, start_steps=2, steps=1,
                             uncertainty=False, progress=False)
        return r.start_losses, r.y, np.asarray(r.loss)

    with jax.set_mesh(dr.batch_mesh(jax.devices()[:1])):
        ref = run()
    got = run()
    np.savez(out, ref_start_losses=ref[0], ref_y=ref[1], ref_loss=ref[2],
             start_losses=got[0], y=got[1], loss=got[2], devices=np.asarray(jax.device_count()))


if __name__ == "__main__":
    dr.enable_compile_cache()  # DIFFRAST_CACHE_DIR: the test suite's cache
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    what, path = sys.argv[1], sys.argv[2]
    if what == "fit":
        fit(path)
    else:
        renders(what, path)
