"""Lie groups SO(3), SE(3) (and SL(3) for homographies) on plain tensors."""

from .conversions import matrix_to_quaternion, quaternion_to_matrix
from .se3 import (
    se3_apply,
    se3_compose,
    se3_exp,
    se3_from_rt,
    se3_hat,
    se3_inverse,
    se3_log,
    se3_to_rt,
    se3_vee,
)
from .so3 import so3_coefficients, so3_exp, so3_hat, so3_log, so3_vee

__all__ = [
    "so3_hat",
    "so3_vee",
    "so3_exp",
    "so3_log",
    "so3_coefficients",
    "se3_hat",
    "se3_vee",
    "se3_exp",
    "se3_log",
    "se3_inverse",
    "se3_compose",
    "se3_apply",
    "se3_from_rt",
    "se3_to_rt",
    "matrix_to_quaternion",
    "quaternion_to_matrix",
]
