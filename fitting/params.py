"""Free parameters as selections of a scene: `Free(where, kind)` leaves ↔ one flat vector `y`.

    free = [ft.Free(lambda s: s.model, ft.Rigid),               # pose on SE(3)
            ft.Free(lambda s: s.lights[1].position),            # Additive (the default)
            ft.Free(lambda s: s.camera.fov_y, ft.LogScale),     # needs a PerspectiveCamera
            ft.Free(lambda s: s.material.ks, ft.Logit)]
    params = ft.Params.create(scene, free)
    y = params.y0()                    # [n] zeros: every free leaf at its initial value
    params.scene_at(y)                 # the scene with the free leaves of y (differentiable)
    params.bind(y)                     # one diffrast.Scene per target camera

A `Free` names one array leaf of the scene (any field reached by attribute and index access,
as in `eqx.tree_at`) and its reparameterisation (`fitting.reparam`: `Rigid` for a 4x4 model or
camera pose, `LogScale` for positives, `Logit` for [0, 1] values, `UnitDirection` for
directions, `Additive` otherwise), built from the leaf's initial value. `create` turns each
selection into a *path* once: labels in reports are these paths (`model`,
`lights[1].position`, `camera.fov_y`), binding is one `eqx.tree_at`, and two equal
selections give equal (hashable) static data, so fits with the same free set share compiled
code. `y = 0` reproduces the initial scene exactly; `inverse` maps user values back to `y`.

The scene may be any pytree with a `build(tree) -> diffrast.Scene` function (a module-level
function, it is static): e.g. a dict of scene-graph angles and a scene whose mesh `build`
rebuilds from them (`examples/bicycle.py`). `cameras` (one per target; None = the scene's own
camera) renders the same scene from several fixed viewpoints; free camera leaves belong to the
scene's own camera.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

import diffrast as dr

from .reparam import Additive

__all__ = ["Free", "Params", "Prior", "path_label"]

_GEOMETRIC = ("model", "camera", "mesh.vertices")


@dataclasses.dataclass(frozen=True, eq=False)
class Prior:
    """A Gaussian prior on one free leaf: the residuals `deviation(value, mean) / sigma` are
    appended to the fit's (MAP estimation; what a tracker's predicted pose or a detector's
    estimate with a known uncertainty gives).

    `deviation` is the leaf's offset from `mean` in its reparameterisation's coordinates
    (`kind(mean).inverse(value)`; for `Rigid` the rotation vector in radians, then the
    translation in scene units, of `mean⁻¹ · value`, `Rigid.deviation`). `sigma` is a
    positive scalar or one value per coordinate (`[size]`), in units where the image
    residuals have unit noise: for image residuals with noise standard deviation `s` and a
    prior standard deviation `σ`, give `sigma = σ / s`. `mean`: a value of the leaf (a 4x4
    matrix for a pose); None: its initial value. Both are array data: changing them never
    recompiles a fit.
    """

    sigma: object
    mean: object = None

    def __post_init__(self):
        sigma = np.asarray(self.sigma, np.float64)
        if sigma.ndim > 1 or not np.all(np.isfinite(sigma)) or not np.all(sigma > 0):
            raise ValueError(f"Prior(sigma=...) must be a positive finite scalar or a vector "
                             f"of them; got {self.sigma!r}")


@dataclasses.dataclass(frozen=True)
class Free:
    """One free leaf: `where(scene)` returns it, `kind(initial, name=label, **options)` builds
    its reparameterisation (default `Additive`); `label` overrides the path label; `prior`
    (a `Prior`) adds a Gaussian prior on it."""

    where: Callable
    kind: Callable = Additive
    label: str | None = None
    options: tuple = ()
    prior: Prior | None = None

    def __init__(self, where: Callable, kind: Callable = Additive, *, label: str | None = None,
                 prior: Prior | None = None, **options):
        if not callable(where):
            raise TypeError(f"Free(where=...) must be a function of the scene, such as "
                            f"`lambda s: s.model`; got {type(where).__name__}")
        if not callable(kind):
            raise TypeError(f"Free(kind=...) must be a reparameterisation class such as "
                            f"fitting.Rigid; got {type(kind).__name__}")
        if prior is not None and not isinstance(prior, Prior):
            raise TypeError(f"Free(prior=...) must be a fitting.Prior or None; got "
                            f"{type(prior).__name__}")
        object.__setattr__(self, "where", where)
        object.__setattr__(self, "kind", kind)
        object.__setattr__(self, "label", label)
        object.__setattr__(self, "options", tuple(sorted(options.items())))
        object.__setattr__(self, "prior", prior)


def _deviation(reparam, value) -> Array:
    """`value` against `reparam.base` in the prior's coordinates (see `Prior`)."""
    fn = getattr(reparam, "deviation", None)
    return reparam.inverse(value) if fn is None else fn(value)


class _PriorTerm(eqx.Module):
    """A `Prior` bound to free leaf `index`: `centre` the reparameterisation at the mean,
    `scale` `1/sigma` per coordinate."""

    centre: object
    scale: Float[Array, " k"]
    index: int = eqx.field(static=True)


class _Slot:
    """A stand-in leaf that remembers its path (to read a selection's path)."""

    __slots__ = ("path",)

    def __init__(self, path):
        self.path = path


def path_label(path) -> str:
    """`(GetAttrKey('lights'), SequenceKey(1), GetAttrKey('position'))` → `lights[1].position`."""
    out = ""
    for key in path:
        if isinstance(key, jax.tree_util.GetAttrKey):
            out += f".{key.name}"
        elif isinstance(key, jax.tree_util.SequenceKey):
            out += f"[{key.idx}]"
        elif isinstance(key, jax.tree_util.DictKey):
            out += f".{key.key}" if isinstance(key.key, str) else f"[{key.key!r}]"
        else:
            out += str(key)
    return out.lstrip(".")


def _get(tree, path):
    for key in path:
        if isinstance(key, jax.tree_util.GetAttrKey):
            tree = getattr(tree, key.name)
        elif isinstance(key, jax.tree_util.SequenceKey):
            tree = tree[key.idx]
        elif isinstance(key, jax.tree_util.DictKey):
            tree = tree[key.key]
        else:
            raise TypeError(f"Free: cannot follow the path key {key!r}")
    return tree


def _path(tree, free: Free, k: int):
    slots = jax.tree_util.tree_map_with_path(lambda p, _: _Slot(p), tree)
    try:
        got = free.where(slots)
    except Exception as e:  # noqa: BLE001 - re-raised with the argument named
        raise ValueError(f"free[{k}]: the selection failed on the scene ({type(e).__name__}: "
                         f"{e}); select a field, such as `lambda s: s.lights[1].position`, "
                         f"not a computed value") from None
    if got is None:
        raise ValueError(f"free[{k}]: the selection picks None (the scene has no such array, "
                         f"e.g. a mesh without colors or texture); set it first")
    if not isinstance(got, _Slot):
        raise ValueError(f"free[{k}]: the selection must return one array leaf of the scene; "
                         f"got {type(got).__name__}")
    return got.path


def _prior_term(free: Free, k: int, leaf, name: str, reparam) -> _PriorTerm:
    """`free.prior` checked against its leaf and bound (see `Prior`)."""
    prior = free.prior
    mean = leaf if prior.mean is None else prior.mean
    if np.shape(mean) != np.shape(leaf):
        raise ValueError(f"free[{k}]: Prior(mean=...) of {name} must have the leaf's shape "
                         f"{np.shape(leaf)}; got {np.shape(mean)}")
    dtype = jnp.asarray(leaf).dtype
    centre = free.kind(jnp.asarray(mean, dtype), name=f"{name} (prior mean)",
                       **dict(free.options))
    sigma = np.asarray(prior.sigma, np.float64)
    if sigma.ndim == 1 and sigma.shape != (reparam.size,):
        raise ValueError(f"free[{k}]: Prior(sigma=...) of {name} must be a scalar or have "
                         f"{reparam.size} values (one per coordinate); got {sigma.shape[0]}")
    scale = jnp.asarray(np.broadcast_to(1.0 / sigma, (reparam.size,)), dtype)
    return _PriorTerm(centre, scale, k)


def _float_dtype(*trees) -> np.dtype:
    """The promoted dtype of every float array leaf of `trees` (what a render of them gives)."""
    leaves = [x for x in jax.tree.leaves(trees) if eqx.is_inexact_array(x)]
    return np.dtype(jnp.result_type(*leaves) if leaves else jnp.result_type(float))


def _cast(tree, dtype):
    """`tree` with every float array leaf in `dtype` (others unchanged)."""
    return jax.tree.map(lambda x: x.astype(dtype) if eqx.is_inexact_array(x) else x, tree)


def _identity(tree):
    return tree


class Params(eqx.Module):
    """The free parameters over an initial scene (see the module docstring).

    **Fields:** `tree` the initial scene (a `diffrast.Scene`, or any pytree `build` turns into
    one), `cameras` (tuple, one per target: a camera or None), `reparams` (one per free leaf,
    in `y` order); static: `paths`, `names` (one label per free leaf), `build`, `dtype`
    (the fit's float dtype, that of `y`: `create` promotes the float leaves of the scene and
    the cameras, as a render of them would, and casts every one of them to it).
    """

    tree: object
    cameras: tuple
    reparams: tuple
    priors: tuple
    paths: tuple = eqx.field(static=True)
    names: tuple = eqx.field(static=True)
    build: Callable = eqx.field(static=True)
    dtype: np.dtype = eqx.field(static=True)

    def __init__(self, tree, cameras, reparams, paths, names, build=_identity, dtype=None,
                 priors=()):
        self.tree, self.cameras, self.reparams = tree, tuple(cameras), tuple(reparams)
        self.paths, self.names, self.build = tuple(paths), tuple(names), build
        self.dtype = np.dtype(_float_dtype(tree, build(tree), self.cameras) if dtype is None
                              else dtype)
        self.priors = tuple(priors)

    @classmethod
    def create(cls, scene, free: Free | Sequence[Free], *, cameras: Sequence | None = None,
               build: Callable | None = None) -> Params:
        """Free the leaves selected by `free` (see the module docstring).

        **Arguments:**

        - `scene`: the initial `diffrast.Scene` (or a pytree that `build` turns into one).
        - `free`: a `Free` or a sequence of them; each selects a distinct leaf.
        - `cameras`: one per target image (None: one target seen by the scene's camera); an
          entry None uses the scene's own camera.
        - `build`: a module-level function `tree -> diffrast.Scene` (default: identity).
        """
        build = _identity if build is None else build
        free = [free] if isinstance(free, Free) else list(free)
        if not free:
            raise ValueError("free: nothing is free; give at least one fitting.Free")
        for k, f in enumerate(free):
            if not isinstance(f, Free):
                raise TypeError(f"free[{k}] must be a fitting.Free; got {type(f).__name__}")
        base = build(scene)
        if not isinstance(base, dr.Scene):
            raise TypeError(f"Params.create: the scene must be a diffrast.Scene (or `build` must "
                            f"return one); got {type(base).__name__}")
        cameras = (None,) if cameras is None else tuple(cameras)
        if not cameras:
            raise ValueError("Params.create(cameras=...) needs at least one camera (or None)")
        for k, c in enumerate(cameras):
            if c is not None and not isinstance(c, dr.AbstractCamera):
                raise TypeError(f"cameras[{k}] must be a diffrast camera or None; got "
                                f"{type(c).__name__}")
        # One dtype for the whole fit: float32 geometry beside a float64 camera (jax_enable_x64
        # and numpy intrinsics) would render in float64 against float32 parameters.
        dtype = _float_dtype(scene, base, cameras)
        scene, cameras = _cast(scene, dtype), _cast(cameras, dtype)
        base = build(scene)
        paths, names, reparams, priors = [], [], [], []
        for k, f in enumerate(free):
            path = _path(scene, f, k)
            if path in paths:
                raise ValueError(f"free[{k}]: {path_label(path)} is selected twice")
            name = f.label or path_label(path)
            leaf = _get(scene, path)
            if not eqx.is_inexact_array(jnp.asarray(leaf)):
                raise ValueError(f"free[{k}]: {name} is not a float array; only float leaves "
                                 f"can be fitted")
            paths.append(path)
            names.append(name)
            reparams.append(f.kind(leaf, name=name, **dict(f.options)))
            if f.prior is not None:
                priors.append(_prior_term(f, k, leaf, name, reparams[-1]))
        if None not in cameras and any(path_label(p).startswith("camera") for p in paths):
            raise ValueError("free: the scene's camera is free but no target uses it (every "
                             "target has its own camera); free leaves of the scene's camera "
                             "need a target without `camera`")
        if len(set(names)) != len(names):
            raise ValueError(f"free: two free leaves have the same label: {names}")
        return cls(scene, cameras, reparams, paths, names, build, dtype, priors)

    # ------------------------------------------------------------------ layout
    @property
    def size(self) -> int:
        """n, the length of `y`."""
        return sum(r.size for r in self.reparams)

    @property
    def num_views(self) -> int:
        return len(self.cameras)

    @property
    def geometric(self) -> bool:
        """Whether a free leaf moves geometry (model, camera or vertices): such fits need the
        soft renderer's silhouette gradients."""
        return any(path_label(p).startswith(_GEOMETRIC) for p in self.paths)

    @property
    def prior_size(self) -> int:
        """The number of prior residuals (static): the coordinates of every free leaf with a
        `Prior`."""
        return sum(self.reparams[p.index].size for p in self.priors)

    def prior_residuals(self, y: Float[ArrayLike, " n"]) -> Float[Array, " p"]:
        """`deviation(value, mean) / sigma` of every free leaf with a `Prior`, in `y` order
        (`[prior_size]`; empty without priors)."""
        if not self.priors:
            return jnp.zeros((0,), self.dtype)
        values = tuple(self.values(y).values())
        return jnp.concatenate([(_deviation(p.centre, values[p.index]) * p.scale)
                                .astype(self.dtype) for p in self.priors])

    def downscaled(self, factor: int) -> Params:
        """The same free parameters (same `y`) seen on pixel grids `factor` times coarser:
        every camera `camera.downscaled(factor)` (the scene's own and the targets').

        The scene's camera must be a field of a `diffrast.Scene` tree (not made by `build`),
        and no free leaf may be a pixel-unit intrinsic of an `OpenCVCamera` (focal, principal,
        skew), which a coarser grid rescales, so that a value of `y` means the same on both
        grids."""
        cameras = tuple(None if c is None else c.downscaled(factor) for c in self.cameras)
        tree = self.tree
        if None in self.cameras:
            if not isinstance(tree, dr.Scene):
                raise ValueError("Params.downscaled: the scene's camera is made by `build`; "
                                 "give every target its own camera (Target(camera=...))")
            if isinstance(tree.camera, dr.OpenCVCamera):
                pixel = [path_label(p) for p in self.paths if path_label(p).split(".")[:2] in
                         (["camera", "focal"], ["camera", "principal"], ["camera", "skew"])]
                if pixel:
                    raise ValueError(f"Params.downscaled: free {', '.join(pixel)} are in pixels "
                                     f"of the full-size image; a coarser grid would change "
                                     f"what y means (free them only at full size)")
            tree = eqx.tree_at(lambda t: t.camera, tree, tree.camera.downscaled(factor))
        return Params(tree, cameras, self.reparams, self.paths, self.names, self.build,
                      self.dtype, self.priors)

    def view_cameras(self) -> tuple:
        """The camera of every target at the initial values."""
        cam = self.build(self.tree).camera
        return tuple(cam if c is None else c for c in self.cameras)

    def y0(self) -> Float[Array, " n"]:
        """The initial guess: `zeros([n])` (every free leaf at its initial value)."""
        return jnp.zeros((self.size,), self.dtype)

    def split(self, y: Float[ArrayLike, " n"]) -> tuple:
        """`y` cut into one slice per free leaf."""
        y = jnp.asarray(y)
        if y.shape != (self.size,):
            raise ValueError(f"Params: `y` must have shape ({self.size},); got {y.shape}")
        out, offset = [], 0
        for r in self.reparams:
            out.append(y[offset:offset + r.size])
            offset += r.size
        return tuple(out)

    def values(self, y: Float[ArrayLike, " n"]) -> dict[str, Array]:
        """`{label: user value}` at `y` (a pose: its 4x4 matrix)."""
        return {n: r(u) for n, r, u in zip(self.names, self.reparams, self.split(y))}

    def inverse(self, values: Mapping[str, ArrayLike]) -> Float[Array, " n"]:
        """The `y` whose `values(y)` are `values` (labels missing from it stay at 0)."""
        unknown = set(values) - set(self.names)
        if unknown:
            raise ValueError(f"Params.inverse: not free parameters: {sorted(unknown)}; the free "
                             f"ones are {list(self.names)}")
        parts = [r.inverse(values[n]) if n in values else jnp.zeros((r.size,), self.dtype)
                 for n, r in zip(self.names, self.reparams)]
        return jnp.concatenate([jnp.ravel(p).astype(self.dtype) for p in parts])

    def read(self, tree) -> dict[str, Array]:
        """`{label: leaf}` of another tree of the same structure (e.g. the true scene of a
        synthetic experiment: `params.inverse(params.read(true_scene))` is its `y`)."""
        return {n: _get(tree, p) for n, p in zip(self.names, self.paths)}

    # ------------------------------------------------------------------ user-facing values
    @property
    def labels(self) -> tuple[str, ...]:
        """One label per entry of `user_vector` (e.g. `model.translation[0]`)."""
        out: list[str] = []
        for n, r in zip(self.names, self.reparams):
            out += r.labels(n)
        return tuple(out)

    def leaf_slices(self) -> dict[str, slice]:
        """`{label: slice of user_vector}` per free leaf."""
        out, offset = {}, 0
        for n, r in zip(self.names, self.reparams):
            k = len(r.labels(n))
            out[n] = slice(offset, offset + k)
            offset += k
        return out

    def parts(self) -> tuple[tuple[str, tuple[int, ...], slice], ...]:
        """`((label, shape, slice of user_vector), ...)`: the user-facing values (a pose gives
        two, its translation and its rotation vector in degrees)."""
        out, offset = [], 0
        for n, r in zip(self.names, self.reparams):
            for label, shape in r.parts(n):
                k = math.prod(shape)
                out.append((label, shape, slice(offset, offset + k)))
                offset += k
        return tuple(out)

    def user_vector(self, y: Float[ArrayLike, " n"]) -> Array:
        """The free values in user units, flat (a pose: translation and rotation vector in
        degrees). Its Jacobian carries standard errors from `y` to user units."""
        vals = self.values(y)
        return jnp.concatenate([jnp.ravel(r.user_vector(vals[n]))
                                for n, r in zip(self.names, self.reparams)])

    # ------------------------------------------------------------------ binding
    def tree_at(self, y: Float[ArrayLike, " n"]):
        """The scene tree with the free leaves of `y` (before `build`)."""
        vals = tuple(self.values(y).values())
        return eqx.tree_at(lambda t: tuple(_get(t, p) for p in self.paths), self.tree, vals)

    def scene_at(self, y: Float[ArrayLike, " n"]) -> dr.Scene:
        """The `diffrast.Scene` with the free leaves of `y` (differentiable in `y`)."""
        return self.build(self.tree_at(y))

    def bind(self, y: Float[ArrayLike, " n"]) -> tuple:
        """One `diffrast.Scene` per target: `scene_at(y)` seen by that target's camera."""
        scene = self.scene_at(y)
        return tuple(scene if c is None else eqx.tree_at(lambda s: s.camera, scene, c)
                     for c in self.cameras)
