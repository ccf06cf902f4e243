"""Lie groups SO(3), SE(3) and SL(3) on plain tensors, and rotation conversions.

Conventions (see ``docs/lie.md``): tangent vectors of SE(3) are ``(rho, omega)``, translation
first; quaternions are ``(w, x, y, z)``; ``exp(xi + d) = exp(J_l(xi) d) exp(xi) =
exp(xi) exp(J_r(xi) d)`` to first order; SL(3) uses BARF's generator order.
"""

from .conversions import (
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
)
from .euler import euler_to_matrix, matrix_to_euler
from .quaternion import (
    matrix_to_quaternion,
    quaternion_apply,
    quaternion_conjugate,
    quaternion_multiply,
    quaternion_slerp,
    quaternion_to_matrix,
    quaternion_to_rotvec,
    random_quaternion,
    rotvec_to_quaternion,
)
from .se3 import (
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
)
from .sl3 import sl3_act, sl3_exp, sl3_hat, sl3_log, sl3_vee
from .so3 import (
    so3_coefficients,
    so3_exp,
    so3_hat,
    so3_left_jacobian,
    so3_left_jacobian_inverse,
    so3_log,
    so3_right_jacobian,
    so3_right_jacobian_inverse,
    so3_vee,
)

__all__ = [
    # SO(3)
    "so3_hat",
    "so3_vee",
    "so3_exp",
    "so3_log",
    "so3_coefficients",
    "so3_left_jacobian",
    "so3_right_jacobian",
    "so3_left_jacobian_inverse",
    "so3_right_jacobian_inverse",
    # SE(3)
    "se3_hat",
    "se3_vee",
    "se3_exp",
    "se3_log",
    "se3_inverse",
    "se3_compose",
    "se3_apply",
    "se3_from_rt",
    "se3_to_rt",
    "se3_adjoint",
    "se3_left_jacobian",
    "se3_right_jacobian",
    "se3_left_jacobian_inverse",
    "se3_right_jacobian_inverse",
    "se3_interpolate",
    # SL(3)
    "sl3_hat",
    "sl3_vee",
    "sl3_exp",
    "sl3_log",
    "sl3_act",
    # quaternions (w, x, y, z)
    "matrix_to_quaternion",
    "quaternion_to_matrix",
    "quaternion_multiply",
    "quaternion_conjugate",
    "quaternion_apply",
    "quaternion_to_rotvec",
    "rotvec_to_quaternion",
    "quaternion_slerp",
    "random_quaternion",
    # other rotation representations
    "axis_angle_to_matrix",
    "matrix_to_axis_angle",
    "rotvec_to_matrix",
    "matrix_to_rotvec",
    "rotation_6d_to_matrix",
    "matrix_to_rotation_6d",
    "euler_to_matrix",
    "matrix_to_euler",
    "rotation_angle",
    "rotation_angle_between",
    "geodesic_distance",
    "random_rotation",
]
