"""Axis-angle, rotation vectors, 6D representation, geodesic distance and random rotations."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from torchcam3d import ShapeError
from torchcam3d.lie import (
    axis_angle_to_matrix,
    geodesic_distance,
    matrix_to_axis_angle,
    matrix_to_rotation_6d,
    matrix_to_rotvec,
    random_rotation,
    rotation_6d_to_matrix,
    rotation_angle,
    rotation_angle_between,
    rotvec_to_matrix,
    so3_exp,
)

from ._helpers import BATCH_SHAPES, HARD_ANGLES, rotvec, unit_axis

F64 = torch.float64


def test_axis_angle_matches_scipy():
    g = torch.Generator().manual_seed(0)
    axis = torch.randn(100, 3, generator=g, dtype=F64) * 3  # unnormalised on purpose
    angle = (torch.rand(100, generator=g, dtype=F64) * 2 - 1) * math.pi
    unit = axis / axis.norm(dim=-1, keepdim=True)
    ref = Rotation.from_rotvec((unit * angle[:, None]).numpy()).as_matrix()
    assert np.abs(axis_angle_to_matrix(axis, angle).numpy() - ref).max() < 1e-12


def test_matrix_to_axis_angle_round_trip_and_identity():
    g = torch.Generator().manual_seed(1)
    axis = unit_axis(g, (50,))
    angle = torch.rand(50, generator=g, dtype=F64) * (math.pi - 1e-9)
    a2, t2 = matrix_to_axis_angle(axis_angle_to_matrix(axis, angle))
    torch.testing.assert_close(t2, angle, atol=1e-12, rtol=0)
    torch.testing.assert_close(a2, axis, atol=1e-9, rtol=0)  # axis is ill-conditioned as angle -> 0
    a0, t0 = matrix_to_axis_angle(torch.eye(3, dtype=F64))
    assert t0.item() == 0.0 and torch.equal(a0, torch.tensor([1.0, 0, 0], dtype=F64))


def test_rotvec_aliases():
    w = torch.tensor([0.1, -0.5, 0.3], dtype=F64)
    assert torch.equal(rotvec_to_matrix(w), so3_exp(w))
    torch.testing.assert_close(matrix_to_rotvec(so3_exp(w)), w)


def test_rotation_6d_uses_pytorch3d_row_convention():
    """PyTorch3D: the 6D vector holds the first two rows; Gram-Schmidt on them."""
    g = torch.Generator().manual_seed(2)
    R = random_rotation(20, generator=g, dtype=F64)
    d6 = matrix_to_rotation_6d(R)
    torch.testing.assert_close(d6, torch.cat((R[:, 0], R[:, 1]), dim=-1))
    torch.testing.assert_close(rotation_6d_to_matrix(d6), R, atol=1e-14, rtol=0)
    # non-orthonormal input: explicit Gram-Schmidt on the rows
    a1, a2 = torch.randn(2, 20, 3, generator=g, dtype=F64)
    b1 = a1 / a1.norm(dim=-1, keepdim=True)
    b2 = a2 - (b1 * a2).sum(-1, keepdim=True) * b1
    b2 = b2 / b2.norm(dim=-1, keepdim=True)
    out = rotation_6d_to_matrix(torch.cat((a1, a2), dim=-1))
    torch.testing.assert_close(out[:, 0], b1)
    torch.testing.assert_close(out[:, 1], b2)
    torch.testing.assert_close(torch.linalg.det(out), torch.ones(20, dtype=F64))


def test_rotation_angle_accurate_for_tiny_and_near_pi_angles():
    g = torch.Generator().manual_seed(3)
    for angle in [0.0, 1e-12, 1e-8, 1e-4, 1.0, math.pi - 1e-4, math.pi - 1e-8, math.pi]:
        R = so3_exp(rotvec(angle, g, 4))
        err = (rotation_angle(R) - angle).abs().max().item()
        assert err < 1e-12 * max(1.0, angle), (angle, err)


def test_rotation_angle_between_matches_scipy_magnitude():
    a = Rotation.random(100, random_state=np.random.default_rng(4))
    b = Rotation.random(100, random_state=np.random.default_rng(5))
    ref = (a.inv() * b).magnitude()
    Ra, Rb = torch.from_numpy(a.as_matrix()), torch.from_numpy(b.as_matrix())
    assert np.abs(rotation_angle_between(Ra, Rb).numpy() - ref).max() < 1e-12
    assert torch.equal(geodesic_distance(Ra, Rb), rotation_angle_between(Ra, Rb))


def test_rotation_angle_gradients():
    g = torch.Generator().manual_seed(6)
    R1 = random_rotation(3, generator=g, dtype=F64).requires_grad_(True)
    R2 = random_rotation(3, generator=g, dtype=F64).requires_grad_(True)
    assert torch.autograd.gradcheck(rotation_angle_between, (R1, R2))
    near = so3_exp(rotvec(1e-7, g, 2)).requires_grad_(True)
    assert torch.autograd.gradcheck(rotation_angle, (near,), eps=1e-9, atol=1e-5)
    near_pi = so3_exp(rotvec(math.pi - 1e-6, g, 2)).requires_grad_(True)
    assert torch.autograd.gradcheck(rotation_angle, (near_pi,), eps=1e-9, atol=1e-5)
    # exactly at 0 and pi: zero subgradient of the cone point, never NaN
    R = torch.stack([torch.eye(3, dtype=F64), so3_exp(torch.tensor([math.pi, 0, 0], dtype=F64))])
    R.requires_grad_(True)
    (gr,) = torch.autograd.grad(rotation_angle(R).sum(), R)
    assert torch.isfinite(gr).all()


@pytest.mark.parametrize("name,angle", HARD_ANGLES + [("pi", math.pi)], ids=[n for n, _ in HARD_ANGLES] + ["pi"])
def test_conversion_gradcheck_at_hard_angles(name, angle):
    g = torch.Generator().manual_seed(7)
    axis = unit_axis(g, (2,)).requires_grad_(True)
    theta = torch.full((2,), angle, dtype=F64, requires_grad=True)
    assert torch.autograd.gradcheck(axis_angle_to_matrix, (axis, theta))
    R = so3_exp(rotvec(angle, g)).detach().requires_grad_(True)
    d6 = matrix_to_rotation_6d(R).detach().requires_grad_(True)
    assert torch.autograd.gradcheck(rotation_6d_to_matrix, (d6,))
    assert torch.autograd.gradcheck(matrix_to_rotation_6d, (R,))
    if 1e-6 < angle < 3:  # the axis is undefined at 0 and flips at pi
        assert torch.autograd.gradcheck(lambda m: matrix_to_axis_angle(m)[0], (R,))
    if angle < 3:
        assert torch.autograd.gradcheck(lambda m: matrix_to_axis_angle(m)[1], (R,), eps=1e-9, atol=1e-5)


def test_matrix_to_axis_angle_no_nan_gradient_at_identity():
    R = torch.eye(3, dtype=F64, requires_grad=True)
    axis, angle = matrix_to_axis_angle(R)
    (gr,) = torch.autograd.grad(axis.sum() + angle, R)
    assert torch.isfinite(gr).all()


@pytest.mark.parametrize("shape", BATCH_SHAPES, ids=str)
def test_shapes_broadcast(shape, dtype):
    R = random_rotation(shape, generator=torch.Generator().manual_seed(8), dtype=dtype)
    assert R.shape == (*shape, 3, 3) and R.dtype == dtype
    assert rotation_6d_to_matrix(matrix_to_rotation_6d(R)).shape == (*shape, 3, 3)
    assert rotation_angle_between(R, R).shape == shape
    axis, angle = matrix_to_axis_angle(R)
    assert axis.shape == (*shape, 3) and angle.shape == shape
    assert axis_angle_to_matrix(axis, angle).shape == (*shape, 3, 3)


def test_float32_matches_float64():
    g = torch.Generator().manual_seed(9)
    R = random_rotation(200, generator=g, dtype=F64)
    d6 = matrix_to_rotation_6d(R) + 0.1 * torch.randn(200, 6, generator=g, dtype=F64)
    assert (rotation_6d_to_matrix(d6.float()).double() - rotation_6d_to_matrix(d6)).abs().max() < 1e-6
    R2 = random_rotation(200, generator=g, dtype=F64)
    err = rotation_angle_between(R.float(), R2.float()).double() - rotation_angle_between(R, R2)
    assert err.abs().max() < 1e-6


def test_random_rotation_is_reproducible_uniform_and_orthonormal():
    R = random_rotation(20000, generator=torch.Generator().manual_seed(10), dtype=F64)
    again = random_rotation(20000, generator=torch.Generator().manual_seed(10), dtype=F64)
    assert torch.equal(R, again)
    torch.testing.assert_close(R @ R.mT, torch.eye(3, dtype=F64).expand_as(R), atol=1e-14, rtol=0)
    # Haar: E[R] = 0 and E[R_ij^2] = 1/3
    assert R.mean(0).abs().max() < 0.02
    assert (R.pow(2).mean(0) - 1 / 3).abs().max() < 0.02


def test_validation_errors():
    with pytest.raises(ValueError, match="axis contains a zero vector"):
        axis_angle_to_matrix(torch.zeros(3), torch.tensor(1.0))
    with pytest.raises(ShapeError, match=r"axis must have shape \(\.\.\., 3\)"):
        axis_angle_to_matrix(torch.ones(4), torch.tensor(1.0))
    with pytest.raises(ValueError, match="angle has dtype"):
        axis_angle_to_matrix(torch.ones(3), torch.tensor(1.0, dtype=F64))
    with pytest.raises(ShapeError, match=r"d6 must have shape \(\.\.\., 6\)"):
        rotation_6d_to_matrix(torch.ones(5))
    with pytest.raises(ValueError, match="first 3-vector is zero"):
        rotation_6d_to_matrix(torch.tensor([0.0, 0, 0, 1, 0, 0]))
    with pytest.raises(ValueError, match="parallel"):
        rotation_6d_to_matrix(torch.tensor([1.0, 2, 3, 2, 4, 6]))
    with pytest.raises(ShapeError, match="R2 must have shape"):
        rotation_angle_between(torch.eye(3), torch.eye(4))
    with pytest.raises(ShapeError, match="R must have shape"):
        matrix_to_rotation_6d(torch.eye(4))
    with pytest.raises(ValueError, match="n must be a non-negative int"):
        random_rotation((2, -3))
