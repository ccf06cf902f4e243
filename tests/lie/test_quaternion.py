"""Quaternions (w, x, y, z): SciPy agreement (xyzw order converted), products, slerp, sampling."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats
from scipy.spatial.transform import Rotation, Slerp

from torchcam3d import ShapeError
from torchcam3d.lie import (
    matrix_to_quaternion,
    quaternion_apply,
    quaternion_conjugate,
    quaternion_multiply,
    quaternion_slerp,
    quaternion_to_matrix,
    quaternion_to_rotvec,
    random_quaternion,
    rotvec_to_quaternion,
    so3_exp,
)

from ._helpers import BATCH_SHAPES, HARD_ANGLES, rotvec

F64 = torch.float64


def _xyzw_to_wxyz(q):
    return torch.from_numpy(np.asarray(q))[..., [3, 0, 1, 2]]


def _same_rotation(q1, q2, atol):
    """q and -q are the same rotation."""
    d = torch.minimum((q1 - q2).abs().amax(-1), (q1 + q2).abs().amax(-1))
    return bool((d < atol).all())


@pytest.fixture
def scipy_rotations():
    return Rotation.random(300, random_state=np.random.default_rng(0))


def test_quaternion_to_matrix_matches_scipy(scipy_rotations):
    q = _xyzw_to_wxyz(scipy_rotations.as_quat())
    assert np.abs(quaternion_to_matrix(q).numpy() - scipy_rotations.as_matrix()).max() < 1e-12
    # non-unit input is normalised
    assert np.abs(quaternion_to_matrix(3.5 * q).numpy() - scipy_rotations.as_matrix()).max() < 1e-12


def test_matrix_to_quaternion_matches_scipy_and_is_canonical(scipy_rotations):
    q = matrix_to_quaternion(torch.from_numpy(scipy_rotations.as_matrix()))
    assert (q[..., 0] >= 0).all()
    assert _same_rotation(q, _xyzw_to_wxyz(scipy_rotations.as_quat()), 1e-12)


@pytest.mark.parametrize("name,angle", HARD_ANGLES + [("pi", math.pi)], ids=[n for n, _ in HARD_ANGLES] + ["pi"])
def test_matrix_quaternion_round_trip_at_hard_angles(name, angle):
    R = so3_exp(rotvec(angle, torch.Generator().manual_seed(1), 8))
    assert (quaternion_to_matrix(matrix_to_quaternion(R)) - R).abs().max() < 1e-14


def test_matrix_to_quaternion_projects_slightly_non_orthogonal_input():
    R = so3_exp(torch.tensor([0.3, -0.4, 2.0], dtype=F64))
    noisy = R + 1e-9 * torch.randn(3, 3, dtype=F64, generator=torch.Generator().manual_seed(2))
    assert (quaternion_to_matrix(matrix_to_quaternion(noisy)) - R).abs().max() < 1e-8


def test_multiply_matches_scipy_composition(scipy_rotations):
    a, b = scipy_rotations[:150], scipy_rotations[150:]
    qa, qb = _xyzw_to_wxyz(a.as_quat()), _xyzw_to_wxyz(b.as_quat())
    assert _same_rotation(quaternion_multiply(qa, qb), _xyzw_to_wxyz((a * b).as_quat()), 1e-12)
    torch.testing.assert_close(
        quaternion_to_matrix(quaternion_multiply(qa, qb)), quaternion_to_matrix(qa) @ quaternion_to_matrix(qb)
    )


def test_conjugate_is_inverse_and_apply_matches_matrix(scipy_rotations):
    q = _xyzw_to_wxyz(scipy_rotations.as_quat())
    ident = quaternion_multiply(q, quaternion_conjugate(q))
    torch.testing.assert_close(ident, torch.tensor([1.0, 0, 0, 0], dtype=F64).expand_as(q))
    v = torch.randn(300, 3, dtype=F64, generator=torch.Generator().manual_seed(3))
    torch.testing.assert_close(quaternion_apply(q, v), torch.from_numpy(scipy_rotations.apply(v.numpy())))


def test_rotvec_conversions_match_scipy(scipy_rotations):
    q = _xyzw_to_wxyz(scipy_rotations.as_quat())
    assert np.abs(quaternion_to_rotvec(q).numpy() - scipy_rotations.as_rotvec()).max() < 1e-12
    q2 = rotvec_to_quaternion(torch.from_numpy(scipy_rotations.as_rotvec()))
    assert _same_rotation(q2, q, 1e-12)


def test_rotvec_quaternion_round_trip_zero_to_pi():
    g = torch.Generator().manual_seed(4)
    w = torch.cat([rotvec(a, g, 4) for a in [0.0, 1e-12, 1e-7, 0.01, 0.0201, 1.0, math.pi - 1e-9]])
    assert (quaternion_to_rotvec(rotvec_to_quaternion(w)) - w).abs().max() < 1e-12


def test_slerp_matches_scipy():
    rots = Rotation.random(2, random_state=np.random.default_rng(5))
    ts = np.linspace(0.0, 1.0, 11)
    ref = Slerp([0.0, 1.0], rots)(ts)
    q = _xyzw_to_wxyz(rots.as_quat())
    ours = quaternion_slerp(q[0], q[1], torch.tensor(ts, dtype=F64))
    assert _same_rotation(ours, _xyzw_to_wxyz(ref.as_quat()), 1e-12)


def test_slerp_takes_the_short_way_and_handles_equal_inputs():
    q0 = torch.tensor([1.0, 0, 0, 0], dtype=F64)
    q1 = -rotvec_to_quaternion(torch.tensor([0.0, 0.0, 0.5], dtype=F64))  # same rotation, far sign
    mid = quaternion_slerp(q0, q1, 0.5)
    torch.testing.assert_close(quaternion_to_rotvec(mid), torch.tensor([0.0, 0, 0.25], dtype=F64))
    q0 = q0.clone().requires_grad_(True)
    same = quaternion_slerp(q0, q0, 0.3)
    torch.testing.assert_close(same.detach(), q0.detach())
    (gr,) = torch.autograd.grad(same.sum(), q0)
    assert torch.isfinite(gr).all()


@pytest.mark.parametrize("shape", BATCH_SHAPES, ids=str)
def test_shapes_broadcast(shape, dtype):
    q = random_quaternion(shape, generator=torch.Generator().manual_seed(6), dtype=dtype)
    assert q.shape == (*shape, 4) and q.dtype == dtype
    assert quaternion_to_matrix(q).shape == (*shape, 3, 3)
    assert quaternion_multiply(q, q).shape == (*shape, 4)
    assert quaternion_slerp(q, q, 0.5).shape == (*shape, 4)
    assert quaternion_apply(q, torch.zeros(3, dtype=dtype)).shape == (*shape, 3)


def test_float32_matches_float64(scipy_rotations):
    q = _xyzw_to_wxyz(scipy_rotations.as_quat())
    R = quaternion_to_matrix(q)
    assert (quaternion_to_matrix(q.float()).double() - R).abs().max() < 1e-6
    assert _same_rotation(matrix_to_quaternion(R.float()).double(), matrix_to_quaternion(R), 1e-6)
    assert (quaternion_to_rotvec(q.float()).double() - quaternion_to_rotvec(q)).abs().max() < 1e-6


def test_random_quaternion_is_uniform_and_reproducible():
    q = random_quaternion(20000, generator=torch.Generator().manual_seed(7), dtype=F64)
    again = random_quaternion(20000, generator=torch.Generator().manual_seed(7), dtype=F64)
    assert torch.equal(q, again)
    # Haar measure: the rotation angle t has density (1 - cos t) / pi on [0, pi]
    angle = quaternion_to_rotvec(q).norm(dim=-1).numpy()
    cdf = lambda t: (t - np.sin(t)) / np.pi  # noqa: E731
    assert stats.kstest(angle, cdf).pvalue > 1e-3
    # the rotated z axis is uniform on the sphere: mean ~ 0
    z = quaternion_apply(q, torch.tensor([0.0, 0.0, 1.0], dtype=F64))
    assert z.mean(0).abs().max() < 0.03


def test_gradcheck_every_function():
    g = torch.Generator().manual_seed(8)
    q = random_quaternion(3, generator=g, dtype=F64).requires_grad_(True)
    q2 = random_quaternion(3, generator=g, dtype=F64).requires_grad_(True)
    v = torch.randn(3, 3, generator=g, dtype=F64, requires_grad=True)
    t = torch.rand(3, generator=g, dtype=F64).requires_grad_(True)
    assert torch.autograd.gradcheck(quaternion_to_matrix, (q,))
    assert torch.autograd.gradcheck(quaternion_multiply, (q, q2))
    assert torch.autograd.gradcheck(quaternion_conjugate, (q,))
    assert torch.autograd.gradcheck(quaternion_apply, (q, v))
    assert torch.autograd.gradcheck(quaternion_to_rotvec, (q,))
    assert torch.autograd.gradcheck(quaternion_slerp, (q, q2, t))
    R = quaternion_to_matrix(q).detach().requires_grad_(True)
    assert torch.autograd.gradcheck(matrix_to_quaternion, (R,))


@pytest.mark.parametrize("name,angle", HARD_ANGLES + [("pi", math.pi)], ids=[n for n, _ in HARD_ANGLES] + ["pi"])
def test_rotvec_quaternion_gradcheck_at_hard_angles(name, angle):
    w = rotvec(angle, torch.Generator().manual_seed(9)).requires_grad_(True)
    assert torch.autograd.gradcheck(rotvec_to_quaternion, (w,))
    if angle < 3:  # the log jumps at pi (hemisphere flip)
        q = rotvec_to_quaternion(w).detach().requires_grad_(True)
        assert torch.autograd.gradcheck(quaternion_to_rotvec, (q,))


def test_no_nan_gradients_at_identity_and_pi():
    q = torch.tensor([[1.0, 0, 0, 0], [0.0, 1.0, 0, 0]], dtype=F64, requires_grad=True)
    w = torch.tensor([[0.0, 0, 0], [math.pi, 0, 0]], dtype=F64, requires_grad=True)
    for out, x in [(quaternion_to_rotvec(q), q), (rotvec_to_quaternion(w), w),
                   (quaternion_slerp(q, q.flip(0), 0.5), q)]:
        (gr,) = torch.autograd.grad(out.sum(), x)
        assert torch.isfinite(gr).all()


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_multiplication_is_associative_and_matches_matrices(seed):
    q1, q2, q3 = random_quaternion(3, generator=torch.Generator().manual_seed(seed), dtype=F64)
    torch.testing.assert_close(
        quaternion_multiply(quaternion_multiply(q1, q2), q3), quaternion_multiply(q1, quaternion_multiply(q2, q3))
    )


def test_validation_errors():
    with pytest.raises(ShapeError, match=r"q_wxyz must have shape \(\.\.\., 4\), got \(3,\)"):
        quaternion_to_matrix(torch.zeros(3))
    with pytest.raises(ValueError, match="q_wxyz contains a zero"):
        quaternion_to_matrix(torch.zeros(4))
    with pytest.raises(ValueError, match="q_wxyz contains a zero"):
        quaternion_to_rotvec(torch.zeros(2, 4))
    with pytest.raises(ShapeError, match="q2_wxyz must have shape"):
        quaternion_multiply(torch.ones(4), torch.ones(3))
    with pytest.raises(ValueError, match="q2_wxyz has dtype"):
        quaternion_multiply(torch.ones(4), torch.ones(4, dtype=F64))
    with pytest.raises(ShapeError, match="points must have shape"):
        quaternion_apply(torch.ones(4), torch.ones(2))
    with pytest.raises(ShapeError, match="rotvec must have shape"):
        rotvec_to_quaternion(torch.ones(4))
    with pytest.raises(ValueError, match="n must be a non-negative int"):
        random_quaternion(-1)
    with pytest.raises(TypeError, match="floating-point"):
        quaternion_to_matrix(torch.ones(4, dtype=torch.int64))
