"""`fit`: from a scene, target images and a selection of free leaves to a fitted scene.

    result = fit(scene, [ft.Target(photo, mask)], [ft.Free(lambda s: s.model, ft.Rigid)],
                 optx.LevenbergMarquardt(rtol=1e-6, atol=1e-8))
    result.scene             # the fitted diffrast.Scene
    result.estimates         # {"model": Estimate(value [4 4], stderr [6], labels)}
    result.values()          # {"model.translation[0]": ..., } flat, user units
    result.stderr()          # the same labels, standard errors in user units
    result.converged, result.stopped, result.losses

`fit` builds the `Params` and the `Objective` (fragment capacity planned and re-planned
inside) and calls `fit_objective`, the same loop for callers that build an `Objective`
themselves (e.g. to synthesise targets through the solver's own compiled step).

Stages: `schedule=[(sigma, gamma, steps), ...]` anneals the soft renderer coarse to fine
(σ, γ are array leaves: no recompilation between stages); without a schedule one stage uses
the objective's own σ, γ for `steps` steps. Multi-start: `starts` (`[B n]` initial `y`s, or
an int `B` for random starts `y0 + spread·N(0, 1)` from `seed`) are run together (one
compiled step, the starts spread over every visible device and `jax.lax.map` over each
device's starts; `driver.run_batch`) for `start_steps` steps, and the `keep` best (default 1)
continue, one after another, through the whole schedule; the lowest final loss wins (a
start's early loss can favour a near-symmetric wrong pose that the finer stages expose).
`keep_first=True` carries the first start (the initial guess, for `starts=B` and
`fitting.starts.pose_starts`) through as well, last, when it is not among the `keep` best:
a good initial guess is then never lost to a start that only looks better early.
With `start_scale=f` those first steps render every view on a pixel grid `f` times coarser
(`Objective.downscaled`: the cameras' `downscaled(f)`, the targets' `f × f` block means),
`f²` times fewer pixels, and only the finalists render at full size.
Rounds (successive halving): `start_steps`, `start_scale` and `keep` may be tuples, one entry
per round (an int is the same for every round): round `r` runs the survivors of round `r − 1`
(every start in the first) on from where they stopped, for `start_steps[r]` steps at
`start_scale[r]`, and keeps the `keep[r]` best (with `keep_first`, the first start too); the
last round's survivors are the finalists. E.g. `start_steps=(6, 6), start_scale=(4, 2),
keep=(24, 3)`: 240 starts 6 steps at a quarter of the size, the 24 best 6 more at half the
size, the 3 best through the whole schedule — a second look at a short list costs little and
ranks better than the first steps on the coarsest grid alone.
The fragment capacity is grown (never shrunk) to what the schedule's largest σ needs at the
start (a multi-start: each round's at its own survivors, the finalists' at theirs); an
overflow during the fit re-plans it (with `margin`) where it happened and resumes.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Sequence
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax
import optimistix as optx

import diffrast as dr

from . import driver
from .rounds import plan_rounds
from .objective import LossConfig, Objective, Target, residual_fn
from .params import Params
from .solvers import is_least_squares, make_solver
from .uncertainty import Uncertainty, from_jacobian, jacobian, user_jacobian

__all__ = ["Estimate", "Finalist", "FitResult", "fit", "fit_objective", "evaluate",
           "render_views", "synthesize", "as_solver"]


@eqx.filter_jit
def _evaluate(y, objective):
    return residual_fn(y, objective)


def evaluate(objective: Objective, y):
    """`(r, aux)` at `y` (jitted once per objective structure)."""
    return _evaluate(jnp.asarray(y, objective.params.dtype), objective)


def render_views(objective: Objective, y) -> list[np.ndarray]:
    """The renders at `y` as RGBA images `[H W 4]` (alpha = coverage), one per view: with
    the objective's own settings, so they are exact synthetic targets for it."""
    _, aux = evaluate(objective, y)
    return [np.concatenate([np.asarray(rgb), np.asarray(a)[..., None]], axis=-1)
            for rgb, a in zip(aux.rgb, aux.alpha)]


def synthesize(objective: Objective, solver, y) -> list[np.ndarray]:
    """Exact synthetic targets at `y`: the renders (RGBA `[H W 4]`, one per view) with the
    objective's own settings, taken from one throwaway step of `solver` (a solver object,
    see `as_solver`). Same images as `render_views`, but without compiling a separate
    render: the step a fit needs anyway is compiled here and reused by `fit` (the targets'
    values do not change the compiled code)."""
    _, solver_obj = _solver(solver)
    aux = driver.compile_step(objective, solver_obj, y)
    return [np.concatenate([np.asarray(rgb), np.asarray(a)[..., None]], axis=-1)
            for rgb, a in zip(aux.rgb, aux.alpha)]


class Estimate(NamedTuple):
    """One free leaf's fit: `value` (user units, the leaf's shape; a pose: its 4x4 matrix),
    `stderr` (`[k]`, one per `labels` entry: a pose's translation and rotation vector in
    degrees; `inf` where unidentifiable; NaN when no uncertainty was computed)."""

    value: np.ndarray
    stderr: np.ndarray
    labels: tuple


@dataclasses.dataclass(frozen=True)
class FitResult:
    """Outcome of `fit` (immutable).

    `y0`, `y` initial and fitted unconstrained vectors; `initial_loss`, `loss`; `losses`
    every step's loss over all stages (`stage_ends`: step counts where stages ended);
    `frames` uint8 renders of view 0 during the fit; `renders`/`initial_renders` RGB images
    per view at `y`/`y0`; `steps`, `stopped`, `result`, `solver`, `seconds`;
    `uncertainty` (`fitting.Uncertainty`, or None; its checks: `warnings`); `start_losses`
    the multi-start losses after the first steps (with `start_scale > 1` on the coarser grid,
    comparable with each other only); `round_losses` one `[B]` array per multi-start round
    (NaN for the starts that did not reach it; the first is `start_losses`); `finalists` the
    last round's `keep` best starts carried through the whole schedule in that order (with
    `keep_first`, the first start last when it is not among them; `Finalist`: start index,
    final loss, steps, stop), the result being the one with the lowest final loss,
    `finalists[winner]` (empty without multi-start).
    `stopped` says why the fit ended; `converged` is True only for the stops in
    `fitting.driver.SUCCESS` (a solver convergence test or a plateau), never for
    `"max_steps"`, `"nan"`, `"diverged"` or `"interrupted"`.
    """

    objective: Objective
    solver: str
    y0: np.ndarray
    y: np.ndarray
    initial_loss: float
    loss: float
    losses: list
    stage_ends: list
    frames: list
    renders: list
    initial_renders: list
    steps: int
    stopped: str
    result: str
    seconds: float
    uncertainty: Uncertainty | None = None
    start_losses: np.ndarray | None = None
    round_losses: tuple = ()
    finalists: tuple = ()

    @property
    def params(self):
        return self.objective.params

    @property
    def scene(self):
        """The fitted scene (`diffrast.Scene`; for a custom tree, see `Params.tree_at`)."""
        return self.params.scene_at(jnp.asarray(self.y, self.params.dtype))

    @property
    def estimates(self) -> dict[str, Estimate]:
        """`{leaf label: Estimate(value, stderr, labels)}` per free leaf."""
        params = self.params
        values = params.values(jnp.asarray(self.y, params.dtype))
        se = (self.uncertainty.stderr if self.uncertainty is not None
              else np.full(len(params.labels), np.nan))
        return {name: Estimate(np.asarray(values[name]), np.asarray(se[sl]), params.labels[sl])
                for name, sl in params.leaf_slices().items()}

    @property
    def winner(self) -> int | None:
        """The index in `finalists` of the one this result is (None without multi-start)."""
        if not self.finalists:
            return None
        return min(range(len(self.finalists)), key=lambda i: _rank(self.finalists[i].loss))

    @property
    def converged(self) -> bool:
        return self.stopped in driver.SUCCESS

    @property
    def warnings(self) -> tuple:
        """The checks of the standard errors (`fitting.Uncertainty.warnings`: identifiability
        and noise model), as `FitWarning` instances (`str(w)` the message); `fit` has issued
        them as Python warnings. Empty when no uncertainty was computed."""
        return () if self.uncertainty is None else tuple(self.uncertainty.warnings)

    def values(self, y=None) -> dict[str, float]:
        """`{label: value}` in user units at `y` (default: the fitted point)."""
        vec = np.asarray(self.params.user_vector(jnp.asarray(self.y if y is None else y)))
        return dict(zip(self.params.labels, vec.tolist()))

    def initial_values(self) -> dict[str, float]:
        return self.values(self.y0)

    def stderr(self) -> dict[str, float]:
        """`{label: standard error}` (empty when no uncertainty was computed)."""
        if self.uncertainty is None:
            return {}
        return dict(zip(self.uncertainty.labels, self.uncertainty.stderr.tolist()))


def _warm(state, params) -> None:
    driver.compile_jacobian(state)
    user_jacobian(params, params.y0())


def as_solver(solver, *, rtol: float = 1e-6, atol: float = 1e-8):
    """An optimistix solver from `solver`: an optimistix least-squares solver or minimiser
    (returned as is), an optax `GradientTransformation` (wrapped in `optx.OptaxMinimiser`
    with Cauchy tolerances `rtol`, `atol`), or None (`fitting.solvers.make_solver("lm")`)."""
    if solver is None:
        return make_solver("lm", rtol=rtol, atol=atol)
    if isinstance(solver, optax.GradientTransformation):
        return optx.OptaxMinimiser(solver, rtol=rtol, atol=atol)
    is_least_squares(solver)  # raises TypeError naming what it got
    return solver


def _solver(solver):
    """`(name, optimistix solver)` for a solver object (see `as_solver`)."""
    if isinstance(solver, str):
        raise TypeError(f"solver={solver!r}: fits take a solver object (e.g. "
                        f"fitting.solvers.LevenbergMarquardt(rtol=1e-6, atol=1e-8), "
                        f"optx.BFGS(rtol=1e-6, atol=1e-8) or optax.adam(0.02)); names are for "
                        f"the command line (fitting.make_solver({solver!r}))")
    solver = as_solver(solver)
    return type(solver).__name__, solver


def _starts(starts, y0: np.ndarray, spread, seed: int) -> np.ndarray | None:
    if starts is None:
        return None
    if isinstance(starts, int) and not isinstance(starts, bool):
        if starts < 1:
            raise ValueError(f"fit(starts=...) must be >= 1; got {starts}")
        rng = np.random.default_rng(seed)
        spread = np.broadcast_to(np.asarray(spread, np.float64), y0.shape)
        ys = y0 + spread * rng.standard_normal((starts, y0.size))
        ys[0] = y0
        return ys
    ys = np.asarray(starts, np.float64)
    if ys.ndim != 2 or ys.shape[1] != y0.size:
        raise ValueError(f"fit(starts=...) must be an int or an array (B, {y0.size}); got "
                         f"shape {ys.shape}")
    return ys


def _schedule(schedule, objective: Objective, steps: int) -> list[tuple[float, float, int]]:
    if schedule is None:
        return [(float(objective.settings.sigma), float(objective.settings.gamma), steps)]
    stages = []
    for i, stage in enumerate(schedule):
        try:
            sigma, gamma, n = stage
        except (TypeError, ValueError):
            raise ValueError(f"fit(schedule[{i}]) must be (sigma, gamma, steps); got "
                             f"{stage!r}") from None
        if not (float(sigma) > 0 and float(gamma) > 0 and int(n) >= 1):
            raise ValueError(f"fit(schedule[{i}]): need sigma > 0, gamma > 0, steps >= 1; got "
                             f"{stage!r}")
        stages.append((float(sigma), float(gamma), int(n)))
    if not stages:
        raise ValueError("fit(schedule=...) must have at least one stage")
    return stages


def _rank(loss: float) -> tuple:
    """Sort key of the finalists: the lowest final loss first, a non-finite one last."""
    return (not np.isfinite(loss), loss)


class Finalist(NamedTuple):
    """One of the `keep` best multi-starts carried through the whole schedule: its index in
    `starts`, its final loss, its steps and why it stopped (`FitResult.finalists`)."""

    start: int
    loss: float
    steps: int
    stopped: str


@dataclasses.dataclass
class _Stages:
    """One point carried through every stage of the schedule (`_run_stages`)."""

    y: np.ndarray
    losses: list = dataclasses.field(default_factory=list)
    frames: list = dataclasses.field(default_factory=list)
    stage_ends: list = dataclasses.field(default_factory=list)
    initial_aux: object = None
    last: object = None  # the last driver.Run that took a step
    steps: int = 0
    stopped: str = "max_steps"
    result: str = "successful"

    @property
    def loss(self) -> float:
        return float("nan") if self.last is None else float(self.last.loss)


def _run_stages(obj: Objective, solver_obj, y, stages, margin: float,
                run_options: dict) -> tuple[Objective, _Stages]:
    """Carry `y` through every `(σ, γ, steps)` stage; a capacity overflow re-plans the
    objective (returned: later points reuse its capacity) and resumes where it happened."""
    out = _Stages(np.asarray(y))
    for sigma, gamma, n in stages:
        obj = obj.with_soft(sigma, gamma)
        remaining = n
        while remaining > 0:
            run = driver.run(obj, solver_obj, out.y, max_steps=remaining,
                             desc=f"fit σ={sigma:.2g}", **run_options)
            if run.losses:
                out.initial_aux = run.initial_aux if out.initial_aux is None else out.initial_aux
                out.losses += run.losses
                out.frames += run.frames
                out.y, out.last = run.y, run
            taken = run.steps - (run.stopped == "overflow")
            out.steps += taken
            remaining -= max(taken, 0)
            if run.stopped != "overflow":
                out.stopped, out.result = run.stopped, run.result
                break
            obj = obj.replan(np.stack([np.asarray(out.y), run.overflow_y]), 2 * margin)
        out.stage_ends.append(len(out.losses))
        if out.stopped in ("nan", "diverged", "interrupted"):
            break
    return obj, out


@driver.interruptible()  # Ctrl-C stops between steps (a context manager used as decorator)
def fit_objective(objective: Objective, *, solver=None, steps: int = 50,
                  schedule: Sequence | None = None, y0=None, starts=None,
                  start_steps: int | Sequence[int] = 10, keep: int | Sequence[int] = 1,
                  keep_first: bool = False, start_scale: int | Sequence[int] = 1,
                  spread=0.1, seed: int = 0, patience: int = 10,
                  min_improvement: float = 1e-5, loss_rtol: float = 0.0,
                  frame_every: int = 1, progress: bool | None = None,
                  uncertainty: bool = True, margin: float = 1.25,
                  callback=None) -> FitResult:
    """Fit an `Objective`'s free parameters (`fit` builds the objective and calls this).

    `solver` is a solver object (see `as_solver`; default Levenberg–Marquardt).
    `patience`/`min_improvement` stop a stage early on a plateau (at once when the loss is
    below 1e-10 of the stage's first, the rounding floor: `fitting.driver`), `loss_rtol` once
    the loss falls below that fraction of the stage's first loss. `callback(step, y, loss,
    aux)` runs after every step (with `keep > 1`, every finalist's steps in turn). `starts`,
    `start_steps`, `keep`, `keep_first`, `start_scale`, `spread`, `seed`: multi-start and its
    rounds (module docstring).
    With `uncertainty` (the default) the standard
    errors are computed at the end and their checks are issued as warnings
    (`fitting.IdentifiabilityWarning` when the targets do not determine some parameters
    separately, `fitting.NoiseModelWarning` when the residuals are far from the noise the
    errors assume; `fitting.uncertainty`) and kept in `FitResult.warnings`.
    """
    start = time.perf_counter()
    name, solver_obj = _solver(solver)
    if not isinstance(patience, int) or isinstance(patience, bool) or patience < 1:
        raise ValueError(f"fit(patience=...) must be a positive int; got {patience!r}")
    if not 0 <= min_improvement < 1:
        raise ValueError(f"fit(min_improvement=...) must be in [0, 1); got {min_improvement!r}")
    params = objective.params
    y_init = np.asarray(params.y0() if y0 is None else y0, np.float64)
    if y_init.shape != (params.size,):
        raise ValueError(f"fit(y0=...) must have shape ({params.size},); got {y_init.shape}")
    stages = _schedule(schedule, objective, steps)
    y = y_init
    start_losses, round_losses = None, []
    ys = _starts(starts, y_init, spread, seed)
    rounds = plan_rounds(start_steps, start_scale, keep, None if ys is None else len(ys))
    if not isinstance(keep_first, bool):
        raise ValueError(f"fit(keep_first=...) must be True or False; got {keep_first!r}")
    if keep_first and ys is None:
        raise ValueError("fit(keep_first=True) keeps a multi-start's first start: it needs "
                         "starts (fit(starts=...))")
    for f in sorted({r.scale for r in rounds} - {1}):
        objective.params.downscaled(f)  # refuses a size f does not divide, before any compile
    sigma_max, gamma_max, _ = max(stages)

    def planned(o, at):
        # Enough fragment slots at the points `at` for the largest σ of the schedule (only
        # grows: no recompilation when the capacity `o` has suffices).
        return o.with_soft(sigma_max, gamma_max).replan(at, margin, grow_only=True)

    obj = objective
    if ys is not None:  # the rounds: each runs the survivors of the one before (module doc)
        sigma, gamma, _ = stages[0]
        survivors, points, round_losses, coarse = np.arange(len(ys)), ys, [], {}
        for rnd in rounds:
            # Planned at this round's own points (a coarse round at the first stage's σ).
            if rnd.scale == 1:
                first = planned(obj, points).with_soft(sigma, gamma)
            elif rnd.scale in coarse:
                first = coarse[rnd.scale].replan(points, margin, grow_only=True)
            else:
                first = objective.with_soft(sigma, gamma).downscaled(rnd.scale, margin=margin,
                                                                     y=points)
            for _ in range(3):
                batch = driver.run_batch(first, solver_obj, points, max_steps=rnd.steps,
                                         progress=progress)
                if batch.stopped != "overflow":
                    break
                first = first.replan(np.concatenate([points, batch.overflow_y]), 2 * margin)
            if rnd.scale == 1:
                obj = first  # its capacity re-planned: the finalists reuse it
            else:
                coarse[rnd.scale] = first
            loss_r = np.asarray(batch.loss, np.float64)
            round_losses.append(np.full(len(ys), np.nan))
            round_losses[-1][survivors] = loss_r
            order = np.argsort(np.where(np.isfinite(loss_r), loss_r, np.inf),
                               kind="stable")[:rnd.keep]
            at_first = np.flatnonzero(survivors == 0)
            if keep_first and at_first.size and at_first[0] not in order:
                order = np.append(order, at_first[0])  # the first start, carried last
            survivors, points = survivors[order], np.asarray(batch.y)[order]
            if batch.stopped == "interrupted":
                break
        start_losses = round_losses[0]
    obj = planned(obj, y_init if ys is None else points)  # where the schedule runs from
    background = []

    def warm_jacobian(state):
        # Compile the Jacobian materialisation (for the standard errors) while the first
        # step compiles: XLA compiles in parallel threads.
        if uncertainty and not background:
            background.append(driver.in_background(_warm, state, params))
    run_options = dict(patience=patience, min_improvement=min_improvement,
                       loss_rtol=loss_rtol, frame_every=frame_every, progress=progress,
                       callback=callback, on_init=warm_jacobian)
    if ys is None:
        obj, chosen = _run_stages(obj, solver_obj, y, stages, margin, run_options)
        finalists = ()
    else:  # the `keep` best starts, each through the whole schedule; the lowest loss wins
        runs = []
        for i, point in zip(survivors, points):
            obj, run = _run_stages(obj, solver_obj, point, stages, margin, run_options)
            runs.append((int(i), run))
            if run.stopped == "interrupted":
                break
        finalists = tuple(Finalist(i, run.loss, run.steps, run.stopped) for i, run in runs)
        chosen = min((run for _, run in runs), key=lambda run: _rank(run.loss))
        if runs[-1][1].stopped == "interrupted":
            chosen.stopped, chosen.result = "interrupted", runs[-1][1].result
    y, last, stopped, result = chosen.y, chosen.last, chosen.stopped, chosen.result
    losses, frames, stage_ends = chosen.losses, chosen.frames, chosen.stage_ends
    initial_aux, total_steps = chosen.initial_aux, chosen.steps
    if stopped == "interrupted":
        dr.interrupt.clear()  # honoured: the caller may now write the results
    if last is None and stopped == "interrupted":  # before the first step: y is the best
        _, aux_y = evaluate(obj, y)  # y0, or the best multi-start point
        _, aux0 = evaluate(obj, y_init) if ys is not None else (None, aux_y)
        to_np = lambda aux: [np.asarray(jax.device_get(x)) for x in aux.rgb]  # noqa: E731
        return FitResult(objective=obj, solver=name, y0=y_init, y=np.asarray(y, np.float64),
                         initial_loss=float(aux0.loss), loss=float(aux_y.loss), losses=[],
                         stage_ends=stage_ends, frames=[], renders=to_np(aux_y),
                         initial_renders=to_np(aux0), steps=0,
                         stopped=stopped, result="interrupted before the first step",
                         seconds=time.perf_counter() - start, start_losses=start_losses,
                         round_losses=tuple(round_losses), finalists=finalists)
    if last is None:
        if stopped == "nan":
            raise FloatingPointError("fit: the loss is not finite at the initial point (check "
                                     "the targets for NaN/inf and the scene's values)")
        raise RuntimeError("fit: no step could be taken (fragment capacity kept overflowing)")
    if ys is not None or initial_aux is None:
        _, initial_aux = evaluate(obj, y_init)
    for thread in background:
        thread.join()
    unc = None
    if uncertainty:
        rJ = driver.final_jacobian(last)
        r, J = rJ if rJ is not None else jacobian(obj, y)
        unc = from_jacobian(params, y, r, J, obj.effective_count(),
                            quantization=obj.quantization(last.aux),
                            layout=obj.residual_layout())
        unc.warn(stacklevel=4)  # IdentifiabilityWarning / NoiseModelWarning, once per fit
    to_np = lambda aux: [np.asarray(jax.device_get(x)) for x in aux.rgb]  # noqa: E731
    return FitResult(objective=obj, solver=name, y0=y_init, y=np.asarray(y, np.float64),
                     initial_loss=float(initial_aux.loss), loss=float(last.loss),
                     losses=losses, stage_ends=stage_ends, frames=frames,
                     renders=to_np(last.aux), initial_renders=to_np(initial_aux),
                     steps=total_steps, stopped=stopped, result=result,
                     seconds=time.perf_counter() - start, uncertainty=unc,
                     start_losses=start_losses, round_losses=tuple(round_losses),
                     finalists=finalists)


def _loss_options(loss) -> dict:
    if loss is None:
        return {}
    if not isinstance(loss, LossConfig):
        raise TypeError(f"fit(loss=...) must be a fitting.LossConfig; got {type(loss).__name__}")
    return dict(rgb_weight=float(loss.rgb_weight), silhouette_weight=float(loss.silhouette_weight),
                pyramid_levels=loss.pyramid_levels, robust=loss.robust,
                robust_scale=float(loss.robust_scale), fade=loss.fade)


def fit(scene, targets, free, solver=None, *, settings: dr.RenderSettings | None = None,
        loss: LossConfig | None = None, build: Callable | None = None, steps: int = 50,
        **options) -> FitResult:
    """Fit the free leaves of `scene` to `targets` (see the module docstring).

    **Arguments:**

    - `scene`: the initial guess, a `diffrast.Scene` (or a pytree `build` turns into one).
    - `targets`: a sequence of `fitting.Target` (or images `[H W 3|4]`, alpha = mask), each
      seen by its `camera` (default: the scene's camera).
    - `free`: a `fitting.Free` or a sequence of them (the leaves to fit).
    - `solver`: an optimistix least-squares solver or minimiser, or an optax optimiser
      (default: Levenberg–Marquardt, `fitting.solvers.make_solver("lm")`).
    - `settings`: `diffrast.RenderSettings` (default: soft mode when a free leaf moves
      geometry, so silhouettes have gradients, else hard); its capacity is planned inside.
    - `loss`: a `fitting.LossConfig` (weights, pyramid, robust loss).
    - `build`: a module-level function `tree -> diffrast.Scene` (see `fitting.Params`).
    - `steps` and `options`: as for `fit_objective` (`schedule` for σ annealing, `starts`
      for multi-start, `patience`, `uncertainty`, `callback`, `progress`, …).

    **Returns:** an immutable `FitResult`: `.scene`, `.estimates` (value and standard errors
    per free leaf), `.losses`, `.stopped`, `.converged`.
    """
    _solver(solver)  # a name or a wrong type is refused before anything compiles
    if isinstance(targets, (Target, np.ndarray)) or hasattr(targets, "shape"):
        targets = [targets]
    targets = [t if isinstance(t, Target) else Target(t) for t in targets]
    if not targets:
        raise ValueError("fit(targets=...) needs at least one target image")
    params = Params.create(scene, free, cameras=[t.camera for t in targets], build=build)
    if settings is None:
        settings = dr.RenderSettings(mode="soft" if params.geometric else "hard")
    if not isinstance(settings, dr.RenderSettings):
        raise TypeError(f"fit(settings=...) must be a diffrast.RenderSettings; got "
                        f"{type(settings).__name__}")
    objective = Objective.create(params, targets, settings, **_loss_options(loss))
    return fit_objective(objective, solver=solver, steps=steps, **options)
