"""Driving an optimistix solver step by step from Python (progress bar, history, frames).

`run(objective, solver, y0, max_steps=...)` calls the solver's `init` once and then its
`step`/`terminate` in a Python loop, so between steps it can update a tqdm bar (only on a
terminal), record the loss, keep GIF frames and stop early. `init`, `step` and `terminate`
are module-level `eqx.filter_jit` functions of `(solver, fn, y, args, ...)`: the first fit
compiles them, every later step (and every later fit with the same shapes, solver and
static settings) reuses the compiled code; σ/γ and the targets are array leaves of `args`.
`init` is jitted too so that its output's static part (the Jacobian's jaxpr in the
Gauss–Newton family) is the *same object* on every call, which keeps `step`'s cache warm.

`run_batch(objective, solver, ys, ...)` runs `B` starts in one compiled step, spread over
every visible device (`dr.batch_mesh()`, or the mesh set with `jax.set_mesh`; `jax.jit`
partitions the starts, see `_map`) and, on each device, one start after another
(`jax.lax.map`); the multi-start of `fitting.fit`.
Every step's `aux` describes the `y` the step started from, for every optimistix solver
used here; the loop keeps the best `(y, loss)` seen.

Stopping: the solver's own Cauchy test (`terminate`), `max_steps`, `patience` steps without
a relative improvement of `min_improvement` (improvements below 1e-10 of the first loss are
rounding noise and do not count, so a loss at or below that floor stops at once: no later
step could count as an improvement), or a fragment overflow (`stopped = "overflow"`,
the caller re-plans the capacity and continues). A fit never reports a failure as a success:
a non-finite loss stops it (`"nan"`), so does a loss above `DIVERGED` times the first one
(`"diverged"`), and Ctrl-C (SIGINT) during the loop finishes the step in flight and stops
(`"interrupted"`; a second Ctrl-C raises `KeyboardInterrupt` at once). In every case the
best point seen so far is returned. `SUCCESS` lists the stops that count as converged.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import threading
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jax.sharding import NamedSharding
from jax.sharding import PartitionSpec as P

import diffrast as dr


from .objective import Objective, lsq_fn, scalar_fn
from .solvers import is_least_squares

__all__ = ["RunResult", "run", "run_batch", "function_for", "final_jacobian",
           "compile_step", "compile_jacobian", "in_background", "SUCCESS", "interruptible",
           "interrupted"]

interruptible = dr.interrupt.deferred  # Ctrl-C between steps only (see diffrast.interrupt)

SUCCESS = ("converged", "plateau")
DIVERGED = 1e3
ROUNDING_FLOOR = 1e-10  # improvements below this fraction of the first loss are rounding noise

_OPTIONS: dict = {}
_TAGS: frozenset = frozenset()


def function_for(solver):
    """`lsq_fn` (residuals, Jacobian formed once per step) for least-squares solvers,
    `scalar_fn` (½‖r‖², reverse mode) for minimisers."""
    return lsq_fn if is_least_squares(solver) else scalar_fn


@eqx.filter_jit
def _structs(fn, y, args):
    return eqx.filter_eval_shape(fn, y, args)


@eqx.filter_jit
def _init(solver, fn, y, args, f_struct, aux_struct):
    return solver.init(fn, y, args, _OPTIONS, f_struct, aux_struct, _TAGS)


@eqx.filter_jit
def _step(solver, fn, y, args, state):
    return solver.step(fn, y, args, _OPTIONS, state, _TAGS)


@eqx.filter_jit
def _terminate(solver, fn, y, args, state):
    return solver.terminate(fn, y, args, _OPTIONS, state, _TAGS)


def _map(f, *xs):
    """`f` over the leading axis of the array leaves of `xs`, like `eqx.filter_vmap(f)(*xs)`
    (non-array leaves pass through unbatched), one item after another (`jax.lax.map`: XLA:CPU
    vectorises the renderer badly, a batched soft forward+backward is 2–4× slower per item;
    benchmarks/RESULTS.md), the items spread over the devices of `dr.batch_mesh()` (or the
    mesh set with `jax.set_mesh`).

    On `D > 1` devices the batch is padded to a multiple of `D` (copies of the last item),
    reshaped to `[D, B/D, ...]` with the leading axis placed on the devices
    (`NamedSharding(mesh, P("batch"))`), and mapped as `vmap` over the devices of `lax.map`
    over each device's items: `jax.jit` partitions the `vmap`ped axis, so each device runs
    its `B/D` starts one after another. Not `jax.shard_map`: inside it, the optimistix
    solvers' linear solves (lineax) compare structures that carry the manual mesh in their
    sharding with ones that do not, and fail (the renderer alone works under shard_map,
    `dr.sharded_map`). On one device it is `lax.map` alone, as before.
    """
    dynamic, static = eqx.partition(xs, eqx.is_array)
    out_static = []

    def one(d):
        out_dynamic, o_static = eqx.partition(f(*eqx.combine(d, static)), eqx.is_array)
        out_static.append(o_static)
        return out_dynamic

    mesh = jax.sharding.get_abstract_mesh()
    mesh = dr.batch_mesh() if mesh.empty else mesh
    count = mesh.size
    if count == 1:
        return eqx.combine(jax.lax.map(one, dynamic), out_static[0])
    size = jax.tree_util.tree_leaves(dynamic)[0].shape[0]
    pad = -size % count
    placed = NamedSharding(mesh, P(mesh.axis_names[0]))

    def split(x):
        x = jnp.concatenate([x, jnp.repeat(x[-1:], pad, axis=0)]) if pad else x
        return jax.lax.with_sharding_constraint(x.reshape((count, -1) + x.shape[1:]), placed)

    out = jax.vmap(lambda d: jax.lax.map(one, d))(jax.tree_util.tree_map(split, dynamic))
    out = jax.tree_util.tree_map(
        lambda y: jax.lax.with_sharding_constraint(y, placed).reshape((-1,) + y.shape[2:])[:size],
        out)
    return eqx.combine(out, out_static[0])


@eqx.filter_jit
def _batch_init(solver, fn, ys, args):
    def init(y):
        # The output structures as seen inside the map (under vmap, as the steps see them).
        f_struct, aux_struct = eqx.filter_eval_shape(fn, y, args)
        return solver.init(fn, y, args, _OPTIONS, f_struct, aux_struct, _TAGS)
    return _map(init, ys)


@eqx.filter_jit
def _batch_step(solver, fn, ys, args, states):
    return _map(lambda y, s: solver.step(fn, y, args, _OPTIONS, s, _TAGS), ys, states)


@eqx.filter_jit
def _batch_terminate(solver, fn, ys, args, states):
    return _map(lambda y, s: solver.terminate(fn, y, args, _OPTIONS, s, _TAGS), ys, states)


@dataclasses.dataclass
class RunResult:
    """One solver run.

    `y` the best point (`[n]`; `[B n]` for a batch) and `loss` its loss (`[B]` for a batch);
    `aux` the `Aux` (renders) at `y` and `initial_aux` at the start (single runs only);
    `losses` the loss of every step's starting point (`[B]` arrays for a batch); `frames`
    uint8 renders of view 0; `steps` steps taken; `stopped` why it stopped (`"converged"`,
    `"max_steps"`, `"plateau"`, `"overflow"`); `seconds` wall time; `result` the solver's
    result message; `overflow_y` where the fragment capacity overflowed; `state` the final
    solver state (its linearisation gives the Jacobian at `y` for least-squares solvers, see
    `final_jacobian`). `stopped` is also `"nan"`, `"diverged"` or `"interrupted"` (see the
    module docstring); only those in `SUCCESS` are a converged fit.
    """

    y: np.ndarray
    loss: float | np.ndarray
    losses: list
    frames: list
    steps: int
    stopped: str
    seconds: float
    aux: object = None
    initial_aux: object = None
    state: object = None
    y_is_state_point: bool = False
    overflow_y: np.ndarray | None = None
    result: str = "successful"


def interrupted() -> bool:
    """Whether Ctrl-C asked the fit to stop (`diffrast.interrupt`)."""
    return dr.interrupt.requested()


def _progress(total: int, desc: str, show: bool | None):
    from tqdm.auto import tqdm

    if show is None:
        show = sys.stderr.isatty()
    return tqdm(total=total, desc=desc, disable=not show, leave=False, dynamic_ncols=True)


def _frame(aux) -> np.ndarray:
    return dr.to_uint8(jax.device_get(aux.rgb[0]))


def run(objective: Objective, solver, y0, *, max_steps: int = 50, patience: int = 10,
        min_improvement: float = 1e-5, loss_rtol: float = 0.0, frame_every: int = 1,
        progress: bool | None = None, desc: str = "fit", callback=None,
        on_init=None) -> RunResult:
    """Minimise the objective from `y0` (`[n]`) with `solver` for at most `max_steps` steps.

    `callback(step, y, loss, aux)` runs after every step (Python values; `aux` at `y`).
    Frames of view 0 are kept every `frame_every` steps (0: none). `loss_rtol > 0` also stops
    once the loss is below `loss_rtol` times the first loss (`stopped = "converged"`; for
    noise-free synthetic targets). `on_init(state)` is called with the initial solver state
    (e.g. to compile `final_jacobian` in the background). See the module docstring for
    stopping.
    """
    if not isinstance(max_steps, int) or isinstance(max_steps, bool) or max_steps < 1:
        raise ValueError(f"run(max_steps=...) must be a positive int; got {max_steps!r}")
    fn = function_for(solver)
    start = time.perf_counter()
    y = jnp.asarray(y0, objective.params.dtype)
    f_struct, aux_struct = _structs(fn, y, objective)
    state = _init(solver, fn, y, objective, f_struct, aux_struct)
    if on_init is not None:
        on_init(state)
    best_y, best_loss, best_aux, first_aux = np.asarray(y), np.inf, None, None
    last_improved = 0
    losses, frames = [], []
    stopped, result, overflow_y = "max_steps", "successful", None
    bar = _progress(max_steps, desc, progress)
    steps = 0
    try:
        for steps in range(1, max_steps + 1):
            if interrupted():
                stopped, steps = "interrupted", steps - 1
                break
            y_in = y
            y, state, aux = _step(solver, fn, y, objective, state)
            if bool(aux.overflow):
                stopped, overflow_y = "overflow", np.asarray(y_in)
                break
            loss = float(aux.loss)
            if not math.isfinite(loss):
                stopped, result = "nan", "the loss became non-finite"
                break
            if losses and loss > DIVERGED * losses[0]:
                stopped, result = "diverged", f"the loss grew above {DIVERGED:g}x the first"
                break
            first_aux = aux if first_aux is None else first_aux
            losses.append(loss)
            floor = ROUNDING_FLOOR * losses[0]  # smaller improvements are not progress
            if loss < best_loss:
                if loss < best_loss * (1 - min_improvement) and best_loss - loss > floor:
                    last_improved = steps
                best_y, best_loss, best_aux = np.asarray(y_in), loss, aux
            if frame_every and (steps - 1) % frame_every == 0:
                frames.append(_frame(aux))
            bar.update(1)
            bar.set_postfix(loss=f"{loss:.4g}")
            if callback is not None:
                callback(steps, np.asarray(y_in), loss, aux)
            done, res = _terminate(solver, fn, y, objective, state)
            if bool(done):
                stopped, result = "converged", _result_message(res)
                break
            if loss <= loss_rtol * losses[0]:
                stopped = "converged"
                break
            if steps - last_improved >= patience or best_loss <= floor:
                # At or below the rounding floor no later improvement can count (each is
                # smaller than the loss itself): the patience would only run out.
                stopped = "plateau"
                break
    finally:
        bar.close()
    at_state = False
    if is_least_squares(solver) and losses and stopped not in ("overflow", "nan", "diverged"):
        # The Gauss-Newton family keeps the last accepted point with its residuals,
        # linearisation and aux in the state: it is at least as good as anything seen.
        state_loss = float(state.aux.loss)
        if state_loss <= best_loss and not bool(state.aux.overflow) and math.isfinite(state_loss):
            best_y, best_loss, best_aux, at_state = np.asarray(y), state_loss, state.aux, True
    return RunResult(y=best_y, loss=best_loss, losses=losses, frames=frames, steps=steps,
                     stopped=stopped, seconds=time.perf_counter() - start, aux=best_aux,
                     initial_aux=first_aux, state=state, y_is_state_point=at_state,
                     overflow_y=overflow_y, result=result)


def _result_message(res) -> str:
    if res == optx.RESULTS.successful:
        return "successful"
    try:
        return str(optx.RESULTS[res])
    except Exception:  # noqa: BLE001 - only a message
        return str(res)


@eqx.filter_jit
def _materialise(f_info):
    return f_info.residual, f_info.jac.as_matrix()


def compile_jacobian(state) -> bool:
    """Compile (and run once) `final_jacobian`'s materialisation for states shaped like
    `state` (the initial state from `run`'s `on_init`); False if `state` has none."""
    f_info = getattr(state, "f_info", None)
    if not isinstance(f_info, optx.FunctionInfo.ResidualJac):
        return False
    jax.block_until_ready(_materialise(f_info))
    return True


def compile_step(objective: Objective, solver, y=None):
    """Compile `init`, `step` and `terminate` for this objective's structure and `solver`
    by running one throwaway step at `y` (default y0); returns that step's `Aux`, i.e. the
    renders at `y`. The targets' values do not matter: any objective with the same shapes
    and static settings then reuses the compiled code."""
    fn = function_for(solver)
    y = objective.params.y0() if y is None else jnp.asarray(y, objective.params.dtype)
    f_struct, aux_struct = _structs(fn, y, objective)
    state = _init(solver, fn, y, objective, f_struct, aux_struct)
    y1, state, aux = _step(solver, fn, y, objective, state)
    jax.block_until_ready(_terminate(solver, fn, y1, objective, state))
    return aux


def in_background(fn, *args) -> threading.Thread:
    """Run `fn(*args)` in a daemon thread (XLA compiles there in parallel with the caller's
    work); `join()` it before relying on the result. Exceptions are re-raised by `join`."""
    box = {}

    def target():
        try:
            fn(*args)
        except BaseException as e:  # noqa: BLE001 - handed to join()
            box["error"] = e

    class _Thread(threading.Thread):
        def join(self, timeout=None):
            super().join(timeout)
            if "error" in box:
                raise box["error"]

    thread = _Thread(target=target, daemon=True)
    thread.start()
    return thread


def final_jacobian(run: RunResult) -> tuple[np.ndarray, np.ndarray] | None:
    """`(r, J)` at `run.y` from the solver's own final linearisation (least-squares solvers
    whose last accepted point is `run.y`), else None. Cheaper than a fresh `jacfwd`."""
    f_info = getattr(run.state, "f_info", None)
    if not run.y_is_state_point or not isinstance(f_info, optx.FunctionInfo.ResidualJac):
        return None
    r, J = _materialise(f_info)
    return np.asarray(r), np.asarray(J)


def run_batch(objective: Objective, solver, ys, *, max_steps: int = 20,
              progress: bool | None = None, desc: str = "multi-start") -> RunResult:
    """Run `B` starts `ys` (`[B n]`) in one compiled step (over every visible device, see
    the module docstring) for `max_steps` steps (or until all have converged); returns the
    best point and loss of *each* start (`y` `[B n]`, `loss` `[B]`) and the per-step losses
    (`[B]` arrays)."""
    fn = function_for(solver)
    start = time.perf_counter()
    ys = jnp.asarray(ys, objective.params.dtype)
    if ys.ndim != 2 or ys.shape[1] != objective.params.size:
        raise ValueError(f"run_batch(ys=...) must have shape (B, {objective.params.size}); got "
                         f"{ys.shape}")
    states = _batch_init(solver, fn, ys, objective)
    best_y = np.asarray(ys).copy()
    best_loss = np.full(ys.shape[0], np.inf)
    losses = []
    stopped, overflow_y = "max_steps", None
    bar = _progress(max_steps, desc, progress)
    steps = 0
    try:
        for steps in range(1, max_steps + 1):
            if interrupted():
                stopped, steps = "interrupted", steps - 1
                break
            y_in = np.asarray(ys)
            ys, states, aux = _batch_step(solver, fn, ys, objective, states)
            if bool(jnp.any(aux.overflow)):
                stopped, overflow_y = "overflow", y_in
                break
            loss = np.asarray(aux.loss, dtype=np.float64)
            losses.append(loss)
            better = loss < best_loss
            best_y[better], best_loss[better] = y_in[better], loss[better]
            bar.update(1)
            bar.set_postfix(best=f"{np.nanmin(best_loss):.4g}")
            done, _ = _batch_terminate(solver, fn, ys, objective, states)
            if bool(jnp.all(done)):
                stopped = "converged"
                break
    finally:
        bar.close()
    return RunResult(y=best_y, loss=best_loss, losses=losses, frames=[], steps=steps,
                     stopped=stopped, seconds=time.perf_counter() - start,
                     overflow_y=overflow_y)
