"""The per-pair arithmetic of the mesh rasteriser's fragments: barycentrics, depth and edge
distances of selected (pixel, face) pairs (:func:`_forward`) and their hand-derived
vector-Jacobian product (:func:`_backward`).

One definition, used by the eager autograd node (:class:`torchcam3d.render._mesh_frag.
PairFragments`) and by the compiled kernels (:mod:`torchcam3d.render._mesh_fused`), which
import it from here (this module imports neither).
"""

from __future__ import annotations

import torch


def _forward(vx, vy, vz, px, py, perspective_correct):
    area2 = (vx[1] - vx[0]) * (vy[2] - vy[0]) - (vy[1] - vy[0]) * (vx[2] - vx[0])
    # row i: w_i, the edge opposite vertex i, from a = v_{i+1} to c = v_{i+2}; the three
    # edges in one pass per step over (3, M) rows (the same arithmetic per element)
    ax, ay, cx, cy = vx.roll(-1, 0), vy.roll(-1, 0), vx.roll(-2, 0), vy.roll(-2, 0)
    ex, ey = cx - ax, cy - ay
    rx, ry = px - ax, py - ay
    b = (ex * ry - ey * rx) / area2
    t = ((rx * ex + ry * ey) / (ex * ex + ey * ey)).clamp(0, 1)
    qx, qy = ax + t * ex - px, ay + t * ey - py
    ds = qx * qx + qy * qy  # squared distances to the edge segments
    d2 = torch.minimum(torch.minimum(ds[0], ds[1]), ds[2])
    inside = (b[0] >= 0) & (b[1] >= 0) & (b[2] >= 0)
    pos = d2 > 0
    d = torch.where(pos, torch.where(pos, d2, torch.ones_like(d2)).sqrt(), torch.zeros_like(d2))
    dist = torch.where(inside, -d, d)
    dist2 = torch.where(inside, -d2, d2)
    bc = b.clamp(min=0)
    total_b = bc[0] + bc[1] + bc[2]
    bc = bc / total_b
    if perspective_correct:
        qz = bc / vz
        depth = (qz[0] + qz[1] + qz[2]).reciprocal()
        bary = (qz * depth).t().contiguous()
    else:
        bary = bc.t().contiguous()
        depth = bc[0] * vz[0] + bc[1] * vz[1] + bc[2] * vz[2]
    saved = (area2, b, total_b, bc, t, qx, qy, ds, d, inside)
    return (bary, depth, dist, dist2), saved


def _min_weights(ds):
    """d(min(min(d0, d1), d2)) / d(d_i) as torch.minimum's backward gives it (ties: halves)."""
    d0, d1, d2 = ds
    m01 = torch.minimum(d0, d1)
    half = torch.full_like(d0, 0.5)
    tie2, tie01 = m01 == d2, d0 == d1
    w01 = torch.where(tie2, half, (m01 < d2).to(d0.dtype))  # share of min(d0, d1)
    w2 = torch.where(tie2, half, (d2 < m01).to(d0.dtype))
    w0 = torch.where(tie01, half, (d0 < d1).to(d0.dtype)) * w01
    w1 = torch.where(tie01, half, (d1 < d0).to(d0.dtype)) * w01
    return w0, w1, w2


def _backward(vx, vy, vz, px, py, bary, depth, area2, b, total_b, bc, t, qx, qy, ds, d, inside,
              g_bary, g_depth, g_dist, g_dist2, perspective_correct):
    """``(g_vx, g_vy, g_vz)`` from the forward's saved values and the outputs' cotangents
    (``None`` where an output gets none)."""
    zero = torch.zeros((), dtype=vx.dtype)
    g_bary = g_bary if g_bary is not None else torch.zeros_like(bary)
    g_depth = g_depth if g_depth is not None else torch.zeros_like(depth)
    # per-vertex (M,) accumulators (lists, not in-place updates of (3, M) rows, so that a
    # compiler can fuse the whole backward into one loop)
    gx, gy = [0.0] * 3, [0.0] * 3
    # barycentrics and depth -> normalised clamped barycentrics bc (and z)
    # (3, M) rows, contiguous like the saved rows: mixed layouts make every elementwise pass
    # below a strided loop
    gb = g_bary.t().contiguous()
    if perspective_correct:
        # bary_i = (bc_i / z_i) / S, depth = 1 / S, S = sum_j bc_j / z_j
        gw = depth * (gb - (g_bary * bary).sum(-1) - g_depth * depth)  # dL / d(bc_i / z_i)
        g_bc = gw / vz
        gz = -gw * bc / (vz * vz)
    else:
        g_bc = gb + g_depth * vz
        gz = g_depth * bc
    # bc = clamp(b, 0) / total: the clamp passes where b >= 0
    g_raw = (g_bc - (g_bc * bc).sum(0)) / total_b
    g_b = torch.where(b >= 0, g_raw, zero)  # dL / db_i
    # b_i = n_i / A, n_i = (c - a) x (p - a)
    g_n = g_b / area2
    g_area = -(g_b * b).sum(0) / area2
    for i in range(3):
        j, k = (i + 1) % 3, (i + 2) % 3  # a = v_j, c = v_k
        ex, ey = vx[k] - vx[j], vy[k] - vy[j]
        rx, ry = px - vx[j], py - vy[j]
        gx[k] = gx[k] + g_n[i] * ry
        gy[k] = gy[k] - g_n[i] * rx
        gx[j] = gx[j] + g_n[i] * (ey - ry)
        gy[j] = gy[j] + g_n[i] * (rx - ex)
    # A = (x1 - x0)(y2 - y0) - (y1 - y0)(x2 - x0)
    gx[0] = gx[0] + g_area * (vy[1] - vy[2])
    gx[1] = gx[1] + g_area * (vy[2] - vy[0])
    gx[2] = gx[2] + g_area * (vy[0] - vy[1])
    gy[0] = gy[0] + g_area * (vx[2] - vx[1])
    gy[1] = gy[1] + g_area * (vx[0] - vx[2])
    gy[2] = gy[2] + g_area * (vx[1] - vx[0])
    # distances: dist = -+ sqrt(d2), dist2 = -+ d2 (minus inside), d2 = min_i |q_i|^2
    sign = torch.where(inside, -torch.ones_like(d), torch.ones_like(d))
    g_d2 = torch.zeros_like(d) if g_dist2 is None else g_dist2 * sign
    if g_dist is not None:
        pos = d > 0
        g_d2 = g_d2 + torch.where(pos, g_dist * sign / torch.where(pos, 2 * d, 1.0), zero)
    g2 = 2 * g_d2
    for i, w in enumerate(_min_weights(ds.unbind(0))):
        j, k = (i + 1) % 3, (i + 2) % 3
        gq = g2 * w  # dL / d|q|^2 times 2: q = (1 - t) a + t c - p
        gqx, gqy, omt = gq * qx[i], gq * qy[i], 1 - t[i]
        gx[j] = gx[j] + gqx * omt
        gy[j] = gy[j] + gqy * omt
        gx[k] = gx[k] + gqx * t[i]
        gy[k] = gy[k] + gqy * t[i]
    # gz follows g_bary's (M, 3) layout: make it (3, M)-contiguous like gx, gy (fused when
    # compiled; the same copy that reshaping it would do otherwise)
    return torch.stack(gx), torch.stack(gy), gz.contiguous()
