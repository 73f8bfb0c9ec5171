"""diffrast's hard image formation against real OpenGL (Mesa llvmpipe, headless EGL).

`diffrast.render` against `render_gl` (tests/gl_reference.py, itself checked against numpy in
tests/test_opengl.py): coverage agreement >= 99.9 % of the pixels and max |diff| <= 2/255
(8-bit) on interior pixels; the near-hard soft renderer (sigma = gamma = 1e-7) must reach
PSNR >= 40 dB. Skips until `diffrast.render` exists.

"Interior" pixels: covered in both images with their whole 3x3 neighbourhood covered in both,
and (from GL's gl_PrimitiveID) not on a depth/occlusion discontinuity: for flat shading all
nine pixels show the same face, for smooth shading all nine faces share a vertex with the
centre pixel's face. Pixels whose centre lies within llvmpipe's 1/256-pixel vertex snapping of
an edge may legitimately go to the other face; those are exactly the pixels excluded here.
"""

from __future__ import annotations

import numpy as np
import pytest

from gl_reference import render_gl, to_image8
from gl_scenes import (
    GL_MARKS,
    LIGHTS_MULTI,
    QUAD_C,
    QUAD_F,
    QUAD_N,
    QUAD_V,
    TOL8,
    erode,
    hemisphere,
    icosphere,
    material,
    merge,
    rot,
    torus,
    trs,
    vertex_colors,
)

pytestmark = GL_MARKS


def neighbourhood(a, fill=-1):
    """[9, H, W] stack of the 3x3 neighbourhood values of an int image."""
    p = np.pad(a, 1, constant_values=fill)
    h, w = a.shape
    return np.stack([p[dy:dy + h, dx:dx + w] for dy in range(3) for dx in range(3)])


def same_surface(face_id, faces, flat):
    """True where the 3x3 neighbourhood in GL's face-id image has no surface discontinuity."""
    nb = neighbourhood(face_id)  # [9, H, W]
    centre = face_id[None]
    if flat:
        return np.all(nb == centre, axis=0)
    ok = (nb >= 0) & (centre >= 0)
    fc = faces[np.maximum(centre, 0)]  # [1, H, W, 3]
    fn = faces[np.maximum(nb, 0)]  # [9, H, W, 3]
    share = np.any(fc[..., :, None] == fn[..., None, :], axis=(-1, -2))
    return np.all(ok & share, axis=0)


# --------------------------------------------------------------------------------------
# diffrast against GL
# --------------------------------------------------------------------------------------

_DR_NAMES = ("render", "Mesh", "Camera", "Scene", "RenderSettings", "Material",
             "AmbientLight", "PointLight", "DirectionalLight")


@pytest.fixture(scope="module")
def dr():
    try:
        import diffrast
    except Exception as exc:  # noqa: BLE001
        pytest.skip(f"diffrast does not import yet: {exc!r}")
    missing = [n for n in _DR_NAMES if not hasattr(diffrast, n)]
    if missing:
        pytest.skip(f"diffrast does not export {missing} yet")
    return diffrast


# One mesh for every diffrast scene, so that jit compiles once per static configuration
# (shading, specular model, culling, mode) and not once per scene: four groups of objects far
# apart, and each scene's camera looks at one group.
GROUP_CENTRES = {"spheres": np.array([0.0, 0.0, 0.0]), "torus": np.array([30.0, 0.0, 0.0]),
                 "hemisphere": np.array([0.0, 30.0, 0.0]), "quad": np.array([-30.0, 0.0, 0.0])}
DR_SIZE = (96, 96)  # (width, height) of every diffrast scene


def _placed(mesh, r, t):
    v, f, n = mesh
    return v @ r[:3, :3].T + t, f, n @ r[:3, :3].T


_UNIVERSAL = {}


def universal_mesh():
    """(vertices, faces, normals, colours, {group: face range}) of the shared scene mesh."""
    if not _UNIVERSAL:
        groups = {
            # occlusion: the small sphere is partly in front of the big one
            "spheres": merge(icosphere(2, 0.8, center=(-0.25, 0.0, -0.3)),
                             icosphere(1, 0.42, center=(0.45, 0.2, 0.55))),
            # self-occlusion: a torus seen at an angle
            "torus": _placed(torus(0.9, 0.35, 32, 16), rot([1.0, 0.2, 0.0], 1.1),
                             GROUP_CENTRES["torus"]),
            # an open mesh whose inside faces the cameras (two-sided lighting)
            "hemisphere": _placed(hemisphere(2, 0.9), rot([1.0, 0.3, 0.0], -2.3),
                                  GROUP_CENTRES["hemisphere"]),
            # a quad seen from behind
            "quad": _placed((QUAD_V, QUAD_F, QUAD_N), rot([0.2, 1.0, 0.0], 2.7),
                            GROUP_CENTRES["quad"]),
        }
        vs, fs, ns, cs, ranges, off_v, off_f = [], [], [], [], {}, 0, 0
        for name, (v, f, n) in groups.items():
            vs.append(v)
            fs.append(f + off_v)
            ns.append(n)
            cs.append(QUAD_C if name == "quad" else vertex_colors(n))
            ranges[name] = (off_f, off_f + len(f))
            off_v += len(v)
            off_f += len(f)
        _UNIVERSAL["mesh"] = (np.concatenate(vs), np.concatenate(fs), np.concatenate(ns),
                              np.concatenate(cs), ranges)
    return _UNIVERSAL["mesh"]


def _about(centre, m):
    """T(c)·M·T(−c): a model matrix acting about a group's centre."""
    return trs(t=centre) @ m @ trs(t=-centre)


# Static configurations, each compiles once (about 8 s on a CPU): between them they cover
# the three shading modes, both specular models, culling on and off, vertex and material
# colours. With culling off, closed meshes must render exactly as with culling on (the
# back faces lose the depth test), and open meshes show their lit insides.
CONFIGS = {
    "phong_blinn_twosided": dict(shading="phong", specular="blinn", cull=False, colors=True),
    "gouraud_phong_cull_matcolor": dict(shading="gouraud", specular="phong", cull=True,
                                        colors=False),
    "flat_phong_twosided": dict(shading="flat", specular="phong", cull=False, colors=True),
}
SOFT_CONFIG = dict(shading="phong", specular="blinn", cull=True, colors=True)

# name: (config, group, projection, model about the group's centre)
RIGID = trs(r=rot([1.0, 2.0, 0.5], 0.7), s=1.15)  # rotation + uniform scale
NONUNIFORM = trs(r=rot([0.0, 1.0, 1.0], 0.4), s=(1.0, 0.7, 0.9))  # exercises the normal matrix
HARD_SCENES = {
    "phong_blinn/spheres/persp": ("phong_blinn_twosided", "spheres", "perspective", None),
    "phong_blinn/spheres/ortho": ("phong_blinn_twosided", "spheres", "orthographic", None),
    "phong_blinn/spheres/persp/rigid": ("phong_blinn_twosided", "spheres", "perspective",
                                        RIGID),
    "phong_blinn/torus/persp": ("phong_blinn_twosided", "torus", "perspective", None),
    "phong_blinn/hemisphere/persp": ("phong_blinn_twosided", "hemisphere", "perspective",
                                     None),
    "phong_blinn/quad_behind/ortho": ("phong_blinn_twosided", "quad", "orthographic", None),
    "gouraud_phong/spheres/persp/cull": ("gouraud_phong_cull_matcolor", "spheres",
                                         "perspective", None),
    "gouraud_phong/torus/ortho/cull": ("gouraud_phong_cull_matcolor", "torus",
                                       "orthographic", None),
    "gouraud_phong/spheres/ortho/nonuniform/cull": ("gouraud_phong_cull_matcolor", "spheres",
                                                    "orthographic", NONUNIFORM),
    "flat_phong/spheres/persp": ("flat_phong_twosided", "spheres", "perspective", None),
    "flat_phong/quad_behind/persp": ("flat_phong_twosided", "quad", "perspective", None),
    "flat_phong/hemisphere/ortho": ("flat_phong_twosided", "hemisphere", "orthographic",
                                    RIGID),
}


def _spec(config, group, projection, model=None):
    cfg = SOFT_CONFIG if config == "soft" else CONFIGS[config]
    v, f, n, c, ranges = universal_mesh()
    centre = GROUP_CENTRES[group]
    if projection == "perspective":
        cam = {"kind": "perspective", "eye": centre + [0.4, 0.5, 3.6], "target": centre,
               "up": [0.0, 1.0, 0.0], "fov_y": 45.0}
    else:
        cam = {"kind": "orthographic", "eye": centre + [0.6, 0.3, 3.0], "target": centre,
               "up": [0.0, 1.0, 0.0], "height_world": 2.6}
    lights = [dict(light) for light in LIGHTS_MULTI]
    for light in lights:  # the point lights follow the group
        if light["type"] == "point":
            light["position"] = list(np.asarray(light["position"]) + centre)
    return dict(mesh=(v, f, n, c if cfg["colors"] else None), group=ranges[group],
                camera=cam, model=np.eye(4) if model is None else _about(centre, model),
                lights=lights, material=material(cfg["specular"]), shading=cfg["shading"],
                cull=cfg["cull"], background=[0.05, 0.05, 0.1], width=DR_SIZE[0],
                height=DR_SIZE[1])


def _dr_scene(dr, spec):
    import jax.numpy as jnp

    v, f, n, c = spec["mesh"]
    mesh = dr.Mesh(vertices=jnp.asarray(v), faces=jnp.asarray(f, dtype=jnp.int32),
                   normals=jnp.asarray(n), colors=None if c is None else jnp.asarray(c))
    cam = spec["camera"]
    common = dict(near=0.1, far=100.0, width=spec["width"], height=spec["height"])
    eye, target, up = (jnp.asarray(np.asarray(cam[k], np.float64)) for k in
                       ("eye", "target", "up"))
    if cam["kind"] == "perspective":
        camera = dr.Camera.look_at(eye, target, up, fov_y=cam.get("fov_y", 45.0), **common)
    else:
        camera = dr.Camera.orthographic_look_at(eye, target, up,
                                                height_world=cam.get("height_world", 2.0),
                                                **common)
    lights = []
    for light in spec["lights"]:
        col = jnp.asarray(light["color"], jnp.float64)
        inten = jnp.asarray(light["intensity"], jnp.float64)
        if light["type"] == "ambient":
            lights.append(dr.AmbientLight(color=col, intensity=inten))
        elif light["type"] == "point":
            lights.append(dr.PointLight(position=jnp.asarray(light["position"], jnp.float64),
                                        color=col, intensity=inten,
                                        attenuation=jnp.asarray(light.get(
                                            "attenuation", [1.0, 0.0, 0.0]), jnp.float64)))
        else:
            lights.append(dr.DirectionalLight(
                direction=jnp.asarray(light["direction"], jnp.float64), color=col,
                intensity=inten))
    m = spec["material"]
    mat = dr.Material(color=jnp.asarray(m["color"], jnp.float64),
                      ka=jnp.asarray(m["ka"], jnp.float64), kd=jnp.asarray(m["kd"], jnp.float64),
                      ks=jnp.asarray(m["ks"], jnp.float64),
                      shininess=jnp.asarray(m["shininess"], jnp.float64),
                      specular=m["specular"])
    scene = dr.Scene(mesh=mesh, camera=camera, lights=tuple(lights), material=mat,
                     model=jnp.asarray(spec["model"], jnp.float64))
    return scene, camera


def _render_dr_and_gl(dr, spec, min_capacity=1 << 15, **settings_kw):
    import jax.numpy as jnp

    scene, camera = _dr_scene(dr, spec)

    def settings(**extra):
        return dr.RenderSettings(shading=spec["shading"], cull_backfaces=spec["cull"],
                                 background=jnp.asarray(spec["background"], jnp.float64),
                                 **settings_kw, **extra)

    extra = {}
    if hasattr(dr, "plan_capacity"):  # one fixed capacity → one compile per configuration
        extra["capacity"] = max(int(dr.plan_capacity(scene, settings())), min_capacity)
    out = dr.render(scene, settings(**extra))
    v, f, n, c = spec["mesh"]
    gl = render_gl(vertices=v, faces=f, normals=n, colors=c, model=spec["model"],
                   view=np.asarray(camera.view, np.float64),
                   projection=np.asarray(camera.projection, np.float64),
                   width=spec["width"], height=spec["height"], lights=spec["lights"],
                   material=spec["material"], shading=spec["shading"],
                   cull_backfaces=spec["cull"], background=spec["background"])
    return out, gl


@pytest.mark.parametrize("name", list(HARD_SCENES))
def test_diffrast_hard_matches_gl(dr, name):
    spec = _spec(*HARD_SCENES[name])
    out, gl = _render_dr_and_gl(dr, spec, mode="hard")
    rgb = np.asarray(out.rgb, np.float64)
    alpha = np.asarray(out.alpha, np.float64)
    h, w = spec["height"], spec["width"]
    assert rgb.shape == (h, w, 3) and alpha.shape == (h, w)
    mask = alpha > 0.5
    agree = float(np.mean(mask == gl["mask"]))
    inter = erode(mask & gl["mask"]) & same_surface(gl["face_id"], spec["mesh"][1],
                                                    flat=spec["shading"] == "flat")
    diff = np.abs(to_image8(rgb).astype(int) - to_image8(gl["rgb"]).astype(int))
    maxdiff = int(diff[inter].max()) if inter.any() else -1
    both = mask & gl["mask"]
    mean_all = float(diff[both].mean()) / 255 if both.any() else 0.0
    bg8 = to_image8(np.asarray(spec["background"]))
    bg_bad = int(np.sum(np.any(to_image8(rgb)[~mask & ~gl["mask"]] != bg8, axis=-1)))
    lo, hi = spec["group"]
    in_group = float(np.mean((gl["face_id"][gl["mask"]] >= lo) & (gl["face_id"][gl["mask"]]
                                                                   < hi)))
    msg = (f"{name}: mask agreement {agree:.4%} ({int((mask != gl['mask']).sum())} px differ "
           f"of {h * w}); {int(inter.sum())} interior px, max |diff| {maxdiff}/255 "
           f"(tolerance {TOL8}/255); mean |diff| on covered px {mean_all:.2e}; "
           f"{bg_bad} background px not the background colour")
    assert gl["mask"].sum() > 0.05 * h * w and in_group > 0.99, msg  # the scene is in view
    assert agree >= 0.999, msg
    assert inter.sum() >= (0.02 if spec["shading"] == "flat" else 0.1) * gl["mask"].sum(), msg
    assert maxdiff <= TOL8, msg
    assert bg_bad == 0, msg
    assert np.all((alpha < 1e-6) | (alpha > 1 - 1e-6)), f"{name}: hard alpha is not 0/1"


def test_diffrast_hard_culling_hides_quad_from_behind(dr):
    spec = _spec("gouraud_phong_cull_matcolor", "quad", "perspective")
    out, gl = _render_dr_and_gl(dr, spec, mode="hard")
    assert not gl["mask"].any()
    assert float(np.asarray(out.alpha).max()) < 1e-6
    np.testing.assert_allclose(np.asarray(out.rgb), np.broadcast_to(
        np.asarray(spec["background"]), (spec["height"], spec["width"], 3)), atol=1e-6)


def psnr(a, b):
    mse = float(np.mean((np.asarray(a, np.float64) - np.asarray(b, np.float64)) ** 2))
    return float("inf") if mse == 0 else 10 * np.log10(1.0 / mse)


@pytest.mark.parametrize("group", ["spheres", "torus"])
def test_diffrast_soft_near_hard_matches_gl(dr, group):
    import jax.numpy as jnp

    spec = _spec("soft", group, "perspective")
    out, gl = _render_dr_and_gl(dr, spec, min_capacity=1 << 16, mode="soft",
                                sigma=jnp.array(1e-7), gamma=jnp.array(1e-7))
    value = psnr(np.asarray(out.rgb), gl["rgb"])
    assert value >= 40.0, (f"{group}: soft (sigma = gamma = 1e-7) vs GL PSNR {value:.2f} dB "
                           f"< 40 dB")
