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

Checks of the result (`Uncertainty.warnings`; `fitting.fit` issues them as Python warnings,
see `fitting._warnings`):

* Identifiability. `condition` is the condition number of the unit-diagonal `JᵀJ` (`inf`
  when rank-deficient). Above `CONDITION_LIMIT` (1e8: some combination of the parameters is
  10⁴ times less determined than the parameters one by one) an `IdentifiabilityWarning`
  names the parameters of each weak eigenvector (those carrying at least 1 % of it), e.g.
  `material.kd` and `lights[1].intensity`, which only enter as a product when `ks = 0`.
  `unidentified` holds those groups of names.
* The noise model. The errors above assume independent pixel noise; on real photos the
  residuals are mostly model misfit (shading, geometry, camera), smooth over many pixels, and
  then the errors are too small. `stderr_spatial` is a spatially correlated estimate
  computed from the residuals themselves: the sandwich `A Ŝ Aᵀ` with `Ŝ_ij = K_ij r_i r_j`
  and the 2-D Bartlett kernel `K = (1 − |dx|/b)(1 − |dy|/b)` over neighbouring pixels (all
  channels) of the same residual image (`Objective.residual_layout`; images are
  independent of each other), with the bandwidth `b` from the residuals' neighbour
  correlation ρ by Andrews' AR(1) rule `b = 1.1447 (α N)^{1/3}`, `α = 4ρ²/((1−ρ)²(1+ρ)²)`,
  `N` the image side, `b ∈ [2, N/2]`. For independent noise it agrees with `stderr`; where
  `stderr_spatial / stderr` (`stderr_factor`, the largest over the parameters) exceeds
  `FACTOR_LIMIT` (2) and the residual RMS is more than twice the quantisation noise
  (`step/√12`; rounding alone is handled above; for float targets 10 machine epsilons of the
  fit's dtype, i.e. an exact synthetic target), a `NoiseModelWarning` says that the
  standard errors may be about that many times too small. Computed for up to
  `SPATIAL_MAX_PARAMETERS` (64) parameters.
"""

from __future__ import annotations

import dataclasses
import warnings

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._warnings import IdentifiabilityWarning, NoiseModelWarning
from .objective import Objective, jacobian_columns, residual_fn
from .params import Params
from .reparam import Rigid

__all__ = ["Uncertainty", "jacobian", "user_jacobian", "from_jacobian", "standard_errors",
           "CONDITION_LIMIT", "FACTOR_LIMIT", "SPATIAL_MAX_PARAMETERS"]

_RANK_RTOL = 1e-10
CONDITION_LIMIT = 1e8
FACTOR_LIMIT = 2.0
SPATIAL_MAX_PARAMETERS = 64
_INVOLVED = 0.1  # a parameter is named when it carries >= 1 % (0.1²) of a weak direction


@dataclasses.dataclass
class Uncertainty:
    """Standard errors and the checks of the module docstring.

    **Fields:** `labels`, `values` (user units), `stderr` (same units, `inf` where
    unidentifiable), `cov` (user covariance), `cov_y` (of `y`), `s2` (residual variance),
    `m`, `n`, `rank`; `condition` (of the unit-diagonal `JᵀJ`, `inf` when rank-deficient),
    `unidentified` (groups of parameter names, one per weak direction); `stderr_spatial`
    (the spatially correlated estimate, NaN when not computed), `stderr_factor` (the largest
    `stderr_spatial / stderr`, NaN when not computed), `bandwidth` (its largest `b`, pixels),
    `residual_rms`, `quantization_rms` (`step/√12` of the targets, 0 for float targets);
    `warnings` (`FitWarning` instances: `str(w)` is the message, `type(w)` the category).
    """

    labels: tuple
    values: np.ndarray
    stderr: np.ndarray
    cov: np.ndarray
    cov_y: np.ndarray
    s2: float
    m: float
    n: int
    rank: int
    condition: float = float("nan")
    unidentified: tuple = ()
    stderr_spatial: np.ndarray | None = None
    stderr_factor: float = float("nan")
    bandwidth: int = 0
    residual_rms: float = float("nan")
    quantization_rms: float = 0.0
    warnings: tuple = ()

    def as_dict(self) -> dict:
        """`{label: (value, stderr)}`."""
        return {lab: (float(v), float(s)) for lab, v, s in zip(self.labels, self.values,
                                                              self.stderr)}

    def warn(self, stacklevel: int = 2) -> None:
        """Issue `warnings` as Python warnings (each with its category)."""
        for w in self.warnings:
            warnings.warn(w, stacklevel=stacklevel + 1)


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


def _y_names(params: Params) -> list[str]:
    """One name per entry of `y`: the element label where an entry is one user value, else
    the leaf's name (a direction's two angles; a pose's `.rotation` / `.translation`)."""
    out: list[str] = []
    for name, r in zip(params.names, params.reparams):
        labels = r.labels(name)
        if isinstance(r, Rigid):  # y is the twist (ω, v), of each part of a stack
            out += r.twist_names(name)
        elif len(labels) == r.size:
            out += list(labels)
        else:
            out += [name] * r.size
    return out


def _involved(v: np.ndarray, names: list[str]) -> tuple[str, ...]:
    """The names carrying at least `_INVOLVED²` of the unit vector `v`, largest first."""
    weight: dict[str, float] = {}
    for name, x in zip(names, v):
        weight[name] = weight.get(name, 0.0) + float(x) ** 2
    return tuple(n for n, w in sorted(weight.items(), key=lambda item: -item[1])
                 if w >= _INVOLVED**2)


def _box_sums(x: np.ndarray, b: int) -> np.ndarray:
    """Sums of `x` (`[k H W]`) over every `b`x`b` window overlapping the image (zero padded):
    `[k H+b-1 W+b-1]`."""
    k, h, w = x.shape
    p = np.zeros((k, h + 2 * b - 1, w + 2 * b - 1))
    p[:, b:b + h, b:b + w] = x
    c = p.cumsum(axis=1).cumsum(axis=2)
    return c[:, b:, b:] - c[:, :-b, b:] - c[:, b:, :-b] + c[:, :-b, :-b]


def _bandwidth(e: np.ndarray) -> tuple[int, float]:
    """`(b, ρ)`: Andrews' AR(1) Bartlett bandwidth for a residual image `e` `[H W]` (see the
    module docstring) and the neighbour correlation it comes from."""
    energy = float(np.sum(e * e))
    if not energy > 0:
        return 2, 0.0
    rho = (float(np.sum(e[1:] * e[:-1])) + float(np.sum(e[:, 1:] * e[:, :-1]))) / (2 * energy)
    rho = min(max(rho, 0.0), 0.97)
    side = min(e.shape)
    alpha = 4 * rho**2 / ((1 - rho) ** 2 * (1 + rho) ** 2)
    b = round(1.1447 * (alpha * side) ** (1 / 3)) if alpha > 0 else 2
    return int(min(max(b, 2), max(side // 2, 2))), rho


def _spatial_cov(A: np.ndarray, r: np.ndarray, layout) -> tuple[np.ndarray, int, float]:
    """`(A Ŝ Aᵀ, largest b, ρ of the first image)` (module docstring); residuals outside
    `layout` count as independent (`Ŝ_ii = r_i²`)."""
    n = A.shape[0]
    cov = np.zeros((n, n))
    X = A * r[None, :]
    covered = np.zeros(r.shape[0], bool)
    b_max, rho0 = 0, float("nan")
    for offset, h, w, c in layout:
        sl = slice(offset, offset + h * w * c)
        covered[sl] = True
        x = X[:, sl].reshape(n, h, w, c).sum(axis=-1)  # channels of one pixel together
        b, rho = _bandwidth(r[sl].reshape(h, w, c).sum(axis=-1))
        rho0 = rho if np.isnan(rho0) else rho0
        b_max = max(b_max, b)
        S = _box_sums(x, b).reshape(n, -1)
        cov += (S @ S.T) / b**2
    rest = X[:, ~covered]
    return cov + rest @ rest.T, b_max, rho0


def _and(names) -> str:
    names = list(names)
    return names[0] if len(names) == 1 else ", ".join(names[:-1]) + " and " + names[-1]


_LISTED = 8


def _listed(items, sep: str = ", ") -> str:
    """The first `_LISTED` items joined by `sep`, then how many more."""
    items = list(items)
    more = len(items) - _LISTED
    return sep.join(items[:_LISTED]) + (f"{sep}and {more} more" if more > 0 else "")


def _identifiability(names, w, V, keep, condition) -> tuple[tuple, list]:
    groups, messages = [], []
    weak = np.flatnonzero(w <= max(float(w.max()), 0.0) / CONDITION_LIMIT)
    for j in weak:
        group = _involved(V[:, j], names)
        if group and group not in groups:
            groups.append(group)
    if not groups:
        return (), []
    rank, n = int(keep.sum()), len(w)
    how = (f"JᵀJ has rank {rank} of {n}" if rank < n else
           f"the condition number of JᵀJ is {condition:.1e}")
    alone = [g[0] for g in groups if len(g) == 1]
    together = [g for g in groups if len(g) > 1]
    said = []
    if alone:
        said.append(f"{_listed(alone)} (changing {'it' if len(alone) == 1 else 'each'} "
                    f"alone leaves the renders (almost) unchanged: not seen, or too weakly)")
    if together:
        said.append(f"{_listed([_and(g) for g in together], sep='; ')} separately (a change "
                    f"along {'that direction' if len(together) == 1 else 'those directions'} "
                    f"leaves the renders (almost) unchanged, as for values that only enter as "
                    f"a product, like a material's kd and a light's intensity when ks = 0)")
    messages.append(IdentifiabilityWarning(
        f"not identifiable ({how}): the targets do not determine {'; nor '.join(said)}; "
        f"such values are arbitrary and their standard errors are "
        f"{'inf' if rank < n else 'huge'}. Fix all but one of each group (or the unseen "
        f"ones), or add targets that tell them apart"))
    return tuple(groups), messages


def from_jacobian(params: Params, y, r, J, m: float, quantization=None,
                  layout=None) -> Uncertainty:
    """Standard errors and checks (see the module docstring) at `y`.

    **Arguments:**

    - `params`: the `Params` of the fit.
    - `y`: the optimum (`[n]`).
    - `r`, `J`: residuals `[m]` and Jacobian `[m n]` at `y`.
    - `m`: the number of informative residuals (masked-out pixels not counted).
    - `quantization`: `(x, a)` from `Objective.quantization` (None: no quantised target).
    - `layout`: the residual images, `Objective.residual_layout()` (None: no spatial
      estimate, no noise-model check).

    **Returns:** an `Uncertainty` (its `warnings` are not issued here; see `Uncertainty.warn`).
    """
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
    A = None
    quant_rms = 0.0
    if quantization is not None:
        x, a = (np.asarray(v, np.float64) for v in quantization)
        if x.shape != r.shape or a.shape != r.shape:
            raise ValueError(f"from_jacobian: quantization arrays must have shape {r.shape}")
        rounding = float(np.sum(a**2)) / 12 / max(m, 1)
        # What rounding alone would leave at this fit: a·(x − round(x)) (0 where x is a
        # level, e.g. a black background).
        quant_rms = float(np.sqrt(np.sum((a * (x - np.round(x))) ** 2) / max(m, 1)))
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
    condition = float(w.max() / w.min()) if w.min() > 0 and keep.all() else float("inf")
    names = _y_names(params)
    # (a parameter that changes nothing has a zero row in C: an eigenvalue 0, found too)
    unidentified, found = _identifiability(names, w, V, keep, condition)
    residual_rms = float(np.sqrt(r @ r / max(m, 1)))
    spatial, factor, bandwidth = None, float("nan"), 0
    if layout is not None and n <= SPATIAL_MAX_PARAMETERS and 0 < s2 < np.inf:
        if A is None:
            A = (inv / np.outer(d_safe, d_safe)) @ J.T
        cov_s, bandwidth, rho = _spatial_cov(A, r, layout)
        spatial = np.sqrt(np.clip(np.diag(G @ cov_s @ G.T), 0, None))
        spatial = np.where(unresolved, np.inf, spatial)
        ok = np.isfinite(stderr) & (stderr > 0) & np.isfinite(spatial)
        if ok.any():
            ratios = spatial[ok] / stderr[ok]
            factor = float(ratios.max())
            worst = np.asarray(params.labels)[ok][int(np.argmax(ratios))]
            # Residuals at the targets' quantisation (or, for float targets, at the fit's
            # rounding, 10 eps) are no misfit: the rounding term above covers them.
            floor = max(quant_rms, 10 * float(np.finfo(params.dtype).eps))
            excess = residual_rms / floor
            if factor > FACTOR_LIMIT and excess > 2:
                noise = (f", {excess:.0f}x what the targets' rounding leaves"
                         if quant_rms > 0 else "")
                found.append(NoiseModelWarning(
                    f"the residuals are far from independent pixel noise (RMS "
                    f"{residual_rms:.3g}{noise}; neighbour correlation {rho:.2f}): the model "
                    f"does not explain the targets down to noise, and the standard errors, "
                    f"which assume independent noise, are likely about {factor:.1f}x too "
                    f"small or more (most for {worst}); stderr_spatial is a spatially "
                    f"correlated estimate (still a lower bound for misfit that is smooth "
                    f"across the whole image)"))
    return Uncertainty(labels=params.labels, values=np.asarray(values, np.float64),
                       stderr=stderr, cov=cov_u, cov_y=cov_y, s2=s2, m=m, n=n,
                       rank=int(keep.sum()), condition=condition, unidentified=unidentified,
                       stderr_spatial=spatial, stderr_factor=factor, bandwidth=bandwidth,
                       residual_rms=residual_rms, quantization_rms=quant_rms,
                       warnings=tuple(found))


def standard_errors(objective: Objective, y, *, warn: bool = True) -> Uncertainty:
    """Standard errors and checks at `y` (the optimum) with a forward-mode Jacobian.

    **Arguments:**

    - `objective`: the fit's `Objective`.
    - `y`: the optimum (`[n]`).
    - `warn`: issue the checks' `FitWarning`s (see the module docstring).

    **Returns:** an `Uncertainty`.
    """
    r, J = jacobian(objective, y)
    _, aux = _residuals(jnp.asarray(y, objective.params.dtype), objective)
    unc = from_jacobian(objective.params, y, r, J, objective.effective_count(),
                        quantization=objective.quantization(aux),
                        layout=objective.residual_layout())
    if warn:
        unc.warn(stacklevel=2)
    return unc
