"""Scene-file schema: the validated values (frozen dataclasses), the allowed names and keys,
the error type and the built-in demo scene."""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass
from typing import Any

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

    `key` is the full key at fault (`"light[1].position"`; `""` for the file as a whole),
    `source` the scene file when known. `str(error)` is one line: `[source: ]key: problem`.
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
    """`[mesh]`. Exactly one of `path` (absolute, normalised) and `builtin` is set;
    `subdivisions` is set only for the icosphere."""

    path: str | None = None
    builtin: str | None = None
    subdivisions: int | None = None
    color: Vec3 | None = None

    def to_dict(self) -> dict[str, Any]:
        return _drop_none(dataclasses.asdict(self))


@dataclass(frozen=True)
class TransformSpec:
    """`[transform]`: model matrix T(translation)·R(axis, degrees)·S(scale)."""

    scale: Vec3 = (1.0, 1.0, 1.0)
    rotation: tuple[float, float, float, float] = (0.0, 1.0, 0.0, 0.0)
    translation: Vec3 = (0.0, 0.0, 0.0)

    def to_dict(self) -> dict[str, Any]:
        return _drop_none(dataclasses.asdict(self))


@dataclass(frozen=True)
class CameraSpec:
    """`[camera]`. `fov_y` is set only for perspective, `ortho_height` only for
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
    """One `[[light]]`. `position` and `attenuation` are set only for point lights,
    `direction` only for directional lights."""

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
    """`[material]` (Phong reflection model)."""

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
    """`[render]`: the render settings."""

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

    `to_dict()` gives the JSON-able form (lists instead of tuples, keys that do not apply
    left out); `parse_scene(spec.to_dict(), base_dir) == spec`.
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
