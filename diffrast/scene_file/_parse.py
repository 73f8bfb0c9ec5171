"""Scene-file validation: a scene dict (as `tomllib` returns it) into a `SceneSpec`, with
errors that name the full key; reading a scene file; size and setting overrides."""

from __future__ import annotations

import difflib
import json
import math
import os
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from ._schema import (
    BUILTINS,
    CAMERA_KEYS,
    DEFAULT_LIGHTS,
    LIGHT_KEYS,
    LIGHT_TYPES,
    MATERIAL_KEYS,
    MAX_IMAGE_SIZE,
    MAX_SUBDIVISIONS,
    MESH_KEYS,
    MODES,
    PROJECTIONS,
    RENDER_KEYS,
    SHADINGS,
    SPECULARS,
    TOP_LEVEL_KEYS,
    TRANSFORM_KEYS,
    CameraSpec,
    LightSpec,
    MaterialSpec,
    MeshSpec,
    RenderSpec,
    SceneFileError,
    SceneSpec,
    TransformSpec,
    Vec3,
)

# --------------------------------------------------------------------------------------------
# Validation helpers
# --------------------------------------------------------------------------------------------

def _describe(value: Any) -> str:
    """The TOML type of `value`, for error messages."""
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
    """Validate a scene dict (as `tomllib` returns it) into a `SceneSpec`.

    `mesh.path` is resolved against `base_dir` (the scene file's folder) and must exist.
    Raises `SceneFileError` naming the full key on any problem.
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
    """Read and validate a scene TOML file. Errors are `SceneFileError` with
    `source` set to the file."""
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

def parse_size(text: str) -> tuple[int, int]:
    """`"640x480"` -> `(640, 480)`; raises `ValueError` with a one-line message."""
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
    """A copy of `spec` with the given camera size / render settings replaced (validated
    like the scene file; `None` keeps the value)."""
    d = spec.to_dict()
    for table, key, value in (
        ("camera", "width", width), ("camera", "height", height),
        ("render", "mode", mode), ("render", "shading", shading),
    ):
        if value is not None:
            d[table][key] = value
    # mesh.path is absolute already, so base_dir does not matter.
    return parse_scene(d, "/")
