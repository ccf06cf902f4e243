"""Fused forward / analytic backward kernels for ``so3_exp`` and ``se3_exp``.

Plain autograd through Rodrigues' formula stores a dozen ``(N,)`` intermediates and replays as
many small kernels backwards.  Here the forward computes the matrix entries in cache-sized
chunks into one preallocated output, and the backward evaluates the closed-form vector-Jacobian
product (derived below) in the same chunked way.  The backward is written with differentiable
torch operations and runs unchunked when ``create_graph=True``, so double backward works.

Derivation (``K = hat(w)``, ``t2 = |w|^2``, ``R = I + A K + B K^2``, ``K^2 = w w^T - t2 I``):
for an upstream gradient ``G = dL/dR``,
``dL/dw = 2 dA (w . g) w + A g + 2 dB (w^T G w - t2 tr G) w + B ((G + G^T) w - 2 tr G w)``
with ``g = (G21 - G12, G02 - G20, G10 - G01)`` (so ``<G, hat(v)> = v . g``).
For SE(3), ``t = rho + B (w x rho) + C w x (w x rho)`` and ``h = dL/dt``:
``dL/drho = h - B (w x h) + C w x (w x h)`` and
``dL/dw += B (rho x h) + 2 dB (h . (w x rho)) w
+ C (h (w . rho) + rho (w . h) - 2 (rho . h) w) + 2 dC (h . (w x (w x rho))) w``.
"""

from __future__ import annotations

import torch

from ._coefficients import coefficients

__all__ = ["so3_exp_fused", "se3_exp_fused", "functorch_active"]

_CHUNK = 1 << 15


def functorch_active() -> bool:
    """True inside ``torch.func`` transforms (vmap, grad, jacrev...): use composable code there."""
    probe = getattr(torch._C, "_are_functorch_transforms_active", None)
    if probe is None:  # older torch: assume active, which selects the always-correct path
        return True
    return bool(probe())


def _rot_entries(x, y, z, A, B):
    """The nine entries of ``R = cos(t) I + A K + B w w^T`` in row-major order."""
    Bx, By, Bz = B * x, B * y, B * z
    Ax, Ay, Az = A * x, A * y, A * z
    Bxy, Bxz, Byz = Bx * y, Bx * z, By * z
    c = 1 - B * (x * x + y * y + z * z)  # cos t
    return (
        c + Bx * x, Bxy - Az, Bxz + Ay,
        Bxy + Az, c + By * y, Byz - Ax,
        Bxz - Ay, Byz + Ax, c + Bz * z,
    )


def _so3_values(w: torch.Tensor, out: torch.Tensor) -> None:
    """``w (c, 3) -> out (c, 9)`` rotation entries."""
    x, y, z = w.unbind(-1)
    A, B = coefficients("A B", x * x + y * y + z * z)
    torch.stack(_rot_entries(x, y, z, A, B), dim=-1, out=out)


def _so3_vjp_parts(x, y, z, t2, G):
    """Shared pieces of the SO(3) VJP: returns ``(gx, gy, gz)`` for upstream ``G (c, 9)``."""
    g00, g01, g02, g10, g11, g12, g20, g21, g22 = G.unbind(-1)
    A, B, dA, dB = coefficients("A B dA dB", t2)
    vx, vy, vz = g21 - g12, g02 - g20, g10 - g01
    s01, s02, s12 = g01 + g10, g02 + g20, g12 + g21
    tr = g00 + g11 + g22
    # (G + G^T) w
    sx = 2 * g00 * x + s01 * y + s02 * z
    sy = s01 * x + 2 * g11 * y + s12 * z
    sz = s02 * x + s12 * y + 2 * g22 * z
    wGw = 0.5 * (x * sx + y * sy + z * sz)
    wv = x * vx + y * vy + z * vz
    k = 2 * dA * wv + 2 * dB * (wGw - t2 * tr) - 2 * B * tr
    return k * x + A * vx + B * sx, k * y + A * vy + B * sy, k * z + A * vz + B * sz


def _so3_vjp(w: torch.Tensor, G: torch.Tensor) -> torch.Tensor:
    x, y, z = w.unbind(-1)
    gx, gy, gz = _so3_vjp_parts(x, y, z, x * x + y * y + z * z, G)
    return torch.stack((gx, gy, gz), dim=-1)


def _cross(ax, ay, az, bx, by, bz):
    return ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx


def _se3_values(xi: torch.Tensor, out: torch.Tensor) -> None:
    """``xi (c, 6) -> out (c, 16)`` transform entries (row-major 4x4)."""
    px, py, pz, x, y, z = xi.unbind(-1)
    A, B, C = coefficients("A B C", x * x + y * y + z * z)
    r = _rot_entries(x, y, z, A, B)
    ux, uy, uz = _cross(x, y, z, px, py, pz)  # w x rho
    vx, vy, vz = _cross(x, y, z, ux, uy, uz)  # w x (w x rho)
    tx, ty, tz = px + B * ux + C * vx, py + B * uy + C * vy, pz + B * uz + C * vz
    zero = torch.zeros_like(x)
    one = torch.ones_like(x)
    torch.stack(
        (r[0], r[1], r[2], tx, r[3], r[4], r[5], ty, r[6], r[7], r[8], tz, zero, zero, zero, one),
        dim=-1,
        out=out,
    )


def _se3_vjp(xi: torch.Tensor, G: torch.Tensor) -> torch.Tensor:
    px, py, pz, x, y, z = xi.unbind(-1)
    t2 = x * x + y * y + z * z
    G = G.unflatten(-1, (4, 4))
    GR = G[..., :3, :3].flatten(-2)
    hx, hy, hz = G[..., :3, 3].unbind(-1)
    gx, gy, gz = _so3_vjp_parts(x, y, z, t2, GR)
    B, C, dB, dC = coefficients("B C dB dC", t2)
    # d/drho = V^T h = h - B (w x h) + C w x (w x h)
    ax, ay, az = _cross(x, y, z, hx, hy, hz)
    bx, by, bz = _cross(x, y, z, ax, ay, az)
    drho = (hx - B * ax + C * bx, hy - B * ay + C * by, hz - B * az + C * bz)
    # d/dw of h . t
    ux, uy, uz = _cross(x, y, z, px, py, pz)  # w x rho
    vx, vy, vz = _cross(x, y, z, ux, uy, uz)  # w x (w x rho)
    qx, qy, qz = _cross(px, py, pz, hx, hy, hz)  # rho x h
    w_rho = x * px + y * py + z * pz
    w_h = x * hx + y * hy + z * hz
    rho_h = px * hx + py * hy + pz * hz
    h_u = hx * ux + hy * uy + hz * uz
    h_v = hx * vx + hy * vy + hz * vz
    k = 2 * dB * h_u + 2 * dC * h_v - 2 * C * rho_h
    dw = (
        gx + B * qx + C * (hx * w_rho + px * w_h) + k * x,
        gy + B * qy + C * (hy * w_rho + py * w_h) + k * y,
        gz + B * qz + C * (hz * w_rho + pz * w_h) + k * z,
    )
    return torch.stack((*drho, *dw), dim=-1)


def _chunked(fn, x: torch.Tensor, width: int) -> torch.Tensor:
    out = x.new_empty(x.shape[0], width)
    for i in range(0, x.shape[0], _CHUNK):
        fn(x[i:i + _CHUNK], out[i:i + _CHUNK])
    return out


def _chunked_vjp(fn, x: torch.Tensor, G: torch.Tensor) -> torch.Tensor:
    if torch.is_grad_enabled():  # create_graph=True: differentiable, unchunked
        return fn(x, G)
    out = torch.empty_like(x)
    for i in range(0, x.shape[0], _CHUNK):
        out[i:i + _CHUNK] = fn(x[i:i + _CHUNK], G[i:i + _CHUNK])
    return out


class _SO3Exp(torch.autograd.Function):
    @staticmethod
    def forward(w: torch.Tensor) -> torch.Tensor:  # (M, 3) -> (M, 9)
        return _chunked(_so3_values, w, 9)

    @staticmethod
    def setup_context(ctx, inputs, output):
        ctx.save_for_backward(inputs[0])

    @staticmethod
    def backward(ctx, grad):
        (w,) = ctx.saved_tensors
        return _chunked_vjp(_so3_vjp, w, grad.contiguous())


class _SE3Exp(torch.autograd.Function):
    @staticmethod
    def forward(xi: torch.Tensor) -> torch.Tensor:  # (M, 6) -> (M, 16)
        return _chunked(_se3_values, xi, 16)

    @staticmethod
    def setup_context(ctx, inputs, output):
        ctx.save_for_backward(inputs[0])

    @staticmethod
    def backward(ctx, grad):
        (xi,) = ctx.saved_tensors
        return _chunked_vjp(_se3_vjp, xi, grad.contiguous())


def so3_exp_fused(omega: torch.Tensor) -> torch.Tensor:
    """``(..., 3) -> (..., 3, 3)`` Rodrigues with the fused kernels (validated by the caller)."""
    batch = omega.shape[:-1]
    flat = omega.reshape(-1, 3).contiguous()
    return _SO3Exp.apply(flat).reshape(*batch, 3, 3)


def se3_exp_fused(xi: torch.Tensor) -> torch.Tensor:
    """``(..., 6) -> (..., 4, 4)`` SE(3) exponential with the fused kernels."""
    batch = xi.shape[:-1]
    flat = xi.reshape(-1, 6).contiguous()
    return _SE3Exp.apply(flat).reshape(*batch, 4, 4)
