"""Tests for diffrast.primitives: counts, closedness, outward winding, the asymmetric object."""

import jax.numpy as jnp
import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from diffrast.mesh import face_normals, vertex_normals
from diffrast.primitives import cube, default_object, icosphere, torus


def _np(mesh):
    return np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces)


def _trimesh(mesh, merge=False):
    v, f = _np(mesh)
    return trimesh.Trimesh(v, f, process=merge)


def _outward_fraction(mesh, centre_of=None):
    """Fraction of faces whose normal points away from ``centre_of(face centroids)``."""
    v, f = _np(mesh)
    n = np.asarray(face_normals(v, f))
    centroids = v[f].mean(axis=1)
    centres = np.zeros_like(centroids) if centre_of is None else centre_of(centroids)
    return np.mean(np.sum(n * (centroids - centres), axis=1) > 0)


def _check_closed_and_outward(mesh, merge=False):
    tm = _trimesh(mesh, merge)
    assert tm.is_watertight
    assert tm.is_winding_consistent
    assert tm.volume > 0  # consistent winding with outward (CCW) faces
    normals = np.asarray(mesh.normals)
    v, f = _np(mesh)
    np.testing.assert_allclose(normals, vertex_normals(v, f, "uniform"), atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-6)


# --------------------------------------------------------------------------- icosphere


@pytest.mark.parametrize("n", range(6))
def test_icosphere_counts(n):
    sphere = icosphere(n)
    assert sphere.num_faces == 20 * 4**n
    assert sphere.num_vertices == 10 * 4**n + 2
    assert sphere.vertices.dtype == jnp.float32 and sphere.faces.dtype == jnp.int32


def test_icosphere_known_face_counts_and_radius():
    assert icosphere(3).num_faces == 1280
    assert icosphere(5).num_faces == 20480
    sphere = icosphere(2, radius=2.5, dtype=jnp.float64)
    assert sphere.vertices.dtype == jnp.float64
    np.testing.assert_allclose(np.linalg.norm(sphere.vertices, axis=1), 2.5, rtol=1e-12)
    assert _outward_fraction(sphere) == 1.0
    _check_closed_and_outward(sphere)
    # the uniform vertex normals of a fine sphere are nearly radial
    np.testing.assert_allclose(sphere.normals, sphere.vertices / 2.5, atol=2e-2)


def test_icosphere_rejects_negative_subdivisions():
    with pytest.raises(ValueError, match="subdivisions"):
        icosphere(-1)


# --------------------------------------------------------------------------- cube


def test_cube_faces_are_outward_and_crisp():
    box = cube(3.0)
    assert (box.num_faces, box.num_vertices) == (12, 24)
    v, f = _np(box)
    np.testing.assert_allclose(np.abs(v), 1.5)
    assert _outward_fraction(box) == 1.0
    # every vertex belongs to one side only, so its normal is that side's axis
    n = np.asarray(face_normals(v, f))
    for k in range(3):
        np.testing.assert_allclose(np.asarray(box.normals)[f[:, k]], n, atol=1e-6)
    _check_closed_and_outward(box, merge=True)  # closed once the duplicated corners are merged
    assert _trimesh(box, merge=True).volume == pytest.approx(27.0)


# --------------------------------------------------------------------------- torus


def test_torus_closed_outward_and_sized():
    R, r = 1.0, 0.3
    ring = torus(R, r, major_segments=32, minor_segments=16)
    assert (ring.num_vertices, ring.num_faces) == (32 * 16, 2 * 32 * 16)
    _check_closed_and_outward(ring)
    v, _ = _np(ring)
    np.testing.assert_allclose(v[:, 2].max(), r, rtol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(v[:, :2], axis=1).max(), R + r, rtol=1e-6)
    # polygonal torus: volume a little below 2π²Rr²
    volume = _trimesh(ring).volume
    assert 0.95 * 2 * np.pi**2 * R * r**2 < volume < 2 * np.pi**2 * R * r**2

    def tube_centre(points):  # nearest point of the core circle (radius R in the z = 0 plane)
        xy = points[:, :2] / np.linalg.norm(points[:, :2], axis=1, keepdims=True)
        return np.concatenate([R * xy, np.zeros((len(points), 1))], axis=1)

    assert _outward_fraction(ring, tube_centre) == 1.0


def test_torus_rejects_bad_parameters():
    with pytest.raises(ValueError, match="minor_radius"):
        torus(1.0, 1.5)
    with pytest.raises(ValueError, match="segments"):
        torus(major_segments=2)


# --------------------------------------------------------------------------- default object


def test_default_object_is_closed_outward_and_unit_sized():
    obj = default_object()
    assert 300 <= obj.num_faces <= 2000
    assert obj.vertices.dtype == jnp.float32
    _check_closed_and_outward(obj)  # no duplicated vertices: watertight as indexed
    tm = _trimesh(obj)
    assert tm.is_volume
    v, _ = _np(obj)
    radius = np.linalg.norm(v, axis=1).max()
    assert 0.8 < radius <= 1.0
    np.testing.assert_allclose(tm.center_mass, 0.0, atol=1e-5)
    assert np.all(tm.area_faces > 1e-4)  # no sliver faces


def test_default_object_colours_vary_smoothly():
    obj = default_object()
    colors = np.asarray(obj.colors)
    assert colors.shape == (obj.num_vertices, 3)
    assert colors.min() >= 0.0 and colors.max() <= 1.0
    assert np.all(colors.std(axis=0) > 0.1)  # each channel varies over the surface
    # smooth: neighbouring vertices have similar colours
    edges = _trimesh(obj).edges_unique
    jumps = np.abs(colors[edges[:, 0]] - colors[edges[:, 1]]).max(axis=1)
    assert jumps.max() < 0.25  # colour slope ≤ ~1.2 per unit, edges ≈ 0.16 long


def _surface_samples(mesh, count=40_000, seed=0):
    """Area-uniform random points on the surface and their interpolated vertex colours."""
    v, f = _np(mesh)
    colors = np.asarray(mesh.colors, dtype=np.float64)
    rng = np.random.default_rng(seed)
    area = np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1)
    faces = rng.choice(len(f), size=count, p=area / area.sum())
    bary = rng.dirichlet([1.0, 1.0, 1.0], size=count)
    points = np.einsum("nk,nkd->nd", bary, v[f[faces]])
    return points, np.einsum("nk,nkd->nd", bary, colors[f[faces]])


def _symmetry_residuals(mesh):
    """Shape and colour mismatch of the mesh with itself under each candidate symmetry.

    When the three principal moments are distinct, any symmetry (a rotation or reflection
    about the centroid) must map each principal axis to ± itself, so the only candidates are
    the 7 sign flips ``diag(±1, ±1, ±1) ≠ I`` in the principal frame: three 180° rotations,
    three mirror planes and the point inversion. Returns the moments and ``{flip: (mean, max,
    colour)}``: mean and largest distance of the flipped vertices to the surface, and their
    mean colour difference to the surface point they land on.
    """
    tm = _trimesh(mesh)
    moments, axes = tm.principal_inertia_components, tm.principal_inertia_vectors
    v = (np.asarray(mesh.vertices, np.float64) - tm.center_mass) @ axes.T  # principal frame
    points, point_colors = _surface_samples(mesh)
    points = (points - tm.center_mass) @ axes.T
    tree = cKDTree(points)
    colors = np.asarray(mesh.colors, np.float64)
    out = {}
    for flip in np.array(np.meshgrid([1, -1], [1, -1], [1, -1])).T.reshape(-1, 3)[1:]:
        dist, idx = tree.query(v * flip)
        out[tuple(flip)] = (dist.mean(), dist.max(), np.abs(point_colors[idx] - colors).mean())
    return moments, out


def test_default_object_has_no_symmetry():
    obj = default_object(dtype=jnp.float64)
    moments, residuals = _symmetry_residuals(obj)
    gaps = np.diff(np.sort(moments)) / moments.max()
    assert np.all(gaps > 0.1), moments  # three clearly distinct principal moments
    assert len(residuals) == 7
    for flip, (mean, largest, colour) in residuals.items():
        assert mean > 0.03, (flip, mean)  # surface sampling noise is ~0.003
        assert largest > 0.15, (flip, largest)  # the nose and the knob land far off
        assert colour > 0.1, (flip, colour)


def test_symmetry_check_detects_a_symmetric_object():
    """Negative control: an ellipsoid with mirror-symmetric colours passes every flip."""
    sphere = icosphere(3, dtype=jnp.float64)
    v = np.asarray(sphere.vertices) * [1.0, 0.75, 0.5]
    colors = 0.5 + 0.4 * np.cos(3 * v)  # even in every coordinate
    ellipsoid = type(sphere)(v, sphere.faces, colors=colors)
    moments, residuals = _symmetry_residuals(ellipsoid)
    assert np.all(np.diff(np.sort(moments)) / moments.max() > 0.1)
    for flip, (mean, largest, colour) in residuals.items():
        assert mean < 0.01 and largest < 0.03 and colour < 0.01, (flip, mean, largest, colour)
