"""Standard errors of the free parameters from `JᵀJ` at the optimum, in user units.

At a least-squares optimum `y*` with residuals `r` (`[m]`) and Jacobian `J = ∂r/∂y`
(`[m n]`), the usual linearised estimate is

    cov_y = s² (JᵀJ)⁻¹,   s² = r·r / (m − n),

(`m` counts the residuals that carry information: masked-out pixels are not counted). The
user-facing values `u = g(y)` (`ParamSpace.user_vector`: positions, intensities, ka…,
translation and rotation vector in degrees) get `cov_u = G cov_y Gᵀ` with `G = ∂g/∂y` (the
delta method), and `stderr = sqrt(diag(cov_u))`. `JᵀJ` is inverted in float64 after scaling
it to unit diagonal; directions it cannot resolve (eigenvalues below `1e-10` of the largest,
e.g. ka together with the ambient intensity) give `inf` standard errors for every parameter
they involve, and `rank` reports the identifiable dimension. These are the errors of the
linearised model with independent, equal-variance pixel noise; with a pyramid or a robust
loss they are indicative only.
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .objective import Objective, residual_fn
from .space import ParamSpace

__all__ = ["Uncertainty", "jacobian", "user_jacobian", "from_jacobian", "standard_errors"]

_RANK_RTOL = 1e-10


@dataclasses.dataclass
class Uncertainty:
    """`labels`, `values` (user units), `stderr` (same units, `inf` where unidentifiable),
    `cov` (user covariance), `cov_y` (of `y`), `s2` (residual variance), `m`, `n`, `rank`."""

    labels: tuple
    values: np.ndarray
    stderr: np.ndarray
    cov: np.ndarray
    cov_y: np.ndarray
    s2: float
    m: float
    n: int
    rank: int

    def as_dict(self) -> dict:
        """`{label: (value, stderr)}`."""
        return {lab: (float(v), float(s)) for lab, v, s in zip(self.labels, self.values,
                                                              self.stderr)}


@eqx.filter_jit
def _jacobian(y, objective):
    def f(y):
        r, _ = residual_fn(y, objective)
        return r, r

    J, r = jax.jacfwd(f, has_aux=True)(y)
    return r, J


@eqx.filter_jit
def _user_jacobian(space, y):
    return space.user_vector(y), jax.jacfwd(space.user_vector)(y)


def user_jacobian(space: ParamSpace, y) -> tuple[np.ndarray, np.ndarray]:
    """`(u, G)`: the user-facing values `space.user_vector(y)` and `G = ∂u/∂y`."""
    u, G = _user_jacobian(space, jnp.asarray(y, space.dtype))
    return np.asarray(u, np.float64), np.asarray(G, np.float64)


def jacobian(objective: Objective, y) -> tuple[np.ndarray, np.ndarray]:
    """`(r [m], J [m n])` at `y` by forward mode (one compiled function, cached)."""
    r, J = _jacobian(jnp.asarray(y, objective.space.dtype), objective)
    return np.asarray(r), np.asarray(J)


def from_jacobian(space: ParamSpace, y, r, J, m: float) -> Uncertainty:
    """Standard errors from residuals `r`, Jacobian `J` at `y` and `m` informative residuals
    (see the module docstring)."""
    r = np.asarray(r, np.float64)
    J = np.asarray(J, np.float64)
    n = J.shape[1]
    if J.shape[0] != r.shape[0] or n != space.size:
        raise ValueError(f"from_jacobian: J {J.shape} does not match r {r.shape} and "
                         f"{space.size} parameters")
    dof = m - n
    s2 = float(r @ r / dof) if dof > 0 else float("inf")
    JtJ = J.T @ J
    d = np.sqrt(np.diag(JtJ))
    dead = ~(d > 0)
    d_safe = np.where(dead, 1.0, d)
    C = JtJ / np.outer(d_safe, d_safe)
    w, V = np.linalg.eigh(C)
    keep = w > _RANK_RTOL * max(float(w.max()), 0.0)
    inv = (V[:, keep] / w[keep]) @ V[:, keep].T
    cov_y = s2 * inv / np.outer(d_safe, d_safe)
    weak = dead | (np.abs(V[:, ~keep]) > 1e-6).any(axis=1)
    values, G = user_jacobian(space, y)
    cov_u = G @ cov_y @ G.T
    var = np.clip(np.diag(cov_u), 0, None)
    unresolved = (np.abs(G[:, weak]) > 0).any(axis=1) if weak.any() else np.zeros(len(var), bool)
    stderr = np.where(unresolved, np.inf, np.sqrt(var))
    return Uncertainty(labels=space.labels, values=np.asarray(values, np.float64),
                       stderr=stderr, cov=cov_u, cov_y=cov_y, s2=s2, m=m, n=n,
                       rank=int(keep.sum()))


def standard_errors(objective: Objective, y) -> Uncertainty:
    """Standard errors at `y` (the optimum) with a forward-mode Jacobian."""
    r, J = jacobian(objective, y)
    return from_jacobian(objective.space, y, r, J, objective.effective_count())
