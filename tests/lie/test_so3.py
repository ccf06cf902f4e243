"""SO(3): exp/log accuracy (round trips, SciPy), Jacobians, gradients at every hard point."""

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
    so3_exp,
    so3_hat,
    so3_left_jacobian,
    so3_left_jacobian_inverse,
    so3_log,
    so3_right_jacobian,
    so3_right_jacobian_inverse,
    so3_vee,
)
from torchcam3d.lie._reference import so3_exp as _so3_exp_reference

from ._helpers import BATCH_SHAPES, EXP_HARD_ANGLES, HARD_ANGLES, rotvec

F64 = torch.float64
ANGLE_IDS = [name for name, _ in HARD_ANGLES]
JACOBIANS = [
    so3_left_jacobian,
    so3_right_jacobian,
    so3_left_jacobian_inverse,
    so3_right_jacobian_inverse,
]


def _angles_zero_to_pi():
    return np.concatenate(
        [[0.0, 1e-12, 1e-9, 1e-7, 1e-5, 0.0099, 0.0101, 0.02, 0.0201], np.linspace(0.03, 3.1, 40),
         [math.pi - 1e-3, math.pi - 1e-6, math.pi - 1e-9]]
    )


def test_hat_vee_cross_product():
    g = torch.Generator().manual_seed(1)
    w, v = torch.randn(2, 5, 3, generator=g, dtype=F64)
    torch.testing.assert_close(so3_hat(w) @ v.unsqueeze(-1), torch.linalg.cross(w, v).unsqueeze(-1))
    torch.testing.assert_close(so3_vee(so3_hat(w)), w, rtol=0, atol=0)


@pytest.mark.parametrize("shape", BATCH_SHAPES, ids=str)
def test_exp_log_broadcast_batch_shapes(shape, dtype):
    g = torch.Generator().manual_seed(2)
    w = torch.randn(*shape, 3, generator=g, dtype=dtype)
    R = so3_exp(w)
    assert R.shape == (*shape, 3, 3) and R.dtype == dtype
    assert so3_log(R).shape == (*shape, 3)
    for J in JACOBIANS:
        assert J(w).shape == (*shape, 3, 3)


def test_log_of_exp_round_trip_from_zero_to_pi():
    g = torch.Generator().manual_seed(3)
    angles = torch.tensor(_angles_zero_to_pi(), dtype=F64)
    axes = torch.randn(len(angles), 3, generator=g, dtype=F64)
    w = axes / axes.norm(dim=-1, keepdim=True) * angles[:, None]
    err = (so3_log(so3_exp(w)) - w).abs().max()
    assert err < 1e-12


def test_exp_of_log_round_trip_from_zero_to_pi():
    g = torch.Generator().manual_seed(4)
    angles = _angles_zero_to_pi()
    axes = torch.randn(len(angles), 3, generator=g, dtype=F64).numpy()
    R = torch.from_numpy(Rotation.from_rotvec(axes / np.linalg.norm(axes, axis=1)[:, None]
                                              * angles[:, None]).as_matrix())
    assert (so3_exp(so3_log(R)) - R).abs().max() < 1e-12


@pytest.mark.parametrize("axis", [[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0], [1.0, 1.0, 0], [1.0, -2.0, 3.0]])
def test_log_exactly_at_pi_returns_a_valid_axis(axis):
    a = torch.tensor(axis, dtype=F64)
    a = a / a.norm()
    R = so3_exp(a * math.pi)
    w = so3_log(R)
    assert abs(w.norm().item() - math.pi) < 1e-12
    assert abs(abs(float(w @ a)) - math.pi) < 1e-12  # +axis or -axis: both rotate by pi
    assert (so3_exp(w) - R).abs().max() < 1e-12


def test_agrees_with_scipy():
    g = torch.Generator().manual_seed(5)
    w = torch.randn(200, 3, generator=g, dtype=F64)
    w = w / w.norm(dim=-1, keepdim=True) * torch.rand(200, 1, generator=g, dtype=F64) * math.pi
    ref = Rotation.from_rotvec(w.numpy())
    assert np.abs(so3_exp(w).numpy() - ref.as_matrix()).max() < 1e-12
    assert np.abs(so3_log(torch.from_numpy(ref.as_matrix())).numpy() - ref.as_rotvec()).max() < 1e-12


def test_float32_matches_float64():
    g = torch.Generator().manual_seed(6)
    w = torch.randn(500, 3, generator=g, dtype=F64) * 1.2
    w[:5] *= 1e-6
    R64 = so3_exp(w)
    assert (so3_exp(w.float()).double() - R64).abs().max() < 1e-6
    w_back = so3_log(R64.float()).double()
    assert (w_back - so3_log(R64)).abs().max() < 1e-6
    for J in JACOBIANS:
        assert (J(w.float()).double() - J(w)).abs().max() < 1e-6


def test_fused_exp_matches_reference_values_and_gradients():
    g = torch.Generator().manual_seed(7)
    w = torch.cat([rotvec(a, g, 3) for _, a in HARD_ANGLES]).requires_grad_(True)
    R_fast, R_ref = so3_exp(w), _so3_exp_reference(w)
    torch.testing.assert_close(R_fast, R_ref, rtol=0, atol=4e-15)
    G = torch.randn(R_fast.shape, generator=g, dtype=F64)
    (g_fast,) = torch.autograd.grad(R_fast, w, G)
    (g_ref,) = torch.autograd.grad(R_ref, w, G)
    torch.testing.assert_close(g_fast, g_ref, rtol=1e-12, atol=1e-13)


@pytest.mark.parametrize("name,angle", HARD_ANGLES + [("pi", math.pi), ("3", 3.0)], ids=ANGLE_IDS + ["pi", "3"])
def test_exp_gradcheck_and_gradgradcheck(name, angle):
    g = torch.Generator().manual_seed(8)
    w = rotvec(angle, g).requires_grad_(True)
    assert torch.autograd.gradcheck(so3_exp, (w,))
    assert torch.autograd.gradgradcheck(so3_exp, (w,))


@pytest.mark.parametrize("name,angle", HARD_ANGLES, ids=ANGLE_IDS)
def test_log_gradcheck(name, angle):
    g = torch.Generator().manual_seed(9)
    R = so3_exp(rotvec(angle, g)).detach().requires_grad_(True)
    # near pi the log jumps where the quaternion hemisphere flips: keep the probe step small
    eps = 1e-9 if angle > 3 else 1e-6
    assert torch.autograd.gradcheck(so3_log, (R,), eps=eps, atol=1e-5)


@pytest.mark.parametrize("J", JACOBIANS, ids=lambda f: f.__name__)
def test_jacobian_gradcheck_at_every_hard_angle(J):
    g = torch.Generator().manual_seed(10)
    w = torch.cat([rotvec(a, g, 1) for _, a in EXP_HARD_ANGLES + [("pi", math.pi)]])
    assert torch.autograd.gradcheck(J, (w.requires_grad_(True),))


@pytest.mark.parametrize("fn", [so3_exp, *JACOBIANS], ids=lambda f: f.__name__)
def test_no_nan_gradient_at_exactly_zero_and_pi(fn):
    w = torch.tensor([[0.0, 0.0, 0.0], [math.pi, 0.0, 0.0], [0.0, 0.0, -math.pi]], dtype=F64)
    w.requires_grad_(True)
    (gr,) = torch.autograd.grad(fn(w).sum(), w)
    assert torch.isfinite(gr).all()


def test_log_no_nan_gradient_at_identity_and_pi():
    R = torch.stack([torch.eye(3, dtype=F64), so3_exp(torch.tensor([0.0, math.pi, 0.0], dtype=F64))])
    R.requires_grad_(True)
    (gr,) = torch.autograd.grad(so3_log(R).sum(), R)
    assert torch.isfinite(gr).all()


def test_double_backward_through_fused_exp():
    w = torch.tensor([0.3, -0.2, 0.5], dtype=F64, requires_grad=True)
    (gr,) = torch.autograd.grad(so3_exp(w).sum(), w, create_graph=True)
    (hess_row,) = torch.autograd.grad(gr[0], w)
    ref = torch.autograd.functional.hessian(lambda v: _so3_exp_reference(v).sum(), w.detach())
    torch.testing.assert_close(hess_row, ref[0])


def test_torch_func_transforms_work():
    w = torch.randn(4, 3, dtype=F64, generator=torch.Generator().manual_seed(11))
    jac = torch.func.vmap(torch.func.jacrev(so3_exp))(w)
    ref = torch.stack([torch.autograd.functional.jacobian(_so3_exp_reference, v) for v in w])
    torch.testing.assert_close(jac, ref)


def test_forward_mode_ad_works():
    import torch.autograd.forward_ad as fwAD

    w = torch.tensor([0.3, -0.2, 0.5], dtype=F64)
    t = torch.tensor([1.0, 0.0, 0.0], dtype=F64)
    with fwAD.dual_level():
        out = fwAD.unpack_dual(so3_exp(fwAD.make_dual(w, t))).tangent
    ref = torch.autograd.functional.jvp(_so3_exp_reference, w, t)[1]
    torch.testing.assert_close(out, ref)


# ---------------------------------------------------------------------------------------------
# Jacobian identities (hypothesis)

def _rotvecs(max_angle=3.1):
    axis = st.tuples(*[st.floats(-1, 1) for _ in range(3)]).filter(lambda a: sum(x * x for x in a) > 1e-2)
    angle = st.one_of(st.just(0.0), st.just(1e-7), st.floats(0.0, max_angle))
    return st.builds(
        lambda a, t: torch.tensor(a, dtype=F64) / torch.tensor(a, dtype=F64).norm() * t, axis, angle
    )


@settings(max_examples=25, deadline=None)
@given(_rotvecs())
def test_left_jacobian_is_R_times_right_jacobian(w):
    torch.testing.assert_close(so3_left_jacobian(w), so3_exp(w) @ so3_right_jacobian(w))


@settings(max_examples=25, deadline=None)
@given(_rotvecs())
def test_inverse_jacobians_are_inverses(w):
    eye = torch.eye(3, dtype=F64)
    torch.testing.assert_close(so3_right_jacobian_inverse(w) @ so3_right_jacobian(w), eye)
    torch.testing.assert_close(so3_left_jacobian(w) @ so3_left_jacobian_inverse(w), eye)


@settings(max_examples=20, deadline=None)
@given(_rotvecs(max_angle=3.0))
def test_jacobians_match_finite_differences_of_exp(w):
    """``exp(w + d) = exp(J_l d) exp(w) = exp(w) exp(J_r d)``: differentiate the logs at d = 0."""
    R = so3_exp(w)
    zero = torch.zeros(3, dtype=F64)
    right = torch.autograd.functional.jacobian(lambda d: so3_log(R.mT @ so3_exp(w + d)), zero)
    left = torch.autograd.functional.jacobian(lambda d: so3_log(so3_exp(w + d) @ R.mT), zero)
    torch.testing.assert_close(right, so3_right_jacobian(w), atol=1e-9, rtol=1e-9)
    torch.testing.assert_close(left, so3_left_jacobian(w), atol=1e-9, rtol=1e-9)
    h = 1e-6
    fd = torch.stack([(so3_log(R.mT @ so3_exp(w + h * e)) - so3_log(R.mT @ so3_exp(w - h * e))) / (2 * h)
                      for e in torch.eye(3, dtype=F64)], dim=-1)
    torch.testing.assert_close(fd, so3_right_jacobian(w), atol=1e-7, rtol=1e-7)


@settings(max_examples=25, deadline=None)
@given(_rotvecs(max_angle=math.pi))
def test_exp_is_a_rotation(w):
    R = so3_exp(w)
    torch.testing.assert_close(R @ R.mT, torch.eye(3, dtype=F64), atol=1e-14, rtol=0)
    assert abs(torch.linalg.det(R).item() - 1) < 1e-14


# ---------------------------------------------------------------------------------------------
# validation

@pytest.mark.parametrize("fn", [so3_exp, so3_hat, *JACOBIANS], ids=lambda f: f.__name__)
def test_wrong_shape_raises(fn):
    with pytest.raises(ShapeError, match=r"omega must have shape \(\.\.\., 3\), got \(4, 2\)"):
        fn(torch.zeros(4, 2))


def test_log_wrong_shape_raises():
    with pytest.raises(ShapeError, match=r"R must have shape \(\.\.\., 3, 3\), got \(3, 4\)"):
        so3_log(torch.zeros(3, 4))
    with pytest.raises(ShapeError, match="Omega must have shape"):
        so3_vee(torch.zeros(2, 2))


def test_integer_input_raises():
    with pytest.raises(TypeError, match="omega must have a floating-point dtype"):
        so3_exp(torch.zeros(3, dtype=torch.int64))
    with pytest.raises(TypeError, match="R must have a floating-point dtype"):
        so3_log(torch.eye(3, dtype=torch.int64))


def test_fused_exp_handles_empty_and_non_contiguous_batches():
    assert so3_exp(torch.zeros(0, 3)).shape == (0, 3, 3)
    w = torch.randn(3, 8, dtype=F64, generator=torch.Generator().manual_seed(12)).T  # (8, 3) strided
    torch.testing.assert_close(so3_exp(w), _so3_exp_reference(w), rtol=0, atol=4e-15)
    from torchcam3d.lie import se3_exp

    assert se3_exp(torch.zeros(2, 0, 6)).shape == (2, 0, 4, 4)


def test_fused_exp_spans_several_chunks():
    from torchcam3d.lie._fast import _CPU_CHUNK

    w = torch.randn(_CPU_CHUNK + 7, 3, dtype=F64, generator=torch.Generator().manual_seed(13))
    w.requires_grad_(True)
    R = so3_exp(w)
    torch.testing.assert_close(R, _so3_exp_reference(w), rtol=0, atol=4e-15)
    (g1,) = torch.autograd.grad(R.sum(), w)
    (g2,) = torch.autograd.grad(_so3_exp_reference(w).sum(), w)
    torch.testing.assert_close(g1, g2, rtol=1e-12, atol=1e-12)
