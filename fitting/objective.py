"""`Objective`: parameters + target images + render settings + loss → residuals of `y`.

    objective = Objective.create(params, [target_rgba, ...], settings)   # (fitting.fit does this)
    r, aux = residual_fn(y, objective)       # [m] residuals (least squares)
    loss, aux = scalar_fn(y, objective)      # ½‖r‖² (minimisers)

`lsq_fn` is `residual_fn` with a custom JVP that forms the Jacobian once per evaluation (what
the Gauss–Newton family of solvers is given, see its docstring).

`residual_fn` and `scalar_fn` are module-level functions of `(y, objective)` (optimistix's
`fn(y, args)`), so the objective (targets, σ, γ, weights, base values) is an *argument*:
changing σ/γ for annealing or swapping targets never recompiles. Per view the residuals are

    robust( rgb_weight · pyramid(mask ⊙ (rgb − target)) ,  silhouette_weight · (alpha − mask) )

concatenated over views, then the prior residuals `deviation / sigma` of the free leaves
with a `fitting.Prior` (Gaussian, not robustified; MAP estimation). `rgb` is the render
(exactly what `diffrast.render` and `diffrast render` produce, so targets rendered by
diffrast match the model). With
`LossConfig(fade=True)` it is faded to the background where the coverage is low (see there).
The silhouette block exists only for targets with a mask (the alpha channel of an RGBA
target) when `silhouette_weight > 0`. `aux` (`Aux`) carries the loss, the
renders of every view, and the fragment-overflow flag.

Fragment capacity: `create` plans it at the initial scenes with `margin` (outside any
transformation) and renders with `on_overflow="flag"`; drivers check `aux.overflow` and call
`objective.replan(y)` (see `fitting.driver`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Bool, Float

import diffrast as dr

from . import losses
from .params import Params

__all__ = ["Target", "LossConfig", "Aux", "Objective", "residual_fn", "lsq_fn", "scalar_fn",
           "trace_count"]

_TRACES = {"residual_fn": 0}


def trace_count() -> int:
    """How many times `residual_fn` has been traced (Python-executed) in this process.

    Each new compilation traces it; a fit loop that does not recompile leaves it unchanged.
    """
    return _TRACES["residual_fn"]


class Target(eqx.Module):
    """One target image: `rgb` `[H W 3]`, an optional `mask` `[H W]` in [0, 1] and an optional
    `camera` (a diffrast camera; None: the scene's own camera) it was taken with.

    `levels` is the number of quantisation steps of the stored image (255 for 8-bit, 65535
    for 16-bit; 0 for a float image): the standard errors account for the rounding error it
    implies (`fitting.uncertainty`). Integer images (uint8, uint16) are scaled to [0, 1] and
    get their `levels` automatically. It is an array leaf (`step` = 1/levels, 0 for none), so
    targets of any bit depth share one compiled fit.
    """

    rgb: Float[Array, "H W 3"]
    mask: Float[Array, "H W"] | None
    step: Float[Array, ""]
    camera: dr.AbstractCamera | None

    def __init__(self, image, mask=None, *, camera=None, dtype=None, levels: int | None = None):
        if camera is not None and not isinstance(camera, dr.AbstractCamera):
            raise TypeError(f"Target(camera=...) must be a diffrast camera or None; got "
                            f"{type(camera).__name__}")
        self.camera = camera
        if camera is not None and tuple(jnp.shape(image)[:2]) != (camera.height, camera.width):
            raise ValueError(f"Target: the image is {jnp.shape(image)[1]}x{jnp.shape(image)[0]} "
                             f"but its camera renders {camera.width}x{camera.height}")
        image = jnp.asarray(image)
        if jnp.issubdtype(image.dtype, jnp.integer):
            top = 255 if image.dtype == jnp.uint8 else 65535 if image.dtype == jnp.uint16 else 0
            if top == 0:
                raise ValueError(f"Target(image=...): integer images must be uint8 or uint16; "
                                 f"got {image.dtype}")
            levels = top if levels is None else levels
            image = image.astype(jnp.float32) / top
        if levels is not None and (not isinstance(levels, int) or isinstance(levels, bool)
                                   or levels < 0):
            raise ValueError(f"Target(levels=...) must be a non-negative int (255 for 8-bit, "
                             f"65535 for 16-bit, 0 for float); got {levels!r}")
        dtype = dtype or (image.dtype if jnp.issubdtype(image.dtype, jnp.floating)
                          else jnp.float32)
        image = image.astype(dtype)
        self.step = jnp.asarray(1.0 / levels if levels else 0.0, dtype)
        if image.ndim != 3 or image.shape[-1] not in (3, 4):
            raise ValueError(f"Target(image=...) must have shape (H, W, 3) or (H, W, 4); got "
                             f"{image.shape}")
        if image.shape[-1] == 4:
            if mask is not None:
                raise ValueError("Target: give the mask either as the alpha channel or as "
                                 "mask=..., not both")
            image, mask = image[..., :3], image[..., 3]
        if mask is not None:
            mask = jnp.asarray(mask, dtype)
            if mask.shape != image.shape[:2]:
                raise ValueError(f"Target(mask=...) must have shape {image.shape[:2]}; got "
                                 f"{mask.shape}")
        self.rgb = image
        self.mask = mask

    @property
    def size(self) -> tuple[int, int]:
        """`(width, height)`."""
        return self.rgb.shape[1], self.rgb.shape[0]


class LossConfig(eqx.Module):
    """Weights (array leaves) and the static shape of the loss (see the module docstring).

    The default `silhouette_weight` is 0.1: the colour residuals already carry the silhouette
    where the background differs from the object, and the coverage residuals are the most
    nonlinear part of the problem (they change only within a pixel or two of the edges), so
    a full weight makes Gauss–Newton models poor far from the optimum (2–3x more steps, and
    more local minima, on the demo). Raise it for targets whose colour says little (a
    uniformly coloured object on a similar background).

    `fade=True` compares `f·rgb + (1 − f)·background` with `f = min(alpha/0.5, 1)` instead of
    the render's own colour: identical in hard mode and inside the object (SoftRas' alpha is
    at least 3/4 there, even at internal edges), and continuous outside the silhouette. The
    soft blend's own colour is not: a pixel takes the colour of its last, nearly transparent
    candidate until that candidate leaves the cut-off radius and then jumps to the
    background, because the background's softmax weight `exp((ε − z_max)/γ)` vanishes for
    small γ. Those jumps stall Levenberg–Marquardt on thin geometry against a contrasting
    background (see `examples/bicycle.py`). Targets must then be formed the same way (e.g.
    with `fitting.synthesize`), so it is off by default.
    """

    rgb_weight: Float[Array, ""]
    silhouette_weight: Float[Array, ""]
    robust_scale: Float[Array, ""]
    silhouette: bool = eqx.field(static=True)
    pyramid_levels: int = eqx.field(static=True)
    robust: str = eqx.field(static=True)
    fade: bool = eqx.field(static=True)

    def __init__(self, rgb_weight=1.0, silhouette_weight=0.1, *, pyramid_levels: int = 1,
                 robust: str = "l2", robust_scale=0.1, fade: bool = False,
                 dtype=jnp.float32):
        if robust not in losses.ROBUST_KINDS:
            raise ValueError(f"LossConfig(robust=...) must be one of {losses.ROBUST_KINDS}; "
                             f"got {robust!r}")
        if not isinstance(pyramid_levels, int) or pyramid_levels < 1:
            raise ValueError(f"LossConfig(pyramid_levels=...) must be a positive int; got "
                             f"{pyramid_levels!r}")
        for name, v in (("rgb_weight", rgb_weight), ("silhouette_weight", silhouette_weight)):
            if not float(v) >= 0:
                raise ValueError(f"LossConfig({name}=...) must be >= 0; got {v!r}")
        if not float(robust_scale) > 0:
            raise ValueError(f"LossConfig(robust_scale=...) must be > 0; got {robust_scale!r}")
        self.rgb_weight = jnp.asarray(rgb_weight, dtype)
        self.silhouette_weight = jnp.asarray(silhouette_weight, dtype)
        self.robust_scale = jnp.asarray(robust_scale, dtype)
        self.silhouette = float(silhouette_weight) > 0
        self.pyramid_levels = pyramid_levels
        self.robust = robust
        self.fade = bool(fade)


class Aux(eqx.Module):
    """Side outputs of `residual_fn`: `loss` ½‖r‖², `rgb`/`alpha` per view, `overflow`
    (some view needed more fragment slots than planned), `needed` (max slots asked for)."""

    loss: Float[Array, ""]
    rgb: tuple
    alpha: tuple
    overflow: Bool[Array, ""]
    needed: Float[Array, ""]


def _strong(settings: dr.RenderSettings, dtype) -> dr.RenderSettings:
    """Settings with every float leaf a strongly typed `dtype` array (no weak types, so
    replacing σ/γ later never changes the compiled signature)."""
    return dataclasses.replace(
        settings, sigma=jnp.asarray(settings.sigma, dtype),
        gamma=jnp.asarray(settings.gamma, dtype), eps=jnp.asarray(settings.eps, dtype),
        background=jnp.asarray(settings.background, dtype),
        background_depth=jnp.asarray(settings.background_depth, dtype))


@eqx.filter_jit
def _bind(params: Params, y):
    return params.bind(y)


def _prepare_targets(params: Params, targets: Sequence) -> list[Target]:
    """`Target`s in the params' dtype, one per view, with matching sizes (their cameras are
    the params' cameras: dropped here)."""
    dtype = params.dtype
    targets = [t if isinstance(t, Target) else Target(t, dtype=dtype) for t in targets]
    views = params.view_cameras()
    if len(targets) != len(views):
        raise ValueError(f"Objective: {len(targets)} target(s) for {len(views)} view(s); give "
                         f"one target per view")
    for k, (t, v) in enumerate(zip(targets, views)):
        if t.size != (v.width, v.height):
            raise ValueError(f"Objective: targets[{k}] is {t.size[0]}x{t.size[1]} but view {k} "
                             f"renders {v.width}x{v.height}")
    return [eqx.tree_at(lambda x: x.step, Target(t.rgb.astype(dtype),
                                                 None if t.mask is None else t.mask.astype(dtype)),
                        t.step.astype(dtype))
            for t in targets]  # without camera: the params hold it


class Objective(eqx.Module):
    """Fields: `params` (`Params`), `targets` (tuple of `Target`, one per view),
    `settings` (`diffrast.RenderSettings` with a planned capacity), `loss` (`LossConfig`)."""

    params: Params
    targets: tuple
    settings: dr.RenderSettings
    loss: LossConfig

    def __init__(self, params, targets, settings, loss):
        self.params, self.targets = params, tuple(targets)
        self.settings, self.loss = settings, loss

    @classmethod
    def create(cls, params: Params, targets: Sequence | None = None,
               settings: dr.RenderSettings | None = None, *, margin: float = 1.25, y=None,
               **loss_options) -> Objective:
        """Check targets against the views, plan the fragment capacity at `y` (default y0).

        `targets`: one per view, each a `Target` or an image `[H W 3|4]` (alpha = mask);
        None: black RGBA placeholders (to synthesise targets with `fitting.render_views`,
        then `with_targets`).
        `loss_options` go to `LossConfig` (rgb_weight, silhouette_weight, pyramid_levels,
        robust, robust_scale).
        """
        if not isinstance(params, Params):
            raise TypeError(f"Objective.create(params=...) must be a Params; got "
                            f"{type(params).__name__}")
        dtype = params.dtype
        if targets is None:
            targets = [jnp.zeros((v.height, v.width, 4), dtype) for v in params.view_cameras()]
        targets = _prepare_targets(params, targets)
        settings = dr.RenderSettings() if settings is None else settings
        settings = _strong(dataclasses.replace(settings, on_overflow="flag"), dtype)
        loss = LossConfig(dtype=dtype, **loss_options)
        obj = cls(params, targets, settings, loss)
        return obj.replan(params.y0() if y is None else y, margin=margin)

    def replan(self, ys, margin: float = 1.25, *, grow_only: bool = False) -> Objective:
        """This objective with a capacity planned at `ys` (`[n]` or a batch `[B n]`): the
        max over views and batch items of `plan_capacity(scene, settings, margin)`. With
        `grow_only`, a capacity that is already large enough is kept (no recompilation)."""
        ys = np.atleast_2d(np.asarray(ys))
        capacity = self.settings.capacity if grow_only and self.settings.capacity else 0
        for y in ys:
            for scene in _bind(self.params, jnp.asarray(y, self.params.dtype)):
                capacity = max(capacity, dr.plan_capacity(scene, self.settings, margin=margin))
        settings = dataclasses.replace(self.settings, capacity=capacity)
        return Objective(self.params, self.targets, settings, self.loss)

    def downscaled(self, factor: int, *, margin: float = 1.25, y=None) -> Objective:
        """This objective on images `factor` times smaller, for the same `y`: the cameras
        `camera.downscaled(factor)` (`Params.downscaled`), every target image and mask the
        mean of its `factor` × `factor` blocks (quantisation dropped: a mean is not on the
        target's grid), `pyramid_levels` lowered by `⌊log2 factor⌋` (at least 1) so the
        coarsest level keeps its size, the loss otherwise unchanged, and the fragment
        capacity planned again at `y` (`[n]` or a batch `[B n]`; default y0) with `margin`.
        A render on the coarser grid samples the view at the blocks' centres. The
        multi-start's first steps use it (`fit(start_scale=...)`); the values of its loss are
        not comparable with this objective's."""
        params = self.params.downscaled(factor)  # validates factor against every view

        def blocks(image):
            h, w = image.shape[:2]
            return image.reshape((h // factor, factor, w // factor, factor)
                                 + image.shape[2:]).mean(axis=(1, 3))

        targets = [eqx.tree_at(lambda x: x.step, Target(blocks(t.rgb), None if t.mask is None
                                                        else blocks(t.mask)),
                               jnp.zeros_like(t.step)) for t in self.targets]
        cfg = self.loss
        loss = LossConfig(cfg.rgb_weight, cfg.silhouette_weight,
                          pyramid_levels=max(1, cfg.pyramid_levels - (factor.bit_length() - 1)),
                          robust=cfg.robust, robust_scale=cfg.robust_scale, fade=cfg.fade,
                          dtype=cfg.rgb_weight.dtype)
        return Objective(params, targets, self.settings, loss).replan(
            params.y0() if y is None else y, margin)

    def with_soft(self, sigma, gamma) -> Objective:
        """σ and γ replaced (same dtype, same static shape: no recompilation)."""
        dtype = self.settings.sigma.dtype
        return eqx.tree_at(lambda o: (o.settings.sigma, o.settings.gamma), self,
                           (jnp.asarray(sigma, dtype), jnp.asarray(gamma, dtype)))

    def with_targets(self, targets: Sequence) -> Objective:
        """Same objective, other target images (same shapes and masks-or-not)."""
        targets = _prepare_targets(self.params, targets)
        for k, (new, old) in enumerate(zip(targets, self.targets)):
            if (new.mask is None) != (old.mask is None):
                raise ValueError(f"Objective.with_targets: targets[{k}] must "
                                 f"{'have' if old.mask is not None else 'not have'} a mask, "
                                 f"like the target it replaces")
        return Objective(self.params, targets, self.settings, self.loss)

    @property
    def capacity(self) -> int:
        return self.settings.capacity

    @property
    def num_residuals(self) -> int:
        """m, the length of the residual vector (static)."""
        m = 0
        for t in self.targets:
            h, w = t.rgb.shape[:2]
            for k in range(self.loss.pyramid_levels):
                m += 3 * (-(-h // 2**k)) * (-(-w // 2**k))
            if t.mask is not None and self.loss.silhouette:
                m += h * w
        return m + self.params.prior_size

    def residual_layout(self) -> tuple[tuple[int, int, int, int], ...]:
        """`((offset, h, w, c), ...)`: the residual vector as images, in order: per view the
        colour residuals (one image per pyramid level, coarse to fine) and the silhouette
        residuals (`c = 1`) when there are any. Used for the spatially correlated standard
        errors (`fitting.uncertainty`); the blocks cover `num_residuals` exactly, except for the
        prior residuals at the end (`Params.prior_size`), which are not images."""
        out, offset = [], 0
        for t in self.targets:
            h, w = t.rgb.shape[:2]
            for k in reversed(range(self.loss.pyramid_levels)):
                hk, wk = -(-h // 2**k), -(-w // 2**k)
                out.append((offset, hk, wk, 3))
                offset += 3 * hk * wk
            if t.mask is not None and self.loss.silhouette:
                out.append((offset, h, w, 1))
                offset += h * w
        return tuple(out)

    def quantization(self, aux: Aux) -> tuple[np.ndarray, np.ndarray] | None:
        """`(x, scale)` (`[m]` each) for the standard errors' rounding term: `x` the render at
        the fit in quantisation steps of the target (the continuous value the target rounded)
        and `scale` the change of each residual per step (0 where the target is not
        quantised, masked out, and on silhouette residuals). None when no target is quantised
        or the loss is not the plain one (pyramid or robust residuals mix pixels)."""
        steps = [float(t.step) for t in self.targets]
        if not any(steps) or self.loss.pyramid_levels > 1 or self.loss.robust != "l2":
            return None
        xs, scales = [], []
        weight = float(self.loss.rgb_weight)
        for t, rgb, step in zip(self.targets, aux.rgb, steps):
            rgb = np.asarray(rgb, np.float64)
            mask = 1.0 if t.mask is None else np.asarray(t.mask, np.float64)[..., None]
            levels = round(1 / step) if step else 0  # `step` is stored in the fit's dtype
            xs.append((rgb * levels).ravel())
            scales.append(np.broadcast_to(weight * (1 / levels if levels else 0.0) * mask,
                                          rgb.shape).ravel())
            if t.mask is not None and self.loss.silhouette:
                n = t.mask.size
                xs.append(np.zeros(n))
                scales.append(np.zeros(n))
        xs.append(np.zeros(self.params.prior_size))
        scales.append(np.zeros(self.params.prior_size))
        return np.concatenate(xs), np.concatenate(scales)

    def effective_count(self) -> float:
        """Residuals that carry information: masked-out RGB residuals are not counted, prior
        residuals are (used for the degrees of freedom of the standard errors)."""
        m = float(self.params.prior_size)
        for t in self.targets:
            h, w = t.rgb.shape[:2]
            if t.mask is None:
                m += 3 * h * w
            else:
                m += 3 * float(jnp.sum(t.mask > 0))
                if self.loss.silhouette:
                    m += h * w
        return m


def residual_fn(y: Float[ArrayLike, " n"], objective: Objective) -> tuple[Array, Aux]:
    """The residual vector `[m]` at `y` and `Aux` (see the module docstring).

    Traced with NaN checks (`diffrast.traced_checks("nan")`): an invalid bound value (say a
    camera pushed past a limit) makes the residuals NaN, which stops a fit with
    `stopped = "nan"`, instead of a host callback, which would keep the fit's compiled programs
    out of JAX's persistent compilation cache.
    """
    _TRACES["residual_fn"] += 1
    with dr.traced_checks("nan"):
        return _residuals(y, objective)


def _residuals(y, objective: Objective) -> tuple[Array, Aux]:
    cfg = objective.loss
    parts, rgbs, alphas, overflow, needed = [], [], [], [], []
    background = objective.settings.background
    for scene, target in zip(objective.params.bind(y), objective.targets):
        out = dr.render(scene, objective.settings)
        rgb = out.rgb
        if cfg.fade:  # see LossConfig: continuous colours at the silhouette
            rgb = losses.fade_to_background(rgb, out.alpha, background)
        diff = rgb - target.rgb
        if target.mask is not None:
            diff = diff * target.mask[..., None]
        if cfg.pyramid_levels > 1:
            rgb_r = losses.pyramid_residuals(diff, cfg.pyramid_levels)
        else:
            rgb_r = diff.ravel()
        parts.append(cfg.rgb_weight * rgb_r)
        if target.mask is not None and cfg.silhouette:
            parts.append(cfg.silhouette_weight
                         * losses.silhouette_residuals(out.alpha, target.mask))
        rgbs.append(rgb)
        alphas.append(out.alpha)
        overflow.append(out.overflow)
        needed.append(out.fragments_needed)
    r = losses.robust_residuals(jnp.concatenate(parts), cfg.robust, cfg.robust_scale)
    if objective.params.priors:  # Gaussian: not robustified
        r = jnp.concatenate([r, objective.params.prior_residuals(y)])
    aux = Aux(loss=losses.sum_of_squares(r), rgb=tuple(rgbs), alpha=tuple(alphas),
              overflow=jnp.any(jnp.stack(overflow)), needed=jnp.max(jnp.stack(needed)))
    return r, aux


@eqx.filter_custom_jvp
def lsq_fn(y: Float[ArrayLike, " n"], objective: Objective) -> tuple[Array, Aux]:
    """`residual_fn` for the least-squares solvers: same values, but its JVP computes the
    whole Jacobian `J` (`[m n]`, forward mode) from the primal alone and returns `J @ ẏ`.

    optimistix linearises the residuals once per step and then applies the linearisation
    to `n` basis vectors (to materialise `J` for its QR) and to a few more vectors (the
    trust region's predicted reduction). With this rule the linearisation is a plain matrix
    product, so each step renders the `n` tangents exactly once, and the compiled step holds
    one forward-mode render instead of several copies of it.
    """
    return residual_fn(y, objective)


@lsq_fn.def_jvp
def _lsq_fn_jvp(primals, tangents):
    y, objective = primals
    ty, _ = tangents
    (r, aux), J = _value_and_jacobian(y, objective)
    t_r = jnp.zeros_like(r) if ty is None else J @ ty
    return (r, aux), (t_r, jax.tree_util.tree_map(lambda _: None, aux))


@eqx.filter_jit
def _jacobian_traced_once(y, objective):
    # A nested jit: JAX traces the Jacobian once per shape and objective structure, and
    # every later use (optimistix's step after its init, the next fit) reuses that trace.
    return jacobian_columns(lambda y: residual_fn(y, objective), y)


@eqx.filter_custom_jvp
def _value_and_jacobian(y: Float[ArrayLike, " n"], objective: Objective):
    """`((r, aux), J)` of `residual_fn` at `y` (`jacobian_columns`), behind a `custom_jvp`
    whose rule is the function's own JVP, so the derivative is unchanged.

    Why the wrapper: JAX's partial evaluation binds a `custom_jvp` call whose inputs are all
    known as it is, without walking its body, but it walks every other call. optimistix
    linearises `lsq_fn` (in its `init` and its `step`), and `lsq_fn`'s rule calls this on
    known values only, so the linearisation no longer partially evaluates the whole Jacobian
    program (its scan over the columns: once to split it and once more to hoist its loop
    invariants). A warm 128² pose fit: 0.7 s of tracing instead of 1.5 s, `python -m
    benchmarks.startup pose`.
    """
    return _jacobian_traced_once(y, objective)


@_value_and_jacobian.def_jvp
def _value_and_jacobian_jvp(primals, tangents):
    # The objective is held constant, as in `lsq_fn`'s rule.
    y, objective = primals
    ty, _ = tangents
    ty = jnp.zeros_like(y) if ty is None else ty
    out, t_out = jax.jvp(lambda y: _jacobian_traced_once(y, objective), (y,), (ty,))
    return out, jax.tree_util.tree_map(lambda p, t: t if eqx.is_inexact_array(p) else None,
                                       out, t_out)


def jacobian_columns(fn, y: Float[Array, " n"]):
    """`(fn(y), J)`: the outputs of `fn(y) -> (r[m], aux)` and `J = ∂r/∂y` (`[m n]`, forward
    mode).

    On CPU the `n` columns are one `jvp` after another (`jax.lax.map` over the basis vectors,
    one primal evaluation more): XLA:CPU vectorises the renderer's tangents badly, and the
    batched form (`jax.jacfwd`, a `vmap` over the basis) is about 1.8× slower at run time and
    compiles longer (6-DoF pose at 128², soft: 233 → 126 ms per Jacobian, compile 8.9 → 8.0 s;
    `python -m benchmarks.run --fit`, benchmarks/RESULTS.md). On other backends, `jax.jacfwd`.
    """
    y = jnp.asarray(y)
    if jax.default_backend() != "cpu":
        def with_aux(y):
            out = fn(y)
            return out[0], out

        J, out = jax.jacfwd(with_aux, has_aux=True)(y)
        return out, J
    out = fn(y)
    basis = jnp.eye(y.shape[0], dtype=y.dtype)
    columns = jax.lax.map(lambda t: jax.jvp(lambda y: fn(y)[0], (y,), (t,))[1], basis)
    return out, columns.T


def scalar_fn(y: Float[ArrayLike, " n"], objective: Objective) -> tuple[Array, Aux]:
    """`½‖r‖²` at `y` (the minimisers' objective) and the same `Aux` as `residual_fn`."""
    r, aux = residual_fn(y, objective)
    return aux.loss, aux
