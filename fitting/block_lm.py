"""Levenberg–Marquardt for block-structured least squares: shared parameters plus one block of
local parameters per item (per photo, per view, per start), solved through the Schur
complement so the cost grows linearly in the number of items.

    result = block_lm(residual, shared, local, data, shared_plus=..., local_plus=...)

The problem is `min Σ_j ½‖r_j(s, l_j)‖²` with `r_j = residual(s, l_j, data_j)` (`[m]` per
item). Each item's Jacobian `[J_s J_l]_j` is formed in forward mode (one `jax.jvp` per tangent
direction, `vmap`ped over directions; items one after another on CPU, `vmap`ped elsewhere),
then the damped normal equations

    [H_ss + λD_s   H_sl     ] [δs]     [g_s]
    [H_ls          H_ll + λD_l] [δl] = − [g_l]        (H_ll block diagonal over items)

are solved by eliminating the local blocks: `(H_ss + λD_s − Σ_j H_sj S_j⁻¹ H_js) δs = −(g_s −
Σ_j H_sj S_j⁻¹ g_j)` with `S_j = H_jj + λD_j`, then `δl_j = −S_j⁻¹(g_j + H_js δs)`. Memory is
`O(items · m · (n_s + n_l))` for the Jacobians and `O(n_s²)` for the reduced system: a photo
set of 96 lights with 5 parameters each is a 4 × 4 system, not a 484 × 484 one. Damping is
Marquardt's (`D = diag(H)`, floored) with Nielsen's update of λ; a step is accepted when it
lowers the cost.

Parameters live on manifolds: `shared_plus(s, δ)` and `local_plus(l, δ)` map a state and a
tangent vector (`[n_s]`, `[n_l]`) to a new state (e.g. a direction rotated about two axes
perpendicular to it), and `residual` is linearised at `δ = 0` of the current state, so
directions, rotations and positive scales need no gauge or bound handling.

The whole solve is one compiled `lax.while_loop` (`jax.jit`), so a photo set of any size is
one program; items are independent given `s`, so `n_s = 0` (no shared parameters) is a batch
of independent fits.
"""

from __future__ import annotations

from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Bool, Float, Int, PyTree

__all__ = ["BlockLMResult", "block_lm"]


class BlockLMResult(eqx.Module):
    """**Fields:** `shared`, `local` (the final states, `local` batched over items), `cost`
    `[]` (½ Σ‖r‖²), `initial_cost` `[]`, `item_cost` `[items]`, `steps` `[]` (iterations,
    accepted or not), `converged` `[]` (MINPACK's tests: the actual and predicted relative
    reductions of a step both below `rtol`, a predicted reduction below rounding, or the
    scaled gradient below `gtol`), `damping` `[]` (the final λ; a fit that stopped at
    `max_steps` or with λ > 1e16 is not converged)."""

    shared: PyTree
    local: PyTree
    cost: Float[Array, ""]
    initial_cost: Float[Array, ""]
    item_cost: Float[Array, " items"]
    steps: Int[Array, ""]
    converged: Bool[Array, ""]
    damping: Float[Array, ""]


def _additive(x, d):
    return x + d


def block_lm(residual: Callable, shared: PyTree, local: PyTree, data: PyTree, *,
             n_shared: int, n_local: int, shared_plus: Callable = _additive,
             local_plus: Callable = _additive, max_steps: int = 50,
             rtol: float | Float[ArrayLike, ""] = 1e-6,
             gtol: float | Float[ArrayLike, ""] = 1e-10,
             damping: float | Float[ArrayLike, ""] = 1e-3) -> BlockLMResult:
    """Minimise `Σ_j ½‖residual(s, l_j, data_j)‖²` (see the module docstring).

    **Arguments:**

    - `residual`: `(shared_state, local_state_j, data_j) -> [m]` residuals of item j.
    - `shared`: the shared state (a pytree); `local`: the local states, every leaf with a
      leading item axis; `data`: per-item data, every leaf with the same leading axis.
    - `n_shared`, `n_local`: tangent dimensions (static; `n_shared` may be 0).
    - `shared_plus(state, δ[n_shared])`, `local_plus(state_j, δ[n_local])`: retractions
      (default: `state + δ` for flat `[n]` states).
    - `max_steps`: iteration limit (static); `rtol`: stop when a step's actual and
      predicted relative reductions of the cost are both below `rtol`; `gtol`: or when the largest scaled gradient entry
      `|g_i| / sqrt(H_ii)` is below `gtol · sqrt(2·cost)`; `damping`: the initial λ.

    **Returns:** a `BlockLMResult`. The tolerances and damping are array arguments of one
    compiled program (changing them never recompiles); `residual` and the retractions are
    static (module-level functions or equinox modules, so repeated calls share the program).
    """
    for name, v in (("n_shared", n_shared), ("n_local", n_local), ("max_steps", max_steps)):
        if not (isinstance(v, int) and not isinstance(v, bool) and v >= (name != "n_shared")):
            raise ValueError(f"block_lm({name}=...) must be an int >= "
                             f"{int(name != 'n_shared')}; got {v!r}")
    leaves = jax.tree_util.tree_leaves(data)
    if not leaves:
        raise ValueError("block_lm(data=...) must have at least one array leaf (per item)")
    dtype = jnp.result_type(leaves[0])
    dtype = dtype if jnp.issubdtype(dtype, jnp.floating) else jnp.result_type(float)
    tol = [jnp.asarray(v, dtype) for v in (rtol, gtol, damping)]
    return _block_lm(residual, shared, local, data, n_shared, n_local, shared_plus, local_plus,
                     max_steps, *tol)


@eqx.filter_jit
def _block_lm(residual, shared, local, data, n_shared: int, n_local: int, shared_plus,
              local_plus, max_steps: int, rtol, gtol, damping) -> BlockLMResult:
    dtype = rtol.dtype
    n_s, n_l = n_shared, n_local
    zs = jnp.zeros((n_s,), dtype)

    def item_residual(s, l_j, d_j):
        return residual(s, l_j, d_j)

    def cost_of(s, l):
        r = jax.vmap(item_residual, in_axes=(None, 0, 0))(s, l, data)
        per = 0.5 * jnp.sum(r * r, axis=1)
        return jnp.sum(per), per

    def linearise(s, l):
        def one(l_j, d_j):
            def f(dz):
                return item_residual(shared_plus(s, dz[:n_s]), local_plus(l_j, dz[n_s:]), d_j)
            n = n_s + n_l
            z = jnp.zeros((n,), dtype)
            r = f(z)
            # Jacobian columns as rows, [n m] (the tangent axis leading: XLA:CPU is slow on
            # a tiny trailing axis), and [J r]ᵀ[J r] by one matrix product: H and g at once.
            C = jax.vmap(lambda t: jax.jvp(f, (z,), (t,))[1])(jnp.eye(n, dtype=dtype))
            Cr = jnp.concatenate([C, r[None]], axis=0)
            A = Cr @ Cr.T
            H, g = A[:n, :n], A[:n, n]
            return H[:n_s, :n_s], H[:n_s, n_s:], H[n_s:, n_s:], g[:n_s], g[n_s:]
        if jax.default_backend() == "cpu":
            # One item at a time: its [n m] Jacobian stays in cache (measured 4.7x faster
            # than the batched form on a 96-photo set, whose Jacobians are 160 MB).
            Hss, Hsl, Hll, gs, gl = jax.lax.map(lambda a: one(*a), (l, data))
        else:
            Hss, Hsl, Hll, gs, gl = jax.vmap(one)(l, data)
        return Hss.sum(0), Hsl, Hll, gs.sum(0), gl

    def solve(lin, lam):
        Hss, Hsl, Hll, gs, gl = lin
        tiny = jnp.finfo(dtype).eps
        Dl = jnp.maximum(jnp.diagonal(Hll, axis1=1, axis2=2), tiny)
        S = Hll + lam * jax.vmap(jnp.diag)(Dl)
        Sinv_g = jnp.linalg.solve(S, gl[..., None])[..., 0]             # [items, n_l]
        if n_s:
            Ds = jnp.maximum(jnp.diagonal(Hss), tiny)
            Sinv_Hls = jnp.linalg.solve(S, jnp.swapaxes(Hsl, 1, 2))    # [items, n_l, n_s]
            R = Hss + lam * jnp.diag(Ds) - jnp.einsum("jsl,jlt->st", Hsl, Sinv_Hls)
            rhs = -(gs - jnp.einsum("jsl,jl->s", Hsl, Sinv_g))
            ds = jnp.linalg.solve(R, rhs)
            dl = -(Sinv_g + jnp.einsum("jls,s->jl", Sinv_Hls, ds))
            pred = 0.5 * (lam * (ds @ (Ds * ds)) - gs @ ds)
        else:
            ds = zs
            dl = -Sinv_g
            pred = jnp.zeros((), dtype)
        pred = pred + 0.5 * jnp.sum(lam * Dl * dl * dl - gl * dl)
        return ds, dl, pred

    def scaled_gradient(lin):
        Hss, _, Hll, gs, gl = lin
        tiny = jnp.finfo(dtype).tiny
        g_l = jnp.abs(gl) / jnp.sqrt(jnp.maximum(jnp.diagonal(Hll, axis1=1, axis2=2), tiny))
        out = jnp.max(g_l)
        if n_s:
            out = jnp.maximum(out, jnp.max(jnp.abs(gs) / jnp.sqrt(jnp.maximum(
                jnp.diagonal(Hss), tiny))))
        return out

    cost0, _ = cost_of(shared, local)
    lam0 = jnp.asarray(damping, dtype)

    def cond(c):
        return (c["steps"] < max_steps) & ~c["done"]

    def body(c):
        s, l, cost, lam, nu = c["s"], c["l"], c["cost"], c["lam"], c["nu"]
        lin = linearise(s, l)
        small_g = scaled_gradient(lin) <= gtol * jnp.sqrt(2 * cost)
        ds, dl, pred = solve(lin, lam)
        s_new = shared_plus(s, ds)
        l_new = jax.vmap(local_plus)(l, dl)
        new, _ = cost_of(s_new, l_new)
        rho = (cost - new) / jnp.where(pred > 0, pred, 1)
        ok = jnp.isfinite(new) & (new < cost) & (pred > 0)
        lam_ok = lam * jnp.maximum(1 / 3, 1 - (2 * rho - 1) ** 3)
        # MINPACK's tests: the actual and the predicted relative reductions both below rtol,
        # or a predicted reduction below rounding (nothing left to gain in this dtype).
        rel_pred = pred / cost
        small_step = ((jnp.abs(cost - new) <= rtol * cost) & (rel_pred <= rtol)
                      & (rho <= 2)) | (rel_pred <= 4 * jnp.finfo(dtype).eps)
        pick = lambda a, b: jax.tree_util.tree_map(lambda x, y: jnp.where(ok, x, y), a, b)  # noqa: E731
        return dict(s=pick(s_new, s), l=pick(l_new, l), cost=jnp.where(ok, new, cost),
                    lam=jnp.where(ok, lam_ok, lam * nu), nu=jnp.where(ok, 2.0, 2 * nu),
                    steps=c["steps"] + 1,
                    done=small_g | small_step | (lam > 1e16),
                    converged=small_g | small_step)

    init = dict(s=shared, l=local, cost=cost0, lam=lam0, nu=jnp.asarray(2.0, dtype),
                steps=jnp.zeros((), jnp.int32), done=jnp.zeros((), bool),
                converged=jnp.zeros((), bool))
    out = jax.lax.while_loop(cond, body, init)
    cost, per = cost_of(out["s"], out["l"])
    return BlockLMResult(shared=out["s"], local=out["l"], cost=cost, initial_cost=cost0,
                         item_cost=per, steps=out["steps"], converged=out["converged"],
                         damping=out["lam"])
