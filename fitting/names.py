"""Free-parameter names: what the user writes (`--free pose,light[1].position`) → canonical names.

Groups: `pose` (the rigid model transform, 6), `camera` (every view's `eye` and `target`),
`light` (every light's free values: ambient → intensity; point → position, intensity;
directional → direction, intensity), `material` (`ka`, `kd`, `ks`, `shininess`) and `colors`
(per-vertex colours). Dotted names pick one value: `pose.rotation`, `pose.translation`,
`camera.eye`, `camera[1].target`, `light[0].intensity`, `light.position` (every point light),
`material.ks`, `material.color`. With one view the camera names are `camera.eye` /
`camera.target`; with several, `camera[k].eye` (`camera.eye` then means every view's eye).

`resolve(free, lights, n_views, movable_views, custom)` returns the canonical names in a fixed
order (pose, cameras, lights, material, colors, custom), without duplicates.
"""

from __future__ import annotations

import difflib
import re
from collections.abc import Sequence

import diffrast as dr

__all__ = ["GROUPS", "MATERIAL_FIELDS", "resolve", "camera_name", "split_free"]

GROUPS = ("pose", "camera", "light", "material", "colors")
MATERIAL_FIELDS = ("ka", "kd", "ks", "shininess", "color")
MATERIAL_GROUP = ("ka", "kd", "ks", "shininess")
CAMERA_FIELDS = ("eye", "target")
POSE_FIELDS = ("rotation", "translation")
_TOKEN = re.compile(r"^([a-z_]+)(?:\[(\d+)\])?(?:\.([a-z_]+))?$")


def split_free(free: str | Sequence[str]) -> list[str]:
    """`"pose, light[1].position"` or a list of names → a list of stripped names."""
    if isinstance(free, str):
        free = free.split(",")
    names = [str(n).strip() for n in free]
    names = [n for n in names if n]
    if not names:
        raise ValueError("free: no parameter named (give e.g. 'pose,light,material')")
    return names


def camera_name(k: int, field: str, n_views: int) -> str:
    """`camera.eye` for a single view, `camera[k].eye` otherwise."""
    return f"camera.{field}" if n_views == 1 else f"camera[{k}].{field}"


def _light_fields(light) -> tuple[str, ...]:
    if isinstance(light, dr.PointLight):
        return ("position", "intensity")
    if isinstance(light, dr.DirectionalLight):
        return ("direction", "intensity")
    return ("intensity",)


def _kind(light) -> str:
    return {dr.PointLight: "point", dr.DirectionalLight: "directional"}.get(type(light),
                                                                          "ambient")


def _unknown(token: str, custom: Sequence[str]) -> ValueError:
    known = list(GROUPS) + [f"{g}.{f}" for g, fs in (("pose", POSE_FIELDS),
                                                      ("camera", CAMERA_FIELDS),
                                                      ("material", MATERIAL_FIELDS))
                            for f in fs] + list(custom)
    hint = difflib.get_close_matches(token, known, n=1)
    suggestion = f" (did you mean {hint[0]!r}?)" if hint else ""
    return ValueError(
        f"free: unknown parameter {token!r}{suggestion}; use groups {', '.join(GROUPS)} or "
        f"dotted names such as pose.rotation, camera.eye, light[1].position, material.ks"
        + (f", or one of {', '.join(custom)}" if custom else ""))


def resolve(free: str | Sequence[str], lights: Sequence, n_views: int,
            movable_views: Sequence[bool], custom: Sequence[str] = ()) -> list[str]:
    """Canonical free names (see the module docstring); raises `ValueError` naming the token."""
    chosen: set[str] = set()
    pose_modes: set[str] = set()
    for token in split_free(free):
        if token in custom:
            chosen.add(token)
            continue
        m = _TOKEN.match(token)
        if not m:
            raise _unknown(token, custom)
        group, index, field = m.group(1), m.group(2), m.group(3)
        index = None if index is None else int(index)
        if group in ("pose", "transform"):
            if index is not None or (field is not None and field not in POSE_FIELDS):
                raise _unknown(token, custom)
            pose_modes.update(POSE_FIELDS if field is None else (field,))
        elif group == "camera":
            if field is not None and field not in CAMERA_FIELDS:
                raise _unknown(token, custom)
            if index is not None and index >= n_views:
                raise ValueError(f"free: {token!r}: there are {n_views} view(s), counted from 0")
            for k in range(n_views) if index is None else (index,):
                if not movable_views[k]:
                    raise ValueError(f"free: {token!r}: view {k} has a fixed camera (not a "
                                     f"look-at View), so its eye/target cannot be fitted")
                for f in CAMERA_FIELDS if field is None else (field,):
                    chosen.add(camera_name(k, f, n_views))
        elif group == "light":
            if index is not None and index >= len(lights):
                raise ValueError(f"free: {token!r}: the scene has {len(lights)} light(s), "
                                 f"counted from 0")
            picked = 0
            for i in range(len(lights)) if index is None else (index,):
                fields = _light_fields(lights[i])
                if field is None:
                    chosen.update(f"light[{i}].{f}" for f in fields)
                    picked += len(fields)
                elif field in fields:
                    chosen.add(f"light[{i}].{field}")
                    picked += 1
                elif index is not None:
                    raise ValueError(f"free: {token!r}: light[{i}] is a {_kind(lights[i])} "
                                     f"light; its free values are {', '.join(fields)}")
            if field is not None and picked == 0:
                raise ValueError(f"free: {token!r}: no light of the scene has a {field!r}")
            if not lights:
                raise ValueError(f"free: {token!r}: the scene has no lights")
        elif group == "material":
            if index is not None or (field is not None and field not in MATERIAL_FIELDS):
                raise _unknown(token, custom)
            chosen.update(f"material.{f}" for f in (MATERIAL_GROUP if field is None else
                                                    (field,)))
        elif group == "colors":
            if index is not None or field is not None:
                raise _unknown(token, custom)
            chosen.add("colors")
        else:
            raise _unknown(token, custom)
    order: list[str] = []
    if pose_modes:
        pose = "pose" if len(pose_modes) == 2 else f"pose.{pose_modes.pop()}"
        chosen.add(pose)
        order.append(pose)
    order += [camera_name(k, f, n_views) for k in range(n_views) for f in CAMERA_FIELDS]
    order += [f"light[{i}].{f}" for i in range(len(lights))
              for f in ("position", "direction", "intensity")]
    order += [f"material.{f}" for f in MATERIAL_FIELDS] + ["colors"] + list(custom)
    return [n for n in order if n in chosen]
