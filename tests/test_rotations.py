"""diffrast.rotations (through diffrast.transforms) against scipy.

References: `scipy.spatial.transform.Rotation` for quaternions and rotation vectors (the
exponential and log maps, the internal Shepperd quaternion, their gradients). The axis
rotations, glRotate, composition and the dtype/jit checks are in tests/test_transforms.py.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads
from scipy.spatial.transform import Rotation

from diffrast import rotations
from diffrast import transforms as T

RNG = np.random.default_rng(0)
X, Y, _ = np.eye(3)


def close(a, b, atol=1e-12):
    np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=0, atol=atol)


def grads(f, *args, atol=1e-6, eps=1e-6):
    check_grads(f, args, order=1, modes=("fwd", "rev"), atol=atol, rtol=atol, eps=eps)


def finite_jacobians(f, x):
    for jac in (jax.jacfwd(f), jax.jacrev(f)):
        assert np.all(np.isfinite(np.asarray(jac(x))))


def random_unit(n=3):
    v = RNG.normal(size=n)
    return v / np.linalg.norm(v)


# ------------------------------------------------------------------ quaternions


def test_rotation_from_quaternion_matches_scipy():
    for _ in range(5):
        q = RNG.normal(size=4) * 2.0  # unnormalised, (w, x, y, z)
        ref = Rotation.from_quat(q, scalar_first=True).as_matrix()
        close(T.rotation_from_quaternion(q)[:3, :3], ref)
        close(T.rotation_from_quaternion(-q), T.rotation_from_quaternion(q))
    close(T.rotation_from_quaternion([1.0, 0, 0, 0]), np.eye(4))


# ------------------------------------------------------------------ rotation vectors

ROTVECS = [
    np.zeros(3),
    1e-12 * random_unit(),
    1e-7 * random_unit(),
    1e-3 * random_unit(),
    0.05 * random_unit(),
    0.3 * random_unit(),
    np.pi * X,
    np.pi * random_unit(),
    (np.pi - 1e-7) * random_unit(),
    2.0 * random_unit(),
    *[RNG.uniform(0, np.pi) * random_unit() for _ in range(4)],
]


@pytest.mark.parametrize("r", ROTVECS, ids=lambda r: f"|r|={np.linalg.norm(r):.3g}")
def test_rotation_from_rotvec_matches_scipy(r):
    close(T.rotation_from_rotvec(r)[:3, :3], Rotation.from_rotvec(r).as_matrix(), atol=1e-14)
    close(T.rotation_from_rotvec(r)[3], [0, 0, 0, 1])


@pytest.mark.parametrize("r", ROTVECS, ids=lambda r: f"|r|={np.linalg.norm(r):.3g}")
def test_rotvec_from_rotation_matches_scipy(r):
    R = Rotation.from_rotvec(r).as_matrix()
    got = np.array(T.rotvec_from_rotation(R))
    ref = Rotation.from_matrix(R).as_rotvec()
    if np.linalg.norm(r) > np.pi - 1e-6:  # r and −r are the same rotation: compare rotations
        assert abs(np.linalg.norm(got) - np.linalg.norm(ref)) < 1e-6
        close(Rotation.from_rotvec(got).as_matrix(), R, atol=1e-7)
    else:
        close(got, ref, atol=1e-12)
    close(T.rotvec_from_rotation(T.rotation_from_rotvec(r)), got)  # [4, 4] input too


def test_rotvec_series_branch_is_continuous():
    """Both sides of the Taylor-branch thresholds agree with scipy to rounding."""
    axis = random_unit()
    for angle in np.geomspace(1e-5, 0.5, 60):
        r = angle * axis
        close(T.rotation_from_rotvec(r)[:3, :3], Rotation.from_rotvec(r).as_matrix(), atol=1e-15)
        close(T.rotvec_from_rotation(Rotation.from_rotvec(r).as_matrix()), r, atol=1e-15)


def test_shepperd_quaternion_matches_scipy():
    """The internal quaternion of `rotvec_from_rotation` (unnormalised, w ≥ 0)."""
    for r in ROTVECS:
        R = Rotation.from_rotvec(r).as_matrix()
        q = np.asarray(rotations._quaternion_from_matrix(jnp.asarray(R)))
        ref = Rotation.from_matrix(R).as_quat(scalar_first=True)
        q = q / np.linalg.norm(q)
        close(q if np.dot(q, ref) >= 0 else -q, ref, atol=1e-12)  # ±q at w = 0
        assert q[0] >= 0


@pytest.mark.parametrize(
    "r", [0.0 * X, 1e-9 * random_unit(), 1e-3 * random_unit(), 0.7 * random_unit(), np.pi * Y,
          2.9 * random_unit()],
    ids=["zero", "1e-9", "1e-3", "0.7", "pi", "2.9"],
)
def test_rotation_from_rotvec_gradients(r):
    grads(lambda v: T.rotation_from_rotvec(v), jnp.asarray(r))


def rotation_with_margin(seed):
    """A random rotation whose two largest Shepperd diagonals differ clearly (no branch switch
    within the finite-difference step)."""
    rng = np.random.default_rng(seed)
    while True:
        R = Rotation.random(random_state=rng).as_matrix()
        d = np.sort([1 + np.trace(R), *(1 + 2 * np.diag(R) - np.trace(R))])
        if d[-1] - d[-2] > 0.1 and Rotation.from_matrix(R).magnitude() < 3.0:
            return R


@pytest.mark.parametrize("seed", range(3))
def test_rotvec_from_rotation_gradients(seed):
    R = jnp.asarray(rotation_with_margin(seed))
    grads(T.rotvec_from_rotation, R)
    r = jnp.asarray(Rotation.from_matrix(np.asarray(R)).as_rotvec())
    grads(lambda v: T.rotvec_from_rotation(T.rotation_from_rotvec(v)), r)


def test_rotvec_from_rotation_gradients_at_identity_and_pi_are_finite():
    for R in (np.eye(3), Rotation.from_rotvec(np.pi * X).as_matrix(),
              Rotation.from_rotvec(np.pi * random_unit()).as_matrix(), np.diag([-1.0, -1, 1]),
              Rotation.from_rotvec((np.pi - 1e-7) * random_unit()).as_matrix()):
        finite_jacobians(T.rotvec_from_rotation, jnp.asarray(R))
    # At the identity the log map's derivative is the identity on rotation vectors.
    f = lambda v: T.rotvec_from_rotation(T.rotation_from_rotvec(v))  # noqa: E731
    close(jax.jacrev(f)(jnp.zeros(3)), np.eye(3))
    grads(f, jnp.zeros(3))
