"""The command line's `--free` names → `fitting.Free` selections (the string front-end).

Groups: `pose` (the model matrix on SE(3), 6 values), `camera` (the scene camera's `eye` and
`target`), `light` (every light's free values: ambient → intensity; point → position,
intensity; directional → direction, intensity), `material` (`ka`, `kd`, `ks`, `shininess`),
`colors` (per-vertex colours; a mesh without them starts from the material colour) and
`texture`. Dotted names pick one value: `pose.rotation`, `pose.translation`, `camera.eye`,
`camera.target`, `camera.fov_y` (perspective), `camera.height_world` (orthographic),
`light[0].intensity`, `light[1].color`, `light.position` (every point light), `material.ks`,
`material.color`.

`parse_free(text, scene)` returns the scene (with per-vertex colours set when `colors` is
free) and the selections in a fixed order (pose, camera, lights, material, colors, texture);
each name picks a reparameterisation once, here, and everything downstream uses the
selections' path labels (`model`, `camera.fov_y`, `lights[1].position`, …).

Reparameterisations: positions, eye and target `Additive`; directions `UnitDirection`;
intensities, shininess, `fov_y`, `height_world` and a light's `color` `LogScale` (a light's
RGB intensity is `color · intensity`, so its colour is a positive scale, not a value capped at
1: a white light starts exactly at 1 and may end above it, which `fitted.toml` writes back as
a colour in [0, 1] times a larger intensity); `ka`, `kd`, `ks` and the material colour
`Logit` (in (0, 1); a coefficient of exactly 0 or 1 is refused with a message, see
`fitting.reparam`); `colors` and `texture` `Logit(clip=True)` (texels at 0 or 1 start at
0.001 / 0.999, with a warning). Freeing a light's `color` together with its `intensity`
leaves one scale undetermined (the fit warns: `fitting.IdentifiabilityWarning`); free one
of them.
"""

from __future__ import annotations

import dataclasses
import difflib
import re
from collections.abc import Sequence

import jax.numpy as jnp

import diffrast as dr
import fitting as ft

__all__ = ["GROUPS", "parse_free", "split_free"]

GROUPS = ("pose", "camera", "light", "material", "colors", "texture")
MATERIAL_FIELDS = ("ka", "kd", "ks", "shininess", "color")
MATERIAL_GROUP = ("ka", "kd", "ks", "shininess")
CAMERA_FIELDS = ("eye", "target", "fov_y", "height_world")
CAMERA_GROUP = ("eye", "target")
POSE_FIELDS = ("rotation", "translation")
LIGHT_FIELDS = ("position", "direction", "intensity", "color")
_TOKEN = re.compile(r"^([a-z_]+)(?:\[(\d+)\])?(?:\.([a-z_]+))?$")
_KINDS = {"position": ft.Additive, "direction": ft.UnitDirection, "intensity": ft.LogScale,
          "color": ft.Logit, "light color": ft.LogScale, "ka": ft.Logit, "kd": ft.Logit,
          "ks": ft.Logit,
          "shininess": ft.LogScale, "eye": ft.Additive, "target": ft.Additive,
          "fov_y": ft.LogScale, "height_world": ft.LogScale}


def split_free(free: str | Sequence[str]) -> list[str]:
    """`"pose, light[1].position"` or a list of names → a list of stripped names."""
    if isinstance(free, str):
        free = free.split(",")
    names = [str(n).strip() for n in free]
    names = [n for n in names if n]
    if not names:
        raise ValueError("free: no parameter named (give e.g. 'pose,light,material')")
    return names


def _light_fields(light) -> tuple[str, ...]:
    if isinstance(light, dr.PointLight):
        return ("position", "intensity")
    if isinstance(light, dr.DirectionalLight):
        return ("direction", "intensity")
    return ("intensity",)


def _kind(light) -> str:
    return {dr.PointLight: "point", dr.DirectionalLight: "directional"}.get(type(light),
                                                                          "ambient")


def _unknown(token: str) -> ValueError:
    known = list(GROUPS) + [f"{g}.{f}" for g, fs in (("pose", POSE_FIELDS),
                                                      ("camera", CAMERA_FIELDS),
                                                      ("material", MATERIAL_FIELDS),
                                                      ("light", LIGHT_FIELDS))
                            for f in fs]
    hint = difflib.get_close_matches(token, known, n=1)
    suggestion = f" (did you mean {hint[0]!r}?)" if hint else ""
    return ValueError(
        f"free: unknown parameter {token!r}{suggestion}; use groups {', '.join(GROUPS)} or "
        f"dotted names such as pose.rotation, camera.eye, camera.fov_y, light[1].position, "
        f"light[1].color, material.ks")


def _camera_field(camera, token: str, field: str) -> None:
    has = {"fov_y": isinstance(camera, dr.PerspectiveCamera),
           "height_world": isinstance(camera, dr.OrthographicCamera)}.get(
        field, isinstance(camera, (dr.PerspectiveCamera, dr.OrthographicCamera)))
    if not has:
        raise ValueError(f"free: {token!r}: the scene's camera is a {type(camera).__name__}, "
                         f"which has no {field!r} to fit")


def parse_free(free: str | Sequence[str], scene: dr.Scene) -> tuple[dr.Scene, list]:
    """`(scene, [fitting.Free, ...])` for the names in `free` (see the module docstring);
    raises `ValueError` naming the token at fault."""
    lights = scene.lights
    pose_modes: set[str] = set()
    chosen: set[tuple] = set()
    for token in split_free(free):
        m = _TOKEN.match(token)
        if not m:
            raise _unknown(token)
        group, index, field = m.group(1), m.group(2), m.group(3)
        index = None if index is None else int(index)
        if group in ("pose", "transform"):
            if index is not None or (field is not None and field not in POSE_FIELDS):
                raise _unknown(token)
            pose_modes.update(POSE_FIELDS if field is None else (field,))
        elif group == "camera":
            if index is not None:
                raise ValueError(f"free: {token!r}: only the scene's own camera can be fitted "
                                 f"(name it camera.eye, camera.target, camera.fov_y, ...)")
            if field is not None and field not in CAMERA_FIELDS:
                raise _unknown(token)
            for f in CAMERA_GROUP if field is None else (field,):
                _camera_field(scene.camera, token, f)
                chosen.add(("camera", f))
        elif group == "light":
            if not lights:
                raise ValueError(f"free: {token!r}: the scene has no lights")
            if index is not None and index >= len(lights):
                raise ValueError(f"free: {token!r}: the scene has {len(lights)} light(s), "
                                 f"counted from 0")
            if field is not None and field not in LIGHT_FIELDS:
                raise _unknown(token)
            picked = 0
            for i in range(len(lights)) if index is None else (index,):
                fields = _light_fields(lights[i]) + ("color",)
                if field is None:
                    chosen.update(("light", i, f) for f in _light_fields(lights[i]))
                    picked += 1
                elif field in fields:
                    chosen.add(("light", i, field))
                    picked += 1
                elif index is not None:
                    raise ValueError(f"free: {token!r}: light[{i}] is a {_kind(lights[i])} "
                                     f"light; its free values are {', '.join(fields)}")
            if picked == 0:
                raise ValueError(f"free: {token!r}: no light of the scene has a {field!r}")
        elif group == "material":
            if index is not None or (field is not None and field not in MATERIAL_FIELDS):
                raise _unknown(token)
            chosen.update(("material", f) for f in (MATERIAL_GROUP if field is None else
                                                    (field,)))
        elif group in ("colors", "texture"):
            if index is not None or field is not None:
                raise _unknown(token)
            if group == "texture" and scene.mesh.texture is None:
                raise ValueError("free: 'texture': the mesh has no texture (load a textured "
                                 "mesh, e.g. an OBJ with a map_Kd image)")
            chosen.add((group,))
        else:
            raise _unknown(token)
    frees = []
    if pose_modes:
        mode = "full" if len(pose_modes) == 2 else next(iter(pose_modes))
        frees.append(ft.Free(lambda s: s.model, ft.Rigid, mode=mode))
    for f in CAMERA_FIELDS:
        if ("camera", f) in chosen:
            frees.append(ft.Free(lambda s, f=f: getattr(s.camera, f), _KINDS[f]))
    for i in range(len(lights)):
        for f in LIGHT_FIELDS:
            if ("light", i, f) in chosen:
                kind = _KINDS["light color" if f == "color" else f]
                frees.append(ft.Free(lambda s, i=i, f=f: getattr(s.lights[i], f), kind))
    for f in MATERIAL_FIELDS:
        if ("material", f) in chosen:
            frees.append(ft.Free(lambda s, f=f: getattr(s.material, f), _KINDS[f]))
    if ("colors",) in chosen:
        if scene.mesh.colors is None:
            colors = jnp.broadcast_to(scene.material.color, scene.mesh.vertices.shape)
            scene = dataclasses.replace(scene, mesh=dataclasses.replace(scene.mesh,
                                                                        colors=colors))
        frees.append(ft.Free(lambda s: s.mesh.colors, ft.Logit, clip=True))
    if ("texture",) in chosen:
        frees.append(ft.Free(lambda s: s.mesh.texture, ft.Logit, clip=True))
    return scene, frees
