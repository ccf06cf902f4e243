"""Elementwise kernels of the soft mesh rasteriser in a form :func:`torch.compile` fuses.

Used with ``torchcam3d.set_backend("compiled")`` (or
``TORCHCAM3D_COMPILE=1``); the eager rasteriser does the same arithmetic in a few dozen tensor
passes per step, each kernel here is one loop:

- :func:`soft_grid`: the soft depth (or distance) key of every (face, pixel-centre) pair of a
  dense grid of equal-size boxes, ``-inf`` where the pair lies beyond the blur radius of the
  face, outside its true box or (optionally) below the pixel's k-th best lower bound (the
  pair's own key is formed anyway, so it is tested instead of the face's upper bound that the
  eager prefilter uses); the survivors are then taken with one ``nonzero``;
- :func:`pair_forward` / :func:`pair_backward`: the barycentrics, depth and edge distances of
  the selected pairs (:mod:`torchcam3d.render._mesh_pair`) and their vector-Jacobian product,
  which recomputes the intermediates inside the loop instead of storing them.

The arithmetic is that of the eager kernels, op for op (``v - p``, then the cross products, the
orientation sign, ``-1 / |e|``), so the two agree to the compiler's rounding (it may contract
products and sums into fused multiply-adds). Scalars that change between calls (the blur
radius, the image width) are 0-d tensors, so a new value does not trigger a recompilation.
"""

from __future__ import annotations

import torch

from ..cameras._kernels import maybe_compiled
from . import _mesh_pair


def edge_functions(x, y):
    """The doubled signed areas ``w_i = (v_{i+1} - p) x (v_{i+2} - p)`` from ``x[i] = x_i - p_x``
    and ``y[i] = y_i - p_y`` (any broadcastable shapes): the barycentric numerators."""
    return [x[1] * y[2] - y[1] * x[2], x[2] * y[0] - y[2] * x[0], x[0] * y[1] - y[0] * x[1]]


def nearest_line(sw, inv, negated=False):
    """The largest signed distance ``max_i -w_i inv_i`` to the three edge lines (negative
    inside), ``inv[i]`` the reciprocal length of the edge opposite vertex ``i`` (``negated``:
    ``inv`` holds ``-inv`` already, so no pass negates it)."""
    n = inv if negated else [-t for t in inv]
    return torch.maximum(torch.maximum(sw[0] * n[0], sw[1] * n[1]), sw[2] * n[2])


def weighted_key(w, kz, total):
    """Depth key ``(w_0 kz_0 + w_1 kz_1 + w_2 kz_2) / total`` (the interpolated 1/z or -z)."""
    return (w[0] * kz[0] + w[1] * kz[1] + w[2] * kz[2]) / total


def soft_key(w, kz):
    """Soft-mode depth key: the vertex keys weighted by the clamped edge functions
    ``max(w_i, 0)``, normalised (the key at the face's point nearest in barycentric terms)."""
    bc = [t.clamp(min=0) for t in w]
    return weighted_key(bc, kz, bc[0] + bc[1] + bc[2])


def _soft_grid(c0, vx, vy, s, inv, kz, n, radius, nx: int, ny: int, by_distance: bool, lb=None,
               base=None, width=None):
    P = nx * ny
    dt = vx.dtype
    j = torch.arange(P, dtype=dt, device=vx.device)
    ly = torch.floor((j + 0.5) / nx)  # pair j of a box: (j mod nx, j div nx) from its corner
    lx = j - ly * nx
    px = c0[0, :, None] + lx  # (G, P) pixel centres (exact: small integers plus 1/2)
    py = c0[1, :, None] + ly
    sc = s[:, None]
    x = [vx[i, :, None] - px for i in range(3)]  # as _grid_candidates: v - p, then the areas
    if not by_distance:
        x = [t * sc for t in x]
    y = [vy[i, :, None] - py for i in range(3)]
    sw = edge_functions(x, y)
    if by_distance:
        sw = [t * sc for t in sw]
    line = nearest_line(sw, inv[:, :, None])
    cand = (line < radius) & (lx < n[0, :, None]) & (ly < n[1, :, None])
    key = -line if by_distance else soft_key(sw, kz[:, :, None])
    if lb is not None:
        # the pair's own key (at the float32 resolution the kept faces are ranked at) against
        # the pixel's k-th best lower bound: tighter than the face's bound ``upper``
        pid = base[:, None] + (ly * width + lx).long()
        cand = cand & (lb[pid.clamp(max=lb.numel() - 1)] <= key.to(torch.float32))
    return torch.where(cand, key, -torch.inf)


def _soft_grid_lb(c0, vx, vy, s, inv, kz, n, radius, nx: int, ny: int, by_distance: bool, lb,
                  base, width):
    return _soft_grid(c0, vx, vy, s, inv, kz, n, radius, nx, ny, by_distance, lb, base, width)


def soft_grid(c0, vx, vy, s, inv, kz, n, radius, nx, ny, by_distance, lb=None, base=None,
              width=None):
    """``(G, nx ny)`` keys over the boxes' pixel centres (row-major from the corner): the
    soft depth (or distance) key where the pair lies within ``radius`` of its face, inside its
    true box and (with ``lb``, the pixels' k-th best lower bounds) has a float32 key of at
    least ``lb[pixel]``; ``-inf`` elsewhere. ``c0`` are the boxes' first pixel centres."""
    # one compiled function per form of the call, so that each has few variants (dtypes,
    # orders) to keep within Dynamo's per-function recompile limit
    fn = maybe_compiled(_soft_grid if lb is None else _soft_grid_lb, parallel=True)
    one = vx.shape[1] == 1  # a single face: padded to two, so that no size-1 variant compiles
    if one:
        c0, vx, vy, s, inv, kz, n = (t.repeat_interleave(2, -1)
                                     for t in (c0, vx, vy, s, inv, kz, n))
        base = None if base is None else base.repeat(2)
    args = (c0, vx, vy, s, inv, kz, n, torch.as_tensor(radius, dtype=vx.dtype, device=vx.device),
            nx, ny, by_distance)
    if lb is not None:
        args += (lb, base, torch.as_tensor(width, device=vx.device))
    out = fn(*args)
    return out[:1] if one else out


def _pair_forward(vx, vy, vz, px, py, perspective_correct: bool):
    return _mesh_pair._forward(vx, vy, vz, px, py, perspective_correct)[0]


def _pair_backward(vx, vy, vz, px, py, g_bary, g_depth, g_dist, g_dist2,
                   perspective_correct: bool):
    (bary, depth, _, _), saved = _mesh_pair._forward(vx, vy, vz, px, py, perspective_correct)
    return _mesh_pair._backward(vx, vy, vz, px, py, bary, depth, *saved, g_bary, g_depth,
                                g_dist, g_dist2, perspective_correct)


def pair_forward(vx, vy, vz, px, py, perspective_correct):
    """``(bary, depth, dist, dist2)`` of the pairs, one fused loop."""
    return maybe_compiled(_pair_forward, parallel=True)(vx, vy, vz, px, py, perspective_correct)


def pair_backward(vx, vy, vz, px, py, g_bary, g_depth, g_dist, g_dist2, perspective_correct):
    """``(g_vx, g_vy, g_vz)``, the forward's intermediates recomputed in the same loop (``None``
    cotangents are passed as zeros, so one compiled variant serves every pattern)."""
    z = torch.zeros_like(px)
    g_bary = torch.zeros_like(vx.t()) if g_bary is None else g_bary
    g_depth = z if g_depth is None else g_depth
    g_dist = z if g_dist is None else g_dist
    g_dist2 = z if g_dist2 is None else g_dist2
    fn = maybe_compiled(_pair_backward, parallel=True)
    return fn(vx, vy, vz, px, py, g_bary, g_depth, g_dist, g_dist2, perspective_correct)
