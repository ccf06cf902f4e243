"""gradcheck (float64) of every differentiable public function of torchcam3d.lie at a random point.

The hard points (zero, 1e-7, thresholds, near pi) are covered function by function in the other
test modules; this file makes sure nothing public is left without a gradient check.
"""

from __future__ import annotations

import pytest
import torch

import torchcam3d.lie as L

F64 = torch.float64
g = torch.Generator().manual_seed(123)


def _w():
    return torch.randn(2, 3, generator=g, dtype=F64)


def _xi():
    return torch.randn(2, 6, generator=g, dtype=F64)


def _R():
    return L.so3_exp(_w())


def _T():
    return L.se3_exp(_xi())


def _q():
    return L.random_quaternion(2, generator=g, dtype=F64)


CASES = {
    "so3_hat": (L.so3_hat, lambda: (_w(),)),
    "so3_vee": (L.so3_vee, lambda: (torch.randn(2, 3, 3, generator=g, dtype=F64),)),
    "so3_exp": (L.so3_exp, lambda: (_w(),)),
    "so3_log": (L.so3_log, lambda: (_R(),)),
    "so3_coefficients": (lambda t: L.so3_coefficients(t, order=3), lambda: (torch.rand(4, generator=g, dtype=F64),)),
    "so3_left_jacobian": (L.so3_left_jacobian, lambda: (_w(),)),
    "so3_right_jacobian": (L.so3_right_jacobian, lambda: (_w(),)),
    "so3_left_jacobian_inverse": (L.so3_left_jacobian_inverse, lambda: (_w(),)),
    "so3_right_jacobian_inverse": (L.so3_right_jacobian_inverse, lambda: (_w(),)),
    "se3_hat": (L.se3_hat, lambda: (_xi(),)),
    "se3_vee": (L.se3_vee, lambda: (torch.randn(2, 4, 4, generator=g, dtype=F64),)),
    "se3_exp": (L.se3_exp, lambda: (_xi(),)),
    "se3_log": (L.se3_log, lambda: (_T(),)),
    "se3_inverse": (L.se3_inverse, lambda: (_T(),)),
    "se3_compose": (L.se3_compose, lambda: (_T(), _T())),
    "se3_apply": (L.se3_apply, lambda: (_T(), torch.randn(2, 5, 3, generator=g, dtype=F64))),
    "se3_from_rt": (L.se3_from_rt, lambda: (_R(), torch.randn(2, 3, generator=g, dtype=F64))),
    "se3_to_rt": (L.se3_to_rt, lambda: (_T(),)),
    "se3_adjoint": (L.se3_adjoint, lambda: (_T(),)),
    "se3_left_jacobian": (L.se3_left_jacobian, lambda: (_xi(),)),
    "se3_right_jacobian": (L.se3_right_jacobian, lambda: (_xi(),)),
    "se3_left_jacobian_inverse": (L.se3_left_jacobian_inverse, lambda: (_xi(),)),
    "se3_right_jacobian_inverse": (L.se3_right_jacobian_inverse, lambda: (_xi(),)),
    "se3_interpolate": (L.se3_interpolate, lambda: (_T(), _T(), torch.rand(2, generator=g, dtype=F64))),
    "sl3_hat": (L.sl3_hat, lambda: (torch.randn(2, 8, generator=g, dtype=F64),)),
    "sl3_vee": (L.sl3_vee, lambda: (torch.randn(2, 3, 3, generator=g, dtype=F64),)),
    "sl3_exp": (L.sl3_exp, lambda: (0.3 * torch.randn(2, 8, generator=g, dtype=F64),)),
    "sl3_log": (L.sl3_log, lambda: (L.sl3_exp(0.3 * torch.randn(2, 8, generator=g, dtype=F64)),)),
    "sl3_act": (L.sl3_act, lambda: (L.sl3_exp(0.3 * torch.randn(2, 8, generator=g, dtype=F64)),
                                    torch.randn(2, 5, 2, generator=g, dtype=F64))),
    "matrix_to_quaternion": (L.matrix_to_quaternion, lambda: (_R(),)),
    "quaternion_to_matrix": (L.quaternion_to_matrix, lambda: (_q(),)),
    "quaternion_multiply": (L.quaternion_multiply, lambda: (_q(), _q())),
    "quaternion_conjugate": (L.quaternion_conjugate, lambda: (_q(),)),
    "quaternion_apply": (L.quaternion_apply, lambda: (_q(), torch.randn(2, 3, generator=g, dtype=F64))),
    "quaternion_to_rotvec": (L.quaternion_to_rotvec, lambda: (_q(),)),
    "rotvec_to_quaternion": (L.rotvec_to_quaternion, lambda: (_w(),)),
    "quaternion_slerp": (L.quaternion_slerp, lambda: (_q(), _q(), torch.rand(2, generator=g, dtype=F64))),
    "axis_angle_to_matrix": (L.axis_angle_to_matrix, lambda: (_w(), torch.randn(2, generator=g, dtype=F64))),
    "matrix_to_axis_angle": (L.matrix_to_axis_angle, lambda: (_R(),)),
    "rotvec_to_matrix": (L.rotvec_to_matrix, lambda: (_w(),)),
    "matrix_to_rotvec": (L.matrix_to_rotvec, lambda: (_R(),)),
    "rotation_6d_to_matrix": (L.rotation_6d_to_matrix, lambda: (torch.randn(2, 6, generator=g, dtype=F64),)),
    "matrix_to_rotation_6d": (L.matrix_to_rotation_6d, lambda: (_R(),)),
    "euler_to_matrix": (lambda a: L.euler_to_matrix(a, "zyx"), lambda: (_w(),)),
    "matrix_to_euler": (lambda R: L.matrix_to_euler(R, "XYZ"), lambda: (L.euler_to_matrix(0.5 * _w(), "XYZ"),)),
    "rotation_angle": (L.rotation_angle, lambda: (_R(),)),
    "rotation_angle_between": (L.rotation_angle_between, lambda: (_R(), _R())),
    "geodesic_distance": (L.geodesic_distance, lambda: (_R(), _R())),
}
NOT_DIFFERENTIABLE = {"random_rotation", "random_quaternion"}


def test_every_public_function_is_covered():
    assert set(L.__all__) == set(CASES) | NOT_DIFFERENTIABLE


@pytest.mark.parametrize("name", sorted(CASES))
def test_gradcheck(name):
    fn, make = CASES[name]
    args = tuple(a.detach().requires_grad_(True) for a in make())
    assert torch.autograd.gradcheck(fn, args)
