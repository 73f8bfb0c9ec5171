"""Batches over devices: one leading batch axis spread over every visible device.

A batch here is many independent, unbatched calls: the views of a multi-view fit, the starts
of a multi-start fit, the trials of a pose experiment. JAX's own machinery spreads them:

- `batch_mesh()`: a 1-D `jax.sharding.Mesh` over the visible devices, axis `"batch"`.
- `shard_batch(tree)`: places the leading axis of every array leaf with
  `NamedSharding(mesh, P("batch"))`; `jax.jit(jax.vmap(f))` on such inputs runs sharded (XLA
  partitions the batch; nothing else moves).
- `sharded_map(f, *xs)`: `f` over the leading axis of `xs` with `jax.shard_map` (its default
  `check_vma=True`), each device running its share with `jax.lax.map` (one item after
  another; faster for the renderer on CPU) or `jax.vmap` (usually faster on GPU); the batch
  is padded to a multiple of the device count and the result unpadded, so it equals a plain
  loop over the items.

The same code runs on one CPU, several host devices
(`XLA_FLAGS=--xla_force_host_platform_device_count=N`, set before JAX is imported), one GPU
or several, and on several hosts after `jax.distributed.initialize()` (docs/SCALING.md):
`jax.devices()` then lists every process's devices and the mesh spans them all.

Under `check_vma=True` JAX type-checks what varies over the devices: a `jvp` tangent must
vary like its primal (build it from the primal, `jnp.ones_like(x)`, not `jnp.ones(n)`), a
scan's carry in like its carry out, `cond` branches alike. diffrast's
renderer passes these checks (hard and soft, value, `grad`, `jvp`). A function of one's own
that does not can run with `sharded_map(..., check_vma=False)` (the same results, the check
off). `fitting`'s multi-start does not use `shard_map` at all: inside it, lineax's linear
solves (under optimistix's least-squares solvers) compare structures whose shardings differ
and fail with either setting; it lets `jax.jit` partition the starts instead
(`fitting.driver`).

`render` plans its fragment capacity on the host only for concrete inputs; inside
`vmap`/`shard_map` it uses a default and raises when a scene needs more. For a batch of
renders plan it outside with `plan_batch_capacity` and pass `RenderSettings(capacity=...)`.
"""

from __future__ import annotations

from collections.abc import Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import AbstractMesh, AxisType, Mesh, NamedSharding
from jax.sharding import PartitionSpec as P
from jaxtyping import PyTree

from .capacity import plan_capacity

__all__ = ["AXIS", "batch_mesh", "plan_batch_capacity", "shard_batch", "sharded_map"]

AXIS = "batch"
INNER = ("map", "vmap")


def batch_mesh(devices: Sequence | None = None, axis_name: str = AXIS) -> Mesh:
    """A 1-D device mesh for batches.

    **Arguments:**

    - `devices`: the devices, in order (default: `jax.devices()`, every visible device, of
        every process under `jax.distributed`).
    - `axis_name`: the name of the mesh axis (default `"batch"`).

    **Returns:**

    A `jax.sharding.Mesh` of shape `(len(devices),)` whose axis is of type `Auto` (so
    `jax.jit` partitions arrays placed on it and `jax.shard_map` takes them as they are).
    """
    if not isinstance(axis_name, str) or not axis_name:
        raise TypeError(f"batch_mesh(axis_name=...) must be a non-empty str; got {axis_name!r}")
    if devices is None:
        devices = jax.devices()
    if isinstance(devices, (str, bytes)) or not isinstance(devices, Sequence):
        raise TypeError(f"batch_mesh(devices=...) must be a sequence of jax devices; got "
                        f"{type(devices).__name__}")
    devices = list(devices)
    if not devices:
        raise ValueError("batch_mesh(devices=...) must not be empty")
    for d in devices:
        if not isinstance(d, jax.Device):
            raise TypeError(f"batch_mesh(devices=...) must hold jax devices; got "
                            f"{type(d).__name__}")
    if len(set(devices)) != len(devices):
        raise ValueError("batch_mesh(devices=...) lists a device twice")
    return Mesh(np.array(devices, dtype=object), (axis_name,), axis_types=(AxisType.Auto,))


def _check_mesh(mesh, fn: str, concrete: bool = False) -> Mesh | AbstractMesh:
    """`mesh`, validated; None: the mesh set with `jax.set_mesh` (its abstract mesh inside
    `jax.jit`), else `batch_mesh()`. `concrete`: the caller needs devices (not inside jit)."""
    if mesh is None:
        if concrete:
            mesh = jax.sharding.get_mesh()
        else:
            mesh = jax.sharding.get_abstract_mesh()  # also inside jax.jit
            if not mesh.empty and mesh.manual_axes:
                raise ValueError(f"{fn} cannot be nested inside shard_map (pass mesh=...)")
        if mesh.empty:
            return batch_mesh()
        where = f"{fn}: the mesh set with jax.set_mesh"
    else:
        kinds = (Mesh,) if concrete else (Mesh, AbstractMesh)
        if not isinstance(mesh, kinds):
            raise TypeError(f"{fn}(mesh=...) must be a jax.sharding.Mesh "
                            f"(diffrast.batch_mesh()); got {type(mesh).__name__}")
        where = f"{fn}(mesh=...)"
    if len(mesh.axis_names) != 1:
        raise ValueError(f"{where} must have one axis (diffrast.batch_mesh()); got axes "
                         f"{mesh.axis_names}")
    if mesh.axis_types[0] != AxisType.Auto:
        raise ValueError(f"{where} must have an Auto axis (diffrast.batch_mesh(), or "
                         f"jax.make_mesh(..., axis_types=(AxisType.Auto,))); got "
                         f"{mesh.axis_types[0]}")
    return mesh


def _batch_size(dynamic: PyTree, fn: str, what: str) -> int:
    """The common leading size of the array leaves of `dynamic` (ValueError otherwise)."""
    leaves = jax.tree_util.tree_leaves_with_path(dynamic)
    if not leaves:
        raise ValueError(f"{fn}({what}=...) holds no array to batch over")
    size = None
    for path, leaf in leaves:
        name = what + jax.tree_util.keystr(path)
        if leaf.ndim == 0:
            raise ValueError(f"{fn}: {name} is a scalar; every array of {what} needs a "
                             f"leading batch axis")
        if size is None:
            size, first = leaf.shape[0], name
        elif leaf.shape[0] != size:
            raise ValueError(f"{fn}: the leading (batch) axes differ: {first} has "
                             f"{size}, {name} has {leaf.shape[0]}")
    if size == 0:
        raise ValueError(f"{fn}({what}=...) has an empty batch (leading axis 0)")
    return size


def shard_batch(tree: PyTree, mesh=None) -> PyTree:
    """Place the leading axis of every array leaf of `tree` across the devices of `mesh`.

    **Arguments:**

    - `tree`: a pytree whose array leaves share a leading batch axis `[B, ...]`, `B` a
        multiple of the device count (`sharded_map` pads instead); other leaves are kept.
    - `mesh`: a 1-D mesh (default: the mesh set with `jax.set_mesh`, else `batch_mesh()`).

    **Returns:**

    `tree` with every array leaf a `jax.Array` sharded as `NamedSharding(mesh, P(axis))`:
    each device holds `B / devices` items. `jax.jit(jax.vmap(f))(tree)` then runs sharded
    and returns results sharded the same way.
    """
    mesh = _check_mesh(mesh, "shard_batch", concrete=True)
    dynamic, static = eqx.partition(tree, eqx.is_array)
    size = _batch_size(dynamic, "shard_batch", "tree")
    count = mesh.size
    if size % count:
        raise ValueError(f"shard_batch: the batch size {size} is not a multiple of the "
                         f"{count} devices of the mesh (pad it, or use sharded_map)")
    sharding = NamedSharding(mesh, P(mesh.axis_names[0]))
    return eqx.combine(jax.device_put(dynamic, sharding), static)


def sharded_map(f, *xs: PyTree, mesh=None, inner: str | None = None,
                check_vma=True) -> PyTree:
    """`f` over the leading axis of `xs`, the items spread over the devices of `mesh`.

    (Arguments that are checked here carry no annotation, so that a wrong one gets the
    message below rather than a type checker's.)

    Like `eqx.filter_vmap(f)(*xs)` (or a Python loop stacking `f(*item)`): array leaves of
    `xs` are batched along their leading axis, other leaves are passed to every call
    unchanged, and `f`'s array outputs gain a leading batch axis (its other outputs must not
    depend on the item). Runs with `jax.shard_map` over `mesh` (default checks on: the body
    is type-checked for what varies across devices); arrays `f` closes over are replicated.
    Works inside and outside `jax.jit`; differentiable like the `vmap` it equals.

    **Arguments:**

    - `f`: an unbatched function of `len(xs)` arguments.
    - `xs`: pytrees whose array leaves share a leading batch axis `[B, ...]`, `B >= 1`.
    - `mesh`: a 1-D mesh (default: the mesh set with `jax.set_mesh`, else `batch_mesh()`,
        every visible device).
    - `inner`: how each device runs its share: `"map"` (`jax.lax.map`, one item after
        another) or `"vmap"` (`jax.vmap`, all at once). Default: `"map"` when the mesh's
        devices are CPUs (XLA:CPU vectorises the renderer badly: a batched soft
        forward+backward is 2–4× slower per item), else `"vmap"`.
    - `check_vma`: `jax.shard_map`'s type check of what varies over the devices (default on;
        off only for code that does not type-check under it, see the module docstring).

    **Returns:**

    The outputs of `f` with a leading axis `[B, ...]` on every array leaf (item `i` is
    `f(*xs[i])`). The batch is padded to a multiple of the device count with copies of its
    last item, which are computed and dropped.
    """
    if not callable(f):
        raise TypeError(f"sharded_map(f=...) must be callable; got {type(f).__name__}")
    mesh = _check_mesh(mesh, "sharded_map")
    if inner is None:
        inner = "map" if mesh.abstract_mesh.abstract_device.platform == "cpu" else "vmap"
    if inner not in INNER:
        raise ValueError(f"sharded_map(inner=...) must be one of {INNER}; got {inner!r}")
    if not isinstance(check_vma, bool):
        raise TypeError(f"sharded_map(check_vma=...) must be a bool; got {check_vma!r}")
    if not xs:
        raise ValueError("sharded_map needs at least one batched argument xs")
    dynamic, static = eqx.partition(xs, eqx.is_array)
    size = _batch_size(dynamic, "sharded_map", "xs")
    count = mesh.size
    pad = -size % count
    if pad:
        dynamic = jax.tree_util.tree_map(
            lambda x: jnp.concatenate([x, jnp.repeat(x[-1:], pad, axis=0)]), dynamic)
    out_static = []

    def one(d):
        out_dynamic, o_static = eqx.partition(f(*eqx.combine(d, static)), eqx.is_array)
        out_static.append(o_static)
        return out_dynamic

    def per_device(d):
        return jax.lax.map(one, d) if inner == "map" else jax.vmap(one)(d)

    spec = P(mesh.axis_names[0])
    out = jax.shard_map(per_device, mesh=mesh, in_specs=(spec,), out_specs=spec,
                        check_vma=check_vma)(dynamic)
    if pad:
        out = jax.tree_util.tree_map(lambda y: y[:size], out)
    return eqx.combine(out, out_static[0])


def plan_batch_capacity(scene_fn, *xs: PyTree, settings,
                        margin: float | int = 1.25) -> int:
    """The fragment capacity for a batch of renders: `plan_capacity` of every item's scene,
    the largest (on the host; pass it as `RenderSettings(capacity=...)` to the batched
    renders, which cannot plan it inside `vmap`/`shard_map`).

    **Arguments:**

    - `scene_fn`: builds item `i`'s `Scene` from the `i`-th slice of `xs` (the function the
        batch maps, up to the scene).
    - `xs`: pytrees whose array leaves share a leading batch axis `[B, ...]` (concrete).
    - `settings`: the `RenderSettings` the batch renders with.
    - `margin`: as for `plan_capacity`.

    **Returns:**

    The capacity (an int); `dataclasses.replace(settings, capacity=capacity)` makes the
    settings.
    """
    if not callable(scene_fn):
        raise TypeError(f"plan_batch_capacity(scene_fn=...) must be callable; got "
                        f"{type(scene_fn).__name__}")
    dynamic, static = eqx.partition(xs, eqx.is_array)
    size = _batch_size(dynamic, "plan_batch_capacity", "xs")
    return max(plan_capacity(scene_fn(*eqx.combine(
        jax.tree_util.tree_map(lambda x, i=i: x[i], dynamic), static)), settings, margin)
        for i in range(size))

