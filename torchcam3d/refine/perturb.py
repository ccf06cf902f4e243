"""Pose perturbation protocols for refinement experiments.

BARF (``model/barf.py``, ``Graph.__init__`` of the Blender runs) draws ``xi ~ N(0, 0.15^2 I_6)``
per training camera and composes it on the *right* of the world-to-camera matrix,
``P = P_gt @ exp(xi)`` (its ``pose.compose([pose_noise, pose_GT])`` applies the noise first):
the noise acts in the world frame, about 15 degrees of rotation and 0.26 units of translation
on average for the lego cameras. The twist is isotropic, so the order of its components
(BARF: rotation first; torchcam3d: ``(rho, omega)``) does not change the distribution.
"""

from __future__ import annotations

import math

import torch

from .._checks import check_floating, check_shape
from ..lie import se3_exp, se3_from_rt, so3_exp

__all__ = ["perturb_se3", "perturb_rotation_translation"]


def perturb_se3(cam_from_world: torch.Tensor, std: float = 0.15,
                generator: torch.Generator | None = None) -> torch.Tensor:
    """BARF's perturbation ``P = P_gt @ se3_exp(xi)``, ``xi ~ N(0, std^2 I_6)``.

    Args:
        cam_from_world: ``(N, 4, 4)`` true cameras.
        std: standard deviation of every twist component (BARF: 0.15).
        generator: random generator (the draw is made on the CPU in float64, so one seed gives
            the same perturbation on every device and dtype).

    Returns:
        ``(N, 4, 4)`` perturbed cameras.

    Examples:
        >>> T = torch.eye(4).expand(3, 4, 4)
        >>> perturb_se3(T, 0.0).allclose(T)
        True
    """
    n = check_shape(cam_from_world, ("N", 4, 4), "cam_from_world")["N"]
    check_floating(cam_from_world, "cam_from_world")
    xi = torch.randn(n, 6, dtype=torch.float64, generator=generator) * std
    noise = se3_exp(xi).to(cam_from_world)
    return cam_from_world @ noise


def perturb_rotation_translation(
    cam_from_world: torch.Tensor, rotation_deg: float, translation: float,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """Independent rotation and translation noise applied in each camera's frame.

    ``cam_from_world_noisy = [[R_n, t_n], [0, 1]] @ cam_from_world`` with ``R_n = exp(omega)``,
    ``omega ~ N(0, (rotation_deg in radians)^2 I_3)`` and ``t_n ~ N(0, translation^2 I_3)``:
    the camera turns about its own centre and its centre moves by ``-R^T t_n``.

    Args:
        cam_from_world: ``(N, 4, 4)``.
        rotation_deg: per-axis standard deviation of the rotation vector, degrees.
        translation: per-axis standard deviation of the translation, scene units.
        generator: random generator (CPU, float64 draw).

    Returns:
        ``(N, 4, 4)`` perturbed cameras.
    """
    n = check_shape(cam_from_world, ("N", 4, 4), "cam_from_world")["N"]
    check_floating(cam_from_world, "cam_from_world")
    omega = torch.randn(n, 3, dtype=torch.float64, generator=generator) * math.radians(rotation_deg)
    t = torch.randn(n, 3, dtype=torch.float64, generator=generator) * translation
    noise = se3_from_rt(so3_exp(omega), t).to(cam_from_world)
    return noise @ cam_from_world
