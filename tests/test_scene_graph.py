"""diffrast.scene_graph: node transforms, world matrices, flattening, the lecture's bicycle."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import unchecked
from jax.test_util import check_grads
from scipy.spatial.transform import Rotation

from diffrast.scene_graph import Node, NodeTransform, bicycle, flatten, world_matrices


def close(a, b, atol=1e-12):
    np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=0, atol=atol)


def tr(t):
    M = np.eye(4)
    M[:3, 3] = t
    return M


def rot(rotvec):
    M = np.eye(4)
    M[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    return M


def rz(theta):
    return rot([0.0, 0.0, theta])


def tiny_mesh(offset=0.0):
    """One tetrahedron with unit normals and colours (no dependency on diffrast.primitives)."""
    from diffrast.mesh import Mesh

    v = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]]) + offset
    f = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]], dtype=np.int32)
    n = v - v.mean(axis=0)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    return Mesh(vertices=jnp.asarray(v), faces=jnp.asarray(f), normals=jnp.asarray(n),
                colors=jnp.full((4, 3), 0.5))


PARAMS = dict(
    translation=np.array([1.0, -2.0, 0.5]),
    rotation=np.array([0.3, -0.8, 0.4]),
    scale=np.array([2.0, 0.5, 1.5]),
    pivot=np.array([0.2, 0.7, -1.0]),
)


def reference_matrix(translation, rotation, scale, pivot):
    return tr(translation) @ tr(pivot) @ rot(rotation) @ np.diag([*scale, 1.0]) @ tr(-pivot)


# ------------------------------------------------------------------ NodeTransform


def test_node_transform_matrix_matches_numpy():
    close(NodeTransform(**PARAMS).matrix(), reference_matrix(**PARAMS))
    close(NodeTransform().matrix(), np.eye(4))
    close(NodeTransform(scale=3.0).matrix(), np.diag([3.0, 3.0, 3.0, 1.0]))


def test_node_transform_keeps_the_pivot_fixed():
    p = PARAMS["pivot"]
    nt = NodeTransform(rotation=PARAMS["rotation"], scale=PARAMS["scale"], pivot=p)
    M = np.asarray(nt.matrix())
    close(M @ np.append(p, 1.0), np.append(p, 1.0))


def test_node_transform_gradients_in_every_parameter():
    args = tuple(jnp.asarray(PARAMS[k]) for k in ("translation", "rotation", "scale", "pivot"))
    check_grads(lambda *a: NodeTransform(*a).matrix(), args, order=1, modes=("fwd", "rev"))


def test_node_transform_validation_and_dtype():
    with pytest.raises(ValueError, match="`pivot`"):
        NodeTransform(pivot=[1.0, 2.0])
    with pytest.raises(ValueError, match="`scale`"), unchecked():
        NodeTransform(scale=np.ones(4))
    nt = NodeTransform(translation=np.ones(3, np.float32))
    assert nt.rotation.dtype == jnp.float32 and nt.matrix().dtype == jnp.float32
    assert NodeTransform().matrix().dtype == jnp.result_type(float)


# ------------------------------------------------------------------ Node and world matrices


def test_world_matrices_compose_parent_times_local():
    a, b, c = (NodeTransform(translation=np.array(t), rotation=np.array(r))
               for t, r in (([1.0, 0, 0], [0, 0, 0.5]), ([0, 2.0, 0], [0.3, 0, 0]),
                            ([0, 0, 3.0], [0, 0.2, 0])))
    root = Node("a", a, children=(Node("b", b, children=[Node("c", c)]), Node("d")))
    W = world_matrices(root)
    assert list(W) == ["a", "b", "c", "d"]  # depth first, parents before children
    A, B, C = (np.asarray(x.matrix()) for x in (a, b, c))
    close(W["a"], A)
    close(W["b"], A @ B)
    close(W["c"], A @ B @ C)
    close(W["d"], A)
    P = tr([0.0, 0.0, -5.0])
    close(world_matrices(root, P)["c"], P @ A @ B @ C)


def test_node_validation():
    with pytest.raises(ValueError, match="`name`"):
        Node("")
    with pytest.raises(TypeError, match="`transform`"), unchecked():
        Node("x", transform=np.eye(4))
    with pytest.raises(TypeError, match=r"`children\[0\]`"):
        Node("x", children=["y"])
    with pytest.raises(TypeError, match="`mesh`"):
        Node("x", mesh=np.zeros((3, 3)))
    with pytest.raises(ValueError, match="'twin'"):
        world_matrices(Node("root", children=(Node("twin"), Node("twin"))))


def test_flatten_transforms_and_merges_meshes():
    M1 = NodeTransform(translation=np.array([1.0, 0, 0]), rotation=np.array([0, 0, 0.7]),
                       scale=np.array([2.0, 1.0, 0.5]))
    child = Node("child", NodeTransform(translation=np.array([0, 3.0, 0])), tiny_mesh(1.0))
    root = Node("root", M1, tiny_mesh(), (child,))
    W = world_matrices(root)
    mesh = flatten(root)
    assert mesh.vertices.shape == (8, 3) and mesh.faces.shape == (8, 3)
    parts = [(W["root"], tiny_mesh()), (W["child"], tiny_mesh(1.0))]
    for k, (M, m) in enumerate(parts):
        M = np.asarray(M)
        v = np.asarray(m.vertices)
        close(mesh.vertices[4 * k:4 * k + 4], v @ M[:3, :3].T + M[:3, 3])
        n = np.asarray(m.normals) @ np.linalg.inv(M[:3, :3])  # (A⁻ᵀ n)ᵀ = nᵀ A⁻¹
        close(mesh.normals[4 * k:4 * k + 4], n / np.linalg.norm(n, axis=1, keepdims=True))
        close(mesh.faces[4 * k:4 * k + 4], np.asarray(m.faces) + 4 * k)
    assert mesh.colors.shape == (8, 3)
    with pytest.raises(ValueError, match="no node"):
        flatten(Node("empty"))


# ------------------------------------------------------------------ the lecture's bicycle

R_WHEEL, BASE = 0.35, 1.05
C1, C2 = np.array([-BASE / 2, R_WHEEL, 0.0]), np.array([BASE / 2, R_WHEEL, 0.0])


def small_bike(angle, position):
    return bicycle(angle, position, wheel_radius=R_WHEEL, wheel_base=BASE,
                   wheel_mesh=tiny_mesh(-0.25), frame_mesh=tiny_mesh())


def test_bicycle_world_matrices_are_the_lecture_products():
    angle, d = 0.8, np.array([2.0, 0.0, -3.0])
    root = small_bike(angle, d)
    assert [n.name for n in root.children] == ["wheel1", "wheel2", "frame"]
    W = world_matrices(root)
    Td = tr(d)
    close(W["bike"], Td)
    close(W["wheel1"], Td @ tr(C1) @ rz(angle) @ tr(-C1))
    close(W["wheel2"], Td @ tr(C2) @ rz(angle) @ tr(-C2))
    close(W["frame"], Td)
    for c, name in ((C1, "wheel1"), (C2, "wheel2")):  # each hub only moves with the bike
        close(np.asarray(W[name]) @ np.append(c, 1.0), np.append(c + d, 1.0))


def test_bicycle_is_differentiable_in_wheel_angle_and_frame_position():
    def matrices(angle, position):
        W = world_matrices(small_bike(angle, position))
        return jnp.stack([W["wheel1"], W["wheel2"], W["frame"]])

    args = (jnp.asarray(0.4), jnp.asarray([0.5, 0.0, -1.0]))
    check_grads(jax.jit(matrices), args, order=1, modes=("fwd", "rev"))
    d_angle = np.asarray(jax.jacfwd(matrices)(*args))
    s, c = np.sin(0.4), np.cos(0.4)
    d_rz = np.zeros((4, 4))
    d_rz[:2, :2] = [[-s, -c], [c, -s]]
    close(d_angle[0], tr(args[1]) @ tr(C1) @ d_rz @ tr(-C1))
    close(d_angle[2], np.zeros((4, 4)))  # the frame does not depend on the wheel angle


def test_bicycle_under_jit_and_vmap():
    angles = jnp.linspace(0.0, 2.0, 3)
    f = jax.jit(jax.vmap(lambda a: world_matrices(small_bike(a, jnp.zeros(3)))["wheel2"]))
    Ws = f(angles)
    for W, a in zip(np.asarray(Ws), np.asarray(angles)):
        close(W, tr(C2) @ rz(a) @ tr(-C2))


def test_default_bicycle_meshes_and_flatten():
    root = bicycle(0.5, (0.0, 0.0, 1.0))
    W = world_matrices(root)
    mesh = flatten(root)
    parts = [root.children[0].mesh, root.children[1].mesh, root.children[2].mesh]
    assert mesh.num_vertices == sum(p.num_vertices for p in parts)
    assert mesh.colors is not None and mesh.normals is not None
    # Wheels are centred on their hubs, in the xy plane (axle along z), and touch the ground.
    for name, c, part in (("wheel1", C1, parts[0]), ("wheel2", C2, parts[1])):
        v = np.asarray(part.vertices)
        close(v.mean(axis=0), c, atol=1e-6)
        assert abs(v[:, 1].min()) < 0.05
        world = v @ np.asarray(W[name])[:3, :3].T + np.asarray(W[name])[:3, 3]
        close(world.mean(axis=0), c + [0.0, 0.0, 1.0], atol=1e-6)
    assert np.all(np.isfinite(np.asarray(mesh.vertices)))
