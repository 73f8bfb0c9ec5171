"""Starts for a multi-start pose fit: rotations spread evenly over SO(3).

A pose fit converges from within some angle of the truth (its basin); a multi-start
(`fitting.fit(starts=..., keep=...)`) succeeds when one of its starts lies inside that basin
and ranks among the `keep` best after the first steps. `rotation_starts(n)` gives `n`
rotations that cover SO(3) evenly for any `n` — the identity (the initial guess itself)
and `n − 1` points of a Super-Fibonacci spiral (M. Alexa, "Super-Fibonacci Spirals: Fast,
Low-Discrepancy Sampling of SO(3)", CVPR 2022): unit quaternions

    q_i = (√t·sin(2πs/φ), √t·cos(2πs/φ), √(1−t)·sin(2πs/ψ), √(1−t)·cos(2πs/ψ)),
    s = i + ½,  t = s/m,  φ = √2,  ψ⁴ = ψ + 4,

as rotation vectors. Compared with the symmetry groups (the cube's 24 rotations: every
rotation within 62.8° of one; the icosahedron's 60: 44.3°, 45 % of rotations within 30°),
240 of them leave every rotation within about 38° of a start and 98 % within 30°
(`python -m benchmarks.pose_success --start-coverage`).

For a pose freed as `fitting.Free(..., fitting.Rigid)` (a right perturbation `P0·exp(δ)`,
`δ = (ω, v)`) the starts are the initial pose rotated about the object's origin:
`pose_starts(params, n)` gives the rows `y` of `fitting.fit(starts=...)`, the pose's `ω`
from `rotation_starts(n)` and every other parameter at its initial value.
"""

from __future__ import annotations

import numpy as np
from jaxtyping import Float

from .params import Params
from .reparam import Rigid

__all__ = ["pose_starts", "rotation_starts"]

_PHI = np.sqrt(2.0)
_PSI = 1.533751168755204288118041  # the real root > 1 of ψ⁴ = ψ + 4


def rotation_starts(n) -> Float[np.ndarray, "N 3"]:
    """`n` rotations spread evenly over SO(3), the first the identity (see the module).

    **Arguments:**

    - `n`: how many (a positive int).

    **Returns:** rotation vectors (axis · angle in radians, angles in [0, π]) `[n 3]`,
    float64; row 0 is zero. Deterministic.
    """
    if not isinstance(n, (int, np.integer)) or isinstance(n, bool) or n < 1:
        raise ValueError(f"rotation_starts(n=...) must be a positive int; got {n!r}")
    m = int(n) - 1
    s = np.arange(m) + 0.5
    t = s / max(m, 1)
    a, b = 2 * np.pi * s / _PHI, 2 * np.pi * s / _PSI
    q = np.stack([np.sqrt(t) * np.sin(a), np.sqrt(t) * np.cos(a),
                  np.sqrt(1 - t) * np.sin(b), np.sqrt(1 - t) * np.cos(b)], 1)  # (x, y, z, w)
    q *= np.where(q[:, 3:] < 0, -1.0, 1.0)  # w ≥ 0: the angle in [0, π]
    angle = 2 * np.arctan2(np.linalg.norm(q[:, :3], axis=1), q[:, 3])
    sin_half = np.linalg.norm(q[:, :3], axis=1)
    axis = q[:, :3] / np.where(sin_half > 0, sin_half, 1.0)[:, None]
    return np.concatenate([np.zeros((1, 3)), axis * angle[:, None]])


def pose_starts(params: Params, n, *, leaf: str | None = None) -> Float[np.ndarray, "N M"]:
    """Multi-start rows for a pose fit: the free pose rotated by `rotation_starts(n)`.

    **Arguments:**

    - `params`: the fit's free parameters (`fitting.Params.create(scene, free)`); one of its
      leaves a single `fitting.Rigid` pose that frees the rotation (`mode="full"` or
      `"rotation"`).
    - `n`: how many starts (a positive int).
    - `leaf`: the pose's label (e.g. `"model"`) when several poses are free.

    **Returns:** `y` rows `[n params.size]` (float64) for `fitting.fit(starts=...)`: zero
    (every parameter at its initial value) but the pose's rotation vector `ω`; row 0 is
    the initial guess itself.
    """
    if not isinstance(params, Params):
        raise ValueError(f"pose_starts(params=...) must be a fitting.Params; got "
                         f"{type(params).__name__}")
    rotations = rotation_starts(n)
    poses, offset = {}, 0
    for name, r in zip(params.names, params.reparams):
        if isinstance(r, Rigid) and r.mode in ("full", "rotation") and r.count is None:
            poses[name] = offset
        offset += r.size
    if leaf is None and len(poses) != 1:
        raise ValueError("pose_starts: needs exactly one free pose that frees the rotation "
                         "(fitting.Rigid, mode 'full' or 'rotation'); got "
                         + (", ".join(poses) if poses else "none")
                         + ("" if len(poses) < 2 else " (name one: pose_starts(leaf=...))"))
    if leaf is not None and leaf not in poses:
        raise ValueError(f"pose_starts(leaf={leaf!r}): not a free pose that frees the "
                         f"rotation; those are: {', '.join(poses) or 'none'}")
    start = poses[leaf if leaf is not None else next(iter(poses))]
    ys = np.zeros((len(rotations), params.size))
    ys[:, start:start + 3] = rotations  # ω comes first in a full twist (ω, v)
    return ys
