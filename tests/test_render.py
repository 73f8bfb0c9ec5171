"""The render entry point: gradients (finite differences, float64), limits, batching, memory.

Gradient checks use the soft renderer: hard renders are piecewise constant in the geometry at
silhouettes and must not be finite-differenced there.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import diffrast as dr
from diffrast import transforms as tf
from helpers import check_grads_in_groups

W = H = 14
# One static capacity for every soft 14x14 render below (the planned one would differ from
# scene to scene): the gradient, Jacobian, vmap and retrace tests share compiled programs.
SOFT = dict(mode="soft", sigma=2e-3, gamma=5e-2, capacity=8192)


def _lights(light_pos, light_dir, intensity):
    return (dr.AmbientLight(intensity=0.25),
            dr.PointLight(position=light_pos, intensity=intensity,
                          attenuation=jnp.array([1.0, 0.05, 0.01])),
            dr.DirectionalLight(direction=light_dir, intensity=0.3))


def _scene(vertices=None, eye=None, target=None, fov=None, rotvec=None, translation=None,
           light_pos=None, light_dir=None, intensity=None, material=None, mesh=None):
    base = dr.icosphere(1, radius=0.8) if mesh is None else mesh
    if vertices is None:
        vertices = base.vertices.astype(jnp.float64)
    mesh = dr.Mesh(vertices=vertices, faces=base.faces,
                   colors=None if base.colors is None else base.colors.astype(jnp.float64))
    eye = jnp.array([0.3, 0.4, 3.0]) if eye is None else eye
    target = jnp.array([0.05, -0.02, 0.0]) if target is None else target
    fov = jnp.array(42.0) if fov is None else fov
    cam = dr.Camera.look_at(eye, target, jnp.array([0.0, 1.0, 0.0]), fov_y=fov, width=W,
                            height=H)
    rotvec = jnp.array([0.1, 0.5, -0.2]) if rotvec is None else rotvec
    translation = jnp.array([0.05, -0.03, 0.1]) if translation is None else translation
    model = tf.translate(translation) @ tf.rotation_from_rotvec(rotvec)
    lights = _lights(jnp.array([1.5, 1.8, 2.2]) if light_pos is None else light_pos,
                     jnp.array([-0.3, 0.5, 0.8]) if light_dir is None else light_dir,
                     jnp.array(0.9) if intensity is None else intensity)
    if material is None:
        material = dr.Material(color=jnp.array([0.7, 0.5, 0.3]), ka=jnp.array(0.3),
                               kd=jnp.array(0.6), ks=jnp.array(0.3), shininess=jnp.array(10.0))
    return dr.Scene(mesh, cam, lights, material, model)


def _image(scene, shading="phong", **kw):
    out = dr.render(scene, dr.RenderSettings(shading=shading, **{**SOFT, **kw}))
    return jnp.concatenate([out.rgb.reshape(-1), out.alpha.reshape(-1)])


TOL = dict(atol=2e-5, rtol=2e-5, eps=1e-6)

# Every float input of the scene above, at the values `_scene` defaults to: the geometric
# ones (mesh vertices, pose, camera), then the lights and the material. Strongly typed
# float64 (`jnp.array(0.3)` is weakly typed, `x + eps·t` is not: two compiled programs).
INPUTS = {name: jnp.asarray(value, jnp.float64) for name, value in dict(
    vertices=dr.icosphere(1, radius=0.8).vertices, rotvec=[0.1, 0.5, -0.2],
    translation=[0.05, -0.03, 0.1], eye=[0.3, 0.4, 3.0], target=[0.05, -0.02, 0.0], fov=42.0,
    light_pos=[1.5, 1.8, 2.2], light_dir=[-0.3, 0.5, 0.8], intensity=0.9,
    color=[0.7, 0.5, 0.3], ka=0.3, kd=0.6, ks=0.3, shininess=10.0).items()}
GEOMETRY = range(6)  # vertices, rotvec, translation, eye, target, fov
LIGHTS_AND_MATERIAL = range(6, 14)


def _render_every_input(shading, specular):
    """The soft render as a function of every entry of INPUTS, in order."""

    def f(vertices, rotvec, translation, eye, target, fov, light_pos, light_dir, intensity,
          color, ka, kd, ks, shininess):
        mat = dr.Material(color=color, ka=ka, kd=kd, ks=ks, shininess=shininess,
                          specular=specular)
        scene = _scene(vertices=vertices, rotvec=rotvec, translation=translation, eye=eye,
                       target=target, fov=fov, light_pos=light_pos, light_dir=light_dir,
                       intensity=intensity, material=mat)
        return dr.render(scene, dr.RenderSettings(shading=shading, **SOFT))

    return f


def _every_input(shading, specular):
    """The soft image (rgb and alpha) as a function of every entry of INPUTS, in order."""
    render = _render_every_input(shading, specular)

    def f(*inputs):
        out = render(*inputs)
        return jnp.concatenate([out.rgb.reshape(-1), out.alpha.reshape(-1)])

    return f


@pytest.mark.parametrize("shading,specular", [
    ("phong", "blinn"),
    pytest.param("gouraud", "phong", marks=pytest.mark.slow),
    pytest.param("flat", "blinn", marks=pytest.mark.slow)])
def test_gradients_geometry_lights_and_materials(shading, specular):
    """Two checks, fwd and rev against finite differences: the geometric inputs (vertices,
    pose and camera; random directions in their joint space, so an error in any one input's
    derivative shows), then the lights and the material, both through one set of compiled
    programs (`helpers.check_grads_in_groups`)."""
    check_grads_in_groups(_every_input(shading, specular), tuple(INPUTS.values()),
                          [GEOMETRY, LIGHTS_AND_MATERIAL], **TOL)


def test_gradient_scene_graph_node_angle():
    """Render a scene graph (an ellipsoid rotated about a pivot inside a translated frame).

    The ellipsoid is the icosphere of the test above, scaled: the render runs through the
    compiled programs of `test_gradients_geometry_lights_and_materials[phong-blinn]`."""
    base = dr.icosphere(1, radius=0.8)
    wheel = dr.Mesh(vertices=(base.vertices * jnp.array([0.75, 0.5, 0.3])).astype(jnp.float64),
                    faces=base.faces)
    others = dict(INPUTS, rotvec=jnp.array([0.6, 0.0, 0.0]), translation=jnp.zeros(3))
    del others["vertices"]
    render = _every_input("phong", "blinn")

    def f(angle, position, *rest):
        child = dr.Node(name="wheel", transform=dr.NodeTransform(
            rotation=jnp.array([0.0, 0.0, 1.0]) * angle, pivot=jnp.array([0.2, 0.0, 0.0])),
            mesh=wheel, children=())
        root = dr.Node(name="bike", transform=dr.NodeTransform(translation=position),
                       mesh=None, children=(child,))
        mesh = dr.flatten(root)
        assert mesh.faces.shape == base.faces.shape
        return render(mesh.vertices, *rest)

    check_grads_in_groups(f, (jnp.array(0.3), jnp.array([0.1, 0.0, 0.0]),
                              *others.values()), [(0, 1)], **TOL)


def test_jacfwd_equals_jacrev():
    """The whole Jacobian of the image in every input, forward and reverse mode (jacrev
    linearises as the rev check of test_gradients_geometry_lights_and_materials[phong-blinn]
    does: one compiled program fewer than over a subset of the inputs)."""
    render = _render_every_input("phong", "blinn")

    def f(*inputs):
        return jnp.mean(render(*inputs).rgb, axis=-1).reshape(-1)  # W·H outputs: cheap jacrev

    argnums = tuple(range(len(INPUTS)))
    jf = jax.jacfwd(f, argnums=argnums)(*INPUTS.values())
    jr = jax.jacrev(f, argnums=argnums)(*INPUTS.values())
    for name, x, a, b in zip(INPUTS, INPUTS.values(), jf, jr):
        assert a.shape == (W * H, *x.shape), name
        assert float(jnp.abs(a).max()) > 1e-3, name  # every input changes the image
        np.testing.assert_allclose(a, b, atol=1e-10, rtol=1e-8, err_msg=name)


def test_soft_tends_to_hard():
    scene = _scene(mesh=dr.icosphere(3, radius=0.8))
    scene = dr.Scene(scene.mesh, dr.Camera.look_at(jnp.array([0.3, 0.4, 3.0]), jnp.zeros(3),
                                                   width=64, height=64),
                     scene.lights, scene.material, scene.model)
    hard = dr.render(scene, dr.RenderSettings(mode="hard")).rgb
    soft = dr.render(scene, dr.RenderSettings(mode="soft", sigma=1e-7, gamma=1e-7)).rgb
    mse = float(jnp.mean((hard - soft) ** 2))
    psnr = 10 * np.log10(1.0 / mse) if mse > 0 else np.inf
    assert psnr >= 40, f"PSNR {psnr:.1f} dB"


@pytest.mark.slow
def test_near_plane_crossing_values_and_gradients_are_finite():
    quad = jnp.array([[-2.0, -0.5, 2.0], [2.0, -0.5, 2.0], [2.0, -0.5, -6.0], [-2.0, -0.5, -6.0]])
    faces = jnp.array([[0, 1, 2], [0, 2, 3]])

    def f(vertices, mode):
        mesh = dr.Mesh(vertices=vertices, faces=faces)
        cam = dr.Camera.look_at(jnp.array([0.0, 0.0, 1.0]), jnp.array([0.0, -0.2, -1.0]),
                                near=0.5, far=20.0, width=12, height=10)
        scene = dr.Scene(mesh, cam, (dr.PointLight(position=(0.0, 1.0, 0.0)),), dr.Material())
        settings = dr.RenderSettings(mode=mode, cull_backfaces=False, sigma=1e-3, gamma=1e-2)
        return jnp.sum(dr.render(scene, settings).rgb)

    # The near plane is at eye-space depth 0.5: put a vertex exactly on it, and across it.
    for z in [2.0, 0.5, 0.5 - 1e-9]:
        v = quad.at[0, 2].set(z).at[1, 2].set(z)
        for mode in ("hard", "soft"):
            val, grad = jax.value_and_grad(f)(v, mode)
            assert np.isfinite(val) and np.all(np.isfinite(grad)), (z, mode)


def test_vmap_over_cameras_lights_and_materials():
    eyes = jnp.array([[0.3, 0.4, 3.0], [-0.5, 0.2, 2.8], [0.0, 1.0, 2.5]])
    kds = jnp.array([0.2, 0.5, 0.8])
    lps = jnp.array([[1.5, 1.8, 2.2], [-1.0, 2.0, 1.0], [0.0, 0.0, 3.0]])
    render = _render_every_input("phong", "blinn")  # the programs of the gradient checks

    def one(eye, kd, lp):
        return render(**dict(INPUTS, eye=eye, kd=kd, light_pos=lp)).rgb

    batched = jax.vmap(one)(eyes, kds, lps)
    for i in range(3):
        np.testing.assert_allclose(batched[i], one(eyes[i], kds[i], lps[i]), atol=1e-12)


def test_changing_sigma_gamma_lights_material_does_not_retrace():
    traces = []

    @jax.jit
    def f(scene, settings):
        traces.append(1)
        return dr.render(scene, settings).rgb

    base = _scene()
    s1 = dr.RenderSettings(**SOFT)
    f(base, s1)
    s2 = dr.RenderSettings(mode="soft", sigma=5e-3, gamma=1e-2, capacity=8192)
    other = _scene(light_pos=jnp.array([0.0, 2.0, 1.0]), intensity=jnp.array(0.4),
                   material=dr.Material(ka=0.5, kd=0.2, ks=0.1, shininess=3.0))
    f(other, s2)
    assert len(traces) == 1


@pytest.mark.slow
def test_scales_80k_faces_soft_with_gradients_under_1gb():
    """Compile-time memory analysis of a 81,920-face soft render + vertex gradient at 256²."""
    mesh = dr.icosphere(6)
    mesh = dr.Mesh(vertices=mesh.vertices.astype(jnp.float32), faces=mesh.faces)
    cam = dr.Camera.look_at(jnp.array([0.0, 0.0, 3.0], jnp.float32), jnp.zeros(3, jnp.float32),
                            fov_y=45.0, width=256, height=256)
    scene = dr.Scene(mesh, cam, (dr.PointLight(position=jnp.array([2.0, 2.0, 2.0], jnp.float32)),),
                     dr.Material(color=jnp.array([0.7, 0.5, 0.3], jnp.float32)))
    settings = dr.RenderSettings(mode="soft", sigma=jnp.float32(1e-4), gamma=jnp.float32(1e-4),
                                 eps=jnp.float32(1e-4), background=jnp.zeros(3, jnp.float32),
                                 background_depth=jnp.float32(1e-3))
    cap = dr.plan_capacity(scene, settings)
    settings = dr.RenderSettings(mode="soft", sigma=jnp.float32(1e-4), gamma=jnp.float32(1e-4),
                                 eps=jnp.float32(1e-4), background=jnp.zeros(3, jnp.float32),
                                 background_depth=jnp.float32(1e-3), capacity=cap)

    def loss(vertices):
        s = dr.Scene(dr.Mesh(vertices=vertices, faces=mesh.faces), cam, scene.lights,
                     scene.material)
        return jnp.sum(dr.render(s, settings).rgb)

    compiled = jax.jit(jax.grad(loss)).lower(mesh.vertices).compile()
    mem = compiled.memory_analysis()
    peak = (mem.temp_size_in_bytes + mem.argument_size_in_bytes + mem.output_size_in_bytes)
    assert cap > 2_000_000  # a real, dense workload (millions of fragment slots)
    assert peak < 1 << 30, f"peak {peak / 2**20:.0f} MiB for {cap} slots"


@pytest.mark.parametrize("kwargs, message", [
    ({"sigma": -1.0}, r"RenderSettings\(sigma=\.\.\.\) must be > 0; got -1\.0"),
    ({"sigma": 0.0}, r"RenderSettings\(sigma=\.\.\.\) must be > 0; got 0\.0"),
    ({"sigma": float("inf")}, r"RenderSettings\(sigma=\.\.\.\) must be finite; got inf"),
    ({"gamma": float("nan")}, r"RenderSettings\(gamma=\.\.\.\) must be finite; got nan"),
    ({"gamma": -1e-4}, r"RenderSettings\(gamma=\.\.\.\) must be > 0"),
    ({"background": (0.0, -1.0, 0.0)}, r"RenderSettings\(background=\.\.\.\) must have every"),
    ({"background_depth": float("inf")}, r"RenderSettings\(background_depth=\.\.\.\) must be"),
])
def test_settings_reject_bad_values(kwargs, message):
    with pytest.raises(ValueError, match=message):
        dr.RenderSettings(**kwargs)


def test_settings_traced_sigma_is_not_checked():
    assert jax.jit(lambda s: dr.RenderSettings(sigma=s).sigma)(jnp.array(-1.0)) == -1.0


@pytest.mark.parametrize("shading", ["flat", "phong"])
def test_mirroring_model_renders_like_transform_mesh(shading):
    """det(model[:3, :3]) < 0: render flips the front-face test like `transform_mesh` flips the
    winding, so `render(model=M)` equals `render(transform_mesh(mesh, M))` (hard, culling on).
    It used to cull the outside and show the inside of the mirrored object."""
    mesh = dr.default_object()
    mesh = dr.Mesh(vertices=mesh.vertices.astype(jnp.float64), faces=mesh.faces,
                   colors=None if mesh.colors is None else mesh.colors.astype(jnp.float64))
    mirror = (tf.translate(jnp.array([0.1, 0.0, -0.2])) @ tf.rotation_from_rotvec(
        jnp.array([0.2, 0.6, -0.1])) @ tf.scale(jnp.array([-1.0, 1.0, 1.0])))
    cam = dr.Camera.look_at(jnp.array([2.0, 1.5, 2.5]), jnp.zeros(3), jnp.array([0.0, 1.0, 0.0]),
                            fov_y=40.0, width=W, height=H)
    lights = (dr.AmbientLight(intensity=0.2), dr.PointLight(position=(3.0, 4.0, 3.0)))
    settings = dr.RenderSettings(mode="hard", shading=shading, cull_backfaces=True,
                                 capacity=4096)
    direct = dr.render(dr.Scene(mesh, cam, lights, dr.Material(), mirror), settings)
    moved = dr.render(dr.Scene(dr.transform_mesh(mesh, mirror), cam, lights, dr.Material()),
                      settings)
    assert float(jnp.linalg.det(mirror[:3, :3])) < 0
    assert float(moved.alpha.sum()) > 0.2 * W * H
    np.testing.assert_array_equal(direct.face, moved.face)
    np.testing.assert_allclose(direct.rgb, moved.rgb, atol=1e-9)
    np.testing.assert_allclose(direct.normal, moved.normal, atol=1e-9)


def _big_scene(mesh, size):
    cam = dr.Camera.look_at(jnp.array([2.0, 1.5, 2.5]), jnp.zeros(3), jnp.array([0.0, 1.0, 0.0]),
                            fov_y=40.0, width=size, height=size)
    return dr.Scene(mesh, cam, (dr.AmbientLight(),), dr.Material())


def test_huge_image_is_refused_before_allocating():
    """8192x8192: the estimate (per-pixel buffers + planned slots) exceeds MEMORY_LIMIT."""
    scene = _big_scene(dr.cube(), 8192)
    with pytest.raises(ValueError, match=r"^render: image 8192x8192 needs an estimated "
                                         r"\d+\.\d GiB \(12 faces, hard mode, float32, \d+ "
                                         r"fragment slots\), over the limit of 8\.0 GiB"):
        dr.render(scene)


def test_int32_slot_overflow_is_a_clear_error():
    """1024x1024, 5120 faces, soft σ = 1 (every triangle's box is the whole image): more slots
    than int32 indices; planning used to go on to an OverflowError in the rasterizer."""
    scene = _big_scene(dr.icosphere(4), 1024)
    settings = dr.RenderSettings(mode="soft", sigma=1.0)
    message = (r"^render: image 1024x1024 needs 2\.\d+e\+09 fragment slots \(5120 faces, soft "
               r"mode, sigma=1\), more than the 2147483647 an int32 slot index can address")
    with pytest.raises(ValueError, match=message):
        dr.plan_capacity(scene, settings)
    with pytest.raises(ValueError, match=message):
        dr.render(scene, settings)
