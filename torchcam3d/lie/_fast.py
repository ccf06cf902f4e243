"""Fused forward / analytic backward kernels for ``so3_exp`` and ``se3_exp``.

Plain autograd through Rodrigues' formula stores a dozen ``(N,)`` intermediates and replays as
many small kernels backwards.  Here the forward writes the matrix entries straight into one
preallocated output, and the backward evaluates the closed-form vector-Jacobian product
(derived below), both in chunks of ``_CPU_CHUNK < 32768`` rows on CPU (one chunk on
accelerators, where kernel launches dominate).  That size keeps the working set in cache and
keeps each elementwise kernel below ATen's parallel grain size, so a chunk never waits on a
thread pool (on a loaded machine every parallel region can cost a scheduler time slice).  The
few transcendental functions (``sqrt``, ``sin``, ``cos`` of the half angle) run once over the
whole batch, multi-threaded.

Derivation (``K = hat(w)``, ``t2 = |w|^2``, ``R = I + A K + B K^2``, ``K^2 = w w^T - t2 I``):
for an upstream gradient ``G = dL/dR``,
``dL/dw = 2 dA (w . v) w + A v + 2 dB (w^T G w - t2 tr G) w + B ((G + G^T) w - 2 tr G w)``
with ``v = (G21 - G12, G02 - G20, G10 - G01)`` (so ``<G, hat(u)> = u . v``).
For SE(3), ``t = rho + B (w x rho) + C w x (w x rho)`` and ``h = dL/dt``:
``dL/drho = h - B (w x h) + C w x (w x h)`` and
``dL/dw += B (rho x h) + 2 dB (h . (w x rho)) w
+ C (h (w . rho) + rho (w . h) - 2 (rho . h) w) + 2 dC (h . (w x (w x rho))) w``.

Coefficients (notation of :mod:`._coefficients`, whose ``closed_forms`` and ``series`` are
the one recipe used here) use the short per-dtype series threshold and the closed forms:
the closed forms of ``C, dA, dB, dC`` lose digits to cancellation just
above the threshold, but each multiplies a power of ``|w|`` that restores full absolute
accuracy of the outputs (e.g. ``dB``'s error ``eps / t2`` multiplies a term of size ``t2^{3/2}``).
The backward is replayed with differentiable, safe-``where`` operations when
``create_graph=True``, so double backward works.
"""

from __future__ import annotations

import torch

from .._numerics import series_threshold
from ._coefficients import closed_forms, coefficients, series

__all__ = ["so3_exp_fused", "se3_exp_fused", "functorch_active"]

_CPU_CHUNK = 30_000  # rows: elementwise kernels below ATen's GRAIN_SIZE (32768) run serially


def _chunk(x: torch.Tensor) -> int:
    """Chunk length: cache-sized on CPU; one chunk on accelerators (kernel launches dominate)."""
    return _CPU_CHUNK if x.device.type == "cpu" else max(1, x.shape[0])


def functorch_active() -> bool:
    """True inside ``torch.func`` transforms (vmap, grad, jacrev...): use composable code there."""
    probe = getattr(torch._C, "_are_functorch_transforms_active", None)
    if probe is None:  # unknown torch: assume active, which selects the always-correct path
        return True
    return bool(probe())


# ------------------------------------------------------------------------------------------
# shared formulas (work on plain tensors; used by the fast and the differentiable paths)

def _rot_entries(x, y, z, A, B, t2=None):
    """The nine entries of ``R = cos(t) I + A K + B w w^T`` in row-major order (Rodrigues'
    formula, the one definition: fused kernel, composable path and host floats alike).

    ``t2``: ``x^2 + y^2 + z^2`` when the caller has it already."""
    Bx, By, Bz = B * x, B * y, B * z
    Ax, Ay, Az = A * x, A * y, A * z
    Bxy, Bxz, Byz = Bx * y, Bx * z, By * z
    c = 1 - B * (x * x + y * y + z * z if t2 is None else t2)  # cos t
    return (
        c + Bx * x, Bxy - Az, Bxz + Ay,
        Bxy + Az, c + By * y, Byz - Ax,
        Bxz - Ay, Byz + Ax, c + Bz * z,
    )


def _cross(ax, ay, az, bx, by, bz):
    return ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx


def _so3_vjp_terms(x, y, z, t2, G9, A, B, dA, dB):
    """``dL/dw`` components for the upstream rotation gradient ``G9`` (9 row-major entries)."""
    g00, g01, g02, g10, g11, g12, g20, g21, g22 = G9
    vx, vy, vz = g21 - g12, g02 - g20, g10 - g01
    s01, s02, s12 = g01 + g10, g02 + g20, g12 + g21
    tr = g00 + g11 + g22
    sx = 2 * g00 * x + s01 * y + s02 * z  # (G + G^T) w
    sy = s01 * x + 2 * g11 * y + s12 * z
    sz = s02 * x + s12 * y + 2 * g22 * z
    wGw = 0.5 * (x * sx + y * sy + z * sz)
    wv = x * vx + y * vy + z * vz
    k = 2 * dA * wv + 2 * dB * (wGw - t2 * tr) - 2 * B * tr
    return k * x + A * vx + B * sx, k * y + A * vy + B * sy, k * z + A * vz + B * sz


def _se3_vjp_terms(p, w, t2, G16, A, B, C, dA, dB, dC):
    """``(dL/drho, dL/dw)`` components for the upstream gradient ``G16`` (row-major 4x4)."""
    px, py, pz = p
    x, y, z = w
    G9 = (G16[0], G16[1], G16[2], G16[4], G16[5], G16[6], G16[8], G16[9], G16[10])
    hx, hy, hz = G16[3], G16[7], G16[11]
    gx, gy, gz = _so3_vjp_terms(x, y, z, t2, G9, A, B, dA, dB)
    ax, ay, az = _cross(x, y, z, hx, hy, hz)  # w x h
    bx, by, bz = _cross(x, y, z, ax, ay, az)  # w x (w x h)
    drho = (hx - B * ax + C * bx, hy - B * ay + C * by, hz - B * az + C * bz)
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
    return drho, dw


# ------------------------------------------------------------------------------------------
# fast path helpers: values only (no autograd), chunked

def _columns(a: torch.Tensor) -> list[torch.Tensor]:
    """Contiguous copies of the columns of a chunk: strided operands are ~3x slower to read,
    and every column is used several times."""
    return [c.contiguous() for c in a.unbind(-1)]


def _half_angle_trig(w: torch.Tensor) -> tuple[torch.Tensor, ...]:
    """``t2 = |w|^2``, ``th = t / 2``, ``sin(th)`` and ``cos(th)`` over the whole batch."""
    M = w.shape[0]
    t2 = w.new_empty(M)
    q = w.new_empty(M)
    n = _chunk(w)
    for i in range(0, M, n):
        x, y, z = w[i:i + n].unbind(-1)
        tt = torch.mul(x, x, out=t2[i:i + n])
        tt.addcmul_(y, y).addcmul_(z, z)
        torch.mul(tt, 0.25, out=q[i:i + n])
    th = q.sqrt_()
    return t2, th, torch.sin(th), torch.cos(th)


def _coeffs_fast(trig, sl: slice, names: str) -> dict[str, torch.Tensor]:
    """Coefficient values for the chunk ``sl`` from the precomputed half-angle trigonometry
    ``trig = (t2, th, sin(th), cos(th))`` of :func:`_half_angle_trig`.

    Values only (no autograd runs through this): the closed forms are evaluated on clamped,
    finite inputs and ``torch.lerp`` with a 0/1 weight selects the series exactly (``lerp``
    returns ``end`` exactly for weight 1 and ``start`` for weight 0), several times faster than
    ``torch.where`` on CPU.
    """
    t2, th, sh, ch = (a[sl] for a in trig)
    thr = series_threshold(t2.dtype)
    m = torch.sign(thr - t2).clamp_min_(0)  # 1 where t2 < thr (0 at equality: closed is fine)
    t2s = t2.clamp_min(thr)  # unchanged wherever the closed form is selected
    ths = th.clamp_min(0.5 * thr**0.5)
    closed = closed_forms(names, t2s, ths, sh, ch)
    return {n: torch.lerp(closed[n], series(n, t2, short=True), m) for n in names.split()}


def _fill_chunks(out: torch.Tensor, rows) -> torch.Tensor:
    """``out[sl, k] = rows(sl)[k]`` for each chunk ``sl`` of the rows of ``out`` (``_chunk``)."""
    n = _chunk(out)
    for i in range(0, out.shape[0], n):
        sl = slice(i, i + n)
        for k, e in enumerate(rows(sl)):
            out[sl, k] = e
    return out


class _ExpFunction(torch.autograd.Function):
    """Shared context of the two kernels: the input and its half-angle trigonometry are saved
    (the trigonometry is not differentiable; the backward recomputes what it needs)."""

    @staticmethod
    def setup_context(ctx, inputs, output):
        _, t2, th, sh, ch = output
        ctx.save_for_backward(inputs[0], t2, th, sh, ch)
        ctx.mark_non_differentiable(t2, th, sh, ch)


class _SO3Exp(_ExpFunction):
    @staticmethod
    def forward(w: torch.Tensor):  # (M, 3) -> (M, 9)
        trig = _half_angle_trig(w)

        def rows(sl):
            x, y, z = _columns(w[sl])
            c = _coeffs_fast(trig, sl, "A B")
            return _rot_entries(x, y, z, c["A"], c["B"])

        return _fill_chunks(w.new_empty(w.shape[0], 9), rows), *trig

    @staticmethod
    def backward(ctx, grad, *_):
        w, *trig = ctx.saved_tensors
        grad = grad.contiguous()
        if torch.is_grad_enabled():  # create_graph=True: differentiable, safe-where version
            x, y, z = w.unbind(-1)
            tt = x * x + y * y + z * z
            A, B, dA, dB = coefficients("A B dA dB", tt)
            return torch.stack(_so3_vjp_terms(x, y, z, tt, grad.unbind(-1), A, B, dA, dB), -1)

        def rows(sl):
            x, y, z = _columns(w[sl])
            c = _coeffs_fast(trig, sl, "A B dA dB")
            return _so3_vjp_terms(
                x, y, z, trig[0][sl], _columns(grad[sl]), c["A"], c["B"], c["dA"], c["dB"]
            )

        return _fill_chunks(torch.empty_like(w), rows)


class _SE3Exp(_ExpFunction):
    @staticmethod
    def forward(xi: torch.Tensor):  # (M, 6) -> (M, 16)
        trig = _half_angle_trig(xi[:, 3:])
        out = xi.new_empty(xi.shape[0], 16)
        out[:, 12:15] = 0
        out[:, 15] = 1

        def rows(sl):
            px, py, pz, x, y, z = _columns(xi[sl])
            c = _coeffs_fast(trig, sl, "A B C")
            B, C = c["B"], c["C"]
            r = _rot_entries(x, y, z, c["A"], B)
            ux, uy, uz = _cross(x, y, z, px, py, pz)  # w x rho
            vx, vy, vz = _cross(x, y, z, ux, uy, uz)  # w x (w x rho)
            return (r[0], r[1], r[2], px + B * ux + C * vx, r[3], r[4], r[5], py + B * uy + C * vy,
                    r[6], r[7], r[8], pz + B * uz + C * vz)

        return _fill_chunks(out, rows), *trig

    @staticmethod
    def backward(ctx, grad, *_):
        xi, *trig = ctx.saved_tensors
        grad = grad.contiguous()
        if torch.is_grad_enabled():  # create_graph=True: differentiable, safe-where version
            px, py, pz, x, y, z = xi.unbind(-1)
            tt = x * x + y * y + z * z
            co = coefficients("A B C dA dB dC", tt)
            drho, dw = _se3_vjp_terms((px, py, pz), (x, y, z), tt, grad.unbind(-1), *co)
            return torch.stack((*drho, *dw), -1)

        def rows(sl):
            px, py, pz, x, y, z = _columns(xi[sl])
            c = _coeffs_fast(trig, sl, "A B C dA dB dC")
            drho, dw = _se3_vjp_terms(
                (px, py, pz), (x, y, z), trig[0][sl], _columns(grad[sl]),
                c["A"], c["B"], c["C"], c["dA"], c["dB"], c["dC"],
            )
            return (*drho, *dw)

        return _fill_chunks(torch.empty_like(xi), rows)


def so3_exp_fused(omega: torch.Tensor) -> torch.Tensor:
    """``(..., 3) -> (..., 3, 3)`` Rodrigues with the fused kernels (validated by the caller)."""
    batch = omega.shape[:-1]
    flat = omega.reshape(-1, 3).contiguous()
    return _SO3Exp.apply(flat)[0].reshape(*batch, 3, 3)


def se3_exp_fused(xi: torch.Tensor) -> torch.Tensor:
    """``(..., 6) -> (..., 4, 4)`` SE(3) exponential with the fused kernels."""
    batch = xi.shape[:-1]
    flat = xi.reshape(-1, 6).contiguous()
    return _SE3Exp.apply(flat)[0].reshape(*batch, 4, 4)
