"""Tests for diffrast.mesh: the Mesh container, normals, areas, merging, transforming."""

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import unchecked
from jax.test_util import check_grads

from diffrast.mesh import (
    Mesh,
    face_areas,
    face_normals,
    merge_meshes,
    transform_mesh,
    vertex_normals,
)
from diffrast.primitives import cube, icosphere


def _random_mesh(seed=0):
    """A perturbed level-1 icosphere (162 faces would be slow in loops; 80 faces, 42 vertices)."""
    rng = np.random.default_rng(seed)
    sphere = icosphere(1, dtype=jnp.float64)
    v = np.asarray(sphere.vertices) + 0.1 * rng.normal(size=sphere.vertices.shape)
    return v, np.asarray(sphere.faces)


def _np_face_cross(v, f):
    out = []
    for a, b, c in f:
        e1, e2 = v[b] - v[a], v[c] - v[b]  # the lecture's e1 = v2 − v1, e2 = v3 − v2
        out.append(np.cross(e1, e2))
    return np.array(out)


def _np_angles(v, f):
    angles = np.zeros(f.shape)
    for i, face in enumerate(f):
        for k in range(3):
            p, q, r = v[face[k]], v[face[(k + 1) % 3]], v[face[(k + 2) % 3]]
            a, b = q - p, r - p
            angles[i, k] = np.arccos(np.dot(a, b) / np.linalg.norm(a) / np.linalg.norm(b))
    return angles


def _np_vertex_normals(v, f, weights):
    """Naive loop: for each vertex, sum the weighted unit normals of the faces that use it."""
    cross = _np_face_cross(v, f)
    unit = cross / np.linalg.norm(cross, axis=1, keepdims=True)
    out = np.zeros_like(v)
    for vi in range(len(v)):
        total = np.zeros(3)
        for fi, face in enumerate(f):
            for k in range(3):
                if face[k] == vi:
                    total += weights(fi, k) * unit[fi]
        out[vi] = total / np.linalg.norm(total)
    return out


# --------------------------------------------------------------------------- normals and areas


def test_face_normals_match_numpy_cross_product():
    v, f = _random_mesh()
    cross = _np_face_cross(v, f)
    expected = cross / np.linalg.norm(cross, axis=1, keepdims=True)
    got = face_normals(jnp.asarray(v), jnp.asarray(f))
    np.testing.assert_allclose(got, expected, atol=1e-12)
    assert got.dtype == jnp.float64


def test_face_normal_of_ccw_triangle_points_towards_viewer():
    v = jnp.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    np.testing.assert_allclose(face_normals(v, jnp.array([[0, 1, 2]])), [[0, 0, 1]])
    np.testing.assert_allclose(face_normals(v, jnp.array([[0, 2, 1]])), [[0, 0, -1]])


def test_face_areas_match_numpy():
    v, f = _random_mesh(1)
    expected = 0.5 * np.linalg.norm(_np_face_cross(v, f), axis=1)
    np.testing.assert_allclose(face_areas(jnp.asarray(v), jnp.asarray(f)), expected, atol=1e-12)
    np.testing.assert_allclose(face_areas(cube(2.0).vertices, cube(2.0).faces), 2.0, rtol=1e-6)


def test_vertex_normals_uniform_is_the_lecture_rule():
    v, f = _random_mesh(2)
    expected = _np_vertex_normals(v, f, lambda fi, k: 1.0)
    got = vertex_normals(jnp.asarray(v), jnp.asarray(f))  # uniform is the default
    np.testing.assert_allclose(got, expected, atol=1e-12)


def test_vertex_normals_area_weighting():
    v, f = _random_mesh(3)
    areas = 0.5 * np.linalg.norm(_np_face_cross(v, f), axis=1)
    expected = _np_vertex_normals(v, f, lambda fi, k: areas[fi])
    got = vertex_normals(jnp.asarray(v), jnp.asarray(f), weighting="area")
    np.testing.assert_allclose(got, expected, atol=1e-12)


def test_vertex_normals_angle_weighting():
    v, f = _random_mesh(4)
    angles = _np_angles(v, f)
    np.testing.assert_allclose(angles.sum(axis=1), np.pi, atol=1e-12)
    expected = _np_vertex_normals(v, f, lambda fi, k: angles[fi, k])
    got = vertex_normals(jnp.asarray(v), jnp.asarray(f), weighting="angle")
    np.testing.assert_allclose(got, expected, atol=1e-12)


def test_vertex_normals_rejects_unknown_weighting():
    v, f = _random_mesh()
    with pytest.raises(ValueError, match="weighting"), unchecked():
        vertex_normals(jnp.asarray(v), jnp.asarray(f), weighting="cotangent")


def test_zero_area_faces_give_zero_normal_and_finite_gradient():
    # a good triangle, a collinear one, a fully collapsed one, and an isolated vertex (index 9)
    v = jnp.array(
        [[0.0, 0, 0], [1, 0, 0], [0, 1, 0]]
        + [[0.0, 0, 0], [1, 0, 0], [2, 0, 0]]
        + [[0.5, 0.5, 0.5]] * 3
        + [[3.0, 3, 3]]
    )
    f = jnp.array([[0, 1, 2], [3, 4, 5], [6, 7, 8]])
    n = np.asarray(face_normals(v, f))
    np.testing.assert_allclose(n[0], [0, 0, 1])
    np.testing.assert_array_equal(n[1:], 0.0)
    np.testing.assert_array_equal(np.asarray(face_areas(v, f))[1:], 0.0)
    weightings = ("uniform", "area", "angle")
    for weighting in weightings:
        vn = np.asarray(vertex_normals(v, f, weighting))
        assert np.all(np.isfinite(vn))
        np.testing.assert_allclose(vn[:3], [[0, 0, 1]] * 3)
        np.testing.assert_array_equal(vn[3:], 0.0)  # degenerate-only and isolated vertices

    def each_term(x):
        terms = [face_normals(x, f).sum(), face_areas(x, f).sum()]
        return jnp.stack(terms + [vertex_normals(x, f, w).sum() for w in weightings])

    jacobian = np.asarray(jax.jit(jax.jacrev(each_term))(v))  # one gradient per function
    assert np.all(np.isfinite(jacobian)), jacobian


def test_normal_gradients_match_finite_differences():
    v, f = _random_mesh(5)
    f = jnp.asarray(f)

    @jax.jit
    def everything(x):
        return (
            face_normals(x, f),
            face_areas(x, f),
            vertex_normals(x, f, "uniform"),
            vertex_normals(x, f, "area"),
            vertex_normals(x, f, "angle"),
        )

    check_grads(everything, (jnp.asarray(v),), order=1, modes=("fwd", "rev"))


def test_normals_follow_input_dtype():
    sphere = icosphere(1)  # float32
    assert face_normals(sphere.vertices, sphere.faces).dtype == jnp.float32
    assert vertex_normals(sphere.vertices, sphere.faces, "angle").dtype == jnp.float32
    assert face_areas(sphere.vertices, sphere.faces).dtype == jnp.float32


# --------------------------------------------------------------------------- the Mesh container

TRI_V = [[0.0, 0, 0], [1, 0, 0], [0, 1, 0]]


def test_mesh_converts_lists_and_numpy():
    m = Mesh(TRI_V, [[0, 1, 2]])
    assert m.vertices.dtype == jnp.float32 and m.faces.dtype == jnp.int32
    assert (m.num_vertices, m.num_faces) == (3, 1)
    m64 = Mesh(np.array(TRI_V), np.array([[0, 1, 2]], dtype=np.int64))
    assert m64.vertices.dtype == jnp.float64  # x64 is on in the tests
    assert m64.faces.dtype == jnp.int32
    m_int = Mesh(np.array(TRI_V, dtype=np.int64), [[0, 1, 2]])
    assert m_int.vertices.dtype == jnp.float32
    empty = Mesh(TRI_V, np.zeros((0, 3), dtype=np.int32))
    assert empty.num_faces == 0


BAD_MESHES = {
    "vertices 2d": (dict(vertices=np.zeros((3, 2)), faces=[[0, 1, 2]]), ValueError,
                    r"Mesh\(vertices=\.\.\.\).*\(V, 3\); got float64\[3,2\]"),
    "faces float": (dict(vertices=TRI_V, faces=np.zeros((12, 3), np.float32)), TypeError,
                    r"Mesh\(faces=\.\.\.\) must be an integer array of shape \(F, 3\); "
                    r"got float32\[12,3\]"),
    "faces shape": (dict(vertices=TRI_V, faces=[0, 1, 2]), ValueError,
                    r"Mesh\(faces=\.\.\.\).*got int32\[3\]"),
    "faces range": (dict(vertices=TRI_V, faces=[[0, 1, 3]]), ValueError,
                    r"indices must lie in \[0, 3\).*\[0, 3\]"),
    "faces negative": (dict(vertices=TRI_V, faces=[[0, -1, 2]]), ValueError, r"\[0, V\)"),
    "colors uint8": (dict(vertices=TRI_V, faces=[[0, 1, 2]], colors=np.zeros((3, 3), np.uint8)),
                     TypeError, r"Mesh\(colors=\.\.\.\).*\[0, 1\].*uint8\[3,3\]"),
    "normals count": (dict(vertices=TRI_V, faces=[[0, 1, 2]], normals=np.zeros((4, 3))),
                      ValueError, r"Mesh\(normals=\.\.\.\) must have shape \(3, 3\)"),
    "uvs width": (dict(vertices=TRI_V, faces=[[0, 1, 2]], uvs=np.zeros((3, 3))), ValueError,
                  r"Mesh\(uvs=\.\.\.\) must have shape \(3, 2\)"),
    "texture no uvs": (dict(vertices=TRI_V, faces=[[0, 1, 2]], texture=np.zeros((4, 4, 3))),
                       ValueError, r"texture.*needs uvs"),
    "texture rgba": (dict(vertices=TRI_V, faces=[[0, 1, 2]], uvs=np.zeros((3, 2)),
                          texture=np.zeros((4, 4, 4))), ValueError, r"\(Ht, Wt, 3\)"),
    "vertices nan": (dict(vertices=[[0.0, 0.0, 0.0], [1.0, float("nan"), 0.0], [0.0, 1.0, 0.0]],
                          faces=[[0, 1, 2]]), ValueError,
                     r"Mesh\(vertices=\.\.\.\) must be finite; got NaN/inf at 1 vertex, the "
                     r"first at vertex 1: \[1\.0, nan, 0\.0\]"),
    "vertices inf": (dict(vertices=[[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, float("inf"), 0.0]],
                          faces=[[0, 1, 2]]), ValueError,
                     r"Mesh\(vertices=\.\.\.\) must be finite.*vertex 2: \[0\.0, inf, 0\.0\]"),
    "normals nan": (dict(vertices=TRI_V, faces=[[0, 1, 2]], normals=np.full((3, 3), np.nan)),
                    ValueError, r"Mesh\(normals=\.\.\.\) must be finite; got NaN/inf at 3 "
                                r"vertices"),
    "colors inf": (dict(vertices=TRI_V, faces=[[0, 1, 2]],
                        colors=np.array([[0.0, 0, 0], [np.inf, 0, 0], [0, 0, 0]])), ValueError,
                   r"Mesh\(colors=\.\.\.\) must be finite"),
    "texture nan": (dict(vertices=TRI_V, faces=[[0, 1, 2]], uvs=np.zeros((3, 2)),
                         texture=np.where(np.arange(48).reshape(4, 4, 3) == 40, np.nan, 0.0)),
                    ValueError, r"Mesh\(texture=\.\.\.\) must be finite.*texture row 3"),
}  # fmt: skip


def test_mesh_with_no_faces_is_a_mesh_but_not_a_scene():
    """`faces=[]` means no faces (it used to fail as shape (0,)); a Scene refuses it with a
    clear message instead of an internal gather error at render time."""
    import diffrast as dr

    empty = Mesh(TRI_V, [])
    assert empty.faces.shape == (0, 3)
    cam = dr.Camera.look_at(jnp.array([0.0, 0.0, 3.0]), jnp.zeros(3), jnp.array([0.0, 1.0, 0.0]),
                            fov_y=40.0, width=8, height=8)
    with pytest.raises(ValueError, match=r"Scene\(mesh=\.\.\.\) has no faces; a scene needs "
                                         r"at least one triangle"):
        dr.Scene(empty, cam, (dr.AmbientLight(),), dr.Material())


def test_traced_vertices_are_not_checked_for_finiteness():
    f = jax.jit(lambda v: Mesh(v, [[0, 1, 2]]).vertices.sum())
    assert np.isnan(f(jnp.array([[np.nan, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])))


@pytest.mark.parametrize("case", BAD_MESHES)
def test_mesh_validation_errors_name_the_field(case):
    kwargs, error, pattern = BAD_MESHES[case]
    with pytest.raises(error, match=pattern):
        Mesh(**kwargs)


def test_mesh_is_a_pytree_under_jit_vmap_grad():
    sphere = icosphere(1, dtype=jnp.float64)
    same = jax.jit(lambda m: m)(sphere)
    np.testing.assert_array_equal(same.vertices, sphere.vertices)
    assert same.normals is not None and same.colors is None

    # constructing inside jit from traced faces skips the (concrete-only) range check
    built = jax.jit(lambda v, f: Mesh(v, f).with_vertex_normals())(sphere.vertices, sphere.faces)
    np.testing.assert_allclose(built.normals, sphere.normals, atol=1e-12)

    scales = jnp.array([1.0, 2.0, 3.0])
    areas = jax.vmap(
        lambda s: face_areas(Mesh(s * sphere.vertices, sphere.faces).vertices, sphere.faces).sum()
    )(scales)
    np.testing.assert_allclose(areas / areas[0], scales**2, rtol=1e-12)

    def loss(m):
        m = m.with_vertex_normals("area")
        return jnp.sum(m.normals[:, 2] * m.vertices[:, 2])

    grads = eqx.filter_grad(loss)(sphere)
    assert isinstance(grads, Mesh) and np.all(np.isfinite(grads.vertices))


def test_with_vertex_normals_matches_function():
    v, f = _random_mesh(7)
    m = Mesh(v, f)
    assert m.normals is None
    for w in ("uniform", "area", "angle"):
        np.testing.assert_allclose(m.with_vertex_normals(w).normals, vertex_normals(v, f, w))


# --------------------------------------------------------------------------- merge and transform


def _tri(offset, colors=None, normals=None):
    return Mesh(np.array(TRI_V) + offset, [[0, 1, 2]], colors=colors, normals=normals)


def test_merge_meshes_offsets_faces_and_keeps_common_attributes():
    red, blue = np.tile([1.0, 0, 0], (3, 1)), np.tile([0, 0, 1.0], (3, 1))
    up = np.tile([0, 0, 1.0], (3, 1))
    merged = merge_meshes([_tri(0, red, up), _tri(5, blue, up), _tri(9, red, up)])
    assert (merged.num_vertices, merged.num_faces) == (9, 3)
    np.testing.assert_array_equal(merged.faces, [[0, 1, 2], [3, 4, 5], [6, 7, 8]])
    np.testing.assert_allclose(merged.vertices[3:6], np.array(TRI_V) + 5)
    np.testing.assert_allclose(merged.colors[3:6], blue)
    np.testing.assert_allclose(merged.normals, np.tile([0, 0, 1.0], (9, 1)))


def test_merge_meshes_colour_policy():
    red = np.tile([1.0, 0, 0], (3, 1))
    partial = [_tri(0, red), _tri(5)]
    dropped = merge_meshes(partial)
    assert dropped.colors is None and dropped.normals is None
    filled = merge_meshes(partial, fill_color=(0.2, 0.4, 0.6))
    grey = np.tile([0.2, 0.4, 0.6], (3, 1))
    np.testing.assert_allclose(filled.colors, np.concatenate([red, grey]))
    with pytest.raises(ValueError, match="at least one"):
        merge_meshes([])


def test_merge_meshes_texture_only_when_shared():
    texture = jnp.ones((2, 2, 3)) * 0.5
    uvs = jnp.zeros((3, 2))
    a = dataclasses.replace(_tri(0), uvs=uvs, texture=texture)
    b = dataclasses.replace(_tri(1), uvs=uvs, texture=texture)
    c = dataclasses.replace(_tri(2), uvs=uvs, texture=jnp.zeros((2, 2, 3)))
    shared = merge_meshes([a, b])
    assert shared.texture is texture and shared.uvs.shape == (6, 2)
    mixed = merge_meshes([a, c])
    assert mixed.texture is None and mixed.uvs is None


def test_transform_mesh_maps_vertices_and_normals_by_inverse_transpose():
    # shear + non-uniform scale + translation: normals must follow A^{-T}, not A
    m_lin = np.array([[2.0, 0.7, 0.0], [0.0, 0.5, 0.3], [0.1, 0.0, 1.5]])
    matrix = np.eye(4)
    matrix[:3, :3], matrix[:3, 3] = m_lin, [1.0, -2.0, 0.5]
    v, f = _random_mesh(8)
    mesh = Mesh(v, f)
    flat = Mesh(np.array(TRI_V) + [0, 0, 1.0], [[0, 1, 2]]).with_vertex_normals()
    for src in (mesh, flat):
        out = transform_mesh(src.with_vertex_normals(), matrix)
        np.testing.assert_allclose(out.vertices, np.asarray(src.vertices) @ m_lin.T + matrix[:3, 3])
        np.testing.assert_array_equal(out.faces, src.faces)
    # for a single flat triangle the vertex normal is the face normal, before and after
    out = transform_mesh(flat, matrix)
    np.testing.assert_allclose(out.normals, np.tile(face_normals(out.vertices, out.faces), (3, 1)))
    np.testing.assert_allclose(np.linalg.norm(out.normals, axis=1), 1.0)


def test_transform_mesh_reflection_keeps_faces_outward():
    sphere = icosphere(1, dtype=jnp.float64)
    mirrored = transform_mesh(sphere, np.diag([-1.0, 1.0, 1.0, 1.0]))
    n = np.asarray(face_normals(mirrored.vertices, mirrored.faces))
    centroids = np.asarray(mirrored.vertices)[np.asarray(mirrored.faces)].mean(axis=1)
    assert np.all(np.sum(n * centroids, axis=1) > 0)
    np.testing.assert_array_equal(mirrored.faces, np.asarray(sphere.faces)[:, ::-1])
    np.testing.assert_allclose(mirrored.normals[:, 0], -sphere.normals[:, 0])


def test_transform_mesh_is_differentiable_in_the_matrix():
    sphere = icosphere(1, dtype=jnp.float64)

    @jax.jit
    def loss(t):
        matrix = jnp.eye(4).at[:3, 3].set(t).at[0, 0].set(2.0)
        return jnp.sum(transform_mesh(sphere, matrix).vertices ** 2)

    check_grads(loss, (jnp.array([0.1, 0.2, 0.3]),), order=1, modes=("fwd", "rev"))
    with pytest.raises(ValueError, match=r"\(4, 4\)"), unchecked():
        transform_mesh(sphere, np.eye(3))
