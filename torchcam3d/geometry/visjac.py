"""Image Jacobians (interaction matrices) for visual servoing, and optical flow fields.

All Jacobians map the camera's spatial velocity ``nu = (v, omega)`` (linear then angular,
camera frame, the tangent order of :mod:`torchcam3d.lie`) to feature velocities:
``d feature / dt = J @ nu``.  References: Hutchinson, Hager & Corke, "A tutorial on visual
servo control", IEEE T-RA 1996 (points); Chaumette & Hutchinson, IEEE RAM 2006/2007 (lines,
polar points); Espiau, Chaumette & Rives, IEEE T-RA 1992 (lines, ellipses).
"""

from __future__ import annotations

import math

import torch

from .._checks import broadcast_batch, check_shape, validate_args

__all__ = ["visjac_p", "visjac_p_normalised", "visjac_p_polar", "visjac_l", "visjac_e", "flowfield"]


@validate_args(xy=("...", 2), agree=("depth",), floating=True)
def visjac_p_normalised(xy: torch.Tensor, depth: torch.Tensor | float) -> torch.Tensor:
    """Point Jacobian in normalised image coordinates ``xy (..., 2)`` -> ``(..., 2, 6)``.

    ``[[-1/Z, 0, x/Z, x y, -(1 + x^2), y], [0, -1/Z, y/Z, 1 + y^2, -x y, -x]]``.
    """
    x, y = xy[..., 0], xy[..., 1]
    iz = 1.0 / torch.as_tensor(depth, dtype=xy.dtype, device=xy.device).expand_as(x)
    z0 = torch.zeros_like(x)
    r1 = torch.stack([-iz, z0, x * iz, x * y, -(1 + x * x), y], -1)
    r2 = torch.stack([z0, -iz, y * iz, 1 + y * y, -x * y, -x], -1)
    return torch.stack([r1, r2], -2)


@validate_args(K=(3, 3), pixels=("...", 2), agree=("depth",))
def visjac_p(K: torch.Tensor, pixels: torch.Tensor, depth: torch.Tensor | float) -> torch.Tensor:
    """Point Jacobian in pixels: ``diag(fx, fy) @ visjac_p_normalised`` ``(..., 2, 6)``.

    Args:
        K: ``(3, 3)`` intrinsics (torchcam3d pixels); pixels: ``(..., 2)``; depth: camera-frame
            ``Z`` of each point, ``(...)`` or a scalar.

    Examples:
        >>> K = torch.tensor([[800.0, 0, 500.5], [0, 800, 500.5], [0, 0, 1]], dtype=torch.float64)
        >>> visjac_p(K, torch.tensor([200.5, 300.5], dtype=torch.float64), 2.0)[0].tolist()
        [-400.0, 0.0, -150.0, 75.0, -912.5, -200.0]
    """
    check_shape(K, (3, 3), "K")
    xy = (pixels - K[:2, 2]) / torch.stack([K[0, 0], K[1, 1]])
    J = visjac_p_normalised(xy, depth)
    return J * torch.stack([K[0, 0], K[1, 1]]).unsqueeze(-1)


@validate_args(phi_r=("...", 2), agree=("depth",), floating=True)
def visjac_p_polar(phi_r: torch.Tensor, depth: torch.Tensor | float) -> torch.Tensor:
    """Jacobian of a point in polar normalised coordinates ``(phi, r)`` -> ``(..., 2, 6)``.

    Rows ``d phi / dt`` and ``d r / dt`` (Corke, Spindler & Chaumette, IROS 2009), with
    ``x = r cos(phi)``, ``y = r sin(phi)`` and the same velocity convention as :func:`visjac_p`.
    """
    phi, r = phi_r[..., 0], phi_r[..., 1]
    c, s = torch.cos(phi), torch.sin(phi)
    iz = 1.0 / torch.as_tensor(depth, dtype=phi_r.dtype, device=phi_r.device).expand_as(r)
    z0 = torch.zeros_like(r)
    k = 1 + r * r
    jphi = torch.stack([s * iz / r, -c * iz / r, z0, c / r, s / r, -torch.ones_like(r)], -1)
    jr = torch.stack([-c * iz, -s * iz, r * iz, k * s, -k * c, z0], -1)
    return torch.stack([jphi, jr], -2)


@validate_args(theta_rho=("...", 2), plane=("...", 4), floating=True, broadcast=True)
def visjac_l(theta_rho: torch.Tensor, plane: torch.Tensor) -> torch.Tensor:
    """Jacobian of an image line ``x cos(theta) + y sin(theta) = rho`` -> ``(..., 2, 6)``.

    Args:
        theta_rho: ``(..., 2)`` line parameters (normalised image coordinates).
        plane: ``(..., 4)`` plane ``a X + b Y + c Z + d = 0`` (camera frame) containing the 3D
            line, ``d != 0``.

    Rows ``d theta / dt`` and ``d rho / dt`` (Espiau et al. 1992; Chaumette 2004).
    """
    batch = broadcast_batch(("theta_rho", theta_rho.shape[:-1]), ("plane", plane.shape[:-1]))
    theta_rho, plane = theta_rho.expand(*batch, 2), plane.expand(*batch, 4)
    th, rho = theta_rho[..., 0], theta_rho[..., 1]
    a, b, c, d = plane.unbind(-1)
    if bool((d == 0).any()):
        raise ValueError("the plane must not pass through the camera centre (d != 0)")
    ct, st = torch.cos(th), torch.sin(th)
    lt = (a * st - b * ct) / d
    lr = (a * rho * ct + b * rho * st + c) / d
    one = torch.ones_like(rho)
    z0 = torch.zeros_like(rho)
    jt = torch.stack([lt * ct, lt * st, -lt * rho, -rho * ct, -rho * st, -one], -1)
    jr = torch.stack(
        [lr * ct, lr * st, -lr * rho, (1 + rho * rho) * st, -(1 + rho * rho) * ct, z0], -1
    )
    return torch.stack([jt, jr], -2)


def _ellipse_points(E: torch.Tensor, n: int) -> torch.Tensor:
    A = torch.stack([torch.stack([torch.ones_like(E[0]), -E[1]]), torch.stack([-E[1], E[0]])])
    b = E[2:4]
    if not bool(torch.linalg.eigvalsh(A).min() > 0):
        raise ValueError("the parameters do not describe an ellipse (E0 > E1^2 is required)")
    centre = -torch.linalg.solve(A, b)
    r = float(b @ centre * -1 - E[4])
    if not r > 0:
        raise ValueError("the ellipse is empty (imaginary) for these parameters")
    evals, evecs = torch.linalg.eigh(A)
    t = torch.linspace(0, 2 * math.pi, n + 1, dtype=E.dtype, device=E.device)[:-1]
    circ = torch.stack([torch.cos(t), torch.sin(t)], -1) * (r / evals).sqrt()
    return centre + circ @ evecs.T


@validate_args(E=(5,), plane=(4,), supported=True)
def visjac_e(E: torch.Tensor, plane: torch.Tensor) -> torch.Tensor:
    """Jacobian ``(5, 6)`` of the ellipse ``u^2 + E0 v^2 - 2 E1 u v + 2 E2 u + 2 E3 v + E4 = 0``.

    ``E (5,)`` are machinevisiontoolbox's ellipse parameters (normalised image coordinates),
    ``plane (4,)`` the camera-frame plane ``a X + b Y + c Z + d = 0`` of the 3D conic.  The
    Jacobian is exact: every ellipse point moves with the point Jacobian at depth
    ``1/Z = -(a x + b y + c) / d``, and ``d f/dt = 0`` on the ellipse gives a linear system for
    ``dE/dt``, solved by least squares on 16 points of the ellipse.
    """
    pts = _ellipse_points(E, 16)
    x, y = pts[:, 0], pts[:, 1]
    a, b, c, d = plane.unbind()
    if float(d) == 0:
        raise ValueError("the plane must not pass through the camera centre (d != 0)")
    depth = -d / (a * x + b * y + c)
    Lp = visjac_p_normalised(pts, depth)  # (16, 2, 6)
    grad = torch.stack(
        [2 * x - 2 * E[1] * y + 2 * E[2], 2 * E[0] * y - 2 * E[1] * x + 2 * E[3]], -1
    )
    dfdE = torch.stack([y * y, -2 * x * y, 2 * x, 2 * y, torch.ones_like(x)], -1)  # (16, 5)
    rhs = -(grad.unsqueeze(-2) @ Lp).squeeze(-2)  # (16, 6)
    return torch.linalg.lstsq(dfdE, rhs).solution


@validate_args(K=(3, 3), velocity=(6,), supported=True)
def flowfield(
    K: torch.Tensor,
    velocity: torch.Tensor,
    depth: float = 2.0,
    *,
    height: int,
    width: int,
    step: int = 50,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Optical flow ``(pixels (M, 2), flow (M, 2))`` (pixels per unit time) of a camera moving
    with ``velocity (6,)`` = ``(v, omega)`` in front of a fronto-parallel scene at ``depth``,
    sampled on a grid with ``step`` pixels spacing (machinevisiontoolbox's ``flowfield``)."""
    us = torch.arange(step / 2, width, step, dtype=K.dtype, device=K.device)
    vs = torch.arange(step / 2, height, step, dtype=K.dtype, device=K.device)
    V, U = torch.meshgrid(vs, us, indexing="ij")
    pix = torch.stack([U.reshape(-1), V.reshape(-1)], -1)
    flow = (visjac_p(K, pix, depth) @ velocity).reshape(-1, 2)
    return pix, flow
