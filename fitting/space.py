"""`ParamSpace`: the free parameters of a fit as one flat unconstrained vector `y`.

    space = ParamSpace.create(base, "pose,light[1].position,material")
    y = space.y0()                     # [n] zeros: the initial guess
    scenes = space.bind(y)             # one diffrast.Scene per view
    space.values(y)                    # {"pose": [4 4], "light[1].position": [3], ...}
    space.user_vector(y), space.labels # flat user-facing values (for standard errors)

Each free name (see `fitting.names`) owns a slice of `y` and a reparameterisation
(`fitting.reparam`): pose → `Rigid` (M = M0·exp(δ)); eye, target, light position →
`Additive`; light direction → `UnitDirection`; intensities and shininess → `LogScale`;
ka, kd, ks, material colour and per-vertex colours → `Logit`. Everything not named stays at
its base value. `y = 0` reproduces the base scene exactly; `inverse(values)` maps user values
back to `y` (round trip). `custom` adds named parameters of your own (a `{name: reparam}`
dict) and `hook(scene, values) -> scene` applies them (e.g. rebuild the mesh from a scene
graph); the hook must be a module-level function (it is a static, hashed field).

Coefficients in [0, 1] start from their base clamped into [1e-3, 1 − 1e-3] (a logit needs
an interior value); a base outside [0, 1], or a non-positive intensity/shininess, is an error
naming the parameter.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Mapping, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

import diffrast as dr

from . import names as nm
from .base import SceneBase
from .reparam import Additive, Logit, LogScale, Rigid, UnitDirection

__all__ = ["Entry", "ParamSpace"]

_UNIT_MARGIN = 1e-3
_LIGHT_NAME = re.compile(r"^light\[(\d+)\]\.(\w+)$")
_CAMERA_NAME = re.compile(r"^camera(?:\[(\d+)\])?\.(\w+)$")


class Entry(eqx.Module):
    """One free parameter: its canonical `name`, reparameterisation and slice of `y`."""

    name: str = eqx.field(static=True)
    reparam: eqx.Module
    offset: int = eqx.field(static=True)

    @property
    def size(self) -> int:
        return self.reparam.size


def _unit_base(value, name: str) -> Array:
    v = jnp.asarray(value)
    lo, hi = float(jnp.min(v)), float(jnp.max(v))
    if lo < 0 or hi > 1:
        raise ValueError(f"free: {name}: initial value(s) in [{lo:g}, {hi:g}] lie outside "
                         f"[0, 1]; a fitted {name} is kept in (0, 1)")
    return jnp.clip(v, _UNIT_MARGIN, 1 - _UNIT_MARGIN)


def _reparam_for(name: str, base: SceneBase):
    """The reparameterisation of canonical `name`, starting at its base value."""
    if name.startswith("pose"):
        mode = {"pose": "full", "pose.rotation": "rotation",
                "pose.translation": "translation"}[name]
        return Rigid(base.pose, mode)
    m = _CAMERA_NAME.match(name)
    if m:
        view = base.views[int(m.group(1) or 0)]
        return Additive(getattr(view, m.group(2)))
    m = _LIGHT_NAME.match(name)
    if m:
        light, field = base.lights[int(m.group(1))], m.group(2)
        value = getattr(light, field)
        if field == "position":
            return Additive(value)
        if field == "direction":
            return UnitDirection(value, name=name)
        return LogScale(value, name=name)
    if name.startswith("material."):
        field = name.split(".", 1)[1]
        value = getattr(base.material, field)
        if field == "shininess":
            return LogScale(value, name=name)
        return Logit(_unit_base(value, name), name=name)
    if name == "colors":
        colors = base.mesh.colors
        if colors is None:
            colors = jnp.broadcast_to(base.material.color, base.mesh.vertices.shape)
        return Logit(_unit_base(colors, name), name=name)
    raise ValueError(f"free: no reparameterisation for {name!r}")


class ParamSpace(eqx.Module):
    """The free parameters over a `SceneBase` (see the module docstring).

    **Fields:** `base` (`SceneBase`), `entries` (tuple of `Entry`, in `y` order), `hook`
    (static callable or None).
    """

    base: SceneBase
    entries: tuple
    hook: Callable | None = eqx.field(static=True)

    def __init__(self, base: SceneBase, entries: Sequence[Entry], hook=None):
        if not isinstance(base, SceneBase):
            raise TypeError(f"ParamSpace(base=...) must be a fitting.SceneBase; got "
                            f"{type(base).__name__}")
        self.base = base
        self.entries = tuple(entries)
        self.hook = hook

    @classmethod
    def create(cls, base: SceneBase, free: str | Sequence[str], *,
               custom: Mapping[str, eqx.Module] | None = None,
               hook: Callable | None = None) -> ParamSpace:
        """Free the parameters named in `free` (a comma-separated string or a list)."""
        custom = dict(custom or {})
        if custom and hook is None:
            raise ValueError("ParamSpace.create: `custom` parameters need a `hook` that "
                             "applies them to the scene")
        canonical = nm.resolve(free, base.lights, len(base.views),
                               [v.can_move for v in base.views], tuple(custom))
        entries, offset = [], 0
        for name in canonical:
            reparam = custom[name] if name in custom else _reparam_for(name, base)
            entries.append(Entry(name, reparam, offset))
            offset += reparam.size
        return cls(base, entries, hook)

    # ------------------------------------------------------------------ layout
    @property
    def size(self) -> int:
        """n, the length of `y`."""
        return sum(e.size for e in self.entries)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(e.name for e in self.entries)

    @property
    def dtype(self):
        return self.base.mesh.vertices.dtype

    def y0(self) -> Float[Array, " n"]:
        """The initial guess: `zeros([n])` (every parameter at its base value)."""
        return jnp.zeros((self.size,), self.dtype)

    def split(self, y: Float[Array, " n"]) -> dict[str, Array]:
        """`y` cut into `{name: u}` slices."""
        y = jnp.asarray(y)
        if y.shape != (self.size,):
            raise ValueError(f"ParamSpace: `y` must have shape ({self.size},); got {y.shape}")
        return {e.name: y[e.offset:e.offset + e.size] for e in self.entries}

    def values(self, y: Float[Array, " n"]) -> dict[str, Array]:
        """User values `{name: value}` at `y` (pose: the 4x4 rigid matrix)."""
        return {e.name: e.reparam(u) for e, u in zip(self.entries, self.split(y).values())}

    def inverse(self, values: Mapping[str, Array]) -> Float[Array, " n"]:
        """The `y` whose `values(y)` are `values` (names missing from `values` stay at 0)."""
        unknown = set(values) - set(self.names)
        if unknown:
            raise ValueError(f"ParamSpace.inverse: not free parameters: {sorted(unknown)}")
        parts = [e.reparam.inverse(values[e.name]) if e.name in values
                 else jnp.zeros((e.size,), self.dtype) for e in self.entries]
        return jnp.concatenate([jnp.ravel(p).astype(self.dtype) for p in parts])

    # ------------------------------------------------------------------ user-facing values
    @property
    def labels(self) -> tuple[str, ...]:
        """One label per entry of `user_vector` (e.g. `transform.translation[0]`)."""
        out: list[str] = []
        for e in self.entries:
            out += e.reparam.labels("transform" if e.name.startswith("pose") else e.name)
        return tuple(out)

    def user_vector(self, y: Float[Array, " n"]) -> Array:
        """The free values in user units, flat (pose: translation and rotation vector in
        degrees). Its Jacobian carries standard errors from `y` to user units."""
        vals = self.values(y)
        return jnp.concatenate([jnp.ravel(e.reparam.user_vector(vals[e.name]))
                                for e in self.entries])

    # ------------------------------------------------------------------ binding
    def bind(self, y: Float[Array, " n"]) -> tuple:
        """One `diffrast.Scene` per view with the free values of `y` (differentiable)."""
        return self.scenes_from_values(self.values(y))

    def scenes_from_values(self, vals: Mapping[str, Array]) -> tuple:
        """Scenes with `vals` (`{name: user value}`) replacing the base values."""
        b = self.base
        mesh = b.mesh
        if "colors" in vals:
            mesh = eqx.tree_at(lambda m: m.colors, mesh, vals["colors"],
                               is_leaf=lambda x: x is None)
        pose = next((vals[n] for n in vals if n.startswith("pose")), None)
        model = b.model(pose)
        lights = []
        for i, light in enumerate(b.lights):
            for field in ("position", "direction", "intensity"):
                key = f"light[{i}].{field}"
                if key in vals:
                    light = eqx.tree_at(lambda lt, f=field: getattr(lt, f), light, vals[key])
            lights.append(light)
        material = b.material
        for field in nm.MATERIAL_FIELDS:
            key = f"material.{field}"
            if key in vals:
                material = eqx.tree_at(lambda m, f=field: getattr(m, f), material, vals[key])
        n_views = len(b.views)
        scenes = []
        for k, view in enumerate(b.views):
            eye = vals.get(nm.camera_name(k, "eye", n_views))
            target = vals.get(nm.camera_name(k, "target", n_views))
            scene = dr.Scene(mesh, view.camera(eye, target), tuple(lights), material, model)
            if self.hook is not None:
                scene = self.hook(scene, vals)
            scenes.append(scene)
        return tuple(scenes)

    def describe(self, y=None) -> str:
        """A readable table of the free parameters and their values at `y` (default y0)."""
        y = self.y0() if y is None else y
        vec = np.asarray(jax.device_get(self.user_vector(y)))
        width = max(len(s) for s in self.labels)
        return "\n".join(f"{lab:<{width}}  {v: .6g}" for lab, v in zip(self.labels, vec))
