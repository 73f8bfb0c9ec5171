"""Scene files ↔ fittable scenes: the application's adapter to `diffrast.scene_file`.

`scene_from_spec(spec)` builds the `diffrast.Scene` and `RenderSettings` of a scene file in
JAX's default float; its camera is parametric (`diffrast.PerspectiveCamera` /
`OrthographicCamera`: eye, target, up and the lens are array leaves), so a fit can free any
of them. `fitted_spec(spec, result)`
writes the fitted free leaves back into the schema: `model` → `[transform]` (decomposed into
translation, rotation axis + degrees and scale), `camera.*` → `[camera]`, `lights[i].*` →
`[[light]]` (a fitted light colour above 1 is written as `color / max(color)` with the
intensity times `max(color)`: the same RGB intensity `color · intensity`, in the schema's
[0, 1] colours), `material.*` → `[material]`. Per-vertex colours and textures do not fit the
schema: `fitted_mesh` returns the mesh with them (the caller saves it and points `mesh.path`
at it). This is the one place that maps scene paths to scene-file keys.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

import diffrast as dr
from diffrast import scene_file as sf

__all__ = ["camera_from_spec", "scene_from_spec", "decompose_model",
           "rotation_axis_degrees", "fitted_spec", "fitted_mesh", "MESH_LEAVES"]

MESH_LEAVES = ("mesh.colors", "mesh.texture")
_CAMERA_KEYS = {"eye": "eye", "target": "target", "up": "up", "fov_y": "fov_y",
                "height_world": "ortho_height"}


def _dtype(dtype):
    return jnp.result_type(float) if dtype is None else dtype


def camera_from_spec(c: sf.CameraSpec, *, dtype=None) -> dr.AbstractCamera:
    """The parametric camera of a `[camera]` table (`dtype` default: JAX's default float)."""
    return sf.build_camera(c, dtype=_dtype(dtype))


def scene_from_spec(spec: sf.SceneSpec, *, dtype=None) -> tuple[dr.Scene, dr.RenderSettings]:
    """`(scene, settings)` of a scene file in JAX's default float (`dtype`), the camera
    parametric (`diffrast.scene_file.build_camera`)."""
    return sf.build_scene(spec, dtype=_dtype(dtype))


def decompose_model(M) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Split a 4x4 model matrix `T·R·S` into `(translation[3], R[3 3], scale[3])` (NumPy).

    `scale` are the column norms of the linear part (one negated when the determinant is
    negative); `R` is the rotation nearest to `A·S⁻¹` (SVD), exact for a T·R·S matrix.
    """
    M = np.asarray(M, dtype=np.float64)
    if M.shape != (4, 4):
        raise ValueError(f"decompose_model: `M` must be 4x4; got shape {M.shape}")
    A = M[:3, :3]
    s = np.linalg.norm(A, axis=0)
    if np.any(s == 0):
        raise ValueError("decompose_model: the model matrix has a zero column (scale 0)")
    if np.linalg.det(A) < 0:
        s[0] = -s[0]
    U, _, Vt = np.linalg.svd(A / s)
    R = U @ Vt
    if np.linalg.det(R) < 0:  # only for a badly sheared matrix
        U[:, -1] = -U[:, -1]
        R = U @ Vt
    return M[:3, 3].copy(), R, s


def rotation_axis_degrees(R) -> tuple[float, float, float, float]:
    """`(x, y, z, degrees)` of a rotation matrix, axis unit length; the identity gives
    `(0, 1, 0, 0)` (the schema needs a non-zero axis)."""
    R = np.asarray(R, np.float64)[:3, :3]
    r = np.asarray(dr.transforms.rotvec_from_rotation(jnp.asarray(R, jnp.result_type(float))),
                   np.float64)
    angle = float(np.linalg.norm(r))
    if angle < 1e-15:
        return (0.0, 1.0, 0.0, 0.0)
    axis = r / angle
    return (float(axis[0]), float(axis[1]), float(axis[2]), math.degrees(angle))


def _floats(x) -> tuple[float, ...]:
    return tuple(float(v) for v in np.ravel(np.asarray(x, np.float64)))


def _value(x):
    x = np.asarray(jax.device_get(x), np.float64)
    return float(x) if x.ndim == 0 else _floats(x)


def fitted_spec(spec: sf.SceneSpec, values: dict) -> sf.SceneSpec:
    """`spec` with the fitted free leaves `values` (`{label: value}`, `Params.values`)."""
    transform, camera = spec.transform, spec.camera
    lights, material = list(spec.lights), spec.material
    for label, v in values.items():
        head, _, field = label.rpartition(".")
        if label == "model":
            t, R, s = decompose_model(np.asarray(v))
            transform = sf.TransformSpec(scale=_floats(s), rotation=rotation_axis_degrees(R),
                                         translation=_floats(t))
        elif head == "camera" and field in _CAMERA_KEYS:
            camera = dataclasses.replace(camera, **{_CAMERA_KEYS[field]: _value(v)})
        elif head.startswith("lights[") and head.endswith("]"):
            i = int(head[len("lights["):-1])
            lights[i] = dataclasses.replace(lights[i], **{field: _value(v)})
        elif head == "material":
            material = dataclasses.replace(material, **{field: _value(v)})
        elif label not in MESH_LEAVES:
            raise ValueError(f"fitted_spec: the scene file has no place for {label!r}")
    lights = [_in_schema(light) for light in lights]
    return dataclasses.replace(spec, transform=transform, camera=camera, lights=tuple(lights),
                               material=material)


def _in_schema(light: sf.LightSpec) -> sf.LightSpec:
    """A light whose colour exceeds 1 as colour / max(colour) with intensity · max(colour)."""
    top = max(light.color)
    if top <= 1:
        return light
    return dataclasses.replace(light, color=tuple(c / top for c in light.color),
                               intensity=light.intensity * top)


def fitted_mesh(mesh: dr.Mesh, values: dict) -> dr.Mesh | None:
    """`mesh` with fitted per-vertex colours / texture (None when neither is free)."""
    changes = {k.split(".", 1)[1]: v for k, v in values.items() if k in MESH_LEAVES}
    return dataclasses.replace(mesh, **changes) if changes else None
