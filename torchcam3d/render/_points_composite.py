"""Front-to-back compositing of per-tile splat lists in slabs (the core of render/points.py).

Every non-empty 4x4-pixel tile owns a depth-ordered list of splats. The lists are walked in
*slabs* of ``SLAB`` consecutive list slots for all still-active tiles at once: one gather of the
slab's splat rows, ``-maha/2`` over the tile's 16 pixels as one matmul of per-slot quadratic
coefficients with the offset monomials, alphas, a cumulative product of ``1 - alpha`` seeded
with the carried transmittance, and one batched matmul for the weighted colour/depth sums.
Tiles leave the walk when their list ends or when every pixel has terminated (3DGS's rule: a
splat is skipped, and the pixel's list ends, where it would push the transmittance below
``min_transmittance``). The backward is analytic and walks the same slabs once: the suffix
sums of ``w_i dL/dw_i`` come from a running prefix and the per-pixel totals ``out . dL/dout``.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
import torch.nn.functional as nnf
from torch.autograd.function import once_differentiable

TILE = 4  # tile side in pixels
SLAB = 32  # list slots composited per step
SIGMA_CUTOFF2 = 9.0  # 3-sigma ellipse
DISK_CUTOFF2 = 1.0  # hard disks: the 1-sigma ellipse


class Plan(NamedTuple):
    """What the compositor walks (built without gradients by ``points.py``)."""

    splat: torch.Tensor  #: ``(E,)`` table rows of the (splat, tile) entries, grouped by tile
    start: torch.Tensor  #: ``(nT,)`` first entry of each non-empty tile, lists longest first
    length: torch.Tensor  #: ``(nT,)`` list lengths, non-increasing
    origin: torch.Tensor  #: ``(nT, 2)`` centre of each tile's first pixel
    alpha_threshold: float
    max_alpha: float
    min_transmittance: float
    disk: bool
    chunk_size: int  #: (slot, pixel) elements per step at most (bounds the temporaries)


def tile_basis(dtype, device):
    """``(6, TILE^2)`` monomials ``(1, qx, qy, qx^2, qx qy, qy^2)`` of the in-tile offsets."""
    q = torch.arange(TILE * TILE, device=device)
    qx, qy = (q % TILE).to(dtype), torch.div(q, TILE, rounding_mode="floor").to(dtype)
    return torch.stack((torch.ones_like(qx), qx, qy, qx * qx, qx * qy, qy * qy))


def quadratic(rows, origin):
    """``-maha / 2`` as a quadratic in the in-tile pixel offsets: ``(A, S, 6)`` coefficients.

    ``rows (A, S, >=5)`` hold ``(mean x, mean y, a, b, c)``; ``origin (A, 2)`` is the centre
    of each tile's first pixel. With ``(u, v) = origin - mean`` and offsets ``(qx, qy)``,
    ``maha = a (u+qx)^2 + 2 b (u+qx)(v+qy) + c (v+qy)^2``.
    """
    u = origin[:, None, 0] - rows[..., 0]
    v = origin[:, None, 1] - rows[..., 1]
    a, b, c = rows[..., 2], rows[..., 3], rows[..., 4]
    au_bv, bu_cv = a * u + b * v, b * u + c * v
    coef = torch.stack((u * au_bv + v * bu_cv, 2 * au_bv, 2 * bu_cv, a, 2 * b, c), -1)
    return coef.mul_(-0.5), u, v, au_bv, bu_cv


def alphas(m, op, alpha_threshold, max_alpha, disk, clamp):
    """Alphas ``(A, S, TILE^2)`` from ``m = -maha/2`` (overwritten), the kernel ``e`` of the
    kept pixels (``exp(m)``, or 1 inside a disk) and ``op * e`` before the clamp."""
    # kept: inside the cut-off ellipse and op * e >= threshold (a per-row bound on m)
    with torch.no_grad():
        if disk:
            lo = torch.where(op >= alpha_threshold, -0.5 * DISK_CUTOFF2, torch.inf)
        else:
            lo = (torch.log(alpha_threshold / op) if alpha_threshold > 0
                  else torch.full_like(op, -torch.inf))
            lo = torch.clamp(lo, min=-0.5 * SIGMA_CUTOFF2)
    drop = m < lo.unsqueeze(-1)
    if disk:
        e = drop.logical_not_().to(m.dtype)
    else:  # exp of finite, non-underflowing values only: exp(-inf) takes a slow path on CPUs
        e = torch.exp_(m.masked_fill_(drop, 0.0)).masked_fill_(drop, 0.0)
    ar = e * op.unsqueeze(-1)
    alpha = ar.clamp(max=max_alpha) if clamp else ar
    return e, ar, alpha


def _fast_alphas(coef, op, basis, alpha_threshold):
    """``op * exp(m)`` where kept, else 0 (threshold > 0, no clamp): 4 passes per element.

    The row bound ``lo = max(log(threshold / op), -4.5)`` is folded into the constant
    coefficient, so the kept test is ``m - lo > 0`` and ``alpha = exp(m - lo) * op e^lo``.
    Dropped entries are set to -20 before the ``exp`` (whose underflow path is ~80x slower
    on CPUs than its normal range) and to 0 after it.
    """
    with torch.no_grad():
        lo = torch.log(alpha_threshold / op).clamp(min=-0.5 * SIGMA_CUTOFF2, max=1.0)
        scale = op * torch.exp(lo)  # (A, S); 0 for zero opacity
    coef[..., 0] -= lo
    A, S = op.shape
    x = (coef.reshape(-1, 6) @ basis).reshape(A, S, -1)
    nnf.threshold_(x, 0.0, -20.0)  # kept: m - lo > 0
    x = nnf.threshold_(torch.exp_(x), 1e-3, 0.0)  # kept: exp(m - lo) >= 1, dropped: e^-20
    return x.mul_(scale.unsqueeze(-1))


class _Slab(NamedTuple):
    tiles: torch.Tensor  # (A,) positions in the plan
    idx: torch.Tensor  # (A * S,) table rows (padding: the last row)
    rows: torch.Tensor  # (A, S, 6 + F)
    alpha: torch.Tensor  # (A, S, Q)
    t_before: torch.Tensor  # (A, S, Q) transmittance before the slot, 0 where skipped
    w: torch.Tensor  # (A, S, Q) compositing weights t_before * alpha
    om: torch.Tensor  # (A, S, Q) 1 - alpha
    keep: torch.Tensor | None  # (A, S, Q) bool, False where skipped (None: nothing skipped)


def _gather(table, plan, tiles, first, slots):
    """Rows ``(A, S, 6 + F)`` of list slots ``first + arange(S)`` of ``tiles``."""
    s = first + torch.arange(slots, device=table.device)
    pad = s >= plan.length[tiles, None]
    pos = (plan.start[tiles, None] + s).clamp(max=max(plan.splat.numel() - 1, 0))
    idx = torch.where(pad, table.shape[0] - 1, plan.splat[pos]).reshape(-1)
    return idx, torch.index_select(table, 0, idx).reshape(len(tiles), slots, -1)


def _slab_forward(rows, origin, t0, plan, basis, fast, clamp):
    """Alphas, transmittances and weights of one slab; ``t0 (A, Q)`` carried in."""
    A, S, _ = rows.shape
    coef = quadratic(rows, origin)[0]
    if fast:
        alpha = _fast_alphas(coef, rows[..., 5], basis, plan.alpha_threshold)
    else:
        m = (coef.reshape(-1, 6) @ basis).reshape(A, S, -1)
        alpha = alphas(m, rows[..., 5], plan.alpha_threshold, plan.max_alpha, plan.disk,
                       clamp)[2]
    t = torch.empty(A, S + 1, alpha.shape[-1], dtype=alpha.dtype, device=alpha.device)
    t[:, 0] = t0
    om = torch.sub(1.0, alpha, out=t[:, 1:])
    t = torch.cumprod(t, 1)
    t_before, keep = t[:, :-1], None
    # 3DGS: skip the splat (and the rest of the list) where T would drop below the minimum
    if bool((t[:, -1] < plan.min_transmittance).any()):  # T only decreases along the list
        keep = t[:, 1:] >= plan.min_transmittance
        t_before = torch.where(keep, t_before, 0.0)
    return alpha, t_before, t_before * alpha, om, keep, t[:, -1]


class SlabComposite(torch.autograd.Function):
    """``table (R + 1, 6 + F)`` rows ``(mean x, mean y, conic a, b, c, opacity, features)``
    (last row: padding, opacity 0) -> per-tile ``sum_i w_i (feat_i, 1)`` ``(nT, TILE^2, F + 1)``
    (the last channel is ``1 - T_final``) and the final transmittance ``(nT, TILE^2)``.

    The transmittance output passes its gradient through the last channel (``T_final =
    1 - sum_i w_i`` over the composited splats), so the backward needs only the suffix sums of
    ``w_i dL/dw_i``; their per-pixel totals are ``out . dL/dout``.
    """

    @staticmethod
    def forward(ctx, table, plan, basis):
        nT, Q = plan.length.numel(), TILE * TILE
        clamp = bool((table[:, 5] > plan.max_alpha).any())
        fast = not plan.disk and plan.alpha_threshold > 0 and not clamp
        shape = table.shape
        table = torch.cat((table, torch.ones_like(table[:, :1])), 1)  # features + (1,)
        out = table.new_zeros(nT, Q, table.shape[1] - 6)
        t_run = table.new_ones(nT, Q)  # transmittance so far, skipped splats included
        slabs, active, first = [], torch.arange(nT, device=table.device), 0
        longest = int(plan.length[0]) if nT else 0
        S = min(SLAB, longest)
        per = max(1, plan.chunk_size // (S * Q)) if S else 1
        while first < longest:
            active = active[plan.length[active] > first]
            active = active[(t_run[active] >= plan.min_transmittance).any(-1)]
            if not active.numel():
                break
            for tiles in active.split(per):
                idx, rows = _gather(table, plan, tiles, first, S)
                alpha, t_before, w, om, keep, t_last = _slab_forward(
                    rows, plan.origin[tiles], t_run[tiles], plan, basis, fast, clamp)
                t_run[tiles] = t_last
                out.index_add_(0, tiles, torch.bmm(w.transpose(1, 2), rows[..., 6:]))
                slabs.append(_Slab(tiles, idx, rows, alpha, t_before, w, om, keep))
            first += S
        # where a pixel's list ended early, T_final is 1 - sum w (the transmittance at its
        # last composited splat); elsewhere the product itself
        done = t_run < plan.min_transmittance
        t_final = torch.where(done, (1.0 - out[..., -1]).clamp(min=0.0), t_run)
        ctx.slabs, ctx.plan, ctx.table_shape = slabs, plan, shape
        ctx.flags = (fast, clamp)
        ctx.save_for_backward(basis, out)
        return out[..., :-1], t_final

    @staticmethod
    @once_differentiable
    def backward(ctx, g_out, g_t):
        basis, out = ctx.saved_tensors
        g_out = torch.cat((g_out, g_t.neg().unsqueeze(-1)), -1)  # T_final = 1 - sum w
        rem = (g_out * out).sum(-1)  # sum_i w_i dL/dw_i per pixel, minus the prefix so far
        R, K = ctx.table_shape
        g_table = g_out.new_zeros(R, K + 1)
        if ctx.slabs:
            # every slab's rows go into one buffer and are accumulated by one index_add_: much
            # faster on a CPU than one call per slab of a few thousand short rows (which stays
            # below the parallel grain size)
            n = [sl.idx.numel() for sl in ctx.slabs]
            g_rows = g_out.new_empty(sum(n), K + 1)
            for sl, out in zip(ctx.slabs, g_rows.split(n), strict=True):
                _slab_backward(sl, g_out[sl.tiles], rem, ctx.plan, basis, *ctx.flags,
                               out=out.view(sl.rows.shape))
            g_table.index_add_(0, torch.cat([sl.idx for sl in ctx.slabs]), g_rows)
        return g_table[:, :K], None, None


def _slab_backward(sl, go, rem, plan, basis, fast, clamp, out):
    """Gradients ``(A, S, 6 + F)`` of one slab's rows, written to ``out``; advances ``rem``
    (in place)."""
    rows, alpha, w = sl.rows, sl.alpha, sl.w
    A, S, Q = alpha.shape
    op = rows[..., 5]
    g_rows = out
    g_feat = torch.bmm(w, go)  # (A, S, F + 1)
    g_rows[..., 6:] = g_feat
    g_w = torch.bmm(rows[..., 6:], go.transpose(1, 2))  # dL/dw (A, S, Q)
    cum = torch.mul(w, g_w).cumsum_(1)
    r = rem[sl.tiles]
    rem[sl.tiles] = r - cum[:, -1]
    after = torch.sub(r.unsqueeze(1), cum, out=cum).div_(sl.om)  # sum_{j>i} w_j g_j / (1-a_i)
    g_alpha = g_w.mul_(sl.t_before).sub_(after)
    if sl.keep is not None:  # skipped splats pass no gradient
        g_alpha = torch.where(sl.keep, g_alpha, 0.0)
    if fast:  # alpha = op exp(m): dalpha/dm = alpha, dalpha/dop = alpha / op
        g_m = g_alpha.mul_(alpha)
        g_rows[..., 5] = g_m.sum(-1) / torch.where(op > 0, op, 1.0)
    else:  # recompute exp(m) (clamped alphas, zero opacities that count as kept, disks)
        coef = quadratic(rows, plan.origin[sl.tiles])[0]
        m = (coef.reshape(-1, 6) @ basis).reshape(A, S, Q)
        e, ar, _ = alphas(m, op, plan.alpha_threshold, plan.max_alpha, plan.disk, clamp)
        if clamp:  # clamped alphas pass no gradient
            e = torch.where(ar <= plan.max_alpha, e, 0.0)
        g_rows[..., 5] = (g_alpha * e).sum(-1)
        g_m = g_alpha.mul_(e).mul_(op.unsqueeze(-1))
    if plan.disk:  # hard edges: no gradient to the means and conics
        g_rows[..., :5] = 0.0
        return g_rows
    _, u, v, au_bv, bu_cv = quadratic(rows, plan.origin[sl.tiles])
    G = (g_m.reshape(-1, Q) @ basis.T).reshape(A, S, 6).mul_(-0.5)
    G0, G1, G2, G3, G4, G5 = G.unbind(-1)
    a, b, c = rows[..., 2], rows[..., 3], rows[..., 4]
    g_rows[..., 2] = G0 * u * u + 2 * G1 * u + G3
    g_rows[..., 3] = 2 * (G0 * u * v + G1 * v + G2 * u + G4)
    g_rows[..., 4] = G0 * v * v + 2 * G2 * v + G5
    g_rows[..., 0] = -2 * (G0 * au_bv + G1 * a + G2 * b)
    g_rows[..., 1] = -2 * (G0 * bu_cv + G1 * b + G2 * c)
    return g_rows
