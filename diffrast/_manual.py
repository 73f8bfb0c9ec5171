"""Types under `jax.shard_map`: which manual mesh axes a value varies over, and casts.

With `shard_map`'s default `check_vma=True`, every value's type records the manual mesh axes
it varies over (a per-device batch varies over the batch axis; a constant such as `jnp.zeros`
does not), and `cond` branches, like a scan's carry in and out, must have equal types. These
helpers cast a non-varying value to vary like another (`jax.lax.pcast(..., to="varying")`, a
type change with no data movement). Outside `shard_map`, or under `check_vma=False`, no value
varies and every helper returns its input unchanged.
"""

from __future__ import annotations

import jax
from jaxtyping import PyTree


def in_manual_mesh() -> bool:
    """Whether the code is being traced inside `shard_map` (some mesh axis is manual)."""
    return bool(jax.sharding.get_abstract_mesh().manual_axes)


def varying(x) -> frozenset:
    """The manual mesh axes over which `x` (an array, a tracer or a `ShapeDtypeStruct`)
    varies; empty outside `shard_map`."""
    kind = getattr(x, "manual_axis_type", None)
    if kind is None:
        kind = getattr(jax.typeof(x), "manual_axis_type", None)
    return frozenset(kind.varying) if kind is not None else frozenset()


def vary_like(x: PyTree, like: PyTree) -> PyTree:
    """`x` cast, leaf by leaf, to also vary over the manual axes that its counterpart in
    `like` (a pytree of the same structure: arrays or `ShapeDtypeStruct`s) varies over.
    Leaves that already do are returned as they are (so outside `shard_map`, all of them)."""
    def one(a, b):
        missing = tuple(sorted(varying(b) - varying(a), key=str))
        return jax.lax.pcast(a, missing, to="varying") if missing else a
    return jax.tree_util.tree_map(one, x, like)
