"""Fragment capacity: how many (pixel, triangle) slots a render needs, and the size limits.

`plan_capacity` runs one cheap compiled pass over the faces (`_fragments_needed`) and rounds
`needed · margin` up to `2^k · (1 + j/8)`; `_default_capacity` is the fallback under an outer
transformation. `estimate_memory`, `_check_slots` and `_check_memory` refuse a render that
cannot be laid out (int32 slot indices) or would exceed the memory limit, before allocating.
"""

from __future__ import annotations

import dataclasses
import math
from typing import TYPE_CHECKING

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float

from ._args import is_traced
from .camera import check_camera
from .checks import traced_checks
from .coverage import SoftCoverage
from .raster import pixel_bounds
from .triangles import window_triangles

if TYPE_CHECKING:
    from .render import RenderSettings, Scene

__all__ = ["estimate_memory", "plan_capacity", "radius_px", "soft_coverage"]


def soft_coverage(scene: Scene, settings: RenderSettings) -> SoftCoverage:
    """The soft-coverage model of this render (`diffrast.coverage`)."""
    cam = scene.camera
    return SoftCoverage(sigma=settings.sigma, gamma=settings.gamma, eps=settings.eps,
                        near=cam.near, far=cam.far, background_depth=settings.background_depth,
                        width=cam.width, height=cam.height)


def radius_px(scene: Scene, settings: RenderSettings) -> Float[Array, ""]:
    """Cut-off radius of the pixel boxes in pixels: 0 in hard mode, else
    `soft_coverage(scene, settings).radius_px()`."""
    if settings.mode == "hard":
        return jnp.zeros((), settings.sigma.dtype)
    return soft_coverage(scene, settings).radius_px()


@eqx.filter_jit
def _fragments_needed(scene: Scene, settings: RenderSettings) -> Float[Array, ""]:
    """Fragment slots the scene asks for (sum of the pixel-box sizes; one compiled pass).

    Traced with NaN checks (no host callback, so the persistent cache can keep it): callers
    check the camera on the host first (`plan_capacity`)."""
    with traced_checks("nan"):
        cam = scene.camera
        tris = window_triangles(scene, settings)
        bounds = pixel_bounds(tris, cam.width, cam.height, radius_px(scene, settings))
        return jnp.sum(bounds.count.astype(jnp.float32))


def _round_capacity(n: float | int) -> int:
    """Round up to `2^k · (1 + j/8)` (at least 1024): at most 12.5 % waste, few distinct sizes."""
    n = max(float(n), 1024.0)
    k = math.floor(math.log2(n)) - 3
    step = 1 << k
    return step * math.ceil(n / step)


_INT32_MAX = 2**31 - 1
_SLOT_BYTES = 28  # tri, pixel, row, col, marker, index (int32) + valid (bool), per slot


def _size_text(scene: Scene, settings: RenderSettings) -> str:
    extra = f", sigma={float(settings.sigma):g}" if settings.mode == "soft" and not is_traced(
        settings.sigma) else ""
    return f"{scene.mesh.num_faces} faces, {settings.mode} mode{extra}"


def _check_slots(scene: Scene, settings: RenderSettings, slots: float | int) -> None:
    """Slot indices are int32: more than 2^31 − 1 slots cannot be laid out (it used to end in
    an OverflowError deep inside the rasterizer)."""
    if slots > _INT32_MAX:
        raise ValueError(
            f"render: image {scene.camera.width}x{scene.camera.height} needs {slots:.3g} "
            f"fragment slots ({_size_text(scene, settings)}), "
            f"more than the {_INT32_MAX} an int32 slot index can address; render a smaller "
            f"image or mesh, or lower sigma/eps (soft mode)")


def estimate_memory(scene: Scene, settings: RenderSettings, capacity: int) -> int:
    """Estimated bytes of one render's per-pixel buffers and `capacity` fragment slots."""
    cam = scene.camera
    itemsize = jnp.dtype(scene.mesh.vertices.dtype).itemsize
    per_pixel = (24 if settings.mode == "hard" else 48) * itemsize
    return cam.width * cam.height * per_pixel + capacity * _SLOT_BYTES


def _check_memory(scene: Scene, settings: RenderSettings, capacity: int, limit: int) -> None:
    """Refuse a render whose `estimate_memory` exceeds `limit` bytes
    (`diffrast.render.MEMORY_LIMIT`), or that needs more slots than int32 can index."""
    _check_slots(scene, settings, capacity)
    need = estimate_memory(scene, settings, capacity)
    if need > limit:
        cam = scene.camera
        raise ValueError(
            f"render: image {cam.width}x{cam.height} needs an estimated {need / 2**30:.1f} GiB "
            f"({_size_text(scene, settings)}, {jnp.dtype(scene.mesh.vertices.dtype).name}, "
            f"{capacity} fragment slots), over the limit of "
            f"{limit / 2**30:.1f} GiB (diffrast.render.MEMORY_LIMIT); render a smaller "
            f"image")


def plan_capacity(scene: Scene, settings: RenderSettings, margin: float | int = 1.25) -> int:
    """Fragment slots for this scene: `needed · margin`, rounded up to `2^k · (1 + j/8)`.

    Needs concrete (untraced) inputs; call it outside `jit`/`vmap`/`grad` and pass the result
    as `RenderSettings(capacity=...)` (for a batch, plan each item and take the max). Raises
    ValueError when more slots are needed than an int32 index can address.
    """
    if is_traced((scene, settings)):
        raise ValueError("plan_capacity needs concrete inputs: call it outside jit/vmap/grad")
    check_camera(scene.camera)
    # The count does not depend on the capacity or the overflow policy: one program for every
    # value of them (a fit plans twice, before and after choosing its capacity).
    counting = dataclasses.replace(settings, capacity=None, on_overflow="flag")
    needed = float(_fragments_needed(scene, counting))
    _check_slots(scene, settings, needed * margin)
    return _round_capacity(needed * margin)


def _default_capacity(scene: Scene, settings: RenderSettings) -> int:
    num_pixels = scene.camera.width * scene.camera.height
    num_tris = 2 * scene.mesh.faces.shape[0]
    if settings.mode == "hard":
        return _round_capacity(4 * num_pixels + 2 * num_tris)
    return _round_capacity(16 * num_pixels + 4 * num_tris)
