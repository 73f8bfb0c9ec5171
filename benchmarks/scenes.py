"""The benchmark scene: an ico-sphere, one camera, two lights, one material, and the two
functions every case times (the batch's images, and `value_and_grad` of an image loss).

Everything a case differentiates lives in one `params` pytree (vertices, pose, point-light
position, material); the rest of the lights are array leaves too (`lights_rest_default`), so
changing any float never recompiles. `plan` sizes the fragment capacity on the host.
"""

from __future__ import annotations

import importlib

import jax
import jax.numpy as jnp
import numpy as np

import diffrast as dr
from diffrast import transforms as tf

F32 = jnp.float32

FACES_TO_LEVEL = {20 * 4 ** n: n for n in range(0, 9)}
EYE = (0.0, 0.0, 3.0)
TARGET = (0.0, 0.0, 0.0)
UP = (0.0, 1.0, 0.0)
FOV_Y = 45.0
NEAR, FAR = 0.1, 100.0
LIGHT_POSITION = (2.0, 2.0, 2.0)
AMBIENT_INTENSITY = 1.0
MATERIAL = dict(color=(0.8, 0.6, 0.4), ka=0.2, kd=0.7, ks=0.4, shininess=32.0,
                specular="phong")
EPS = 1e-4                # soft coverage cut-off (RenderSettings default)
BACKGROUND_DEPTH = 1e-3   # SoftRas' background epsilon (RenderSettings default)
BATCH_EYE_OFFSET = 0.05   # batch item k looks from EYE + 0.05·(cos 2πk/B, sin 2πk/B, 0)

BATCH_METHODS = ("map", "vmap")


def f32(x):
    return jnp.asarray(x, F32)


def lights_rest_default():
    """The light parameters that are not optimised (array leaves, so changing them never
    recompiles)."""
    return dict(ambient_color=f32((1.0, 1.0, 1.0)), ambient_intensity=f32(AMBIENT_INTENSITY),
                point_color=f32((1.0, 1.0, 1.0)), point_intensity=f32(1.0),
                point_attenuation=f32((1.0, 0.0, 0.0)))


def material_default(**over):
    m = dict(MATERIAL, **over)
    spec = m.pop("specular")
    return dr.Material(**{k: f32(v) for k, v in m.items()}, specular=spec)


def make_params(faces: int, radius: float = 1.0):
    """(params, faces array): the differentiable pytree and the (non-differentiable) faces."""
    if faces not in FACES_TO_LEVEL:
        raise ValueError(f"--faces must be 20·4^n (1280, 5120, 20480, 81920, 327680, ...); "
                         f"got {faces}")
    mesh = dr.icosphere(FACES_TO_LEVEL[faces], radius, dtype=F32)
    params = dict(vertices=mesh.vertices, rotvec=f32(np.zeros(3)),
                  translation=f32(np.zeros(3)), light_position=f32(LIGHT_POSITION),
                  material=material_default())
    return params, mesh.faces


def model_matrix(params):
    """Pose: `T(translation) · R(rotvec)` (the exponential map of the rotation vector)."""
    return tf.translate(params["translation"]) @ tf.rotation_from_rotvec(params["rotvec"])


def camera(eye, size: int) -> dr.Camera:
    return dr.Camera.look_at(eye, f32(TARGET), f32(UP), fov_y=FOV_Y, near=NEAR, far=FAR,
                             width=size, height=size)


def build_scene(params, faces, eye, lights_rest, size: int) -> dr.Scene:
    mesh = dr.Mesh(vertices=params["vertices"], faces=faces)  # normals recomputed (diff.)
    lights = (dr.AmbientLight(lights_rest["ambient_color"], lights_rest["ambient_intensity"]),
              dr.PointLight(params["light_position"], lights_rest["point_color"],
                            lights_rest["point_intensity"], lights_rest["point_attenuation"]))
    return dr.Scene(mesh, camera(eye, size), lights, params["material"], model_matrix(params))


def make_settings(mode: str, sigma: float | None, capacity: int | None, gamma=None,
                  background=(0.0, 0.0, 0.0)) -> dr.RenderSettings:
    s = 1e-4 if sigma is None else sigma
    g = s if gamma is None else gamma
    return dr.RenderSettings(mode=mode, shading="phong", sigma=f32(s), gamma=f32(g),
                             eps=f32(EPS), background=f32(background),
                             background_depth=f32(BACKGROUND_DEPTH), cull_backfaces=True,
                             capacity=capacity)


def batch_eyes(batch: int) -> np.ndarray:
    if batch == 1:
        return np.asarray([EYE], np.float32)
    a = 2 * np.pi * np.arange(batch) / batch
    e = np.stack([BATCH_EYE_OFFSET * np.cos(a), BATCH_EYE_OFFSET * np.sin(a),
                  np.zeros(batch)], -1) + np.asarray(EYE)
    return e.astype(np.float32)


def make_functions(size: int, batch: int, counter: list | None = None, method: str = "map"):
    """`(images, value_and_grad(loss))`; images → (rgb [B H W 3], alpha [B H W]).

    A batch (B > 1) is rendered with `jax.lax.map` over the eyes (`method="map"`, one image
    after another inside one compiled program: the per-image cost, the recommended way on
    CPU) or with `jax.vmap` (`method="vmap"`, vectorised; see RESULTS.md for how XLA:CPU
    scales it).
    """
    if method not in BATCH_METHODS:
        raise ValueError(f"method must be one of {BATCH_METHODS}; got {method!r}")

    def images(params, eyes, faces, lights_rest, settings):
        if counter is not None:
            counter[0] += 1  # Python side effect: runs once per trace

        def one(eye):
            out = dr.render(build_scene(params, faces, eye, lights_rest, size), settings)
            return out.rgb, out.alpha

        if batch == 1:
            rgb, alpha = one(eyes[0])
            return rgb[None], alpha[None]
        if method == "map":
            # Hard mode: recomputing an image in the backward is cheaper than stacking its
            # residuals per batch item (measured, standard scene ×8: fwd+bwd 1.0 → 0.6 s,
            # 420 → 52 MB). The soft pass already checkpoints its own scan; an outer
            # checkpoint would only add a forward (5.1 → 6.2 s).
            return jax.lax.map(jax.checkpoint(one) if settings.mode == "hard" else one, eyes)
        return jax.vmap(one)(eyes)

    def loss(params, eyes, faces, lights_rest, settings, target_rgb, target_alpha):
        rgb, alpha = images(params, eyes, faces, lights_rest, settings)
        return jnp.mean((rgb - target_rgb) ** 2) + jnp.mean((alpha - target_alpha) ** 2)

    return images, jax.value_and_grad(loss)


def render_module():
    """The module `diffrast.render` (the attribute `dr.render` is the function)."""
    return importlib.import_module("diffrast.render")


def plan(params, faces, eyes, size, mode, sigma, lights_rest):
    """Host-side planning: (capacity per image, fragments needed per image [max over batch])."""
    rm = render_module()
    settings = make_settings(mode, sigma, None)
    caps, needed = [], []
    for eye in eyes:
        scene = build_scene(params, faces, f32(eye), lights_rest, size)
        caps.append(dr.plan_capacity(scene, settings))
        needed.append(float(rm._fragments_needed(scene, settings)))
    return max(caps), max(needed)


def scene_record() -> dict:
    """The scene, as recorded under `"scene"` in the results JSON."""
    return {"mesh": "dr.icosphere(n), radius 1 at the origin (n = log4(faces/20))",
            "camera": {"eye": EYE, "target": TARGET, "up": UP, "fov_y_deg": FOV_Y,
                       "near": NEAR, "far": FAR},
            "batch_eyes": f"EYE + {BATCH_EYE_OFFSET}·(cos 2πk/B, sin 2πk/B, 0)",
            "lights": {"ambient_intensity": AMBIENT_INTENSITY,
                       "point_position": LIGHT_POSITION},
            "material": MATERIAL, "shading": "phong", "cull_backfaces": True,
            "soft": {"eps": EPS, "background_depth": BACKGROUND_DEPTH, "gamma": "= σ"},
            "loss": "mean((rgb − 0.5)²) + mean((alpha − 0.5)²) over the batch",
            "grad_wrt": ["vertices", "rotvec", "translation", "light_position",
                         "material (color, ka, kd, ks, shininess)"]}
