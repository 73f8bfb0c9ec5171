"""The one render entry point: composition of the stages, nothing else.

    scene ─ transforms ─ clip ─ setup ─ fragment slots ─ visibility ─ fragments ─ shading ─ blend

`render(scene, settings)` is jit-compiled, differentiable in every float leaf of the scene and
settings (grad, jvp, jacfwd, jacrev) and `vmap`-able over cameras, lights and materials.

Fragment capacity: the number of (pixel, triangle) candidate slots is a static shape. With
`capacity=None` and concrete inputs, `render` plans it on the host from the scene (a cheap
O(F) pass) with a 25 % margin, rounded to one of a few sizes (`2^k · (1 + j/8)`) so small
changes never recompile. Under an outer
`jit`/`vmap`/`grad`, no host planning is possible: a default of `4·P + 2·T` slots (hard) or
`16·P + 4·T` (soft) is used, and if the scene needs more, rendering fails with an error that
says so — call `plan_capacity(scene, settings)` outside the transformation and pass
`capacity=` explicitly. An image is never silently incomplete.

Size limits: a scene that needs more than 2^31 − 1 slots (int32 indices), or whose estimated
memory (`estimate_memory`: per-pixel buffers and slots) exceeds `MEMORY_LIMIT` (8 GiB), is
refused with a ValueError that states the estimate, before anything is allocated.
"""

from __future__ import annotations

import math

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int

from ._args import is_positive_int, is_traced
from ._numerics import as_float
from .blend import hard_blend, soft_blend
from .camera import AbstractCamera, check_camera
from .capacity import _check_memory, _default_capacity, plan_capacity, radius_px, soft_coverage
from .capacity import _fragments_needed as _fragments_needed  # read by benchmarks.run.plan
from .capacity import estimate_memory as estimate_memory
from .checks import check, traced_checks, traced_checks_mode
from .mesh import Mesh
from .parts import check_parts, graph_parts, is_stacked, merge_parts, stack_materials
from .raster import expand_fragments, pixel_bounds
from .shading import Light, Material, check_lights, check_values
from .surface import SHADING_MODES, prepare_surface
from .triangles import window_triangles, world_mesh
from .visibility import soft_candidates, zbuffer

MODES = ("hard", "soft")

# Refuse a render whose estimated memory exceeds this many bytes (module-level: set
# `diffrast.render.MEMORY_LIMIT` to allow more). The estimate counts the per-pixel buffers
# (images, z-buffer / soft accumulators, their gradients' copies) and the fragment slots.
MEMORY_LIMIT = 8 * 2**30


class Scene(eqx.Module):
    """A mesh placed in the world by `model` (4x4, T·R·S), seen by `camera`, lit by `lights`.

    **Fields:** `mesh` a `Mesh`; `camera` a diffrast camera; `lights` a tuple of lights;
    `material` a `Material`; `model` `[4 4]`; `parts` None, or for a scene of several parts
    (`diffrast.parts`) the part of every vertex `[V]` int, with `model` `[K 4 4]` (one
    matrix per part) and a stacked `material` (`diffrast.stack_materials`, leaves `[K]`).
    Build multi-part scenes with `Scene.from_parts` or `Scene.from_graph`.
    """

    mesh: Mesh
    camera: AbstractCamera
    lights: tuple[Light, ...]
    material: Material
    model: Float[Array, "4 4"] | Float[Array, "K 4 4"]
    parts: Int[Array, " V"] | None

    def __init__(self, mesh: Mesh, camera: AbstractCamera, lights, material: Material, model=None,
                 parts=None):
        if not isinstance(mesh, Mesh):
            raise TypeError(f"Scene(mesh=...) must be a diffrast.Mesh; got {type(mesh).__name__}")
        if not isinstance(camera, AbstractCamera):
            raise TypeError(f"Scene(camera=...) must be a diffrast camera (Camera, "
                            f"PerspectiveCamera, OrthographicCamera, OpenCVCamera); got "
                            f"{type(camera).__name__}")
        if not isinstance(material, Material):
            raise TypeError(f"Scene(material=...) must be a diffrast.Material; got "
                            f"{type(material).__name__}")
        if mesh.num_faces == 0:
            raise ValueError("Scene(mesh=...) has no faces; a scene needs at least one triangle")
        self.mesh = mesh
        self.camera = camera
        self.lights = check_lights(lights)
        self.material = material
        if model is None:
            model = jnp.eye(4, dtype=mesh.vertices.dtype)
        model = as_float(model)
        if parts is None:
            if model.shape != (4, 4):
                raise ValueError(f"Scene(model=...) must be a 4x4 matrix; got shape "
                                 f"{model.shape} (several matrices need parts=...)")
            if is_stacked(material):
                raise ValueError("Scene(material=...) is stacked (one per part); a multi-part "
                                 "scene needs parts=... (see Scene.from_parts)")
        else:
            parts = check_parts(parts, mesh.num_vertices, model, material)
        self.model = model
        self.parts = parts

    @classmethod
    def from_parts(cls, meshes, camera: AbstractCamera, lights, materials, models=None
                   ) -> Scene:
        """A scene of several parts, each mesh with its own material and model matrix.

        **Arguments:**

        - `meshes`: `K` meshes, each in its own object coordinates (vertex colours and uvs
          on all or none; uvs share one texture).
        - `camera`, `lights`: as for `Scene`.
        - `materials`: `K` materials (one `specular` model), or one for every part.
        - `models`: `K` `[4 4]` matrices, or a `[K 4 4]` array (default: identities).

        **Returns:** a `Scene` with `parts` set; its `model` `[K 4 4]` and stacked
        `material` are leaves like a one-part scene's (differentiable, fittable).
        """
        meshes = list(meshes)
        mesh, parts = merge_parts(meshes)
        k = len(meshes)
        if isinstance(materials, Material):
            materials = [materials] * k
        materials = list(materials)
        if len(materials) != k:
            raise ValueError(f"Scene.from_parts(materials=...) must hold one Material per mesh "
                             f"({k}); got {len(materials)}")
        dtype = mesh.vertices.dtype
        if models is None:
            models = jnp.broadcast_to(jnp.eye(4, dtype=dtype), (k, 4, 4))
        elif not hasattr(models, "shape"):
            models = jnp.stack([as_float(m) for m in models])
        models = as_float(models)
        if models.shape != (k, 4, 4):
            raise ValueError(f"Scene.from_parts(models=...) must hold {k} 4x4 matrices (one per "
                             f"mesh); got shape {models.shape}")
        return cls(mesh, camera, lights, stack_materials(materials), models, parts)

    @classmethod
    def from_graph(cls, root, camera: AbstractCamera, lights, material: Material | None = None,
                   parent=None) -> Scene:
        """The scene of a scene graph (`diffrast.Node`): one part per node with a mesh, its
        model the node's world matrix, its material the node's own (`Node.material`) or
        `material`. Differentiable in every node transform (`Scene.from_graph` inside the
        function you differentiate)."""
        meshes, models, materials, _ = graph_parts(root, parent, material)
        return cls.from_parts(meshes, camera, lights, materials, jnp.stack(models))


class RenderSettings(eqx.Module):
    """How to render. Strings, booleans and ints are static; floats are array leaves.

    **Fields:**
    `mode` `"hard"` (z-buffer) or `"soft"` (SoftRas); `shading` `"flat"`, `"gouraud"` or
    `"phong"`; `sigma` coverage sharpness (squared NDC units); `gamma` depth-softmax
    temperature (normalised depth units); `eps` coverage cut-off (pairs with `D < eps` outside
    the triangle are skipped: radius `sqrt(σ·ln(1/eps − 1))`); `background` RGB;
    `background_depth` the background's normalised depth in the softmax (SoftRas' ε);
    `cull_backfaces` drop faces with clockwise window winding (`vp·n > 0`, vp the view vector);
    `capacity` fragment slots (None: planned, see the module docstring); `chunk` slots per scan
    step (memory/speed trade-off); `on_overflow` `"error"` (raise) or `"flag"` (only report
    `RenderOutput.overflow`, for drivers that re-plan).
    """

    mode: str = eqx.field(static=True)
    shading: str = eqx.field(static=True)
    sigma: Float[Array, ""]
    gamma: Float[Array, ""]
    eps: Float[Array, ""]
    background: Float[Array, "3"]
    background_depth: Float[Array, ""]
    cull_backfaces: bool = eqx.field(static=True)
    capacity: int | None = eqx.field(static=True)
    chunk: int = eqx.field(static=True)
    on_overflow: str = eqx.field(static=True)

    def __init__(self, mode: str = "hard", shading: str = "phong", sigma=1e-4, gamma=1e-4,
                 eps=1e-4, background=(0.0, 0.0, 0.0), background_depth=1e-3,
                 cull_backfaces: bool = True, capacity: int | None = None,
                 chunk: int = 1 << 16, on_overflow: str = "error"):
        if mode not in MODES:
            raise ValueError(f"RenderSettings(mode=...) must be one of {MODES}; got {mode!r}")
        if shading not in SHADING_MODES:
            raise ValueError(f"RenderSettings(shading=...) must be one of {SHADING_MODES}; "
                             f"got {shading!r}")
        if on_overflow not in ("error", "flag"):
            raise ValueError(f"RenderSettings(on_overflow=...) must be 'error' or 'flag'; got "
                             f"{on_overflow!r}")
        for name, v in (("capacity", capacity), ("chunk", chunk)):
            if v is not None and not is_positive_int(v):
                raise ValueError(f"RenderSettings({name}=...) must be a positive int; got {v!r}")
        for name, v in (("sigma", sigma), ("gamma", gamma)):
            check_values(v, f"RenderSettings({name}=...)", gt=0)
        try:
            if not 0 < float(eps) < 0.5:
                raise ValueError(f"RenderSettings(eps=...) must be in (0, 0.5); got {float(eps)}")
        except TypeError:
            pass
        self.mode = mode
        self.shading = shading
        self.sigma = as_float(sigma)
        self.gamma = as_float(gamma)
        self.eps = as_float(eps)
        self.background = as_float(background)
        if self.background.shape != (3,):
            raise ValueError(f"RenderSettings(background=...) must have shape (3,); got "
                             f"{self.background.shape}")
        check_values(self.background, "RenderSettings(background=...)", ge=0, le=1)
        self.background_depth = check_values(as_float(background_depth),
                                             "RenderSettings(background_depth=...)", ge=0)
        self.cull_backfaces = bool(cull_backfaces)
        self.capacity = capacity
        self.chunk = chunk
        self.on_overflow = on_overflow


class RenderOutput(eqx.Module):
    """Images, top row first. `rgb` is composited over the background.

    **Fields:** `rgb` Float[H W 3]; `alpha` Float[H W] (hard: 1 where covered; soft:
    `1 − Π(1 − D)`, the silhouette); `depth` Float[H W] eye-space depth, 0 on the background;
    `normal` Float[H W 3] world-space shading normal, 0 on the background; `face` Int[H W] the
    visible face (hard mode; −1 on the background and everywhere in soft mode);
    `fragments_needed` slots the scene asked for; `overflow` whether that exceeded capacity.
    """

    rgb: Float[Array, "H W 3"]
    alpha: Float[Array, "H W"]
    depth: Float[Array, "H W"]
    normal: Float[Array, "H W 3"]
    face: Int[Array, "H W"]
    fragments_needed: Float[Array, ""]
    overflow: Bool[Array, ""]


def render(scene: Scene, settings: RenderSettings | None = None) -> RenderOutput:
    """Render `scene` (see the module docstring for the stages and the capacity rule)."""
    settings, traced, capacity, chunk = prepare_call(scene, settings, "render")
    if traced:  # inside the caller's program: its check mode (`eqx.error_if` by default)
        return _render(scene, settings, capacity, chunk, traced_checks_mode())
    # Called on concrete values: the camera was checked above and an overflow is raised here,
    # so the program has no host callback and JAX's persistent cache can store it.
    out = _render(scene, settings, capacity, chunk, "nan")
    if settings.on_overflow == "error" and bool(out.overflow):
        raise RuntimeError(OVERFLOW_MESSAGE)
    return out


def prepare_call(scene: Scene, settings: RenderSettings | None, name: str):
    """The checks and the capacity plan of a render-like call `name(scene, settings)`:
    `(settings, traced, capacity, chunk)` (see the module docstring's capacity rule)."""
    if settings is None:
        settings = RenderSettings()
    if not isinstance(scene, Scene):
        raise TypeError(f"{name}(scene=...) must be a diffrast.Scene; got "
                        f"{type(scene).__name__}")
    if not isinstance(settings, RenderSettings):
        raise TypeError(f"{name}(settings=...) must be a diffrast.RenderSettings; got "
                        f"{type(settings).__name__}")
    traced = is_traced((scene, settings))
    if not traced:
        check_camera(scene.camera)
    capacity = settings.capacity
    if capacity is None:
        capacity = _default_capacity(scene, settings) if traced else plan_capacity(scene, settings)
    chunk = min(settings.chunk, capacity)
    capacity = chunk * math.ceil(capacity / chunk)
    _check_memory(scene, settings, capacity, MEMORY_LIMIT)  # before anything is allocated
    return settings, traced, capacity, chunk


OVERFLOW_MESSAGE = (
    "diffrast.render: the scene needs more fragment slots than RenderSettings.capacity; "
    "call diffrast.plan_capacity(scene, settings) outside jit/vmap and pass capacity=")


@eqx.filter_jit
def _render(scene: Scene, settings: RenderSettings, capacity: int, chunk: int,
            checks: str) -> RenderOutput:
    with traced_checks(checks):
        return _render_stages(scene, settings, capacity, chunk)


def _render_stages(scene: Scene, settings: RenderSettings, capacity: int,
                   chunk: int) -> RenderOutput:
    cam = scene.camera
    width, height = cam.width, cam.height
    cull = settings.cull_backfaces
    mesh = world_mesh(scene)
    tris = window_triangles(scene, settings, mesh)
    radius = radius_px(scene, settings)
    slots = expand_fragments(pixel_bounds(tris, width, height, radius), width, height, capacity)
    surface = prepare_surface(mesh, scene.model, cam, scene.material, scene.lights,
                              settings.shading, two_sided=not cull, tris=tris,
                              stacked=settings.mode == "soft", parts=scene.parts)
    background = settings.background.astype(tris.area2.dtype)
    if settings.mode == "hard":
        winner = zbuffer(tris, slots, width, height, chunk)
        rgb, alpha, depth, normal, face = hard_blend(tris, winner, surface, scene.material,
                                                     scene.lights, width, height, background)
    else:
        soft = soft_coverage(scene, settings)
        cands, inside, zmax = soft_candidates(tris, slots, surface, soft, chunk)
        rgb, alpha, depth, normal = soft_blend(
            tris, slots, cands, inside, zmax, surface, scene.material, scene.lights,
            soft=soft, chunk=chunk, background=background)
        face = jnp.full((width * height,), -1, jnp.int32)
    if settings.on_overflow == "error":  # eqx.error_if, or NaN in traced_checks("nan")
        rgb = check(rgb, slots.overflow, OVERFLOW_MESSAGE)
    return RenderOutput(
        rgb=rgb.reshape(height, width, 3), alpha=alpha.reshape(height, width),
        depth=depth.reshape(height, width), normal=normal.reshape(height, width, 3),
        face=face.reshape(height, width), fragments_needed=slots.needed,
        overflow=slots.overflow)
