"""Fitted values back into the scene-file schema (`diffrast.scene_file.SceneSpec`).

`fitted_spec(spec, space, y)` copies `spec` and replaces every free value: the pose becomes
`[transform]` again (the fitted model matrix is decomposed into translation, rotation axis +
degrees and scale), the eye/target of view 0 go to `[camera]`, light positions, directions
and intensities to `[[light]]`, the coefficients to `[material]`. Per-vertex colours do not
fit the schema: `fitted_mesh(space, y)` returns the mesh with its fitted colours (save it and
point `mesh.path` at it). `view_specs(spec_cameras, space, y)` gives the fitted camera of
every view. Everything here runs on concrete values (NumPy, float64).
"""

from __future__ import annotations

import dataclasses
import math

import jax
import numpy as np

from diffrast import scene_file as sf

from . import names as nm
from .base import decompose_model
from .space import ParamSpace

__all__ = ["fitted_spec", "fitted_mesh", "view_specs", "rotation_axis_degrees"]


def _rotvec(R: np.ndarray) -> np.ndarray:
    """Rotation vector of a 3x3 rotation (Shepperd's quaternion, then 2·atan2)."""
    tr = np.trace(R)
    diag = np.array([1 + tr, 1 + 2 * R[0, 0] - tr, 1 + 2 * R[1, 1] - tr, 1 + 2 * R[2, 2] - tr])
    wx, wy, wz = R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]
    xy, xz, yz = R[0, 1] + R[1, 0], R[0, 2] + R[2, 0], R[1, 2] + R[2, 1]
    cols = np.array([[diag[0], wx, wy, wz], [wx, diag[1], xy, xz], [wy, xy, diag[2], yz],
                     [wz, xz, yz, diag[3]]])
    q = cols[int(np.argmax(diag))]
    q = -q if q[0] < 0 else q
    s = np.linalg.norm(q[1:])
    if s == 0:
        return np.zeros(3)
    return 2 * math.atan2(s, q[0]) * q[1:] / s


def rotation_axis_degrees(R) -> tuple[float, float, float, float]:
    """`(x, y, z, degrees)` of a rotation matrix, axis unit length; the identity gives
    `(0, 1, 0, 0)` (the schema needs a non-zero axis)."""
    r = _rotvec(np.asarray(R, np.float64)[:3, :3])
    angle = float(np.linalg.norm(r))
    if angle < 1e-15:
        return (0.0, 1.0, 0.0, 0.0)
    axis = r / angle
    return (float(axis[0]), float(axis[1]), float(axis[2]), math.degrees(angle))


def _floats(x) -> tuple[float, ...]:
    return tuple(float(v) for v in np.ravel(np.asarray(x, np.float64)))


def _values(space: ParamSpace, y) -> dict[str, np.ndarray]:
    vals = space.values(jax.numpy.asarray(y, space.dtype))
    return {k: np.asarray(jax.device_get(v), np.float64) for k, v in vals.items()}


def fitted_spec(spec: sf.SceneSpec, space: ParamSpace, y) -> sf.SceneSpec:
    """`spec` with the free values of `space` at `y` (see the module docstring)."""
    vals = _values(space, y)
    transform = spec.transform
    pose = next((vals[n] for n in vals if n.startswith("pose")), None)
    if pose is not None:
        model = np.asarray(space.base.model(jax.numpy.asarray(pose, space.dtype)), np.float64)
        t, R, s = decompose_model(model)
        transform = sf.TransformSpec(scale=_floats(s), rotation=rotation_axis_degrees(R),
                                     translation=_floats(t))
    camera = spec.camera
    n_views = len(space.base.views)
    updates = {f: vals[nm.camera_name(0, f, n_views)] for f in nm.CAMERA_FIELDS
               if nm.camera_name(0, f, n_views) in vals}
    if updates:
        camera = dataclasses.replace(camera, **{k: _floats(v) for k, v in updates.items()})
    lights = list(spec.lights)
    for i, light in enumerate(lights):
        changes = {}
        for field in ("position", "direction"):
            if f"light[{i}].{field}" in vals:
                changes[field] = _floats(vals[f"light[{i}].{field}"])
        if f"light[{i}].intensity" in vals:
            changes["intensity"] = float(vals[f"light[{i}].intensity"])
        lights[i] = dataclasses.replace(light, **changes) if changes else light
    material = spec.material
    changes = {}
    for field in nm.MATERIAL_FIELDS:
        key = f"material.{field}"
        if key in vals:
            changes[field] = _floats(vals[key]) if field == "color" else float(vals[key])
    if changes:
        material = dataclasses.replace(material, **changes)
    return dataclasses.replace(spec, transform=transform, camera=camera, lights=tuple(lights),
                               material=material)


def fitted_mesh(space: ParamSpace, y):
    """The base mesh with the fitted per-vertex colours (None when `colors` is not free)."""
    vals = space.values(jax.numpy.asarray(y, space.dtype))
    if "colors" not in vals:
        return None
    return dataclasses.replace(space.base.mesh, colors=vals["colors"])


def view_specs(cameras, space: ParamSpace, y) -> list[sf.CameraSpec]:
    """The `CameraSpec` of every view (`cameras`: the views' initial `CameraSpec`s) with the
    fitted eye/target."""
    vals = _values(space, y)
    n_views = len(space.base.views)
    out = []
    for k, cam in enumerate(cameras):
        changes = {f: _floats(vals[nm.camera_name(k, f, n_views)]) for f in nm.CAMERA_FIELDS
                   if nm.camera_name(k, f, n_views) in vals}
        out.append(dataclasses.replace(cam, **changes) if changes else cam)
    return out
