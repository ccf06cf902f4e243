"""The Brown-Conrady distortion polynomial (OpenCV's 4, 5 and 8-coefficient models): the one
place of its formulas.

The radial factor, the tangential terms and the 2x2 point Jacobian, on coordinates ``(x, y)``
and the coefficients split by :func:`_bc_coeffs`.  :mod:`.distortion` (the public functions),
the undistortion kernels of :mod:`._kernels`, the fused projection of :mod:`._fused`, the
projection Jacobians of :mod:`.jacobians` and bundle adjustment's model
(:mod:`torchcam3d.optim._ba_model`) all compute with these; :mod:`._reference` restates them
plainly for the tests.
"""

from __future__ import annotations

import torch

from .._checks import ShapeError

#: Numbers of Brown-Conrady coefficients accepted (OpenCV's 4, 5 and 8-coefficient models).
BROWN_CONRADY_SIZES = (4, 5, 8)


def _bc_coeffs(coeffs: torch.Tensor) -> tuple[torch.Tensor, ...]:
    """Split ``(..., D)`` into eight ``(...)`` tensors ``k1, k2, p1, p2, k3, k4, k5, k6``.

    Missing trailing coefficients are zeros (``None`` is returned for them so that the rational
    and ``k3`` terms cost nothing when absent).
    """
    D = coeffs.shape[-1]
    if D not in BROWN_CONRADY_SIZES:
        raise ShapeError(
            f"Brown-Conrady distortion must have 4, 5 or 8 coefficients (last dim), got {D}"
        )
    c = coeffs.unbind(-1)
    k3 = c[4] if D >= 5 else None
    k456 = c[5:8] if D == 8 else (None, None, None)
    return (c[0], c[1], c[2], c[3], k3, *k456)


def _addcmul(c, t1, t2):
    """``torch.addcmul(c, t1, t2)``; a broadcast ``c`` (per-camera coefficients) is expanded
    and the product accumulated in place, the same arithmetic (fused multiply-add, bit for bit
    on the CPU kernels) in about half the time of the out-of-place kernel with a broadcast
    first operand."""
    shape = torch.broadcast_shapes(c.shape, t1.shape, t2.shape)
    if tuple(c.shape) == tuple(shape) or not (c.dtype == t1.dtype == t2.dtype):
        return torch.addcmul(c, t1, t2)
    return c.expand(shape).clone().addcmul_(t1, t2)


def _bc_polynomial(r2, c1, c2, c3=None):
    """``1 + c1 r2 + c2 r2^2 + c3 r2^3`` (``c3=None``: no cubic term), Horner in ``addcmul``.

    The one definition of the Brown-Conrady radial polynomials (numerator ``k1, k2, k3``,
    rational denominator ``k4, k5, k6``), shared by the public functions, the undistortion and
    fused projection kernels and bundle adjustment's model.
    """
    inner = c2 if c3 is None else _addcmul(c2, r2, c3)
    return _addcmul(c1, r2, inner).mul_(r2).add_(1)


def _bc_polynomial_slope2(r2, c1, c2, c3=None):
    """Twice the derivative in ``r2`` of :func:`_bc_polynomial`: ``2 c1 + 4 c2 r2 + 6 c3 r2^2``."""
    inner = 4 * c2 if c3 is None else _addcmul(4 * c2, r2, 6 * c3)
    return _addcmul(2 * c1, r2, inner)


def _bc_radial(r2, k1, k2, k3=None, k4=None, k5=None, k6=None):
    """Radial factor ``num / den`` and ``den`` (``None`` without the rational terms)."""
    num = _bc_polynomial(r2, k1, k2, k3)
    if k4 is None:
        return num, None
    den = _bc_polynomial(r2, k4, k5, k6)
    return num / den, den


def _bc_radial_slope2(r2, radial, den, k1, k2, k3=None, k4=None, k5=None, k6=None):
    """``2 d radial / d r2`` given :func:`_bc_radial`'s ``(radial, den)``.

    The factor 2 is the one of ``d r2 / d x = 2 x``: ``d (x radial) / d x = radial + x^2 s``
    with ``s`` the value returned.
    """
    dnum2 = _bc_polynomial_slope2(r2, k1, k2, k3)
    if k4 is None:
        return dnum2
    dden2 = _bc_polynomial_slope2(r2, k4, k5, k6)
    return (dnum2 - radial * dden2).div_(den)


def _bc_apply(x, y, r2, radial, p1, p2):
    """Distorted ``(x_d, y_d)`` from ``r2 = x^2 + y^2`` and the radial factor: the one definition
    of the tangential terms, shared by :func:`_bc_forward`, the fused projection kernel and the
    compiled undistortion's first step.

    Grouped as ``x_d = x (radial + 2 p1 y + 2 p2 x) + p2 r2`` and
    ``y_d = y (radial + 2 p2 x + 2 p1 y) + p1 r2`` (the module docstring's
    ``x radial + 2 p1 x y + p2 (r2 + 2 x^2)`` and its ``y`` twin regrouped): four passes per
    coordinate on fresh temporaries and no ``x^2``, ``x y`` temporaries, which is what keeps the
    fused projection kernel fast.  Autograd- and compile-safe.
    """
    xd = torch.addcmul(radial, y, p1, value=2).addcmul_(x, p2, value=2).mul_(x).addcmul_(r2, p2)
    yd = torch.addcmul(radial, x, p2, value=2).addcmul_(y, p1, value=2).mul_(y).addcmul_(r2, p1)
    return xd, yd


def _bc_forward(x, y, c, with_jacobian: bool, target=None):
    """Distorted ``(x_d, y_d)`` and optionally the symmetric-off-diagonal 2x2 Jacobian.

    ``c = (k1, k2, p1, p2, k3, k4, k5, k6)`` (``None`` for absent coefficients), broadcasting
    with ``x``.  With ``target = (x_t, y_t)`` the first two outputs are the residuals
    ``distort(x, y) - target`` (Newton's method).  Returns ``(x_d, y_d[, a, b, d])`` with
    ``a = d x_d / d x``, ``b = d x_d / d y = d y_d / d x``, ``d = d y_d / d y``; written as
    ``addcmul`` chains on fresh temporaries (few memory passes, autograd- and compile-safe).
    """
    k1, k2, p1, p2, k3, k4, k5, k6 = c
    xx, yy = x * x, y * y
    r2 = xx + yy
    radial, den = _bc_radial(r2, k1, k2, k3, k4, k5, k6)
    ex, ey = _bc_apply(x, y, r2, radial, p1, p2)
    if target is not None:
        ex, ey = ex.sub_(target[0]), ey.sub_(target[1])
    if not with_jacobian:
        return ex, ey
    dr2 = _bc_radial_slope2(r2, radial, den, k1, k2, k3, k4, k5, k6)
    return ex, ey, *_bc_point_jacobian(x, y, xx, yy, x * y, radial, dr2, p1, p2)


def _bc_point_jacobian(x, y, xx, yy, xy, radial, dr2, p1, p2):
    """``(a, b, d)``: ``d x_d / d x``, ``d x_d / d y = d y_d / d x`` and ``d y_d / d y`` of the
    Brown-Conrady map (the one definition: :func:`_bc_forward` and bundle adjustment's model).

    ``xx, yy, xy``: ``x^2, y^2, x y``; ``dr2``: :func:`_bc_radial_slope2` (``None``: constant
    radial factor); ``p1 = p2 = None``: no tangential terms.
    """
    if dr2 is None:
        a, b, d = radial, torch.zeros_like(xy), radial
        if p1 is not None:
            a, d = a.clone(), d.clone()
    else:
        a, b, d = torch.addcmul(radial, xx, dr2), xy * dr2, torch.addcmul(radial, yy, dr2)
    if p1 is not None:
        a = a.addcmul_(y, 2 * p1).addcmul_(x, 6 * p2)
        b = b.addcmul_(x, 2 * p1).addcmul_(y, 2 * p2)
        d = d.addcmul_(y, 6 * p1).addcmul_(x, 2 * p2)
    return a, b, d
