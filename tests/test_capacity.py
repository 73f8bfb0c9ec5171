"""Never silently wrong: a fragment-slot overflow raises (or flags) under every transformation.

The fragment capacity is the renderer's only static buffer size that depends on the scene
(near-plane clipping has a fixed two slots per face). Each test forces an overflow: eagerly
(the planned capacity never overflows), under `jit` (the traced default capacity is too small
for this scene), under `vmap` (one item of the batch overflows) and under `grad`, and checks
that the result is an error naming `plan_capacity`, never an incomplete image. Hard output is
deterministic from run to run.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import diffrast as dr

SIZE = 16


def _stack_of_quads(n, z0=0.0):
    """`n` screen-filling quads one behind the other: needs ≈ 2n·P slots, far above 4P + 2T."""
    verts, faces = [], []
    for i in range(n):
        z = z0 - 0.01 * i
        base = len(verts)
        verts += [[-3, -3, z], [3, -3, z], [3, 3, z], [-3, 3, z]]
        faces += [[base, base + 1, base + 2], [base, base + 2, base + 3]]
    return dr.Mesh(vertices=jnp.asarray(verts, float), faces=jnp.asarray(faces))


def _scene(mesh, eye_z=3.0):
    cam = dr.Camera.look_at(jnp.array([0.0, 0.0, eye_z]), jnp.zeros(3), width=SIZE,
                            height=SIZE)
    return dr.Scene(mesh, cam, (dr.AmbientLight(intensity=1.0),), dr.Material())


MESH = _stack_of_quads(12)
ERROR = "plan_capacity"


def test_planned_capacity_never_overflows_and_is_complete():
    scene = _scene(MESH)
    out = dr.render(scene, dr.RenderSettings(mode="hard"))
    assert not bool(out.overflow)
    assert float(out.alpha.min()) == 1.0  # the quads cover every pixel
    assert float(out.fragments_needed) > 4 * SIZE * SIZE + 2 * 2 * MESH.faces.shape[0]


def test_overflow_under_jit_raises(raising_checks):
    @jax.jit
    def f(vertices):
        mesh = dr.Mesh(vertices=vertices, faces=MESH.faces)
        return dr.render(_scene(mesh), dr.RenderSettings(mode="hard")).rgb  # traced default

    with pytest.raises(Exception, match=ERROR):
        f(MESH.vertices).block_until_ready()


def test_overflow_under_vmap_raises_when_any_item_overflows(raising_checks):
    # Planned for a far camera (the stack covers few pixels), then rendered in a batch whose
    # second camera is close (the stack fills the image).
    settings = dr.RenderSettings(
        mode="hard", capacity=dr.plan_capacity(_scene(MESH, eye_z=30.0),
                                               dr.RenderSettings(mode="hard")))

    def f(eye_z):
        cam = dr.Camera.look_at(jnp.stack([0.0, 0.0, eye_z]), jnp.zeros(3), width=SIZE,
                                height=SIZE)
        scene = dr.Scene(MESH, cam, (dr.AmbientLight(intensity=1.0),), dr.Material())
        return dr.render(scene, settings).rgb

    batched = jax.vmap(f)
    fine = batched(jnp.array([30.0, 31.0]))
    assert np.all(np.isfinite(np.asarray(fine))) and float(fine.max()) > 0
    with pytest.raises(Exception, match=ERROR):
        batched(jnp.array([30.0, 3.0])).block_until_ready()


def test_overflow_under_grad_raises_and_flag_mode_reports_it(raising_checks):
    settings = dr.RenderSettings(mode="soft", capacity=1024)

    def loss(vertices):
        mesh = dr.Mesh(vertices=vertices, faces=MESH.faces)
        return dr.render(_scene(mesh), settings).alpha.sum()

    with pytest.raises(Exception, match=ERROR):
        jax.block_until_ready(jax.grad(loss)(MESH.vertices))
    with pytest.raises(Exception, match=ERROR):
        tangent = jnp.ones_like(MESH.vertices)
        jax.block_until_ready(jax.jvp(loss, (MESH.vertices,), (tangent,)))
    flagged = dr.RenderSettings(mode="soft", capacity=1024, on_overflow="flag")
    out = dr.render(_scene(MESH), flagged)
    assert bool(out.overflow)
    assert float(out.fragments_needed) > 1024


def test_hard_output_is_deterministic_run_to_run():
    mesh = dr.default_object()
    cam = dr.Camera.look_at(jnp.array([0.7, 0.4, 2.6]), jnp.zeros(3), width=48, height=40)
    scene = dr.Scene(mesh, cam, (dr.AmbientLight(intensity=0.2),
                                 dr.PointLight(position=(2.0, 2.0, 2.0))), dr.Material())
    runs = [dr.render(scene, dr.RenderSettings(mode="hard")) for _ in range(3)]
    for out in runs[1:]:
        for a, b in [(out.rgb, runs[0].rgb), (out.face, runs[0].face),
                     (out.depth, runs[0].depth)]:
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
