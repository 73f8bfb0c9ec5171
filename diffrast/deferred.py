"""Deferred shading: rasterise once into a G-buffer, then light it as often as needed.

    g = dr.gbuffer(scene)                         # visibility + interpolation, once
    rgb = dr.shade(g, material, lights)           # [H W 3], cheap: per-pixel lighting only

`gbuffer` runs the hard z-buffer of `render` and stores, per pixel, what Phong shading lights:
the interpolated world position, the renormalised interpolated normal (turned towards the
viewer when back faces are not culled) and the object colour (texture, vertex colours or the
material's). `shade` applies `illuminate` there and the background elsewhere, so
`shade(gbuffer(scene, s), scene.material, scene.lights, s.background)` is
`render(scene, s).rgb` for `s.mode == "hard"`, `s.shading == "phong"` (tested).

It is the form for problems whose geometry and camera are fixed while the lighting or the
material changes — photometric stereo, lights from photos (`fitting.photoset`): the
visibility and interpolation are done once, and each lighting costs `O(pixels · lights)`.
Both functions are differentiable (`shade` in every float of the G-buffer, material and
lights; `gbuffer` like the hard renderer: in positions and normals through the
interpolation, not through the silhouette).
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int

from . import _vec as V
from ._numerics import as_float
from .capacity import radius_px
from .checks import traced_checks, traced_checks_mode
from .fragments import gather_triangle, make_fragments
from .parts import material_rows
from .raster import expand_fragments, pixel_bounds, pixel_centres, pixel_grid
from .render import OVERFLOW_MESSAGE, RenderSettings, Scene, prepare_call
from .shading import Material, as_viewer, illuminate_vec
from .surface import fragment_material, phong_inputs, prepare_surface
from .triangles import window_triangles, world_mesh
from .visibility import zbuffer

__all__ = ["GBuffer", "gbuffer", "shade"]


class GBuffer(eqx.Module):
    """Per-pixel inputs of Phong lighting, images top row first.

    **Fields:** `position` Float[H W 3] world position; `normal` Float[H W 3] unit world
    shading normal; `color` Float[H W 3] the object colour `C_obj`; `covered` Bool[H W]
    (False on the background, where the other fields are 0); `viewer` Float[4] the
    camera's homogeneous viewer (`AbstractCamera.viewer`); `overflow` Bool[] whether the
    z-buffer needed more fragment slots than planned; `part` Int[H W] the visible part of a
    multi-part scene (`diffrast.parts`; 0 for one part and on the background), which picks
    each pixel's material from a stacked one in `shade`.
    """

    position: Float[Array, "H W 3"]
    normal: Float[Array, "H W 3"]
    color: Float[Array, "H W 3"]
    covered: Bool[Array, "H W"]
    viewer: Float[Array, "4"]
    overflow: Bool[Array, ""]
    part: Int[Array, "H W"]


def gbuffer(scene: Scene, settings: RenderSettings | None = None) -> GBuffer:
    """The G-buffer of `scene`: the hard z-buffer's visible surface at every pixel.

    **Arguments:**

    - `scene`: a `diffrast.Scene`.
    - `settings`: `RenderSettings` (its `cull_backfaces`, `capacity`, `chunk`,
      `on_overflow` are used; `mode` and `shading` are not: the G-buffer is hard and
      interpolated as for Phong shading).

    **Returns:** a `GBuffer`. Overflow: as `render` (raised on concrete inputs, or flagged
    in `overflow` with `on_overflow="flag"`).
    """
    if settings is not None and not isinstance(settings, RenderSettings):
        raise TypeError(f"gbuffer(settings=...) must be a diffrast.RenderSettings; got "
                        f"{type(settings).__name__}")
    settings = dataclasses.replace(settings or RenderSettings(), mode="hard", shading="phong")
    settings, traced, capacity, chunk = prepare_call(scene, settings, "gbuffer")
    out = _gbuffer(scene, settings, capacity, chunk, traced_checks_mode() if traced else "nan")
    if not traced and settings.on_overflow == "error" and bool(out.overflow):
        raise RuntimeError(OVERFLOW_MESSAGE.replace("render", "gbuffer", 1))
    return out


@eqx.filter_jit
def _gbuffer(scene: Scene, settings: RenderSettings, capacity: int, chunk: int,
             checks: str) -> GBuffer:
    with traced_checks(checks):
        cam = scene.camera
        width, height = cam.width, cam.height
        mesh = world_mesh(scene)
        tris = window_triangles(scene, settings, mesh)
        slots = expand_fragments(pixel_bounds(tris, width, height, radius_px(scene, settings)),
                                 width, height, capacity)
        surface = prepare_surface(mesh, scene.model, cam, scene.material, scene.lights,
                                  "phong", two_sided=not settings.cull_backfaces, tris=tris,
                                  parts=scene.parts)
        winner = zbuffer(tris, slots, width, height, chunk)
        num_tris = tris.valid.shape[0]
        covered = winner < num_tris
        rows, cols = pixel_grid(width, height)
        px, py = pixel_centres(rows, cols, height, tris.area2.dtype)
        frags = make_fragments(tris, jnp.minimum(winner, num_tris - 1), px, py, covered,
                               clamp_outside=False)
        p, normal, c_obj = phong_inputs(surface, frags,
                                        fragment_material(surface, frags, scene.material))
        if surface.part is None:
            part = jnp.zeros((height, width), jnp.int32)
        else:
            part = jnp.where(covered, gather_triangle(surface.part, frags)[0], 0)
            part = part.reshape(height, width)

        def image(v):
            v = V.stack(V.where(covered, v, (0.0, 0.0, 0.0)))
            return v.reshape(height, width, 3)

        return GBuffer(position=image(p), normal=image(normal), color=image(c_obj),
                       covered=covered.reshape(height, width), viewer=surface.viewer,
                       overflow=slots.overflow, part=part)


def shade(g: GBuffer, material: Material, lights, background=(0.0, 0.0, 0.0)
          ) -> Float[Array, "H W 3"]:
    """Light a G-buffer: `illuminate` at covered pixels, `background` elsewhere.

    **Arguments:**

    - `g`: a `GBuffer` (or one with a leading batch axis under `vmap`).
    - `material`: a `Material` (its `color` is not used: `g.color` is the object colour);
      stacked (`diffrast.stack_materials`, a multi-part scene's), each pixel takes the
      material of its part `g.part`.
    - `lights`: a sequence of lights.
    - `background`: `[3]` the colour of uncovered pixels.

    **Returns:** clamped linear RGB, `[H W 3]`.
    """
    if not isinstance(g, GBuffer):
        raise TypeError(f"shade(g=...) must be a diffrast.GBuffer; got {type(g).__name__}")
    if not isinstance(material, Material):
        raise TypeError(f"shade(material=...) must be a diffrast.Material; got "
                        f"{type(material).__name__}")
    g = jax.tree_util.tree_map(jnp.asarray, g)
    background = as_float(background, g.position.dtype)
    if background.shape != (3,):
        raise ValueError(f"shade(background=...) must have shape (3,); got {background.shape}")
    rgb = illuminate_vec(V.unstack(g.position), V.unstack(g.normal), as_viewer(g.viewer),
                         V.unstack(g.color), material_rows(material, g.part), lights)
    return V.stack(V.where(g.covered, rgb, V.const(background)))
