"""Scans over fixed-size chunks of fragment slots (shared by visibility and blend).

Slot arrays `[C, ...]` are reshaped to `[C // chunk, chunk, ...]` and scanned chunk by chunk
so temporaries stay `O(chunk)`; chunks past `Slots.used` are skipped.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, Int

from .raster import Slots


def chunked(x: Array, chunk: int) -> Array:
    """Reshape a `[C, ...]` slot array to `[C // chunk, chunk, ...]`."""
    return x.reshape((x.shape[0] // chunk, chunk) + x.shape[1:])


def chunk_starts(slots: Slots, chunk: int) -> Int[Array, " K"]:
    """First slot index of every chunk (for skipping chunks past `slots.used`)."""
    return jnp.arange(0, slots.tri.shape[0], chunk, dtype=jnp.int32)


def skip_unused(body, used):
    """Wrap a scan body `(carry, (start, x)) -> (carry, y)` so that chunks starting at or past
    `used` return the carry unchanged (and zeros for `y`) without doing the work.

    Slots are filled from the front, so these chunks hold no valid slot; the planned capacity
    margin then costs memory and little time (docs/DESIGN.md, "Skip empty work"; under `vmap`
    the cond becomes a select and both branches run, which is still correct).
    """
    def wrapped(carry, xs):
        start, x = xs
        out_shape = jax.eval_shape(body, carry, x)[1]

        def skip(c, _):
            return c, jax.tree_util.tree_map(lambda s: jnp.zeros(s.shape, s.dtype), out_shape)

        return jax.lax.cond(start < used, body, skip, carry, x)
    return wrapped
