"""Scenes of several parts (own material and model matrix each) and padded mesh batches.

The references are independent of the multi-part code path: the parts rendered one at a
time as one-part scenes and composited by depth (hard mode), the single renders where the
parts' soft footprints do not meet (soft mode), and the parts baked into one mesh with
`transform_mesh` (same material). Gradients: central finite differences in float64.
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

import diffrast as dr
from diffrast import transforms as tf

W, H = 40, 32
LIGHTS = (dr.AmbientLight(intensity=0.2), dr.PointLight((2.0, 3.0, 4.0)),
          dr.DirectionalLight((-1.0, 0.5, 1.0), intensity=0.5))
MATS = (dr.Material(color=(0.9, 0.2, 0.1), ka=0.2, kd=0.6, ks=0.5, shininess=20.0),
        dr.Material(color=(0.1, 0.3, 0.9), ka=0.1, kd=0.8, ks=0.2, shininess=50.0))


def _camera(eye=(0.3, 0.5, 5.0)):
    return dr.PerspectiveCamera(eye=eye, target=(0.0, 0.0, 0.0), width=W, height=H)


def _f64(mesh):
    return jax.tree_util.tree_map(
        lambda x: x.astype(jnp.float64) if jnp.issubdtype(x.dtype, jnp.floating) else x, mesh)


def _meshes():
    return _f64(dr.icosphere(2).with_vertex_normals()), _f64(dr.cube())


def _models(gap: float = 0.0):
    # The second part mirrored (negative scale): its winding must flip, per part.
    a = tf.translate(jnp.array([-0.8 - gap, 0.0, 0.0])) @ tf.scale(0.7)
    b = (tf.translate(jnp.array([0.7 + gap, 0.1, -0.5])) @ tf.rotate_y(0.5)
         @ tf.scale(jnp.array([0.5, 0.6, -0.5])))
    return a, b


@functools.lru_cache(maxsize=None)
def _settings(mode, shading, cull=True):
    return dr.RenderSettings(mode=mode, shading=shading, cull_backfaces=cull, sigma=2e-4,
                             gamma=1e-3, background=(0.1, 0.2, 0.3))


# Per-part materials are picked per face (flat), per vertex (Gouraud) or per fragment (Phong);
# culling off adds the two-sided flip. (Fewer combinations than all six: compile time.)
@pytest.mark.parametrize(("shading", "cull"), [("flat", True), ("gouraud", True),
                                               ("phong", True), ("phong", False)])
def test_hard_parts_are_the_nearest_of_the_parts_rendered_alone(shading, cull):
    meshes, models = _meshes(), _models()
    settings = _settings("hard", shading, cull)
    scene = dr.Scene.from_parts(meshes, _camera(), LIGHTS, MATS, models)
    out = dr.render(scene, settings)
    alone = [dr.render(dr.Scene(m, _camera(), LIGHTS, mat, M), settings)
             for m, mat, M in zip(meshes, MATS, models)]
    depth = [jnp.where(o.alpha > 0, o.depth, jnp.inf) for o in alone]
    first = depth[0] <= depth[1]
    for field in ("rgb", "normal"):
        ref = jnp.where(first[..., None], getattr(alone[0], field), getattr(alone[1], field))
        np.testing.assert_allclose(getattr(out, field), ref, atol=1e-12, err_msg=field)
    np.testing.assert_allclose(out.depth, jnp.where(first, alone[0].depth, alone[1].depth),
                               atol=1e-12)
    np.testing.assert_array_equal(out.alpha, jnp.maximum(alone[0].alpha, alone[1].alpha))
    f0 = meshes[0].num_faces
    face = jnp.where(first, alone[0].face, jnp.where(alone[1].face >= 0, alone[1].face + f0, -1))
    np.testing.assert_array_equal(out.face, face)
    # Both parts are visible, and both materials are used.
    assert int((out.face >= f0).sum()) > 20 and int(((out.face >= 0) & (out.face < f0)).sum()) > 20


def test_soft_parts_equal_the_parts_alone_where_their_footprints_do_not_meet():
    """Phong: the per-fragment material inside the soft aggregation's scan (flat and Gouraud
    pick theirs before blending, as in hard mode)."""
    meshes, models = _meshes(), _models(gap=0.6)
    settings = _settings("soft", "phong")
    scene = dr.Scene.from_parts(meshes, _camera(), LIGHTS, MATS, models)
    out = dr.render(scene, settings)
    alone = [dr.render(dr.Scene(m, _camera(), LIGHTS, mat, M), settings)
             for m, mat, M in zip(meshes, MATS, models)]
    reach = [np.asarray(o.alpha) > 0 for o in alone]  # exactly 0 beyond the cut-off
    assert not np.any(reach[0] & reach[1]) and reach[0].sum() > 50 and reach[1].sum() > 50
    for k in range(2):
        np.testing.assert_allclose(np.asarray(out.rgb)[reach[k]],
                                   np.asarray(alone[k].rgb)[reach[k]], atol=1e-12)
        np.testing.assert_allclose(np.asarray(out.alpha)[reach[k]],
                                   np.asarray(alone[k].alpha)[reach[k]], atol=1e-12)
    none = ~(reach[0] | reach[1])
    np.testing.assert_allclose(np.asarray(out.rgb)[none], np.broadcast_to([0.1, 0.2, 0.3],
                                                                          (none.sum(), 3)))


@pytest.mark.parametrize("mode", ["hard", "soft"])
def test_parts_with_one_material_equal_the_baked_mesh(mode):
    meshes, models = _meshes(), _models()
    settings = _settings(mode, "phong")
    scene = dr.Scene.from_parts(meshes, _camera(), LIGHTS, MATS[0], models)
    baked = dr.merge_meshes([dr.transform_mesh(m, M) for m, M in zip(meshes, models)])
    out = dr.render(scene, settings)
    ref = dr.render(dr.Scene(baked, _camera(), LIGHTS, MATS[0]), settings)
    for field in ("rgb", "alpha", "depth", "normal"):
        np.testing.assert_allclose(getattr(out, field), getattr(ref, field), atol=1e-10,
                                   err_msg=field)


def test_scene_graph_parts_take_the_nodes_materials():
    mats = {"wheel1": MATS[0], "wheel2": MATS[1]}
    frame = dr.Material(color=(0.8, 0.8, 0.2), ka=0.3, kd=0.5, ks=0.0, shininess=4.0)

    def with_materials(node):
        return dr.Node(node.name, node.transform, node.mesh,
                       [with_materials(c) for c in node.children], material=mats.get(node.name))

    root = with_materials(dr.bicycle(wheel_angle=0.3, frame_position=(0.0, -0.4, 0.0)))
    cam = dr.PerspectiveCamera(eye=(0.2, 0.6, 2.6), target=(0.0, 0.0, 0.0), width=W, height=H)
    scene = dr.Scene.from_graph(root, cam, LIGHTS, material=frame)
    worlds = dr.world_matrices(root)
    np.testing.assert_allclose(scene.model, jnp.stack([worlds[n] for n in
                                                       ("wheel1", "wheel2", "frame")]))
    np.testing.assert_allclose(scene.material.kd, [MATS[0].kd, MATS[1].kd, frame.kd])
    settings = _settings("hard", "phong")
    out = dr.render(scene, settings)
    # With one material everywhere it is the flattened graph (the lecture's bicycle).
    one = dr.Scene.from_graph(dr.bicycle(wheel_angle=0.3, frame_position=(0.0, -0.4, 0.0)),
                              cam, LIGHTS, material=frame)
    ref = dr.render(dr.Scene(dr.flatten(root), cam, LIGHTS, frame), settings)
    np.testing.assert_allclose(dr.render(one, settings).rgb, ref.rgb, atol=1e-10)
    differs = np.abs(np.asarray(out.rgb) - np.asarray(ref.rgb)).max(axis=-1) > 1e-3
    wheels = np.asarray(out.face) < 2 * root.children[0].mesh.num_faces
    assert differs.sum() > 10 and not np.any(differs & ~wheels & (np.asarray(out.face) >= 0))


def test_gbuffer_and_shade_use_each_parts_material():
    meshes, models = _meshes(), _models()
    scene = dr.Scene.from_parts(meshes, _camera(), LIGHTS, MATS, models)
    settings = _settings("hard", "phong")
    g = dr.gbuffer(scene, settings)
    out = dr.render(scene, settings)
    rgb = dr.shade(g, scene.material, scene.lights, settings.background)
    np.testing.assert_allclose(rgb, out.rgb, atol=1e-12)
    f0 = meshes[0].num_faces
    np.testing.assert_array_equal(g.part, jnp.where(out.face >= f0, 1, 0))


def test_part_gradients_match_finite_differences():
    """d image / d (part 2's translation, part 1's kd and colour), soft Phong, fwd and rev."""
    meshes = _meshes()
    settings = _settings("soft", "phong")
    weights = jax.random.uniform(jax.random.PRNGKey(0), (H, W, 3))

    def loss(t, kd, color):
        models = jnp.stack([_models()[0], tf.translate(t) @ _models()[1]])
        mats = [dr.Material(color=color, ka=0.2, kd=kd, ks=0.5, shininess=20.0), MATS[1]]
        scene = dr.Scene.from_parts(meshes, _camera(), LIGHTS, mats, models)
        out = dr.render(scene, dr.RenderSettings(mode="soft", shading="phong", sigma=2e-4,
                                                 gamma=1e-3, capacity=16384))
        return jnp.sum(out.rgb * weights) + jnp.sum(out.alpha)

    args = (jnp.array([0.05, -0.02, 0.1]), jnp.array(0.6), jnp.array([0.9, 0.2, 0.1]))
    assert dr.plan_capacity(dr.Scene.from_parts(meshes, _camera(), LIGHTS, MATS, _models()),
                            settings) <= 16384
    check_grads(loss, args, order=1, modes=("fwd", "rev"), atol=1e-6, rtol=1e-5, eps=1e-6)


# --------------------------------------------------------------------------- padded batches


@pytest.mark.parametrize("mode", ["hard", "soft"])
def test_padded_batch_under_vmap_equals_the_meshes_rendered_one_at_a_time(mode):
    meshes = [dr.icosphere(1), dr.torus(0.8, 0.3, 12, 6)]
    padded = dr.pad_meshes(meshes, num_faces=meshes[1].num_faces + 7)
    assert padded.vertices.shape == (2, max(m.num_vertices for m in meshes), 3)
    assert padded.faces.shape == (2, meshes[1].num_faces + 7, 3)
    cam = _camera((0.4, 0.9, 3.5))
    settings = _settings(mode, "phong")
    capacity = max(dr.plan_capacity(dr.Scene(m, cam, LIGHTS, MATS[0]), settings)
                   for m in meshes)
    fixed = dr.RenderSettings(mode=mode, shading="phong", sigma=2e-4, gamma=1e-3,
                              background=(0.1, 0.2, 0.3), capacity=capacity)
    batch = jax.vmap(lambda m, s=fixed: dr.render(dr.Scene(m, cam, LIGHTS, MATS[0]), s)
                     )(padded)
    for b, m in enumerate(meshes):
        one = dr.render(dr.Scene(m, cam, LIGHTS, MATS[0]), fixed)
        for field in ("rgb", "alpha", "depth", "normal"):
            np.testing.assert_allclose(getattr(batch, field)[b], getattr(one, field),
                                       atol=1e-12, err_msg=f"{mode} {field} {b}")
        np.testing.assert_array_equal(batch.face[b], one.face)
        assert float(one.alpha.sum()) > 50


def test_padding_adds_nothing_to_vertex_normals():
    m = dr.icosphere(1)
    padded = dr.pad_meshes([m, dr.cube()], num_vertices=m.num_vertices + 3)
    n = dr.vertex_normals(padded.vertices[0], padded.faces[0], "angle")
    np.testing.assert_allclose(n[:m.num_vertices], dr.vertex_normals(m.vertices, m.faces,
                                                                     "angle"), atol=1e-6)
    np.testing.assert_array_equal(n[m.num_vertices:], 0)


# --------------------------------------------------------------------------- bad input


def test_bad_parts_input_names_the_argument():
    a, b = _meshes()
    cam = _camera()
    stacked = dr.stack_materials(MATS)
    two = jnp.stack(_models())
    merged = dr.merge_meshes([a, b])
    with pytest.raises(ValueError, match=r"Scene\(parts=...\) must be an int array of shape"):
        dr.Scene(merged, cam, LIGHTS, stacked, two, parts=jnp.zeros(3, jnp.int32))
    with pytest.raises(ValueError, match=r"Scene\(parts=...\) must lie in \[0, 2\)"):
        dr.Scene(merged, cam, LIGHTS, stacked, two,
                 parts=jnp.full(merged.num_vertices, 2, jnp.int32))
    with pytest.raises(ValueError, match=r"shape \(K, 4, 4\)"):
        dr.Scene(merged, cam, LIGHTS, stacked, jnp.eye(4),
                 parts=jnp.zeros(merged.num_vertices, jnp.int32))
    with pytest.raises(ValueError, match=r"must be stacked with 2 parts"):
        dr.Scene(merged, cam, LIGHTS, MATS[0], two, parts=jnp.zeros(merged.num_vertices,
                                                                   jnp.int32))
    with pytest.raises(ValueError, match=r"is stacked \(one per part\)"):
        dr.Scene(merged, cam, LIGHTS, stacked)
    with pytest.raises(ValueError, match=r"several matrices need parts"):
        dr.Scene(merged, cam, LIGHTS, MATS[0], two)
    with pytest.raises(ValueError, match=r"one Material per mesh \(2\); got 3"):
        dr.Scene.from_parts([a, b], cam, LIGHTS, list(MATS) + [MATS[0]])
    with pytest.raises(ValueError, match=r"must hold 2 4x4 matrices"):
        dr.Scene.from_parts([a, b], cam, LIGHTS, MATS, [jnp.eye(4)])
    with pytest.raises(ValueError, match=r"parts \[1\] have colors and parts \[0\] do not"):
        coloured = dr.Mesh(b.vertices, b.faces, colors=jnp.ones_like(b.vertices))
        dr.Scene.from_parts([a, coloured], cam, LIGHTS, MATS)
    with pytest.raises(ValueError, match=r"one specular model"):
        dr.stack_materials([MATS[0], dr.Material(specular="phong")])
    with pytest.raises(TypeError, match=r"materials"):
        dr.stack_materials([MATS[0], "red"])
    with pytest.raises(ValueError, match=r"pad_meshes\(num_faces=...\) must be at least 320"):
        dr.pad_meshes([a, b], num_faces=12)
    with pytest.raises(ValueError, match=r"meshes \[0\] have no colors"):
        dr.pad_meshes([dr.Mesh(b.vertices, b.faces),
                       dr.Mesh(b.vertices, b.faces, colors=jnp.ones_like(b.vertices))])
    with pytest.raises(TypeError, match=r"Node\('x'\): `material` must be a diffrast.Material"):
        dr.Node("x", material=(1, 0, 0))
    with pytest.raises(ValueError, match=r"node 'wheel1' has no material"):
        dr.Scene.from_graph(dr.bicycle(), cam, LIGHTS)


# --------------------------------------------------------------------------- fitting parts


def test_rigid_on_a_stack_is_each_pose_in_turn():
    import fitting as ft

    models = jnp.stack(_models())
    stacked = ft.Rigid(models, name="model")
    singles = [ft.Rigid(m) for m in models]
    u = jnp.asarray(np.random.default_rng(3).standard_normal(12) * 0.3)
    assert stacked.size == 12
    np.testing.assert_allclose(stacked(u), jnp.stack([singles[0](u[:6]), singles[1](u[6:])]),
                               atol=1e-14)
    np.testing.assert_allclose(stacked.inverse(stacked(u)), u, atol=1e-10)
    np.testing.assert_allclose(stacked.user_vector(stacked(u)), jnp.concatenate(
        [singles[0].user_vector(singles[0](u[:6])), singles[1].user_vector(singles[1](u[6:]))]),
        atol=1e-12)
    assert stacked.labels("model")[6] == "model[1].translation[0]"
    assert stacked.twist_names("model")[3] == "model[0].translation"
    check_grads(stacked, (u,), order=1, modes=("fwd", "rev"), atol=1e-7, rtol=1e-7, eps=1e-6)
    half = ft.Rigid(models, "translation")
    assert half.size == 6 and half.labels("m")[-1] == "m[1].rotation_vector_deg[2]"


@pytest.mark.slow  # an end-to-end fit (~40 s)
@pytest.mark.filterwarnings("ignore:the residuals are far from independent")
def test_fit_recovers_the_pose_of_every_part():
    """Two cubes moved by different small rigid motions (up to 0.08 rad and 0.08 units);
    one LM fit of `model[K 4 4]` on SE(3), one pose per part, recovers both from the image.

    Not to machine precision: SoftRas' colour jumps where a far pair enters a pixel's
    candidates (its weight dwarfs the background's at γ = 1e-3), so LM stops on a plateau
    close to the truth; the bound is 4x below the start error.
    """
    import fitting as ft

    cube = _meshes()[1]
    cam = dr.PerspectiveCamera(eye=(0.3, 0.5, 3.2), target=(0.0, 0.0, 0.0), width=64,
                               height=48)
    models = jnp.stack([
        tf.translate(jnp.array([-0.6, 0.0, 0.0])) @ tf.rotate_y(-0.6) @ tf.rotate_z(0.4)
        @ tf.scale(0.6),
        tf.translate(jnp.array([0.6, 0.0, 0.0])) @ tf.rotate_y(0.5) @ tf.rotate_x(0.3)
        @ tf.scale(0.6)])
    u = jnp.array([0.05, -0.08, 0.04, 0.06, -0.05, 0.03, -0.06, 0.05, 0.08, -0.05, 0.04, 0.06])
    truth = ft.Rigid(models)(u)
    settings = dr.RenderSettings(mode="soft", shading="phong", sigma=2e-4, gamma=1e-3)
    target = dr.render(dr.Scene.from_parts([cube, cube], cam, LIGHTS, MATS, truth), settings)
    start = dr.Scene.from_parts([cube, cube], cam, LIGHTS, MATS, models)
    result = ft.fit(start, [np.asarray(target.rgb)], ft.Free(lambda s: s.model, ft.Rigid),
                    settings=settings, steps=30, progress=False)
    error = np.abs(np.asarray(ft.Rigid(models).inverse(result.scene.model)) - np.asarray(u))
    assert error[:6].max() < 0.02 and error[6:].max() < 0.02, error
    assert result.losses[-1] < result.losses[0] / 5
    assert "model[1].rotation_vector_deg[2]" in result.values()


def test_vmap_over_part_poses_equals_one_at_a_time():
    """A batch of articulations (every part's matrix varies) with one mesh, under vmap."""
    meshes, (a, b) = _meshes(), _models()
    angles = jnp.array([0.0, 0.4, -0.7])

    def one(angle):
        models = jnp.stack([tf.rotate_z(angle) @ a,
                            tf.translate(jnp.array([0.0, angle, 0.0])) @ b])
        return dr.render(dr.Scene.from_parts(meshes, _camera(), LIGHTS, MATS, models),
                         dr.RenderSettings(shading="phong", capacity=4096,
                                           background=(0.1, 0.2, 0.3))).rgb

    batch = jax.vmap(one)(angles)
    for i, angle in enumerate(angles):
        np.testing.assert_allclose(batch[i], one(angle), atol=1e-12)
    assert float(jnp.abs(batch[1] - batch[0]).max()) > 0.1
