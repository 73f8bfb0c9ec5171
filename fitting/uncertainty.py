"""Standard errors of the free parameters from `JᵀJ` at the optimum, in user units.

At a least-squares optimum `y*` with residuals `r` (`[m]`) and Jacobian `J = ∂r/∂y`
(`[m n]`), the usual linearised estimate is

    cov_y = s² (JᵀJ)⁻¹,   s² = r·r / (m − n),

(`m` counts the residuals that carry information: masked-out pixels are not counted). The
user-facing values `u = g(y)` (`Params.user_vector`: positions, intensities, ka…,
translation and rotation vector in degrees) get `cov_u = G cov_y Gᵀ` with `G = ∂g/∂y` (the
delta method), and `stderr = sqrt(diag(cov_u))`. `JᵀJ` is inverted in float64 after scaling
it to unit diagonal; directions it cannot resolve (eigenvalues below `1e-10` of the largest,
e.g. ka together with the ambient intensity) give `inf` standard errors for every parameter
they involve, and `rank` reports the identifiable dimension. These are the errors of the
linearised model with independent, equal-variance pixel noise; with a pyramid or a robust
loss they are indicative only.

Quantised targets. An 8-bit (or 16-bit) target is the true image rounded to `L` levels, and
that rounding error is not independent noise: pixels of equal intensity share the same error
(a flat region shares one), so the plain estimate above can be many standard errors off. The
rounding error of a pixel whose continuous value is `x` levels is the sawtooth
`q(x) = round(x) − x`; modelling the unknown sub-level offset of the whole image as a
uniformly random phase `u` (`q_i = saw(x_i + u)`) gives the exact covariance
`Cov(q_i, q_j) = R(x_i − x_j)` with `R(Δ) = Σ_{k≥1} cos(2πkΔ) / (2π²k²)` (`R(0) = 1/12`).
Its effect on the estimate `δy ≈ −A q`, `A = (JᵀJ)⁻¹Jᵀ`, is then

    cov_q = Σ_k 1/(2π²k²) · (A c_k c_kᵀ Aᵀ + A s_k s_kᵀ Aᵀ),
    c_k = a ⊙ cos(2πk x),   s_k = a ⊙ sin(2πk x)

(`a` the residual change per level, 64 terms), and the independent part keeps only the
variance left after the rounding's own `a²/12`: `cov_y = max(s² − ⟨a²⟩/12, 0)·(JᵀJ)⁻¹ +
cov_q`. `tests/test_uncertainty_calibration.py` checks over seeded fits to 8-bit, 16-bit and
noisy targets that `|error| / stderr < 3` in at least 95 % of cases.
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .objective import Objective, jacobian_columns, residual_fn
from .params import Params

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
    (r, _), J = jacobian_columns(lambda y: residual_fn(y, objective), y)
    return r, J


_residuals = eqx.filter_jit(residual_fn)


@eqx.filter_jit
def _user_jacobian(params, y):
    return params.user_vector(y), jax.jacfwd(params.user_vector)(y)


def user_jacobian(params: Params, y) -> tuple[np.ndarray, np.ndarray]:
    """`(u, G)`: the user-facing values `params.user_vector(y)` and `G = ∂u/∂y`."""
    u, G = _user_jacobian(params, jnp.asarray(y, params.dtype))
    return np.asarray(u, np.float64), np.asarray(G, np.float64)


def jacobian(objective: Objective, y) -> tuple[np.ndarray, np.ndarray]:
    """`(r [m], J [m n])` at `y` by forward mode (one compiled function, cached)."""
    r, J = _jacobian(jnp.asarray(y, objective.params.dtype), objective)
    return np.asarray(r), np.asarray(J)


_HARMONICS = 64


def _rounding_covariance(A: np.ndarray, x: np.ndarray, a: np.ndarray) -> np.ndarray:
    """`cov_q` of the module docstring: `A` `[n m]`, `x` levels `[m]`, `a` residual per level."""
    cov = np.zeros((A.shape[0], A.shape[0]))
    used = a != 0
    A, x, a = A[:, used], x[used], a[used]
    phase = 2 * np.pi * np.mod(x, 1.0)
    for k in range(1, _HARMONICS + 1):
        c = A @ (a * np.cos(k * phase))
        s = A @ (a * np.sin(k * phase))
        cov += (np.outer(c, c) + np.outer(s, s)) / (2 * np.pi**2 * k**2)
    return cov


def from_jacobian(params: Params, y, r, J, m: float, quantization=None) -> Uncertainty:
    """Standard errors from residuals `r`, Jacobian `J` at `y` and `m` informative residuals
    (see the module docstring). `quantization` is `(x, a)` from
    `Objective.quantization` (None: the targets are not quantised)."""
    r = np.asarray(r, np.float64)
    J = np.asarray(J, np.float64)
    n = J.shape[1]
    if J.shape[0] != r.shape[0] or n != params.size:
        raise ValueError(f"from_jacobian: J {J.shape} does not match r {r.shape} and "
                         f"{params.size} parameters")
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
    if quantization is not None:
        x, a = (np.asarray(v, np.float64) for v in quantization)
        if x.shape != r.shape or a.shape != r.shape:
            raise ValueError(f"from_jacobian: quantization arrays must have shape {r.shape}")
        rounding = float(np.sum(a**2)) / 12 / max(m, 1)
        A = (inv / np.outer(d_safe, d_safe)) @ J.T
        if 0 < s2 < np.inf:
            cov_y = max(s2 - rounding, 0.0) / s2 * cov_y
        cov_y = cov_y + _rounding_covariance(A, x, a)
    weak = dead | (np.abs(V[:, ~keep]) > 1e-6).any(axis=1)
    values, G = user_jacobian(params, y)
    cov_u = G @ cov_y @ G.T
    var = np.clip(np.diag(cov_u), 0, None)
    unresolved = (np.abs(G[:, weak]) > 0).any(axis=1) if weak.any() else np.zeros(len(var), bool)
    stderr = np.where(unresolved, np.inf, np.sqrt(var))
    return Uncertainty(labels=params.labels, values=np.asarray(values, np.float64),
                       stderr=stderr, cov=cov_u, cov_y=cov_y, s2=s2, m=m, n=n,
                       rank=int(keep.sum()))


def standard_errors(objective: Objective, y) -> Uncertainty:
    """Standard errors at `y` (the optimum) with a forward-mode Jacobian."""
    r, J = jacobian(objective, y)
    _, aux = _residuals(jnp.asarray(y, objective.params.dtype), objective)
    return from_jacobian(objective.params, y, r, J, objective.effective_count(),
                         quantization=objective.quantization(aux))
