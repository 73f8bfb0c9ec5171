"""Run-time checks on traced values: raise through a host callback, or turn the output into NaN.

A check on a concrete value raises at once, in Python. A check on a traced value (under
`jit`/`grad`/`vmap`) is compiled into the program, in one of two modes:

- `"raise"` (the default): `eqx.error_if`, which calls back to the host and raises there with
  the message. Host callbacks keep JAX's persistent compilation cache from storing the program
  (XLA cannot serialise them), so every new process compiles it again.
- `"nan"`: the checked output becomes NaN where the check fails; no host callback, so the
  program can be cached. Use it for programs whose inputs were validated on the host and whose
  callers watch for NaN. diffrast's own compiled entry points use it: `render` called on
  concrete inputs validates the camera on the host, compiles with `"nan"` and raises a
  capacity overflow on the host after the run; capacity planning does the same. The fitting
  drivers trace their step programs with `"nan"` and stop a fit whose loss turns NaN
  (`stopped = "nan"`), saying so.

Under `jax.shard_map` (default `check_vma=True`) `eqx.error_if` cannot guard a value that
varies over the manual mesh axes (its callback branch returns a non-varying value, and the
branches of its `cond` must agree), so there mode `"raise"` uses the same scheme with the
callback's results cast to vary like `out` (`_check_manual`); the message is the same,
raised on the host and reported through a `jax.errors.JaxRuntimeError`.

`traced_checks(mode)` sets the mode while a program is *traced* (it is read at trace time, so
a compiled program keeps the mode it was traced with: jit entry points that use it pass the
mode as a static argument or set it inside their body).

Outside any `traced_checks` block the mode is `$DIFFRAST_TRACED_CHECKS` (`raise` or `nan`;
unset or empty: `raise`), read when a check is traced. Setting it to `nan` makes a user's own
jitted programs around `render` storable in the persistent compilation cache, so a new
process loads them instead of compiling again; a failed check then shows as NaN outputs
instead of an exception (the test suite runs so; its tests of the exceptions set the
variable back to `raise`).
"""

from __future__ import annotations

import contextlib
import contextvars
import os
from collections.abc import Iterator

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Bool, PyTree

from ._manual import in_manual_mesh, vary_like

MODES = ("raise", "nan")
ENV = "DIFFRAST_TRACED_CHECKS"
_MODE: contextvars.ContextVar[str | None] = contextvars.ContextVar("diffrast.traced_checks",
                                                                   default=None)


def _env_mode() -> str:
    value = os.environ.get(ENV, "").strip().lower()
    if value and value not in MODES:
        raise ValueError(f"the environment variable {ENV} must be one of {MODES} (or unset); "
                         f"got {os.environ[ENV]!r}")
    return value or "raise"


@contextlib.contextmanager
def traced_checks(mode: str) -> Iterator[None]:
    """Within the block, checks on traced values use `mode` (`"raise"` or `"nan"`).

    **Arguments:**

    - `mode`: `"raise"` (`eqx.error_if`, a host callback) or `"nan"` (NaN outputs, no
        callback; the program can be stored in the persistent compilation cache).
    """
    if mode not in MODES:
        raise ValueError(f"traced_checks(mode=...) must be one of {MODES}; got {mode!r}")
    token = _MODE.set(mode)
    try:
        yield
    finally:
        _MODE.reset(token)


def traced_checks_mode() -> str:
    """The mode `check` uses now: the innermost `traced_checks` block's, else
    `$DIFFRAST_TRACED_CHECKS` (`"raise"` when unset)."""
    mode = _MODE.get()
    return _env_mode() if mode is None else mode


def check(out: PyTree, bad: Bool[ArrayLike, "..."], message: str) -> PyTree:
    """`out`, checked: where any of `bad` is true, raise `message` (mode `"raise"`) or return
    `out` with every floating leaf NaN (mode `"nan"`).

    **Arguments:**

    - `out`: the pytree the check guards (it must contain a floating array in mode `"nan"`).
    - `bad`: boolean array, any shape; true marks a failure.
    - `message`: the error text (mode `"raise"`).

    **Returns:**

    `out`, unchanged where no check fails.
    """
    if traced_checks_mode() == "raise":
        if in_manual_mesh():
            return _check_manual(out, bad, message)
        return eqx.error_if(out, bad, message)
    failed = jnp.any(jnp.asarray(bad))

    def poison(x: Array) -> Array:
        if not jnp.issubdtype(jnp.result_type(x), jnp.inexact):
            return x
        return jnp.where(failed, jnp.asarray(jnp.nan, jnp.result_type(x)), x)

    return jax.tree.map(poison, out)


class _CheckFailed(RuntimeError):
    """Raised on the host by a failed check inside `shard_map` (mode `"raise"`)."""


def _check_manual(out: PyTree, bad: Bool[ArrayLike, "..."], message: str) -> PyTree:
    """Mode `"raise"` inside `shard_map`: `eqx.error_if`'s scheme (a `cond` whose failure
    branch calls back to the host, which raises), with the callback's results cast to vary
    like `out` so that the branches' types agree under `check_vma`."""
    failed = eqx.internal.unvmap_any(jnp.asarray(bad))  # under vmap: the cond stays a cond
    structs = jax.tree.map(lambda a: jax.ShapeDtypeStruct(jnp.shape(a), jnp.result_type(a)),
                           out)

    def raises(_):
        raise _CheckFailed(message)

    def fail(o):
        return vary_like(jax.pure_callback(raises, structs, failed, vmap_method="sequential"), o)

    return jax.lax.cond(failed, fail, lambda o: o, out)
