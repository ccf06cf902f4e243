"""SE(3): exp/log, group axioms, adjoint, Jacobians, interpolation, gradients at hard points."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from torchcam3d import ShapeError
from torchcam3d.lie import (
    se3_adjoint,
    se3_apply,
    se3_compose,
    se3_exp,
    se3_from_rt,
    se3_hat,
    se3_interpolate,
    se3_inverse,
    se3_left_jacobian,
    se3_left_jacobian_inverse,
    se3_log,
    se3_right_jacobian,
    se3_right_jacobian_inverse,
    se3_to_rt,
    se3_vee,
    so3_exp,
    so3_left_jacobian,
)
from torchcam3d.lie.se3 import _se3_exp_reference

from ._helpers import BATCH_SHAPES, EXP_HARD_ANGLES, HARD_ANGLES, twist

F64 = torch.float64
ANGLE_IDS = [name for name, _ in HARD_ANGLES]
JACOBIANS = [se3_left_jacobian, se3_right_jacobian, se3_left_jacobian_inverse, se3_right_jacobian_inverse]


def _twists(max_angle=3.1):
    axis = st.tuples(*[st.floats(-1, 1) for _ in range(3)]).filter(lambda a: sum(x * x for x in a) > 1e-2)
    angle = st.one_of(st.just(0.0), st.just(1e-7), st.floats(0.0, max_angle))
    rho = st.tuples(*[st.floats(-3, 3) for _ in range(3)])

    def build(r, a, t):
        a = torch.tensor(a, dtype=F64)
        return torch.cat((torch.tensor(r, dtype=F64), a / a.norm() * t))

    return st.builds(build, rho, axis, angle)


@pytest.mark.parametrize("shape", BATCH_SHAPES, ids=str)
def test_shapes_broadcast(shape, dtype):
    g = torch.Generator().manual_seed(0)
    xi = torch.randn(*shape, 6, generator=g, dtype=dtype)
    T = se3_exp(xi)
    assert T.shape == (*shape, 4, 4) and T.dtype == dtype
    assert se3_log(T).shape == (*shape, 6)
    assert se3_adjoint(T).shape == (*shape, 6, 6)
    for J in JACOBIANS:
        assert J(xi).shape == (*shape, 6, 6)
    assert se3_apply(T, torch.zeros(*shape, 5, 3, dtype=dtype)).shape == (*shape, 5, 3)


def test_exp_matches_matrix_exponential_of_hat():
    g = torch.Generator().manual_seed(1)
    xi = torch.randn(50, 6, generator=g, dtype=F64)
    torch.testing.assert_close(se3_exp(xi), torch.linalg.matrix_exp(se3_hat(xi)), atol=1e-12, rtol=0)
    assert torch.equal(se3_vee(se3_hat(xi)), xi)


def test_exp_rotation_and_translation_agree_with_scipy_and_v_matrix():
    g = torch.Generator().manual_seed(2)
    xi = torch.randn(100, 6, generator=g, dtype=F64)
    T = se3_exp(xi)
    assert np.abs(T[:, :3, :3].numpy() - Rotation.from_rotvec(xi[:, 3:].numpy()).as_matrix()).max() < 1e-12
    t_ref = (so3_left_jacobian(xi[:, 3:]) @ xi[:, :3, None]).squeeze(-1)
    torch.testing.assert_close(T[:, :3, 3], t_ref, atol=1e-13, rtol=0)
    assert torch.equal(T[:, 3], torch.tensor([0.0, 0, 0, 1], dtype=F64).expand(100, 4))


def test_log_exp_round_trip_from_zero_to_pi():
    g = torch.Generator().manual_seed(3)
    angles = [0.0, 1e-9, 1e-7, 0.0099, 0.0101, 0.5, 2.0, 3.0, math.pi - 1e-6, math.pi - 1e-9]
    xi = torch.cat([twist(a, g, 4) for a in angles])
    assert (se3_log(se3_exp(xi)) - xi).abs().max() < 1e-12 * 1e3  # |rho| up to ~3: V^{-1} near pi
    T = se3_exp(xi)
    assert (se3_exp(se3_log(T)) - T).abs().max() < 1e-12


def test_log_exp_round_trip_tight_away_from_pi():
    g = torch.Generator().manual_seed(4)
    xi = torch.cat([twist(a, g, 4) for a in [0.0, 1e-7, 0.0099, 0.0101, 0.5, 2.0, 3.0]])
    assert (se3_log(se3_exp(xi)) - xi).abs().max() < 1e-12


def test_log_at_pi_is_valid():
    xi = torch.tensor([0.3, -1.0, 2.0, 0.0, math.pi, 0.0], dtype=F64)
    T = se3_exp(xi)
    assert (se3_exp(se3_log(T)) - T).abs().max() < 1e-12


def test_float32_matches_float64():
    g = torch.Generator().manual_seed(5)
    xi = torch.randn(300, 6, generator=g, dtype=F64)
    assert (se3_exp(xi.float()).double() - se3_exp(xi)).abs().max() < 1e-6
    T = se3_exp(xi)
    assert (se3_log(T.float()).double() - se3_log(T)).abs().max() < 1e-6
    for J in JACOBIANS:
        assert (J(xi.float()).double() - J(xi)).abs().max() < 1e-6


def test_fused_exp_matches_reference_values_and_gradients():
    g = torch.Generator().manual_seed(6)
    xi = torch.cat([twist(a, g, 3) for _, a in HARD_ANGLES]).requires_grad_(True)
    T_fast, T_ref = se3_exp(xi), _se3_exp_reference(xi)
    torch.testing.assert_close(T_fast, T_ref, rtol=0, atol=4e-15)
    G = torch.randn(T_fast.shape, generator=g, dtype=F64)
    (g_fast,) = torch.autograd.grad(T_fast, xi, G)
    (g_ref,) = torch.autograd.grad(T_ref, xi, G)
    torch.testing.assert_close(g_fast, g_ref, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("name,angle", EXP_HARD_ANGLES + [("pi", math.pi)], ids=lambda v: str(v))
def test_exp_gradcheck_and_gradgradcheck(name, angle):
    xi = twist(angle, torch.Generator().manual_seed(7)).requires_grad_(True)
    assert torch.autograd.gradcheck(se3_exp, (xi,))
    assert torch.autograd.gradgradcheck(se3_exp, (xi,))


@pytest.mark.parametrize("name,angle", HARD_ANGLES, ids=ANGLE_IDS)
def test_log_gradcheck(name, angle):
    T = se3_exp(twist(angle, torch.Generator().manual_seed(8))).detach().requires_grad_(True)
    eps = 1e-9 if angle > 3 else 1e-6
    assert torch.autograd.gradcheck(se3_log, (T,), eps=eps, atol=1e-5)


@pytest.mark.parametrize("J", JACOBIANS, ids=lambda f: f.__name__)
def test_jacobian_gradcheck_at_every_hard_angle(J):
    g = torch.Generator().manual_seed(9)
    xi = torch.cat([twist(a, g, 1) for _, a in EXP_HARD_ANGLES + [("pi", math.pi)]])
    assert torch.autograd.gradcheck(J, (xi.requires_grad_(True),))


def test_group_helpers_gradcheck():
    g = torch.Generator().manual_seed(10)
    T = se3_exp(torch.randn(2, 6, generator=g, dtype=F64)).requires_grad_(True)
    T2 = se3_exp(torch.randn(2, 6, generator=g, dtype=F64)).requires_grad_(True)
    p = torch.randn(2, 4, 3, generator=g, dtype=F64, requires_grad=True)
    t = torch.tensor([0.3, 0.7], dtype=F64, requires_grad=True)
    assert torch.autograd.gradcheck(se3_inverse, (T,))
    assert torch.autograd.gradcheck(se3_adjoint, (T,))
    assert torch.autograd.gradcheck(se3_compose, (T, T2))
    assert torch.autograd.gradcheck(se3_apply, (T, p))
    assert torch.autograd.gradcheck(se3_interpolate, (T, T2, t))
    R, tr = se3_to_rt(T.detach())
    assert torch.autograd.gradcheck(se3_from_rt, (R.requires_grad_(True), tr.requires_grad_(True)))


@pytest.mark.parametrize("fn", [se3_exp, *JACOBIANS], ids=lambda f: f.__name__)
def test_no_nan_gradient_at_exactly_zero_and_pi(fn):
    xi = torch.tensor([[0.0] * 6, [1.0, 2.0, 3.0, math.pi, 0.0, 0.0]], dtype=F64, requires_grad=True)
    (gr,) = torch.autograd.grad(fn(xi).sum(), xi)
    assert torch.isfinite(gr).all()


def test_log_no_nan_gradient_at_identity_and_pi():
    T = se3_exp(torch.tensor([[0.0] * 6, [1.0, 2.0, 3.0, 0.0, 0.0, math.pi]], dtype=F64))
    T.requires_grad_(True)
    (gr,) = torch.autograd.grad(se3_log(T).sum(), T)
    assert torch.isfinite(gr).all()


def test_torch_func_jacrev_uses_composable_path():
    xi = torch.randn(3, 6, dtype=F64, generator=torch.Generator().manual_seed(11))
    jac = torch.func.vmap(torch.func.jacrev(se3_exp))(xi)
    ref = torch.stack([torch.autograd.functional.jacobian(_se3_exp_reference, v) for v in xi])
    torch.testing.assert_close(jac, ref)


# ---------------------------------------------------------------------------------------------
# group axioms and identities (hypothesis)

@settings(max_examples=20, deadline=None)
@given(_twists(), _twists(), _twists())
def test_group_axioms(a, b, c):
    Ta, Tb, Tc = se3_exp(a), se3_exp(b), se3_exp(c)
    eye = torch.eye(4, dtype=F64)
    torch.testing.assert_close(se3_compose(Ta, eye), Ta)
    torch.testing.assert_close(se3_compose(Ta, se3_inverse(Ta)), eye, atol=1e-12, rtol=0)
    torch.testing.assert_close(se3_compose(se3_compose(Ta, Tb), Tc), se3_compose(Ta, se3_compose(Tb, Tc)))
    torch.testing.assert_close(se3_exp(se3_log(Ta)), Ta, atol=1e-12, rtol=0)
    torch.testing.assert_close(se3_inverse(Ta), se3_exp(-a), atol=1e-12, rtol=0)


@settings(max_examples=20, deadline=None)
@given(_twists(), _twists())
def test_adjoint_identity(a, xi):
    T = se3_exp(a)
    lhs = T @ se3_exp(xi) @ se3_inverse(T)
    torch.testing.assert_close(lhs, se3_exp(se3_adjoint(T) @ xi), atol=1e-11, rtol=1e-11)
    torch.testing.assert_close(se3_adjoint(se3_inverse(T)), torch.linalg.inv(se3_adjoint(T)))


@settings(max_examples=20, deadline=None)
@given(_twists())
def test_jacobian_identities(xi):
    eye = torch.eye(6, dtype=F64)
    Jl, Jr = se3_left_jacobian(xi), se3_right_jacobian(xi)
    torch.testing.assert_close(Jl, se3_adjoint(se3_exp(xi)) @ Jr)
    torch.testing.assert_close(se3_right_jacobian_inverse(xi) @ Jr, eye, atol=1e-10, rtol=0)
    torch.testing.assert_close(Jl @ se3_left_jacobian_inverse(xi), eye, atol=1e-10, rtol=0)


@settings(max_examples=10, deadline=None)
@given(_twists(max_angle=3.0))
def test_jacobians_match_differentiated_exp(xi):
    """``exp(xi + d) = exp(J_l d) exp(xi) = exp(xi) exp(J_r d)`` to first order in ``d``."""
    T, Tinv = se3_exp(xi), se3_inverse(se3_exp(xi))
    zero = torch.zeros(6, dtype=F64)
    right = torch.autograd.functional.jacobian(lambda d: se3_log(Tinv @ se3_exp(xi + d)), zero)
    left = torch.autograd.functional.jacobian(lambda d: se3_log(se3_exp(xi + d) @ Tinv), zero)
    torch.testing.assert_close(right, se3_right_jacobian(xi), atol=1e-9, rtol=1e-9)
    torch.testing.assert_close(left, se3_left_jacobian(xi), atol=1e-9, rtol=1e-9)
    h = 1e-6
    fd = torch.stack([(se3_log(Tinv @ se3_exp(xi + h * e)) - se3_log(Tinv @ se3_exp(xi - h * e))) / (2 * h)
                      for e in torch.eye(6, dtype=F64)], dim=-1)
    torch.testing.assert_close(fd, se3_right_jacobian(xi), atol=1e-6, rtol=1e-6)
    del T


# ---------------------------------------------------------------------------------------------
# interpolation and helpers

def test_interpolate_endpoints_and_midpoint():
    g = torch.Generator().manual_seed(12)
    T0 = se3_exp(torch.randn(5, 6, generator=g, dtype=F64))
    T1 = se3_exp(torch.randn(5, 6, generator=g, dtype=F64))
    torch.testing.assert_close(se3_interpolate(T0, T1, 0.0), T0)
    torch.testing.assert_close(se3_interpolate(T0, T1, 1.0), T1)
    mid = se3_interpolate(T0, T1, torch.full((5,), 0.5, dtype=F64))
    rel = se3_inverse(T0) @ mid
    torch.testing.assert_close(T0 @ rel @ rel, T1)


def test_interpolate_rotation_matches_scipy_slerp():
    from scipy.spatial.transform import Slerp

    g = torch.Generator().manual_seed(13)
    xi0, xi1 = torch.randn(2, 6, generator=g, dtype=F64)
    T0, T1 = se3_exp(xi0), se3_exp(xi1)
    ts = np.linspace(0, 1, 7)
    ref = Slerp([0, 1], Rotation.from_matrix(np.stack([T0[:3, :3], T1[:3, :3]])))(ts).as_matrix()
    ours = se3_interpolate(T0, T1, torch.tensor(ts, dtype=F64))[:, :3, :3]
    assert np.abs(ours.numpy() - ref).max() < 1e-12


def test_apply_and_from_rt():
    g = torch.Generator().manual_seed(14)
    R = so3_exp(torch.randn(3, generator=g, dtype=F64))
    t = torch.randn(3, generator=g, dtype=F64)
    p = torch.randn(7, 3, generator=g, dtype=F64)
    T = se3_from_rt(R, t)
    torch.testing.assert_close(se3_apply(T, p), p @ R.T + t)
    R2, t2 = se3_to_rt(T)
    assert torch.equal(R2, R) and torch.equal(t2, t)


# ---------------------------------------------------------------------------------------------
# validation

@pytest.mark.parametrize("fn", [se3_exp, se3_hat, *JACOBIANS], ids=lambda f: f.__name__)
def test_wrong_twist_shape_raises(fn):
    with pytest.raises(ShapeError, match=r"xi must have shape \(\.\.\., 6\), got \(2, 3\)"):
        fn(torch.zeros(2, 3))


@pytest.mark.parametrize("fn", [se3_log, se3_inverse, se3_adjoint, se3_to_rt], ids=lambda f: f.__name__)
def test_wrong_transform_shape_raises(fn):
    with pytest.raises(ShapeError, match=r"T must have shape \(\.\.\., 4, 4\), got \(3, 3\)"):
        fn(torch.zeros(3, 3))


def test_other_validation_errors():
    with pytest.raises(ShapeError, match="Xi must have shape"):
        se3_vee(torch.zeros(3, 3))
    with pytest.raises(ShapeError, match="points_a must have shape"):
        se3_apply(torch.eye(4), torch.zeros(5, 2))
    with pytest.raises(ShapeError, match="b_from_a must have shape"):
        se3_apply(torch.eye(3), torch.zeros(5, 3))
    with pytest.raises(ShapeError, match="c_from_b must have shape"):
        se3_compose(torch.eye(3), torch.eye(4))
    with pytest.raises(ShapeError, match=r"t must have shape"):
        se3_from_rt(torch.eye(3), torch.zeros(2))
    with pytest.raises(ValueError, match="T1 has dtype torch.float64 but T0 has dtype torch.float32"):
        se3_interpolate(torch.eye(4), torch.eye(4, dtype=F64), 0.5)
    with pytest.raises(TypeError, match="xi must have a floating-point dtype"):
        se3_exp(torch.zeros(6, dtype=torch.int32))
