"""The solvers by name: optimistix least squares and minimisers.

| name     | solver                                              | minimises        | Jacobian  |
|----------|-----------------------------------------------------|------------------|-----------|
| `lm`     | Levenberg–Marquardt (damped Newton + trust region)  | ½‖r(y)‖²         | forward   |
| `gn`     | `optx.GaussNewton`                                  | ½‖r(y)‖²         | forward   |
| `dogleg` | Powell's dogleg (dogleg descent + trust region)     | ½‖r(y)‖²         | forward   |
| `bfgs`   | `optx.BFGS`                                         | ½‖r(y)‖² scalar  | gradient  |
| `adam`   | `optx.OptaxMinimiser(optax.adam(learning_rate))`    | ½‖r(y)‖² scalar  | gradient  |

`lm` and `dogleg` are optimistix's own `DampedNewtonDescent` / `DoglegDescent` with a
`ClassicalTrustRegion` (exactly `optx.LevenbergMarquardt` / `optx.Dogleg`), but with the
usual Moré/Nielsen trust-region constants: grow the region (÷3 the damping) when the actual
reduction is at least half the predicted one, reject only below 1e-3 of it. optimistix's
defaults (grow only above 0.99) leave the damping high after one rejected step, which costs
two to three times more steps on render residuals, which are far from quadratic.

The least-squares solvers build `J` with `n` forward-mode products per step (cheap for the
few parameters of a pose/light/material fit); the minimisers need one gradient per step,
which suits many parameters (per-vertex colours).
"""

from __future__ import annotations

from collections.abc import Callable

import lineax as lx
import optax
import optimistix as optx
from jaxtyping import Array, PyTree

__all__ = ["SOLVERS", "LEAST_SQUARES", "LevenbergMarquardt", "Dogleg", "make_solver",
           "is_least_squares"]

SOLVERS = ("lm", "gn", "dogleg", "bfgs", "adam")
LEAST_SQUARES = ("lm", "gn", "dogleg")


def _quiet(**kwargs) -> None:
    """No verbose output (a module-level function: solvers are hashed as static data)."""
    del kwargs


def _trust_region() -> optx.ClassicalTrustRegion:
    return optx.ClassicalTrustRegion(high_cutoff=0.5, low_cutoff=1e-3, high_constant=3.0,
                                     low_constant=0.25)


class _TrustRegionGaussNewton(optx.AbstractGaussNewton):
    """A Gauss–Newton-family solver with `descent` and the trust region of the module
    docstring (`_trust_region`); subclasses choose the descent."""

    rtol: float
    atol: float
    norm: Callable[[PyTree], Array]
    descent: optx.AbstractDescent
    search: optx.ClassicalTrustRegion
    verbose: Callable[..., None]

    def __init__(self, rtol: float, atol: float, norm, descent: optx.AbstractDescent):
        self.rtol, self.atol, self.norm = rtol, atol, norm
        self.descent = descent
        self.search = _trust_region()
        self.verbose = _quiet


class LevenbergMarquardt(_TrustRegionGaussNewton):
    """Levenberg–Marquardt: optimistix's damped Newton descent (λ = 1/step size) with the
    trust-region constants of the module docstring."""

    def __init__(self, rtol: float, atol: float, norm=optx.max_norm,
                 linear_solver: lx.AbstractLinearSolver = lx.QR()):
        super().__init__(rtol, atol, norm, optx.DampedNewtonDescent(linear_solver=linear_solver))


class Dogleg(_TrustRegionGaussNewton):
    """Powell's dogleg: optimistix's dogleg descent with the trust-region constants of the
    module docstring (the region is a radius in `y`, starting at 1)."""

    def __init__(self, rtol: float, atol: float, norm=optx.max_norm,
                 linear_solver: lx.AbstractLinearSolver = lx.AutoLinearSolver(well_posed=None)):
        super().__init__(rtol, atol, norm, optx.DoglegDescent(linear_solver=linear_solver))


def make_solver(name: str, *, rtol: float = 1e-6, atol: float = 1e-8,
                learning_rate: float = 0.02):
    """The optimistix solver called `name` (see the table), with Cauchy termination
    tolerances `rtol`/`atol` (on both the step in `y` and the change of the residuals)."""
    if name not in SOLVERS:
        raise ValueError(f"solver must be one of {', '.join(SOLVERS)}; got {name!r}")
    for arg, v in (("rtol", rtol), ("atol", atol), ("learning_rate", learning_rate)):
        if not float(v) > 0:
            raise ValueError(f"make_solver({arg}=...) must be > 0; got {v!r}")
    if name == "lm":
        return LevenbergMarquardt(rtol=rtol, atol=atol)
    if name == "gn":
        return optx.GaussNewton(rtol=rtol, atol=atol)
    if name == "dogleg":
        return Dogleg(rtol=rtol, atol=atol)
    if name == "bfgs":
        return optx.BFGS(rtol=rtol, atol=atol)
    return optx.OptaxMinimiser(optax.adam(learning_rate), rtol=rtol, atol=atol)


def is_least_squares(solver) -> bool:
    """Whether `solver` consumes a residual vector (else a scalar loss)."""
    if isinstance(solver, optx.AbstractMinimiser):
        return False
    if isinstance(solver, optx.AbstractLeastSquaresSolver):
        return True
    raise TypeError(f"solver must be an optimistix least-squares solver or minimiser; got "
                    f"{type(solver).__name__}")
