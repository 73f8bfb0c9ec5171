"""Lights from photos: one fixed geometry and material, one light per photo (photometric
stereo's calibration problem, DiLiGenT-style data).

    photos = ft.PhotoSet.create(images, mask)          # [P H W 3] uint16/uint8/float, mask [H W]
    fit = ft.fit_lights(scene, photos)                 # scene: mesh + camera + initial material
    fit.directions, fit.intensities                    # [P 3] each
    fit.material, fit.albedo, fit.converged, fit.rms

The model of pixel `k` in photo `j`, linear RGB (no clamping is needed on valid pixels):

    I_jk = e_j ⊙ ( a_k · max(N_k·L_j, 0) + ks · spec(N_k, L_j, E_k)^ns )

with the G-buffer of the scene (`diffrast.gbuffer`: position, normal, viewer; rendered once),
`L_j` the light's direction (`light="directional"`) or `normalize(P_j − x_k)`
(`light="point"`, with `1/d²` fall-off), `e_j` its RGB intensity, `a_k` the albedo —
`albedo="uniform"`: one RGB colour, reported with its largest channel 1 (a common scale of
albedo and intensities is not identifiable; without a specular term the colour is not
identifiable at all, is fixed at white and the intensities carry it), `albedo="pixel"`: a
shared per-pixel albedo (a texture seen through the fixed camera), solved in closed form per
pixel between rounds (alternation; normalised to a mean of 1, per channel without a
specular term) — and `ks`, `ns` the shared specular
coefficient and exponent (`specular="blinn"` or `"phong"`, as `diffrast.Material`; None for
Lambertian).

Excluded pixels (weight 0): outside `mask`, saturated in any channel (`saturation`: the
integer maximum of 16/8-bit input, dilated by `saturation_margin` pixels) and outside the
rendered object. All photos are solved together by `fitting.block_lm` — shared parameters
(`a_r, a_b, ks, ns`) and per-photo blocks (2 direction + 3 intensity parameters), one
compiled program for the whole set, linear in the number of photos. Initial lights: a
per-photo least-squares Lambertian fit to the G-buffer normals (`lambertian_lights`), the
classical calibration baseline.
"""

from __future__ import annotations


import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

import diffrast as dr

from .block_lm import block_lm
from .reparam import _tangent_basis

__all__ = ["PhotoSet", "LightSetFit", "fit_lights", "lambertian_lights", "LIGHT_KINDS",
           "ALBEDO_KINDS"]

LIGHT_KINDS = ("directional", "point")
ALBEDO_KINDS = ("uniform", "pixel")
SPECULAR_KINDS = ("blinn", "phong", None)


class PhotoSet(eqx.Module):
    """Photos of one scene under different lights, as linear RGB in [0, 1] and per-pixel
    weights.

    **Fields:** `images` Float[P H W 3]; `weights` Float[P H W] (1: use the pixel, 0: masked
    out or saturated); `levels` (static) the integer maximum of the input (65535, 255; 0 for
    float input).
    """

    images: Float[Array, "P H W 3"]
    weights: Float[Array, "P H W"]
    levels: int = eqx.field(static=True)

    def __init__(self, images, weights, levels: int = 0):
        self.images, self.weights, self.levels = images, weights, levels

    @classmethod
    def create(cls, images, mask=None, *, saturation: float | str | None = "auto",
               saturation_margin: int = 1, dtype=jnp.float32) -> PhotoSet:
        """Photos from images and a mask.

        **Arguments:**

        - `images`: `[P H W 3]` (an array or a sequence of `[H W 3]` images), uint16, uint8
          or float linear RGB (integers are scaled to [0, 1]; a 4th channel is refused:
          give the mask as `mask`).
        - `mask`: None (every pixel), `[H W]` for all photos or `[P H W]` per photo; bool,
          or numbers where > 0 means "use".
        - `saturation`: `"auto"` (integer input: a channel at the integer maximum; float
          input: none), a float in (0, 1] (a channel at or above it, after scaling), or None.
          A pixel with any saturated channel is excluded.
        - `saturation_margin`: saturated regions grow by this many pixels (blooming next to
          clipped highlights).
        - `dtype`: the float dtype.
        """
        arr = np.stack([np.asarray(im) for im in images]) if not hasattr(images, "shape") \
            else np.asarray(images)
        if arr.ndim != 4 or arr.shape[-1] != 3:
            raise ValueError(f"PhotoSet.create(images=...) must be [P, H, W, 3] RGB images; "
                             f"got shape {arr.shape}")
        if len(arr) < 1:
            raise ValueError("PhotoSet.create(images=...) is empty")
        if np.issubdtype(arr.dtype, np.integer):
            if arr.dtype not in (np.uint8, np.uint16):
                raise ValueError(f"PhotoSet.create(images=...): integer images must be uint8 "
                                 f"or uint16; got {arr.dtype}")
            levels = 255 if arr.dtype == np.uint8 else 65535
            scaled = arr.astype(np.float64) / levels
        else:
            levels = 0
            scaled = arr.astype(np.float64)
            if not np.all(np.isfinite(scaled)):
                raise ValueError("PhotoSet.create(images=...) has non-finite values")
        P, H, W, _ = arr.shape
        if mask is None:
            use = np.ones((P, H, W), bool)
        else:
            m = np.asarray(mask)
            if m.shape == (H, W):
                m = np.broadcast_to(m, (P, H, W))
            if m.shape != (P, H, W):
                raise ValueError(f"PhotoSet.create(mask=...) must be [H, W] = {(H, W)} or "
                                 f"[P, H, W] = {(P, H, W)}; got {m.shape}")
            use = m > 0
        if saturation == "auto":
            sat = (arr >= levels).any(-1) if levels else np.zeros((P, H, W), bool)
        elif saturation is None:
            sat = np.zeros((P, H, W), bool)
        else:
            if not (isinstance(saturation, (int, float)) and 0 < float(saturation) <= 1):
                raise ValueError(f"PhotoSet.create(saturation=...) must be 'auto', None or a "
                                 f"value in (0, 1]; got {saturation!r}")
            sat = (scaled >= float(saturation)).any(-1)
        if not (isinstance(saturation_margin, int) and saturation_margin >= 0):
            raise ValueError(f"PhotoSet.create(saturation_margin=...) must be an int >= 0; "
                             f"got {saturation_margin!r}")
        sat = _dilate(sat, saturation_margin)
        weights = (use & ~sat).astype(np.float64)
        return cls(jnp.asarray(scaled, dtype), jnp.asarray(weights, dtype), levels)

    @property
    def size(self) -> tuple[int, int]:
        """`(width, height)`."""
        return self.images.shape[2], self.images.shape[1]


def _dilate(m: np.ndarray, r: int) -> np.ndarray:
    """Binary dilation of `[P H W]` masks by a (2r+1)² square."""
    out = m.copy()
    for _ in range(r):
        grown = out.copy()
        grown[:, 1:] |= out[:, :-1]
        grown[:, :-1] |= out[:, 1:]
        grown[:, :, 1:] |= grown[:, :, :-1].copy()
        grown[:, :, :-1] |= grown[:, :, 1:].copy()
        out = grown
    return out


class LightSetFit(eqx.Module):
    """The result of `fit_lights`.

    **Fields:** `directions` Float[P 3] unit vectors towards the lights (for point lights:
    towards the light from the object's centre); `positions` Float[P 3] or None (point
    lights); `intensities` Float[P 3] RGB (in the photos' units for a unit albedo); `material`
    a `diffrast.Material` (`color` = the uniform albedo, `ks`, `shininess`; `ka = 0`,
    `kd = 1`); `albedo` Float[H W 3] the per-pixel albedo or None; `rms` the residual RMS over
    used pixels and channels; `photo_rms` Float[P]; `used` Float[P] used pixels per photo;
    `steps` solver iterations (all rounds); `converged` (the LM converged and, with a
    per-pixel albedo, a round of the alternation no longer lowered the cost by `rtol`
    relatively); `gbuffer` the geometry lit.
    """

    directions: Float[Array, "P 3"]
    positions: Float[Array, "P 3"] | None
    intensities: Float[Array, "P 3"]
    material: dr.Material
    albedo: Float[Array, "H W 3"] | None
    rms: Float[Array, ""]
    photo_rms: Float[Array, " P"]
    used: Float[Array, " P"]
    steps: int
    converged: bool
    gbuffer: dr.GBuffer

    def lights(self, j: int) -> tuple:
        """The fitted light of photo `j` as diffrast lights (for `diffrast.render`)."""
        color = self.intensities[j]
        if self.positions is not None:
            return (dr.PointLight(position=self.positions[j], color=color, intensity=1.0,
                                  attenuation=(0.0, 0.0, 1.0)),)
        return (dr.DirectionalLight(direction=self.directions[j], color=color, intensity=1.0),)

    def render(self, j: int) -> Float[Array, "H W 3"]:
        """The model image of photo `j` (no clamping), black outside the object."""
        g = self.gbuffer
        albedo = self.albedo if self.albedo is not None else jnp.broadcast_to(
            self.material.color, g.color.shape)
        shared = dict(albedo=albedo.reshape(-1, 3).T, ks=self.material.ks,
                      ns=self.material.shininess)
        local = (self.positions if self.positions is not None else self.directions)[j]
        model = _Model("point" if self.positions is not None else "directional",
                       self.material.specular if float(self.material.ks) > 0 else None)
        points = g.position.reshape(-1, 3).T
        out = model.predict(shared, local, self.intensities[j], points,
                            g.normal.reshape(-1, 3).T, _view_vectors(g.viewer, points))
        return jnp.where(g.covered[..., None], out.T.reshape(g.position.shape), 0.0)


class _Model(eqx.Module):
    """The per-photo model and its parameterisation (static: hashable, one compiled solve
    per kind)."""

    light: str = eqx.field(static=True)
    specular: str | None = eqx.field(static=True)

    def predict(self, shared, where, intensity, points, normals, view):
        """The model `[3 K]` at `points`, `normals`, `view` (unit vectors towards the viewer)
        `[3 K]`; `where` the direction or position `[3]`, `intensity` `[3]`, `shared` the
        albedo `[3 K]` (or `[3 1]`), `ks`, `ns`. Written on rows (`x`, `y`, `z` of `[K]`
        each), so XLA:CPU fuses it into one loop instead of materialising `[3 K]`
        intermediates reduced over their short axis."""
        n = tuple(normals)
        if self.light == "directional":
            L = (where[0], where[1], where[2])
            att = 1.0
        else:
            to = tuple(where[i] - points[i] for i in range(3))
            d2 = _dot(to, to)
            inv = jax.lax.rsqrt(d2)
            L = tuple(t * inv for t in to)
            att = 1.0 / d2
        ndl = _dot(n, L)
        diffuse = jnp.maximum(ndl, 0.0) * att
        rows = [shared["albedo"][c] * diffuse for c in range(3)]
        if self.specular is not None:
            E = tuple(view)
            if self.specular == "blinn":
                h = tuple(L[i] + E[i] for i in range(3))
                c = _dot(h, n) * jax.lax.rsqrt(jnp.maximum(_dot(h, h), 1e-30))
            else:
                c = _dot(E, tuple(2 * ndl * n[i] - L[i] for i in range(3)))
            lit = (ndl > 0) & (c > 0)
            spec = jnp.where(lit, jnp.exp(shared["ns"] * jnp.log(jnp.where(lit, c, 1.0))), 0.0)
            spec = shared["ks"] * spec * att
            rows = [r + spec for r in rows]
        return jnp.stack([intensity[c] * rows[c] for c in range(3)])

    def __call__(self, s, l_j, d_j):
        shared = self.shared_values(s)
        model = self.predict(shared, l_j["where"], jnp.exp(l_j["log_e"]), s["points"],
                             s["normals"], s["view"])
        return (jnp.sqrt(d_j["w"]) * (model - d_j["I"])).ravel()

    @staticmethod
    def shared_values(s):
        albedo = s["albedo"] * jnp.exp(s["log_color"])[:, None]
        return dict(albedo=albedo, ks=jnp.exp(s["log_ks"]), ns=jnp.exp(s["log_ns"]))

    def n_shared(self, uniform: bool) -> int:
        # Without a specular term an albedo channel only scales the intensities' channel:
        # the uniform colour is then fixed at 1 (it is identifiable only through the
        # highlights' colour, which is the light's).
        return 4 * (uniform and self.specular is not None) + 2 * (
            not uniform and self.specular is not None)

    def n_local(self) -> int:
        return 5 if self.light == "directional" else 6


def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _view_vectors(viewer, points):
    """Unit vectors `[3 K]` from `points` `[3 K]` towards the homogeneous `viewer` `[4]`."""
    E = viewer[:3, None] - viewer[3] * points
    return E * jax.lax.rsqrt(jnp.sum(E * E, 0))


class _SharedPlus(eqx.Module):
    uniform: bool = eqx.field(static=True)
    specular: bool = eqx.field(static=True)

    def __call__(self, s, d):
        s = dict(s)
        k = 0
        if self.uniform:
            zero = jnp.zeros((1,), d.dtype)
            s["log_color"] = s["log_color"] + jnp.concatenate([d[0:1], zero, d[1:2]])
            k = 2
        if self.specular:
            s["log_ks"] = s["log_ks"] + d[k]
            s["log_ns"] = s["log_ns"] + d[k + 1]
        return s


class _LocalPlus(eqx.Module):
    light: str = eqx.field(static=True)

    def __call__(self, l_j, d):
        l_j = dict(l_j)
        if self.light == "directional":
            w = l_j["where"]
            e1, e2 = _tangent_basis(w)
            moved = w + d[0] * e1 + d[1] * e2
            l_j["where"] = moved / jnp.linalg.norm(moved)
            l_j["log_e"] = l_j["log_e"] + d[2:5]
        else:
            l_j["where"] = l_j["where"] + d[0:3]
            l_j["log_e"] = l_j["log_e"] + d[3:6]
        return l_j


def lambertian_lights(normals: np.ndarray, images: np.ndarray, weights: np.ndarray,
                      iterations: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """Per-photo least-squares Lambertian lights: `b_jc = argmin Σ_k w (I_jkc − N_k·b_jc)²`
    over pixels lit by the current estimate (`N·b > 0`, re-selected `iterations` times).

    **Arguments:** `normals` `[K 3]`, `images` `[P K 3]`, `weights` `[P K]` (numpy).

    **Returns:** `(directions [P 3], intensities [P 3])`: `d_j = normalize(Σ_c b_jc)`,
    `e_jc = b_jc·d_j`.
    """
    N = np.asarray(normals, np.float64)
    I = np.asarray(images, np.float64)
    w = np.asarray(weights, np.float64)
    use = w > 0
    for _ in range(iterations):
        # Normal equations per photo: (Nᵀ W N) b_c = Nᵀ W I_c, all photos at once.
        wu = w * use
        A = np.einsum("pk,ka,kb->pab", wu, N, N)
        rhs = np.einsum("pk,ka,pkc->pca", wu, N, I)
        b = np.linalg.solve(A[:, None], rhs[..., None])[..., 0]      # [P 3(c) 3]
        d = b.sum(1)
        use = (w > 0) & (np.einsum("ka,pa->pk", N, d)
                         > 0.05 * np.linalg.norm(d, axis=1, keepdims=True))
    d = b.sum(1)
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    return d, np.maximum(np.einsum("pca,pa->pc", b, d), 1e-6)


def fit_lights(scene: dr.Scene, photos: PhotoSet, *, light: str = "directional",
               albedo: str = "uniform", specular: str | None = "blinn", rounds: int = 20,
               max_steps: int = 100, rtol: float = 1e-5, distance: float | None = None,
               settings: dr.RenderSettings | None = None) -> LightSetFit:
    """Fit one light per photo, with a shared material (see the module docstring).

    **Arguments:**

    - `scene`: the geometry and camera (`scene.mesh`, `scene.model`, `scene.camera`; its
      lights are not used) and the initial specular coefficients (`material.ks`,
      `material.shininess`; `ks = 0` starts at 0.01).
    - `photos`: a `PhotoSet` of the camera's size.
    - `light`: `"directional"` or `"point"` (position and `1/d²` fall-off; initial positions
      `distance` (default 10× the object's radius) along the Lambertian directions).
    - `albedo`: `"uniform"` or `"pixel"` (alternation: `rounds` rounds of light fits and
      closed-form albedo updates; alternation converges linearly: on 6 synthetic photos
      the directions are within 0.3° after 20 rounds and 0.005° after 60).
    - `specular`: `"blinn"`, `"phong"` or None (Lambertian).
    - `max_steps`, `rtol`: per round, for `fitting.block_lm`.
    - `settings`: `RenderSettings` for the G-buffer (back-face culling, capacity).

    **Returns:** a `LightSetFit`.
    """
    if not isinstance(scene, dr.Scene):
        raise TypeError(f"fit_lights(scene=...) must be a diffrast.Scene; got "
                        f"{type(scene).__name__}")
    if not isinstance(photos, PhotoSet):
        raise TypeError(f"fit_lights(photos=...) must be a fitting.PhotoSet; got "
                        f"{type(photos).__name__}")
    for name, value, kinds in (("light", light, LIGHT_KINDS), ("albedo", albedo, ALBEDO_KINDS),
                               ("specular", specular, SPECULAR_KINDS)):
        if value not in kinds:
            raise ValueError(f"fit_lights({name}=...) must be one of {kinds}; got {value!r}")
    for name, value in (("rounds", rounds), ("max_steps", max_steps)):
        if not (isinstance(value, int) and not isinstance(value, bool) and value >= 1):
            raise ValueError(f"fit_lights({name}=...) must be a positive int; got {value!r}")
    if photos.size != (scene.camera.width, scene.camera.height):
        raise ValueError(f"fit_lights: the photos are {photos.size[0]}x{photos.size[1]} but "
                         f"the camera renders {scene.camera.width}x{scene.camera.height}")
    dtype = photos.images.dtype
    g = dr.gbuffer(scene, settings)
    covered = np.asarray(g.covered).ravel()
    weights = np.asarray(photos.weights).reshape(len(photos.images), -1) * covered
    pixels = np.nonzero(weights.any(0))[0]
    if len(pixels) < 10:
        raise ValueError(f"fit_lights: only {len(pixels)} pixels are both on the object and "
                         f"usable in some photo; check the mask, the camera and the geometry")
    points_np = np.asarray(g.position).reshape(-1, 3)[pixels]
    normals_np = np.asarray(g.normal).reshape(-1, 3)[pixels]
    images = np.asarray(photos.images).reshape(len(photos.images), -1, 3)[:, pixels]
    w = weights[:, pixels]
    counts = w.sum(1)
    if counts.min() < 10:
        j = int(np.argmin(counts))
        raise ValueError(f"fit_lights: photo {j} has only {int(counts[j])} usable pixels on "
                         f"the object (masked out or saturated); drop it or check its mask")
    d0, e0 = lambertian_lights(normals_np, images, w)
    points, normals = jnp.asarray(points_np.T, dtype), jnp.asarray(normals_np.T, dtype)
    model = _Model(light, specular)
    uniform = albedo == "uniform"
    if light == "point":
        centre = points_np.mean(0)
        radius = float(np.max(np.linalg.norm(points_np - centre, axis=1)))
        dist = 10 * radius if distance is None else float(distance)
        where0 = centre + dist * d0
        e0 = e0 * dist**2
    else:
        where0 = d0
    ks0 = max(float(scene.material.ks), 0.01)
    ns0 = float(scene.material.shininess)
    shared = dict(points=points, normals=normals,
                  view=_view_vectors(jnp.asarray(g.viewer, dtype), points),
                  albedo=jnp.ones_like(points), log_color=jnp.zeros((3,), dtype),
                  log_ks=jnp.asarray(np.log(ks0), dtype), log_ns=jnp.asarray(np.log(ns0), dtype))
    local = dict(where=jnp.asarray(where0, dtype), log_e=jnp.asarray(np.log(e0), dtype))
    data = dict(I=jnp.asarray(images.transpose(0, 2, 1), dtype), w=jnp.asarray(w, dtype))
    steps, converged, previous = 0, False, None
    for _ in range(1 if uniform else rounds):
        res = block_lm(model, shared, local, data, n_shared=model.n_shared(uniform),
                       n_local=model.n_local(),
                       shared_plus=_SharedPlus(uniform and specular is not None,
                                               specular is not None),
                       local_plus=_LocalPlus(light), max_steps=max_steps,
                       rtol=jnp.asarray(rtol, dtype), gtol=jnp.asarray(1e-10, dtype))
        shared, local = res.shared, res.local
        steps += int(res.steps)
        converged = bool(res.converged)
        if not uniform:
            shared, local = _update_albedo(model, shared, local, data)
            # The alternation has converged when a round no longer lowers the cost.
            cost = float(res.cost)
            if previous is not None and abs(previous - cost) <= rtol * cost:
                break
            previous = cost
    else:
        converged = converged and uniform  # alternation: all rounds used
    values = model.shared_values(shared)
    intens = jnp.exp(local["log_e"])
    r = jax.vmap(model, in_axes=(None, 0, 0))(shared, local, data).reshape(len(images), -1)
    used = jnp.asarray(3 * w.sum(1), dtype)
    photo_rms = jnp.sqrt(jnp.sum(r * r, 1) / jnp.maximum(used, 1))
    rms = jnp.sqrt(jnp.sum(r * r) / jnp.maximum(jnp.sum(used), 1))
    if light == "point":
        positions = local["where"]
        centre = jnp.asarray(points_np.mean(0), dtype)
        directions = (positions - centre) / jnp.linalg.norm(positions - centre, axis=1,
                                                            keepdims=True)
    else:
        positions, directions = None, local["where"]
    H, W = g.covered.shape
    color = values["albedo"][:, 0] if uniform else jnp.ones((3,), dtype)
    peak = jnp.max(color)  # a colour in [0, 1]; the intensities take the scale
    color, intens = color / peak, intens * peak
    if specular:
        values = dict(values, ks=values["ks"] / peak)
    material = dr.Material(color=color, ka=0.0, kd=1.0,
                           ks=values["ks"] if specular else 0.0,
                           shininess=values["ns"] if specular else 1.0,
                           specular=specular or "blinn")
    if not uniform:
        full = np.zeros((H * W, 3), np.float64)
        full[pixels] = np.asarray(values["albedo"]).T
        albedo_map = jnp.asarray(full.reshape(H, W, 3), dtype)
    else:
        albedo_map = None
    return LightSetFit(directions=directions, positions=positions, intensities=intens,
                       material=material, albedo=albedo_map, rms=rms, photo_rms=photo_rms,
                       used=jnp.asarray(w.sum(1), dtype), steps=steps, converged=converged,
                       gbuffer=g)


@eqx.filter_jit
def _update_albedo(model: _Model, shared, local, data):
    """The per-pixel albedo minimising the cost with the lights and specular part fixed
    (closed form per pixel and channel), normalised to a mean of 1 (the intensities take the
    inverse scale, the specular coefficient the same scale: the model is unchanged)."""
    vals = model.shared_values(shared)
    ones = dict(vals, albedo=jnp.ones_like(vals["albedo"]), ks=jnp.zeros_like(vals["ks"]))
    nospec = dict(vals, albedo=jnp.zeros_like(vals["albedo"]))

    def parts(l_j):
        e = jnp.exp(l_j["log_e"])
        diffuse = model.predict(ones, l_j["where"], e, shared["points"], shared["normals"],
                                shared["view"])
        spec = (model.predict(nospec, l_j["where"], e, shared["points"], shared["normals"],
                              shared["view"]) if model.specular is not None
                else jnp.zeros_like(diffuse))
        return diffuse, spec

    diffuse, spec = jax.vmap(parts)(local)                    # [P K 3]
    w = data["w"][:, None, :]
    num = jnp.sum(w * diffuse * (data["I"] - spec), 0)
    den = jnp.sum(w * diffuse * diffuse, 0)
    old = vals["albedo"]
    a = jnp.where(den > 0, num / jnp.where(den > 0, den, 1), old)
    a = jnp.maximum(a, 0.0)
    # The scale that leaves the model unchanged: one for all channels with a specular term
    # (ks is one number), one per channel without.
    scale = (jnp.mean(a) if model.specular is not None
             else jnp.mean(a, axis=1, keepdims=True))
    a = a / scale
    shared = dict(shared, albedo=a, log_color=jnp.zeros_like(shared["log_color"]),
                  log_ks=shared["log_ks"] - jnp.log(jnp.mean(scale)))
    local = dict(local, log_e=local["log_e"] + jnp.log(scale).reshape(-1))
    return shared, local
