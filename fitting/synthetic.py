"""Helpers for synthetic fitting problems (examples, tests, the demo).

* `rotation(axis, degrees)` → `[4 4]` rotation matrix; `perturb_pose(pose, degrees, axis,
  shift)` → `pose · R(axis, degrees)` moved by `shift` (world units).
* `pose_error(fitted, true)` → `(degrees, distance)`: the geodesic angle of `R_fitᵀ R_true`
  and the distance between the translations.
* `add_noise(image, sigma, seed)` → the image plus i.i.d. Gaussian noise (not clipped, so
  the noise stays zero-mean).
"""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np

from . import lie

__all__ = ["rotation", "perturb_pose", "pose_error", "add_noise"]


def rotation(axis, degrees: float) -> np.ndarray:
    """The 4x4 rotation by `degrees` about `axis` (through the origin), float64."""
    axis = np.asarray(axis, np.float64)
    norm = np.linalg.norm(axis)
    if axis.shape != (3,) or not norm > 0:
        raise ValueError(f"rotation: `axis` must be a non-zero 3-vector; got {axis.tolist()}")
    M = np.eye(4)
    M[:3, :3] = np.asarray(lie.so3_exp(jnp.asarray(axis / norm * math.radians(degrees))))
    return M


def perturb_pose(pose, degrees: float, axis=(0.6, -0.5, 0.62), shift=(0.0, 0.0, 0.0)):
    """`pose` rotated by `degrees` about `axis` (in the object's frame) and moved by `shift`
    (computed in float64, returned in `pose`'s float dtype)."""
    dtype = np.asarray(pose).dtype
    M = np.asarray(pose, np.float64) @ rotation(axis, degrees)
    M[:3, 3] += np.asarray(shift, np.float64)
    return M.astype(dtype if np.issubdtype(dtype, np.floating) else np.float64)


def pose_error(fitted, true) -> tuple[float, float]:
    """`(rotation error in degrees, translation error)` between two rigid 4x4 poses."""
    fitted, true = np.asarray(fitted, np.float64), np.asarray(true, np.float64)
    R = fitted[:3, :3].T @ true[:3, :3]
    cos = np.clip((np.trace(R) - 1) / 2, -1.0, 1.0)
    sin = np.linalg.norm([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]) / 2
    return math.degrees(math.atan2(sin, cos)), float(np.linalg.norm(fitted[:3, 3] - true[:3, 3]))


def add_noise(image, sigma: float, seed: int = 0) -> np.ndarray:
    """`image + N(0, sigma²)` per pixel and channel (float64, not clipped)."""
    image = np.asarray(image, np.float64)
    return image + sigma * np.random.default_rng(seed).standard_normal(image.shape)
