"""Scene files: a strict TOML schema for a diffrast scene and its render settings.

A scene file has six tables. Only ``[mesh]`` is required; every other table and key may be
omitted and then takes the default given here. Any unknown table or key, a wrong type, a wrong
length or an out-of-range value raises :class:`SceneFileError` whose message starts with the full
key, e.g. ``light[1].position: expected 3 numbers, got 2`` (``[[light]]`` entries are counted from
0, in file order).

.. code-block:: toml

    [mesh]                        # required; exactly one of path / builtin
    path = "model.obj"            # any format trimesh reads, relative to the TOML file
    builtin = "icosphere"         # "icosphere" | "cube" | "torus" | "default"
    subdivisions = 3              # builtin = "icosphere" only; integer in [0, 7]; default 3
    color = [0.8, 0.8, 0.8]       # optional, in [0, 1]: sets every vertex colour (and drops any
                                  # texture); default: the mesh's own vertex colours

    [transform]                   # model matrix T·R·S; defaults give the identity
    scale = [1.0, 1.0, 1.0]       # non-zero components
    rotation = [0.0, 1.0, 0.0, 0.0]   # axis x, y, z (non-zero) and angle in degrees
    translation = [0.0, 0.0, 0.0]

    [camera]
    eye = [0.0, 0.0, 3.0]         # must differ from target
    target = [0.0, 0.0, 0.0]
    up = [0.0, 1.0, 0.0]          # non-zero
    projection = "perspective"    # "perspective" | "orthographic"
    fov_y = 45.0                  # degrees, in (0, 180); perspective only
    ortho_height = 2.0            # world units spanned by the image height, > 0; orthographic only
    near = 0.1                    # > 0
    far = 100.0                   # > near
    width = 256                   # integer in [1, 16384]
    height = 256                  # integer in [1, 16384]

    [[light]]                     # zero or more; omitted: the two lights below
    type = "ambient"              # required: "ambient" | "point" | "directional"
    color = [1.0, 1.0, 1.0]       # in [0, 1]; default [1, 1, 1]
    intensity = 0.2               # >= 0; default 1.0

    [[light]]
    type = "point"
    position = [2.0, 2.0, 2.0]    # required for point lights (only)
    color = [1.0, 1.0, 1.0]
    intensity = 1.0
    attenuation = [1.0, 0.0, 0.0] # point only: constant, linear, quadratic; >= 0, not all 0

    # a directional light has direction = [x, y, z] (required, non-zero, towards the light)
    # instead of position and attenuation.

    [material]
    color = [0.7, 0.5, 0.3]       # C_obj where the mesh has no vertex colours; in [0, 1]
    ka = 0.1                      # >= 0
    kd = 0.7                      # >= 0
    ks = 0.4                      # >= 0
    shininess = 32.0              # > 0
    specular = "blinn"            # "blinn" | "phong"

    [render]
    mode = "hard"                 # "hard" | "soft"
    shading = "phong"             # "flat" | "gouraud" | "phong"
    sigma = 1e-4                  # > 0 (soft mode)
    gamma = 1e-4                  # > 0 (soft mode)
    background = [0.0, 0.0, 0.0]  # in [0, 1]
    cull_backfaces = true

Numbers may be written as TOML integers or floats (``1`` and ``1.0`` are the same); booleans
are never numbers, and NaN or infinite values are rejected. ``width``, ``height`` and
``subdivisions`` must be integers.

Public API: :class:`SceneSpec` (the validated values, JSON-able through ``to_dict()``),
:func:`load_scene_file`, :func:`parse_scene`, :func:`build_scene`, :func:`dump_scene_file`,
:func:`default_scene`, :func:`with_overrides` and :func:`parse_size`.
"""

from __future__ import annotations

import dataclasses
import difflib
import json
import math
import os
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

__all__ = [
    "SceneFileError",
    "MeshSpec",
    "TransformSpec",
    "CameraSpec",
    "LightSpec",
    "MaterialSpec",
    "RenderSpec",
    "SceneSpec",
    "BUILTINS",
    "load_scene_file",
    "parse_scene",
    "build_scene",
    "dump_scene_file",
    "scene_to_toml",
    "default_scene",
    "with_overrides",
    "parse_size",
]

BUILTINS = ("icosphere", "cube", "torus", "default")
PROJECTIONS = ("perspective", "orthographic")
LIGHT_TYPES = ("ambient", "point", "directional")
SPECULARS = ("blinn", "phong")
MODES = ("hard", "soft")
SHADINGS = ("flat", "gouraud", "phong")
MAX_SUBDIVISIONS = 7
MAX_IMAGE_SIZE = 16384

Vec3 = tuple[float, float, float]


class SceneFileError(ValueError):
    """An invalid scene file or scene dict.

    ``key`` is the full key at fault (``"light[1].position"``; ``""`` for the file as a whole),
    ``source`` the scene file when known. ``str(error)`` is one line: ``[source: ]key: problem``.
    """

    def __init__(self, key: str, problem: str, source: str | os.PathLike | None = None):
        self.key = key
        self.problem = problem
        self.source = None if source is None else str(source)
        parts = [p for p in (self.source, key, problem) if p]
        super().__init__(": ".join(parts))


# --------------------------------------------------------------------------------------------
# The validated values
# --------------------------------------------------------------------------------------------


def _drop_none(d: dict[str, Any]) -> dict[str, Any]:
    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in d.items() if v is not None}


@dataclass(frozen=True)
class MeshSpec:
    """``[mesh]``. Exactly one of ``path`` (absolute, normalised) and ``builtin`` is set;
    ``subdivisions`` is set only for the icosphere."""

    path: str | None = None
    builtin: str | None = None
    subdivisions: int | None = None
    color: Vec3 | None = None

    def to_dict(self) -> dict[str, Any]:
        return _drop_none(dataclasses.asdict(self))


@dataclass(frozen=True)
class TransformSpec:
    """``[transform]``: model matrix T(translation)·R(axis, degrees)·S(scale)."""

    scale: Vec3 = (1.0, 1.0, 1.0)
    rotation: tuple[float, float, float, float] = (0.0, 1.0, 0.0, 0.0)
    translation: Vec3 = (0.0, 0.0, 0.0)

    def to_dict(self) -> dict[str, Any]:
        return _drop_none(dataclasses.asdict(self))


@dataclass(frozen=True)
class CameraSpec:
    """``[camera]``. ``fov_y`` is set only for perspective, ``ortho_height`` only for
    orthographic projection."""

    eye: Vec3 = (0.0, 0.0, 3.0)
    target: Vec3 = (0.0, 0.0, 0.0)
    up: Vec3 = (0.0, 1.0, 0.0)
    projection: str = "perspective"
    fov_y: float | None = 45.0
    ortho_height: float | None = None
    near: float = 0.1
    far: float = 100.0
    width: int = 256
    height: int = 256

    def to_dict(self) -> dict[str, Any]:
        return _drop_none(dataclasses.asdict(self))


@dataclass(frozen=True)
class LightSpec:
    """One ``[[light]]``. ``position`` and ``attenuation`` are set only for point lights,
    ``direction`` only for directional lights."""

    type: str
    color: Vec3 = (1.0, 1.0, 1.0)
    intensity: float = 1.0
    position: Vec3 | None = None
    direction: Vec3 | None = None
    attenuation: Vec3 | None = None

    def to_dict(self) -> dict[str, Any]:
        return _drop_none(dataclasses.asdict(self))


@dataclass(frozen=True)
class MaterialSpec:
    """``[material]`` (Phong reflection model)."""

    color: Vec3 = (0.7, 0.5, 0.3)
    ka: float = 0.1
    kd: float = 0.7
    ks: float = 0.4
    shininess: float = 32.0
    specular: str = "blinn"

    def to_dict(self) -> dict[str, Any]:
        return _drop_none(dataclasses.asdict(self))


@dataclass(frozen=True)
class RenderSpec:
    """``[render]``: the render settings."""

    mode: str = "hard"
    shading: str = "phong"
    sigma: float = 1e-4
    gamma: float = 1e-4
    background: Vec3 = (0.0, 0.0, 0.0)
    cull_backfaces: bool = True

    def to_dict(self) -> dict[str, Any]:
        return _drop_none(dataclasses.asdict(self))


DEFAULT_LIGHTS: tuple[LightSpec, ...] = (
    LightSpec(type="ambient", color=(1.0, 1.0, 1.0), intensity=0.2),
    LightSpec(
        type="point",
        color=(1.0, 1.0, 1.0),
        intensity=1.0,
        position=(2.0, 2.0, 2.0),
        attenuation=(1.0, 0.0, 0.0),
    ),
)


@dataclass(frozen=True)
class SceneSpec:
    """A validated scene file: plain values only (str, int, float, bool, tuples, None).

    ``to_dict()`` gives the JSON-able form (lists instead of tuples, keys that do not apply
    left out); ``parse_scene(spec.to_dict(), base_dir) == spec``.
    """

    mesh: MeshSpec
    transform: TransformSpec = TransformSpec()
    camera: CameraSpec = CameraSpec()
    lights: tuple[LightSpec, ...] = DEFAULT_LIGHTS
    material: MaterialSpec = MaterialSpec()
    render: RenderSpec = RenderSpec()

    def to_dict(self) -> dict[str, Any]:
        return {
            "mesh": self.mesh.to_dict(),
            "transform": self.transform.to_dict(),
            "camera": self.camera.to_dict(),
            "light": [light.to_dict() for light in self.lights],
            "material": self.material.to_dict(),
            "render": self.render.to_dict(),
        }


# --------------------------------------------------------------------------------------------
# Validation helpers
# --------------------------------------------------------------------------------------------

def _describe(value: Any) -> str:
    """The TOML type of ``value``, for error messages."""
    if isinstance(value, bool):
        return f"a boolean ({'true' if value else 'false'})"
    if isinstance(value, int):
        return f"an integer ({value})"
    if isinstance(value, float):
        return f"a float ({value!r})"
    if isinstance(value, str):
        return f"a string ({value!r})"
    if isinstance(value, (list, tuple)):
        return f"an array of {len(value)}"
    if isinstance(value, Mapping):
        return "a table"
    if value is None:
        return "nothing (None)"
    return f"a {type(value).__name__}"


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


class _Table:
    """A TOML table under validation: hands out keys, remembers which were used."""

    def __init__(self, data: Any, key: str):
        if not isinstance(data, Mapping):
            raise SceneFileError(key, f"expected a table, got {_describe(data)}")
        self.data = data
        self.key = key

    def full(self, name: str) -> str:
        return f"{self.key}.{name}" if self.key else name

    def has(self, name: str) -> bool:
        return name in self.data

    def check_keys(self, allowed: tuple[str, ...], what: str = "key") -> None:
        for name in self.data:
            if not isinstance(name, str) or name not in allowed:
                hint = difflib.get_close_matches(str(name), allowed, n=1)
                suggestion = f"did you mean {hint[0]!r}? " if hint else ""
                raise SceneFileError(
                    self.full(str(name)),
                    f"unknown {what} ({suggestion}expected one of: {', '.join(allowed)})",
                )

    def number(
        self,
        name: str,
        default: float | None,
        *,
        gt: float | None = None,
        ge: float | None = None,
        lt: float | None = None,
        le: float | None = None,
    ) -> float:
        if name not in self.data:
            if default is None:
                raise SceneFileError(self.full(name), "required key is missing")
            return default
        value = self.data[name]
        if not _is_number(value):
            raise SceneFileError(self.full(name), f"expected a number, got {_describe(value)}")
        value = float(value)
        _check_range(self.full(name), value, gt=gt, ge=ge, lt=lt, le=le)
        return value

    def integer(self, name: str, default: int, *, lo: int, hi: int) -> int:
        if name not in self.data:
            return default
        value = self.data[name]
        if type(value) is not int:
            raise SceneFileError(self.full(name), f"expected an integer, got {_describe(value)}")
        if not lo <= value <= hi:
            raise SceneFileError(
                self.full(name), f"expected an integer in [{lo}, {hi}], got {value}"
            )
        return value

    def boolean(self, name: str, default: bool) -> bool:
        if name not in self.data:
            return default
        value = self.data[name]
        if type(value) is not bool:
            raise SceneFileError(
                self.full(name), f"expected a boolean (true or false), got {_describe(value)}"
            )
        return value

    def string(self, name: str, default: str | None) -> str:
        if name not in self.data:
            if default is None:
                raise SceneFileError(self.full(name), "required key is missing")
            return default
        value = self.data[name]
        if not isinstance(value, str):
            raise SceneFileError(self.full(name), f"expected a string, got {_describe(value)}")
        return value

    def choice(self, name: str, default: str | None, choices: tuple[str, ...]) -> str:
        value = self.string(name, default)
        if value not in choices:
            options = " | ".join(f'"{c}"' for c in choices)
            raise SceneFileError(
                self.full(name), f"expected one of {options}, got {json.dumps(value)}"
            )
        return value

    def vector(
        self,
        name: str,
        default: tuple[float, ...] | None,
        n: int,
        *,
        lo: float | None = None,
        hi: float | None = None,
        nonzero: bool = False,
        what: str = "numbers",
    ) -> tuple[float, ...]:
        key = self.full(name)
        if name not in self.data:
            if default is None:
                raise SceneFileError(key, "required key is missing")
            return default
        value = self.data[name]
        if not isinstance(value, (list, tuple)):
            raise SceneFileError(key, f"expected {n} {what}, got {_describe(value)}")
        if len(value) != n:
            raise SceneFileError(key, f"expected {n} {what}, got {len(value)}")
        out = []
        for i, item in enumerate(value):
            if not _is_number(item):
                raise SceneFileError(
                    f"{key}[{i}]", f"expected a number, got {_describe(item)}"
                )
            item = float(item)
            _check_range(f"{key}[{i}]", item, ge=lo, le=hi)
            out.append(item)
        if nonzero and not any(out):
            raise SceneFileError(key, f"must not be all zero, got {_fmt_vec(out)}")
        return tuple(out)

    def color(self, name: str, default: Vec3 | None) -> Vec3:
        return self.vector(name, default, 3, lo=0.0, hi=1.0, what="numbers (RGB in [0, 1])")


def _fmt_vec(values) -> str:
    return "[" + ", ".join(_fmt_num(v) for v in values) + "]"


def _fmt_num(value: float) -> str:
    return repr(int(value)) if float(value).is_integer() and abs(value) < 1e15 else repr(value)


def _check_range(key, value, *, gt=None, ge=None, lt=None, le=None) -> None:
    if not math.isfinite(value):
        raise SceneFileError(key, f"expected a finite number, got {value!r}")
    lower = f"> {_fmt_num(gt)}" if gt is not None else (
        f">= {_fmt_num(ge)}" if ge is not None else None)
    upper = f"< {_fmt_num(lt)}" if lt is not None else (
        f"<= {_fmt_num(le)}" if le is not None else None)
    ok = ((gt is None or value > gt) and (ge is None or value >= ge)
          and (lt is None or value < lt) and (le is None or value <= le))
    if not ok:
        wanted = " and ".join(b for b in (lower, upper) if b)
        raise SceneFileError(key, f"expected a number {wanted}, got {_fmt_num(value)}")


# --------------------------------------------------------------------------------------------
# Parsing
# --------------------------------------------------------------------------------------------

TOP_LEVEL_KEYS = ("mesh", "transform", "camera", "light", "material", "render")
MESH_KEYS = ("path", "builtin", "subdivisions", "color")
TRANSFORM_KEYS = ("scale", "rotation", "translation")
CAMERA_KEYS = (
    "eye", "target", "up", "projection", "fov_y", "ortho_height", "near", "far", "width",
    "height",
)
LIGHT_KEYS = ("type", "color", "intensity", "position", "direction", "attenuation")
MATERIAL_KEYS = ("color", "ka", "kd", "ks", "shininess", "specular")
RENDER_KEYS = ("mode", "shading", "sigma", "gamma", "background", "cull_backfaces")


def _only_with(table: _Table, name: str, condition: bool, requirement: str) -> None:
    if table.has(name) and not condition:
        raise SceneFileError(table.full(name), f"only allowed with {requirement}")


def _parse_mesh(data: Any, base_dir: Path) -> MeshSpec:
    t = _Table(data, "mesh")
    t.check_keys(MESH_KEYS)
    has_path, has_builtin = t.has("path"), t.has("builtin")
    if has_path == has_builtin:
        problem = "give exactly one of mesh.path and mesh.builtin, got " + (
            "both" if has_path else "neither"
        )
        raise SceneFileError("mesh", problem)
    path = builtin = subdivisions = None
    if has_path:
        raw = t.string("path", None)
        if not raw:
            raise SceneFileError("mesh.path", "must not be empty")
        path = os.path.normpath(os.path.join(os.path.abspath(base_dir), os.path.expanduser(raw)))
        if not os.path.isfile(path):
            raise SceneFileError("mesh.path", f"mesh file not found: {path}")
    else:
        builtin = t.choice("builtin", None, BUILTINS)
    _only_with(t, "subdivisions", builtin == "icosphere", 'builtin = "icosphere"')
    if builtin == "icosphere":
        subdivisions = t.integer("subdivisions", 3, lo=0, hi=MAX_SUBDIVISIONS)
    color = t.color("color", None) if t.has("color") else None
    return MeshSpec(path=path, builtin=builtin, subdivisions=subdivisions, color=color)


def _parse_transform(data: Any) -> TransformSpec:
    t = _Table(data, "transform")
    t.check_keys(TRANSFORM_KEYS)
    d = TransformSpec()
    scale = t.vector("scale", d.scale, 3)
    for i, s in enumerate(scale):
        if s == 0.0:
            raise SceneFileError(f"transform.scale[{i}]", "must not be 0 (degenerate model matrix)")
    rotation = t.vector("rotation", d.rotation, 4, what="numbers (axis x, y, z, angle in degrees)")
    if not any(rotation[:3]):
        raise SceneFileError("transform.rotation", "the rotation axis must not be all zero")
    translation = t.vector("translation", d.translation, 3)
    return TransformSpec(scale=scale, rotation=rotation, translation=translation)


def _parse_camera(data: Any) -> CameraSpec:
    t = _Table(data, "camera")
    t.check_keys(CAMERA_KEYS)
    d = CameraSpec()
    eye = t.vector("eye", d.eye, 3)
    target = t.vector("target", d.target, 3)
    if eye == target:
        raise SceneFileError(
            "camera.target", f"must differ from camera.eye, both are {_fmt_vec(eye)}"
        )
    up = t.vector("up", d.up, 3, nonzero=True)
    projection = t.choice("projection", d.projection, PROJECTIONS)
    perspective = projection == "perspective"
    _only_with(t, "fov_y", perspective, 'projection = "perspective"')
    _only_with(t, "ortho_height", not perspective, 'projection = "orthographic"')
    fov_y = t.number("fov_y", 45.0, gt=0.0, lt=180.0) if perspective else None
    ortho_height = None if perspective else t.number("ortho_height", 2.0, gt=0.0)
    near = t.number("near", d.near, gt=0.0)
    far = t.number("far", d.far)
    if not far > near:
        raise SceneFileError(
            "camera.far",
            f"must be greater than camera.near ({_fmt_num(near)}), got {_fmt_num(far)}",
        )
    width = t.integer("width", d.width, lo=1, hi=MAX_IMAGE_SIZE)
    height = t.integer("height", d.height, lo=1, hi=MAX_IMAGE_SIZE)
    return CameraSpec(
        eye=eye, target=target, up=up, projection=projection, fov_y=fov_y,
        ortho_height=ortho_height, near=near, far=far, width=width, height=height,
    )


def _parse_light(data: Any, key: str) -> LightSpec:
    t = _Table(data, key)
    t.check_keys(LIGHT_KEYS)
    kind = t.choice("type", None, LIGHT_TYPES)
    _only_with(t, "position", kind == "point", 'type = "point"')
    _only_with(t, "attenuation", kind == "point", 'type = "point"')
    _only_with(t, "direction", kind == "directional", 'type = "directional"')
    color = t.color("color", (1.0, 1.0, 1.0))
    intensity = t.number("intensity", 1.0, ge=0.0)
    position = direction = attenuation = None
    if kind == "point":
        position = t.vector("position", None, 3)
        attenuation = t.vector(
            "attenuation", (1.0, 0.0, 0.0), 3, lo=0.0, nonzero=True,
            what="numbers (constant, linear, quadratic)",
        )
    elif kind == "directional":
        direction = t.vector("direction", None, 3, nonzero=True)
    return LightSpec(
        type=kind, color=color, intensity=intensity, position=position, direction=direction,
        attenuation=attenuation,
    )


def _parse_lights(data: Any) -> tuple[LightSpec, ...]:
    if isinstance(data, Mapping):
        raise SceneFileError(
            "light", "expected an array of tables (write [[light]], not [light])"
        )
    if not isinstance(data, (list, tuple)):
        raise SceneFileError("light", f"expected an array of tables, got {_describe(data)}")
    return tuple(_parse_light(item, f"light[{i}]") for i, item in enumerate(data))


def _parse_material(data: Any) -> MaterialSpec:
    t = _Table(data, "material")
    t.check_keys(MATERIAL_KEYS)
    d = MaterialSpec()
    return MaterialSpec(
        color=t.color("color", d.color),
        ka=t.number("ka", d.ka, ge=0.0),
        kd=t.number("kd", d.kd, ge=0.0),
        ks=t.number("ks", d.ks, ge=0.0),
        shininess=t.number("shininess", d.shininess, gt=0.0),
        specular=t.choice("specular", d.specular, SPECULARS),
    )


def _parse_render(data: Any) -> RenderSpec:
    t = _Table(data, "render")
    t.check_keys(RENDER_KEYS)
    d = RenderSpec()
    return RenderSpec(
        mode=t.choice("mode", d.mode, MODES),
        shading=t.choice("shading", d.shading, SHADINGS),
        sigma=t.number("sigma", d.sigma, gt=0.0),
        gamma=t.number("gamma", d.gamma, gt=0.0),
        background=t.color("background", d.background),
        cull_backfaces=t.boolean("cull_backfaces", d.cull_backfaces),
    )


def parse_scene(data: Mapping[str, Any], base_dir: str | os.PathLike = ".") -> SceneSpec:
    """Validate a scene dict (as ``tomllib`` returns it) into a :class:`SceneSpec`.

    ``mesh.path`` is resolved against ``base_dir`` (the scene file's folder) and must exist.
    Raises :class:`SceneFileError` naming the full key on any problem.
    """
    top = _Table(data, "")
    top.check_keys(TOP_LEVEL_KEYS, what="top-level table or key")
    if not top.has("mesh"):
        raise SceneFileError("mesh", "required table [mesh] is missing")
    base = Path(base_dir)
    return SceneSpec(
        mesh=_parse_mesh(data["mesh"], base),
        transform=_parse_transform(data.get("transform", {})),
        camera=_parse_camera(data.get("camera", {})),
        lights=_parse_lights(data["light"]) if "light" in data else DEFAULT_LIGHTS,
        material=_parse_material(data.get("material", {})),
        render=_parse_render(data.get("render", {})),
    )


def load_scene_file(path: str | os.PathLike) -> SceneSpec:
    """Read and validate a scene TOML file. Errors are :class:`SceneFileError` with
    ``source`` set to the file."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise SceneFileError("", "scene file not found", source=path) from None
    except OSError as e:
        problem = f"cannot read scene file ({e.strerror or e})"
        raise SceneFileError("", problem, source=path) from None
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError as e:
        raise SceneFileError("", f"not valid UTF-8 ({e.reason})", source=path) from None
    except tomllib.TOMLDecodeError as e:
        raise SceneFileError("", f"invalid TOML: {e}", source=path) from None
    try:
        return parse_scene(data, path.parent)
    except SceneFileError as e:
        raise SceneFileError(e.key, e.problem, source=path) from None


# --------------------------------------------------------------------------------------------
# Defaults and overrides
# --------------------------------------------------------------------------------------------


def default_scene() -> SceneSpec:
    """The built-in demo scene: the default object seen from a 3/4 view, ambient + point
    light, Phong shading, 256x256."""
    return SceneSpec(
        mesh=MeshSpec(builtin="default"),
        camera=CameraSpec(eye=(2.0, 1.5, 2.5), target=(0.0, 0.0, 0.0), fov_y=40.0),
        lights=(
            LightSpec(type="ambient", color=(1.0, 1.0, 1.0), intensity=0.25),
            LightSpec(
                type="point", color=(1.0, 1.0, 1.0), intensity=1.0,
                position=(3.0, 4.0, 3.0), attenuation=(1.0, 0.0, 0.0),
            ),
        ),
        material=MaterialSpec(),
        render=RenderSpec(mode="hard", shading="phong"),
    )


def parse_size(text: str) -> tuple[int, int]:
    """``"640x480"`` -> ``(640, 480)``; raises ``ValueError`` with a one-line message."""
    parts = text.lower().split("x")
    if len(parts) != 2 or not all(p.strip().isdigit() for p in parts):
        raise ValueError(f"expected WIDTHxHEIGHT (e.g. 640x480), got {text!r}")
    width, height = (int(p) for p in parts)
    for name, v in (("width", width), ("height", height)):
        if not 1 <= v <= MAX_IMAGE_SIZE:
            raise ValueError(f"{name} must be in [1, {MAX_IMAGE_SIZE}], got {v}")
    return width, height


def with_overrides(
    spec: SceneSpec,
    *,
    width: int | None = None,
    height: int | None = None,
    mode: str | None = None,
    shading: str | None = None,
) -> SceneSpec:
    """A copy of ``spec`` with the given camera size / render settings replaced (validated
    like the scene file; ``None`` keeps the value)."""
    d = spec.to_dict()
    for table, key, value in (
        ("camera", "width", width), ("camera", "height", height),
        ("render", "mode", mode), ("render", "shading", shading),
    ):
        if value is not None:
            d[table][key] = value
    # mesh.path is absolute already, so base_dir does not matter.
    return parse_scene(d, "/")


# --------------------------------------------------------------------------------------------
# Building diffrast objects
# --------------------------------------------------------------------------------------------


def _build_mesh(spec: MeshSpec, dtype):
    import equinox as eqx
    import jax
    import jax.numpy as jnp

    import diffrast as dr

    if spec.path is not None:
        try:
            mesh = dr.load_mesh(spec.path)
        except (OSError, ValueError) as e:
            raise SceneFileError("mesh.path", f"cannot load mesh {spec.path}: {e}") from e
    elif spec.builtin == "icosphere":
        mesh = dr.icosphere(spec.subdivisions, dtype=dtype)
    elif spec.builtin == "cube":
        mesh = dr.cube(dtype=dtype)
    elif spec.builtin == "torus":
        mesh = dr.torus(dtype=dtype)
    else:
        mesh = dr.default_object(dtype=dtype)

    def cast(x):
        if isinstance(x, jax.Array) and jnp.issubdtype(x.dtype, jnp.floating):
            return x.astype(dtype)
        return x

    mesh = jax.tree_util.tree_map(cast, mesh)
    if spec.color is not None:
        n = mesh.vertices.shape[0]
        colors = jnp.broadcast_to(jnp.asarray(spec.color, dtype), (n, 3))
        mesh = eqx.tree_at(
            lambda m: (m.colors, m.texture), mesh, (colors, None), is_leaf=lambda x: x is None
        )
    return mesh


def build_scene(spec: SceneSpec, *, dtype=None):
    """Turn a :class:`SceneSpec` into ``(diffrast.Scene, diffrast.RenderSettings)``.

    Every float array is ``dtype`` (default float32, the project's default). A mesh file that
    cannot be read raises :class:`SceneFileError` for ``mesh.path``.
    """
    import jax.numpy as jnp

    import diffrast as dr

    dtype = jnp.float32 if dtype is None else dtype

    def arr(x):
        return jnp.asarray(x, dtype=dtype)

    mesh = _build_mesh(spec.mesh, dtype)

    tr = spec.transform
    axis, degrees = tr.rotation[:3], tr.rotation[3]
    model = dr.transforms.compose(
        dr.transforms.translate(arr(tr.translation)),
        dr.transforms.rotate(arr(axis), arr(math.radians(degrees))),
        dr.transforms.scale(arr(tr.scale)),
    )

    c = spec.camera
    if c.projection == "perspective":
        camera = dr.Camera.look_at(
            arr(c.eye), arr(c.target), arr(c.up), fov_y=arr(c.fov_y), near=arr(c.near),
            far=arr(c.far), width=c.width, height=c.height,
        )
    else:
        camera = dr.Camera.orthographic_look_at(
            arr(c.eye), arr(c.target), arr(c.up), height_world=arr(c.ortho_height),
            near=arr(c.near), far=arr(c.far), width=c.width, height=c.height,
        )

    lights = []
    for light in spec.lights:
        if light.type == "ambient":
            lights.append(dr.AmbientLight(color=arr(light.color), intensity=arr(light.intensity)))
        elif light.type == "point":
            lights.append(
                dr.PointLight(
                    position=arr(light.position), color=arr(light.color),
                    intensity=arr(light.intensity), attenuation=arr(light.attenuation),
                )
            )
        else:
            lights.append(
                dr.DirectionalLight(
                    direction=arr(light.direction), color=arr(light.color),
                    intensity=arr(light.intensity),
                )
            )

    m = spec.material
    material = dr.Material(
        color=arr(m.color), ka=arr(m.ka), kd=arr(m.kd), ks=arr(m.ks),
        shininess=arr(m.shininess), specular=m.specular,
    )
    scene = dr.Scene(
        mesh=mesh, camera=camera, lights=tuple(lights), material=material, model=model
    )
    r = spec.render
    settings = dr.RenderSettings(
        mode=r.mode, shading=r.shading, sigma=arr(r.sigma), gamma=arr(r.gamma),
        background=arr(r.background), cull_backfaces=r.cull_backfaces,
    )
    return scene, settings


# --------------------------------------------------------------------------------------------
# Writing TOML
# --------------------------------------------------------------------------------------------

_ESCAPES = {'"': '\\"', "\\": "\\\\", "\b": "\\b", "\t": "\\t", "\n": "\\n", "\f": "\\f",
            "\r": "\\r"}


def _toml_string(s: str) -> str:
    out = []
    for ch in s:
        if ch in _ESCAPES:
            out.append(_ESCAPES[ch])
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:
            out.append(f"\\u{ord(ch):04x}")
        else:
            out.append(ch)
    return '"' + "".join(out) + '"'


def _toml_value(value: Any, key: str) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            raise SceneFileError(key, f"cannot write a non-finite number ({value!r})")
        return repr(value)  # always has '.' or 'e': a TOML float that reads back exactly
    if isinstance(value, str):
        return _toml_string(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml_value(v, f"{key}[{i}]") for i, v in enumerate(value)) + "]"
    raise SceneFileError(key, f"cannot write {_describe(value)} to TOML")


def _toml_table_body(table: Mapping[str, Any], key: str) -> list[str]:
    lines = []
    for name, value in table.items():
        if value is None:
            continue
        lines.append(f"{name} = {_toml_value(value, f'{key}.{name}')}")
    return lines


def scene_to_toml(spec: SceneSpec, relative_to: str | os.PathLike | None = None) -> str:
    """The TOML text of ``spec``. With ``relative_to`` (a folder), ``mesh.path`` is written
    relative to it, so the file can move together with its mesh."""
    d = spec.to_dict()
    if "path" in d["mesh"] and relative_to is not None:
        d["mesh"]["path"] = os.path.relpath(d["mesh"]["path"], os.path.abspath(relative_to))
    lines = ["# diffrast scene file (see diffrast/scene_file.py for the schema)", ""]
    if not d["light"]:
        lines += ["light = []  # no lights", ""]  # a top-level key: before any [table]
    for name in TOP_LEVEL_KEYS:
        if name == "light":
            for i, light in enumerate(d["light"]):
                lines += ["[[light]]", *_toml_table_body(light, f"light[{i}]"), ""]
        else:
            lines += [f"[{name}]", *_toml_table_body(d[name], name), ""]
    return "\n".join(lines)


def dump_scene_file(
    spec_or_dict: SceneSpec | Mapping[str, Any], path: str | os.PathLike, *,
    relative_to: str | os.PathLike | None = None,
) -> SceneSpec:
    """Validate and write a scene as TOML, atomically (temporary file + rename).

    A dict is validated first, with a relative ``mesh.path`` taken relative to the destination
    file's folder. ``mesh.path`` is written relative to that folder, or to ``relative_to``
    (the folder the file will be moved to, when it is written into a staging folder first).
    Returns the spec written.
    """
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    if isinstance(spec_or_dict, SceneSpec):
        spec = spec_or_dict
    else:
        spec = parse_scene(spec_or_dict, folder)
    text = scene_to_toml(spec, relative_to=folder if relative_to is None else Path(relative_to))
    folder.mkdir(parents=True, exist_ok=True)
    from .io import _atomic_write  # the project's one atomic writer (imports JAX: lazily)

    _atomic_write(path if str(path.parent) else folder / path.name, text)
    return spec
