"""No-autograd kernels of the mesh rasteriser: which faces each pixel keeps.

Faces whose (blur-expanded) bounding box holds at most ``_FLAT_MAX_PAIRS`` pixel centres are
evaluated on one flat list of all their (face, pixel-centre) pairs; larger ones are grouped by
box size (sizes above 12 px padded up to a multiple of 8; the rare sizes together on their
largest box) and evaluated on dense ``(faces, ny, nx)`` grids of pixel centres with
broadcasting, in pieces of bounded size. The
edge functions and the depth key are evaluated per (face, pixel-centre) pair with the same
arithmetic in both layouts, and the ``K`` nearest candidates per pixel are kept with a
``scatter_reduce`` z-buffer (K = 1) or a segmented sort (K > 1), merged across pieces;
candidates that provably cannot reach a pixel's top K (behind a k-th best key of an earlier
pass, behind the k-th largest of per-pixel face-group maxima, or, before their keys are formed,
behind a lower bound of it from the faces' vertices and centroids) are dropped before the sort,
and equal keys (to float32 resolution) are ordered by face id. The differentiable part
(barycentrics, depth and distances of the kept pairs) is in :mod:`torchcam3d.render.mesh`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from .. import _native
from .._backend import get_backend
from ..cameras._kernels import compiled_kernels_enabled, maybe_compiled
from . import _mesh_fused
from ._mesh_fused import edge_functions, nearest_line, soft_key, weighted_key

_TWO_PASS_MIN_FACES = 4096  # soft depth order: hidden-face culling from this many faces on
_FLAT_MAX_PAIRS = 32  # faces with at most this many pixel centres in their box: flat pairs
_GRID_PIECE = 1 << 18  # pairs per dense-grid evaluation (its temporaries stay in cache)
_MERGE_SLACK = 1 << 14  # padded pairs a merged run of box-size groups may add (_merged_groups)
_GROUPS_PER_K = 2  # soft depth order: face groups per kept face for the first-pass filter


def _cross2(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


@dataclass
class _FaceTable:
    """Screen data of the faces that can cover a pixel, one column per (camera, face).

    Structure of arrays, so per-face arithmetic runs on contiguous ``(M,)`` rows: ``gid``
    global face id ``n * F + f``; ``rows (13, M)`` the float rows ``x (3)``, ``y (3)``
    (projected vertices), ``area2`` (doubled signed area), ``c0 (2)`` (the first pixel centre
    of the box, x and y), ``nbx`` (the box's width in pixel centres) and ``kz (3)`` (depth
    keys: 1/z, or -z for orthographic cameras; affine in screen space, larger towards the
    camera), of which ``x, y, area2, kz`` are views; ``j0 (2, M)`` the first pixel-centre
    index (x, y) and ``nb (2, M)`` the number of pixel centres of the (blur-expanded)
    bounding box; ``base (M,)`` flat pixel id of ``j0``.
    """

    gid: torch.Tensor
    rows: torch.Tensor
    j0: torch.Tensor
    nb: torch.Tensor
    base: torch.Tensor
    fused: torch.Tensor | None = None  # the fused soft kernel's rows, made on first use

    @property
    def x(self) -> torch.Tensor:
        return self.rows[0:3]

    @property
    def y(self) -> torch.Tensor:
        return self.rows[3:6]

    @property
    def area2(self) -> torch.Tensor:
        return self.rows[6]

    @property
    def kz(self) -> torch.Tensor:
        return self.rows[10:13]


def _face_tables(pix, z, faces, *, znear, perspective_correct, radius, height, width,
                 valid_faces=None):
    """The :class:`_FaceTable` of the valid faces whose bounding box holds a pixel centre.

    Culled: faces with a vertex at ``z <= znear``, slivers whose doubled area is below
    ``16 eps`` times their longest squared edge (this also culls every face with a
    non-finite vertex: its longest edge is inf or NaN), faces outside the image and those
    masked out by ``valid_faces (N, F)``.
    """
    N, V, _ = pix.shape
    F = faces.shape[0]
    vid = faces.t().reshape(-1)
    if N > 1:
        offsets = torch.arange(N, device=vid.device) * V
        vid = (vid.view(3, 1, F) + offsets.reshape(1, N, 1)).reshape(-1)
    soa = torch.stack((pix[..., 0], pix[..., 1], z)).reshape(3, N * V)
    t = soa.index_select(1, vid).view(3, 3, N * F)  # (coordinate, vertex, face)
    xy = t[:2]
    e = torch.empty_like(xy)  # (2, 3, NF) edge i: v_i -> v_{i+1}
    torch.sub(xy[:, 1:], xy[:, :2], out=e[:, :2])
    torch.sub(xy[:, 0], xy[:, 2], out=e[:, 2])
    # = ex0 (y2 - y0) - ey0 (x2 - x0), bitwise (negation and products are exact)
    area2 = e[1, 0] * e[0, 2] - e[0, 0] * e[1, 2]
    edge2 = (e * e).sum(0).amax(0)
    # Slivers whose height is below the dtype's resolution have no usable barycentrics.
    tol = 16.0 * torch.finfo(pix.dtype).eps
    valid = (area2.abs() > tol * edge2) & (t[2].amin(0) > znear)
    if valid_faces is not None:
        valid &= valid_faces.reshape(-1)
    # pixel centres j + 0.5 in [lo, hi]  <=>  j in [ceil(lo - 0.5), floor(hi - 0.5)]
    j0 = torch.ceil(xy.amin(1) - radius - 0.5).clamp_(min=0)  # (2, NF)
    j1 = torch.floor(xy.amax(1) + radius - 0.5)
    j1 = torch.minimum(j1, torch.tensor([[width - 1.0], [height - 1.0]], dtype=j1.dtype,
                                         device=j1.device))
    live = torch.nonzero(valid & (j0 <= j1).all(0)).squeeze(-1)
    j0 = j0.index_select(1, live)
    nb = j1.index_select(1, live) - j0 + 1
    r9 = t.view(9, N * F).index_select(1, live)
    kz = r9[6:9].reciprocal() if perspective_correct else -r9[6:9]
    rows = torch.cat((r9[:6], area2.index_select(0, live)[None], j0 + 0.5, nb[:1], kz))
    j0, nb = j0.long(), nb.long()
    base = j0[1] * width + j0[0]
    if N > 1:
        base += torch.div(live, F, rounding_mode="floor") * (height * width)
    return _FaceTable(live, rows, j0, nb, base)


def _descending_code(key: torch.Tensor) -> torch.Tensor:
    """int64 in [0, 2^32) that orders like ``-key`` (float32 resolution of the key)."""
    bits = key.to(torch.float32).view(torch.int32)
    mono = torch.where(bits < 0, bits ^ 0x7FFFFFFF, bits)  # signed order == float order
    return 0x7FFFFFFF - mono.long()  # >= 0, smaller for larger keys


def _topk_by_pixel(pid, key, face, k, best_key, best_face, code=None, counts=None):
    """Write the k largest keys per pixel (sorted, descending) into ``best_*`` (in place).

    Keys equal to float32 resolution are ordered by face id. One int64 sort of
    ``(pid, code relative to the pixel's best, face)`` packed into 63 bits, which orders the
    ties too; where those do not fit, a sort of ``pid * 2^32 + code(key)`` and a second sort of
    the runs of ties that reach into the top k. ``counts``: the candidates per pixel, if known.
    """
    code = _descending_code(key) if code is None else code
    npix = best_key.shape[0]
    best = torch.full((npix,), 1 << 32, dtype=torch.long, device=best_key.device)
    rel = code - best.scatter_reduce_(0, pid, code, "amin").index_select(0, pid)
    rbits, fbits = int(rel.max()).bit_length(), max(int(face.max()).bit_length(), 1)
    shift = rbits + fbits
    ties = (npix - 1).bit_length() + shift > 63
    if ties:
        packed, order = torch.sort((pid << 32) | code)
        shift = 32
    else:
        packed, order = torch.sort((((pid << rbits) | rel) << fbits) | face)
    ps = packed >> shift
    idx = torch.arange(ps.numel(), device=ps.device)
    counts = torch.bincount(pid, minlength=npix) if counts is None else counts
    rank = idx - (counts.cumsum(0) - counts).index_select(0, ps)  # position in the pixel's run
    if ties:
        tie = torch.zeros_like(ps, dtype=torch.bool)
        tie[1:] = packed[1:] == packed[:-1]
        if bool(tie.any()):
            run = torch.cummax(torch.where(tie, torch.zeros_like(idx), idx), 0).values
            tie[:-1] |= tie[1:].clone()  # every member of a run of ties, its first one included
            sub = torch.nonzero(tie & (rank.index_select(0, run) < k)).squeeze(-1)
            fs = face.index_select(0, order.index_select(0, sub))
            bits = max(int(fs.max()).bit_length(), 1) if fs.numel() else 1
            perm = torch.sort((run.index_select(0, sub) << bits) | fs).indices
            order[sub] = order.index_select(0, sub.index_select(0, perm))
    keep = torch.nonzero(rank < k).squeeze(-1)
    sel = order.index_select(0, keep)
    slot = ps.index_select(0, keep) * k + rank.index_select(0, keep)
    best_key.fill_(-math.inf)
    best_face.fill_(-1)
    best_key.view(-1).index_copy_(0, slot, key.index_select(0, sel))
    best_face.view(-1).index_copy_(0, slot, face.index_select(0, sel))


def _bucket(n: torch.Tensor) -> torch.Tensor:
    """Round bounding-box sizes up so that few distinct grid shapes remain (exact up to 12)."""
    return torch.where(n <= 12, n, (n + 7) // 8 * 8)


def _grid_candidates(ft, sel, radius, soft, by_distance, width, bound=None, kth=None):
    """Evaluate the table columns ``sel`` (all with the same padded grid shape) on their
    pixel grids.

    The edge functions are formed from the vertices relative to the pixel centres exactly as
    a per-pair evaluation would (``v - p`` then cross products), but on broadcast
    ``(G, 1, nx)`` / ``(G, ny, 1)`` differences; the orientation sign ``s = +-1`` multiplies
    the small ``(G, 1, nx)`` factors instead of the three full grids (the same values: the
    products and differences commute with a sign; only the sign of an exact zero can change,
    which no depth key or inside test sees, so the distance order keeps the old form).
    ``bound = (lb, upper)`` (soft depth order): pairs whose face's key bound ``upper[col]``
    is below the pixel's k-th best lower bound ``lb[pid]`` (:func:`_kth_lower_bound`, or an
    earlier pass's k-th best keys) are dropped before their keys are formed, in
    :func:`_grid_candidates_bounded`. With the compiled kernels, soft mode goes through
    :func:`_grid_candidates_fused`, which tests each pair's own key against ``bound``'s
    ``lb`` or against ``kth`` (an earlier pass's k-th best keys, as :class:`_Sink` does).
    Returns the candidates' flat pixel ids, keys (larger is better) and global face ids.
    """
    if soft and compiled_kernels_enabled():
        lb = bound[0] if bound is not None else kth  # the fused kernel tests the pair's key
        return _grid_candidates_fused(ft, sel, radius, by_distance, width, lb)
    if soft and bound is not None:
        return _grid_candidates_bounded(ft, sel, radius, width, bound)
    n = ft.nb.index_select(1, sel)  # (2, G) true sizes
    nx, ny = int(n[0].max()), int(n[1].max())
    padded = not bool(((n[0] == nx) & (n[1] == ny)).all())
    dt = ft.x.dtype
    o = ft.j0.index_select(1, sel).to(dt)
    px = (o[0, :, None] + torch.arange(nx, dtype=dt, device=o.device)) + 0.5  # (G, nx)
    py = (o[1, :, None] + torch.arange(ny, dtype=dt, device=o.device)) + 0.5  # (G, ny)
    vx, vy = ft.x.index_select(1, sel), ft.y.index_select(1, sel)  # (3, G)
    area2 = ft.area2.index_select(0, sel)
    s = area2.sign()[:, None, None]
    x = [(vx[i, :, None] - px)[:, None, :] for i in range(3)]  # (G, 1, nx)
    if not by_distance:
        x = [t * s for t in x]
    y = [(vy[i, :, None] - py)[:, :, None] for i in range(3)]  # (G, ny, 1)
    sw = edge_functions(x, y)
    if by_distance:
        sw = [t * s for t in sw]
    kz = ft.kz.index_select(1, sel)  # (3, G)
    if soft:
        ex, ey = vx.roll(-2, 0) - vx.roll(-1, 0), vy.roll(-2, 0) - vy.roll(-1, 0)  # opposite v_i
        inv = torch.where(area2 != 0, ex * ex + ey * ey, torch.ones_like(ex)).rsqrt()
        line = nearest_line(sw, inv[:, :, None, None])
        cand = line < radius
    else:
        cand = torch.minimum(torch.minimum(sw[0], sw[1]), sw[2]) >= 0
    if padded:
        cand &= ((torch.arange(nx, device=n.device) < n[0, :, None])[:, None, :]
                 & (torch.arange(ny, device=n.device) < n[1, :, None])[:, :, None])
    local = ((torch.arange(ny, device=o.device) * width)[:, None]
             + torch.arange(nx, device=o.device))  # (ny, nx)
    idx = torch.nonzero(cand.reshape(-1)).squeeze(-1)
    g = torch.div(idx, ny * nx, rounding_mode="floor")
    pid = ft.base.index_select(0, sel).index_select(0, g)
    pid += local.view(-1).index_select(0, idx - g * (ny * nx))
    gid = ft.gid.index_select(0, sel).index_select(0, g)
    if soft and by_distance:
        return pid, -line.reshape(-1).index_select(0, idx), gid
    if soft:  # most of a blur-expanded box is candidates: key on the grid
        key = soft_key(sw, kz[:, :, None, None])
        return pid, key.reshape(-1).index_select(0, idx), gid
    w = [t.expand_as(cand).reshape(-1).index_select(0, idx) for t in sw]
    kzg = [kz[i].index_select(0, g) for i in range(3)]
    return pid, weighted_key(w, kzg, area2.abs().index_select(0, g)), gid


def _grid_candidates_bounded(ft, sel, radius, width, bound):
    """:func:`_grid_candidates` in soft depth order with ``bound = (lb, upper)``, eager: the
    bound is tested first on the whole grid (one gather of ``lb`` and one comparison per
    pair; it drops about two thirds of a dense mesh's pairs, the edge-line test a tenth),
    and the edge functions, line distances and keys are formed on its survivors only, from
    per-face ``(G, nx)`` / ``(G, ny)`` tables of ``s (v_x - p_x)`` and ``v_y - p_y``: per pair
    the same products, differences and key as on the grid (bitwise the same candidates)."""
    lb, upper = bound
    n = ft.nb.index_select(1, sel)  # (2, G) true sizes
    nx, ny = int(n[0].max()), int(n[1].max())
    G = sel.numel()
    dev = n.device
    base = ft.base.index_select(0, sel)
    local = (torch.arange(ny, device=dev) * width)[:, None] + torch.arange(nx, device=dev)
    pid_grid = (base[:, None, None] + local).view(-1)  # (G ny nx,)
    padded = not bool(((n[0] == nx) & (n[1] == ny)).all())
    if padded:  # padding past the last pixel is masked out; keep its index in range
        pid_grid.clamp_(max=lb.numel() - 1)
    cand = (lb.index_select(0, pid_grid).view(G, ny, nx)
            <= upper.index_select(0, sel)[:, None, None])
    if padded:
        cand &= ((torch.arange(nx, device=dev) < n[0, :, None])[:, None, :]
                 & (torch.arange(ny, device=dev) < n[1, :, None])[:, :, None])
    idx = torch.nonzero(cand.view(-1)).squeeze(-1)
    gy = torch.div(idx, nx, rounding_mode="floor")  # (face, row) = g ny + ly, idx = gy nx + lx
    g = torch.div(gy, ny, rounding_mode="floor")
    gx = (idx - gy * nx).add_(g * nx)  # (face, column) = g nx + lx
    dt = ft.x.dtype
    o = ft.j0.index_select(1, sel).to(dt)
    px = (o[0, :, None] + torch.arange(nx, dtype=dt, device=dev)) + 0.5  # (G, nx)
    py = (o[1, :, None] + torch.arange(ny, dtype=dt, device=dev)) + 0.5  # (G, ny)
    vx, vy = ft.x.index_select(1, sel), ft.y.index_select(1, sel)  # (3, G)
    area2 = ft.area2.index_select(0, sel)
    s = area2.sign()[:, None]
    xt = ((vx[:, :, None] - px) * s).view(3, G * nx).index_select(1, gx)  # (3, M)
    yt = (vy[:, :, None] - py).view(3, G * ny).index_select(1, gy)
    sw = edge_functions(xt, yt)
    ex, ey = vx.roll(-2, 0) - vx.roll(-1, 0), vy.roll(-2, 0) - vy.roll(-1, 0)  # opposite v_i
    inv = torch.where(area2 != 0, ex * ex + ey * ey, torch.ones_like(ex)).rsqrt()
    line = nearest_line(sw, (-inv).index_select(1, g), negated=True)
    keep = torch.nonzero(line < radius).squeeze(-1)
    g = g.index_select(0, keep)
    kz = ft.kz.index_select(1, sel).index_select(1, g)
    key = soft_key([w.index_select(0, keep) for w in sw], kz)
    pid = pid_grid.index_select(0, idx.index_select(0, keep))
    return pid, key, ft.gid.index_select(0, sel).index_select(0, g)


def _grid_candidates_fused(ft, sel, radius, by_distance, width, lb):
    """:func:`_grid_candidates` in soft mode through the fused kernel of
    :mod:`torchcam3d.render._mesh_fused` (one loop over the grids), then the survivors."""
    if ft.fused is None:  # per table column: rows, -1 / |edge opposite v_i| (3), sign(area2)
        x, y, area2 = ft.x, ft.y, ft.area2
        ex, ey = x.roll(-2, 0) - x.roll(-1, 0), y.roll(-2, 0) - y.roll(-1, 0)
        inv = torch.where(area2 != 0, ex * ex + ey * ey, torch.ones_like(ex)).rsqrt()
        ft.fused = torch.cat((ft.rows, inv, area2.sign()[None]))
    n = ft.nb.index_select(1, sel)  # (2, G) true sizes
    nx, ny = int(n[0].max()), int(n[1].max())
    r = ft.fused.index_select(1, sel)
    vx, vy, c0, kz, inv, s = r[0:3], r[3:6], r[7:9], r[10:13], r[13:16], r[16]
    base = ft.base.index_select(0, sel)
    key = _mesh_fused.soft_grid(c0, vx, vy, s, inv, kz, n, radius, nx, ny, by_distance, lb, base,
                                width)
    key = key.reshape(-1)
    idx = torch.nonzero(key > -math.inf).squeeze(-1)
    g = torch.div(idx, nx * ny, rounding_mode="floor")
    j = idx - g * (nx * ny)  # pair j of its box: pixel offset (j div nx) * width + j mod nx
    pid = base.index_select(0, g) + j + torch.div(j, nx, rounding_mode="floor") * (width - nx)
    return pid, key.index_select(0, idx), ft.gid.index_select(0, sel).index_select(0, g)


def _merge_k1(pid, key, face, best_key, best_face, nf):
    """z-buffer update for K = 1: larger key wins, ties go to the smaller face id."""
    cur = best_key[:, 0]
    new = cur.scatter_reduce(0, pid, key, "amax", include_self=True)
    win = key == new.index_select(0, pid)
    wf = torch.full_like(best_face[:, 0], nf)
    wf = wf.scatter_reduce(0, pid[win], face[win], "amin", include_self=True)
    old = best_face[:, 0]
    wf = torch.where(cur == new, torch.minimum(wf, torch.where(old >= 0, old, nf)), wf)
    best_face[:, 0] = torch.where(wf < nf, wf, old)
    best_key[:, 0] = new


def _prune_topk(pid, code, k, npix, shifts=(20, 16, 12, 8), bins=16):
    """Indices of a superset of each pixel's ``k`` smallest codes (ties at the cut all kept).

    Radix-select on the code relative to the pixel's best one: per level, count the candidates
    per (pixel, bin of width ``2^shift``) and drop those in bins above the first bin where a
    pixel's running count reaches ``k`` (the last bin gathers everything beyond it). The bins
    are ``floor(code / 2^shift) - floor(best / 2^shift)``, monotone in the code for each
    pixel, computed in int32 on ``code >> 6`` (the finest level's resolution). Costs a few
    passes over the candidates, so the exact sort only sees the survivors.
    """
    c = (code >> 6).to(torch.int32)
    best = torch.full((npix,), 1 << 30, dtype=torch.int32, device=code.device)
    best = best.scatter_reduce(0, pid, c, "amin", include_self=True)
    nlive = int(torch.count_nonzero(best < (1 << 30)))
    bestg = best.index_select(0, pid)
    p32 = pid.to(torch.int32)
    keep = None
    for s in shifts:
        if c.numel() <= 2 * k * nlive:
            break
        b = ((c >> (s - 6)) - (bestg >> (s - 6))).clamp_(max=bins - 1)
        count = torch.bincount(p32 * bins + b, minlength=npix * bins).view(npix, bins)
        cut = (count.cumsum_(1) < k).sum(1, dtype=torch.int32)  # first bin reaching k
        ok = torch.nonzero(b <= cut.index_select(0, pid)).squeeze(-1)
        keep = ok if keep is None else keep.index_select(0, ok)
        pid, p32, c, bestg = (t.index_select(0, ok) for t in (pid, p32, c, bestg))
    return torch.arange(code.numel(), device=code.device) if keep is None else keep


def _merge_topk(parts, k, best_key, best_face, fresh=False):
    """Merge candidate lists ``[(pid, key, face)]`` into the per-pixel top-k (in place).

    Only the rows of the pixels that receive candidates are gathered, merged and written
    back, so a late pass with few survivors does not re-sort every pixel's list. ``fresh``:
    ``best_*`` hold no face yet, so the candidates are ranked over all pixels directly.
    """
    pid, key, face = (torch.cat(t) for t in zip(*parts, strict=True))
    if pid.numel() == 0:
        return
    if fresh:  # every pixel's list is empty: rank over all pixels, in place
        sub_key, sub_face, rows = best_key, best_face, None
        counts = torch.bincount(pid, minlength=best_key.shape[0])
        nrows = int(torch.count_nonzero(counts))
    else:
        touched = torch.zeros(best_key.shape[0], dtype=torch.bool, device=best_key.device)
        touched[pid] = True
        rows = torch.nonzero(touched).squeeze(-1)
        local = torch.cumsum(touched, 0).sub_(1)
        sub_key, sub_face = best_key.index_select(0, rows), best_face.index_select(0, rows)
        old = sub_face >= 0
        pid = torch.cat((local.index_select(0, pid), torch.nonzero(old)[:, 0]))
        key = torch.cat((key, sub_key[old]))
        face = torch.cat((face, sub_face[old]))
        counts, nrows = None, rows.numel()
    code = _descending_code(key)
    if pid.numel() > 2 * k * nrows:  # (nrows: the pixels with a candidate)
        keep = _prune_topk(pid, code, k, sub_key.shape[0])
        pid, code, key, face = (t.index_select(0, keep) for t in (pid, code, key, face))
        counts = None
    _topk_by_pixel(pid, key, face, k, sub_key, sub_face, code=code, counts=counts)
    if rows is not None:
        best_key.index_copy_(0, rows, sub_key)
        best_face.index_copy_(0, rows, sub_face)


def _at_least(thr, pid, key, gid):
    """The candidates whose key (in float32, the resolution of the sort codes) is at least
    their pixel's threshold ``thr[pid]``."""
    ok = torch.nonzero(key.to(torch.float32) >= thr.index_select(0, pid)).squeeze(-1)
    return tuple(t.index_select(0, ok) for t in (pid, key, gid))


class _Sink:
    """Collects candidate parts ``(pid, key, gid)`` and merges them into the running top-k
    ``best = (key, face)`` whenever ``chunk`` candidates are pending (so memory stays bounded).

    ``kth`` (optional, ``(N*H*W,)`` float32): per-pixel k-th best keys of an earlier pass;
    candidates below them (in float32, the resolution of the sort codes) are dropped as they
    come, since ``k`` better ones are already known. ``groups`` (a power of two, or 0): the
    candidates' faces are dealt into that many groups by face id, the per-pixel maximum
    float32 key of each group is kept, and before each merge the candidates below the k-th
    largest of those group maxima (and below the current k-th best) are dropped: ``k``
    distinct groups, hence ``k`` distinct faces, reach that key at the pixel, so such a
    candidate cannot be in the top k (ties at the threshold are kept). This replaces a sorted
    merge of many candidates by one ``scatter_reduce`` over them.
    """

    def __init__(self, best, nf, chunk, kth=None, groups=0, fresh=False):
        self.best, self.nf, self.chunk, self.kth, self.groups = best, nf, chunk, kth, groups
        self.fresh = fresh  # ``best`` holds no face yet (until the first merge)
        self.parts, self.pending = [], 0
        if groups:
            self.npix = best[0].shape[0]
            self.gmax = torch.full((groups * self.npix,), -math.inf, dtype=torch.float32,
                                   device=best[0].device)

    def add(self, pid, key, gid, tested=False):
        """Candidates ``(M,)``; ``tested``: already filtered by ``kth``."""
        if self.kth is not None and not tested:
            pid, key, gid = _at_least(self.kth, pid, key, gid)
        if self.groups:
            slot = (gid & (self.groups - 1)) * self.npix + pid  # group-major
            self.gmax.scatter_reduce_(0, slot, key.to(torch.float32), "amax")
        self.parts.append((pid, key, gid))
        self.pending += pid.numel()
        if self.pending >= self.chunk:
            self.flush()

    def flush(self):
        if not self.parts:
            return
        best_key, best_face = self.best
        parts = self.parts
        k = best_key.shape[1]
        if self.groups and k > 1:
            thr = torch.maximum(_kth_largest(self.gmax.view(self.groups, -1), k),
                                best_key[:, -1].to(torch.float32))
            parts = [_at_least(thr, *part) for part in parts]
        _merge(parts, best_key, best_face, self.nf, self.fresh)
        self.parts, self.pending, self.fresh = [], 0, False


def _evaluate_faces(ft, live, best, dims, radius, soft, chunk, by_distance, kth=None,
                    groups=0, bound=None, fresh=False):
    """Rasterise the table columns ``live`` into the running top-k ``best = (key, face)``.

    Faces whose bounding box holds at most ``_FLAT_MAX_PAIRS`` pixel centres are evaluated
    on one flat list of their (face, pixel) pairs (:func:`_flat_candidates`); larger ones by
    groups of equal padded box size on dense grids (:func:`_grid_candidates`), the rare
    sizes merged into runs on their largest box (:func:`_merged_groups`). ``kth`` and
    ``groups``: the candidate filters of :class:`_Sink`; ``bound``: the pair prefilter of
    :func:`_grid_candidates`; ``fresh``: ``best`` holds no face yet.
    """
    N, F, height, width = dims
    if live.numel() == 0:
        return
    sink = _Sink(best, N * F, chunk, kth, groups, fresh)
    add = sink.add
    fused = soft and compiled_kernels_enabled()

    cnt = ft.nb[0].index_select(0, live) * ft.nb[1].index_select(0, live)
    small = cnt <= _FLAT_MAX_PAIRS
    every = bool(small.all())
    flat, cnt_flat = (live, cnt) if every else (live[small], cnt[small])
    if flat.numel():
        for a, b in _pieces(cnt_flat, chunk):
            add(*_flat_candidates(ft, flat[a:b], cnt_flat[a:b], radius, soft, by_distance, width,
                                  bound))
    live = live[:0] if every else live[~small]
    if live.numel() == 0:
        sink.flush()
        return
    pad = _bucket(ft.nb.index_select(1, live))  # (2, L)
    code = pad[1] * (int(pad[0].max()) + 1) + pad[0]
    code, order = torch.sort(code, stable=True)
    live, pad = live.index_select(0, order), pad.index_select(1, order)
    _, counts = torch.unique_consecutive(code, return_counts=True)
    starts = counts.cumsum(0) - counts
    sizes = pad.index_select(1, starts).tolist()  # (2, groups) padded box sizes
    counts, starts = counts.tolist(), starts.tolist()
    for run, per in _merged_groups(counts, *sizes):
        faces_r = torch.cat([live[starts[g]:starts[g] + counts[g]] for g in run])
        step = max(1, min(chunk, _GRID_PIECE) // per)
        for a in range(0, faces_r.numel(), step):
            sel = faces_r[a:a + step]
            # (the fused kernel tests ``kth`` itself)
            add(*_grid_candidates(ft, sel, radius, soft, by_distance, width, bound, kth),
                tested=fused and bound is None)
    sink.flush()


def _merged_groups(counts, nx, ny):
    """``[(group indices, pairs per face)]``: the box-size groups (``counts[g]`` faces with
    padded boxes ``nx[g] x ny[g]``) in runs evaluated together on their largest box.

    Every grid evaluation costs a fixed few dozen operations (and thread wake-ups), so the
    rare box sizes (groups of a few faces) are evaluated together: the groups are taken
    smallest first, and a group joins the current run while that adds at most
    ``_MERGE_SLACK`` padded pairs (about the cost of one evaluation's fixed work). The grid
    kernels mask the pairs outside each face's true box, so merging changes no candidate.
    """
    out = []
    run, faces, bx, by, own = [], 0, 0, 0, 0  # the current run: its box, its groups' own pairs
    for g in sorted(range(len(counts)), key=lambda g: counts[g] * nx[g] * ny[g]):
        c, x, y = counts[g], nx[g], ny[g]
        mx, my = max(bx, x), max(by, y)
        if run and (faces + c) * mx * my - (own + c * x * y) > _MERGE_SLACK:
            out.append((run, bx * by))
            run, faces, own, mx, my = [], 0, 0, x, y
        run.append(g)
        faces, bx, by, own = faces + c, mx, my, own + c * x * y
    if run:
        out.append((run, bx * by))
    return out


def _pieces(cnt, chunk):
    """``[(a, b)]`` ranges of consecutive faces with at most ``chunk`` pairs each (at least
    one face per range)."""
    cs = cnt.cumsum(0)
    n = cs.numel()
    if int(cs[-1]) <= chunk:
        return [(0, n)]
    out, a = [], 0
    while a < n:
        done = int(cs[a - 1]) if a else 0
        b = max(int(torch.searchsorted(cs, done + chunk, right=True)), a + 1)
        out.append((a, b))
        a = b
    return out


def _flat_candidates(ft, sel, cnt, radius, soft, by_distance, width, bound=None):
    """Evaluate the table columns ``sel`` (with ``cnt`` pixel centres in their boxes) on one
    flat list of their (face, pixel-centre) pairs.

    The same arithmetic as :func:`_grid_candidates` per pair (so the keys are bitwise the
    same), with the face data gathered per pair in one ``index_select`` of the table's rows:
    a fixed number of passes over all pairs instead of a few dozen small ops per box size.
    The pixel of pair ``o`` of a face is ``(o mod nbx, o div nbx)`` from its box's corner,
    computed in floating point (exact: the offsets are small integers). ``bound``: as for
    :func:`_grid_candidates`, tested first, so that only the pairs it keeps are gathered and
    get edge functions. Returns the candidates' flat pixel ids, keys (larger is better) and
    global face ids.
    """
    dt = ft.rows.dtype
    g = torch.repeat_interleave(cnt)  # (P,) position in sel of each pair's face
    cols = sel.index_select(0, g)
    start = (cnt.cumsum(0) - cnt).to(dt)
    off = torch.arange(g.numel(), dtype=dt, device=g.device) - start.index_select(0, g)
    nbx = ft.rows[9].index_select(0, cols)
    ly = torch.floor((off + 0.5) / nbx)
    lx = off - ly * nbx
    if soft and bound is not None:  # the bound first: its survivors alone get edge functions
        lb, upper = bound
        pid_all = ft.base.index_select(0, cols) + (ly * width + lx).long()
        ok = torch.nonzero(lb.index_select(0, pid_all) <= upper.index_select(0, cols))
        ok = ok.squeeze(-1)
        cols, ly, lx = cols.index_select(0, ok), ly.index_select(0, ok), lx.index_select(0, ok)
    r = ft.rows[:9].index_select(1, cols)  # x (3), y (3), area2, c0 (2)
    px, py = r[7] + lx, r[8] + ly  # = (j0 + l) + 0.5 exactly
    x = [r[i] - px for i in range(3)]
    y = [r[3 + i] - py for i in range(3)]
    s = r[6].sign()
    sw = [t * s for t in edge_functions(x, y)]
    if soft:
        line = None
        for i in range(3):  # edge opposite v_i; every table face has area2 != 0
            ex, ey = r[(i + 2) % 3] - r[(i + 1) % 3], r[3 + (i + 2) % 3] - r[3 + (i + 1) % 3]
            li = sw[i] * -(ex * ex + ey * ey).rsqrt()
            line = li if line is None else torch.maximum(line, li)
        idx = torch.nonzero(line < radius).squeeze(-1)
        c = cols.index_select(0, idx)
        if by_distance:
            key = -line.index_select(0, idx)
        else:
            key = soft_key([w.index_select(0, idx) for w in sw], ft.kz.index_select(1, c))
    else:
        idx = torch.nonzero(torch.minimum(torch.minimum(sw[0], sw[1]), sw[2]) >= 0).squeeze(-1)
        c = cols.index_select(0, idx)
        key = weighted_key([t.index_select(0, idx) for t in sw], ft.kz.index_select(1, c),
                            r[6].index_select(0, idx).abs())
    loc = (ly.index_select(0, idx) * width + lx.index_select(0, idx)).long()
    return ft.base.index_select(0, c) + loc, key, ft.gid.index_select(0, c)


def _merge(parts, best_key, best_face, nf, fresh=False):
    if best_key.shape[1] == 1:
        pid, key, face = (torch.cat(t) for t in zip(*parts, strict=True))
        _merge_k1(pid, key, face, best_key, best_face, nf)
    else:
        _merge_topk(parts, best_key.shape[1], best_key, best_face, fresh)


def _key_bounds(ft):
    """float32 bounds ``(lower, upper)``, ``(M,)`` per table column, of a face's depth key at
    any pixel: the key there is a convex combination of its vertex keys (clamped, normalised
    barycentrics), so it lies between their minimum and maximum, widened by a rounding margin
    of 1024 eps."""
    kz = ft.kz
    margin = 1024 * torch.finfo(kz.dtype).eps * kz.abs().amax(0)
    return (kz.amin(0) - margin).to(torch.float32), (kz.amax(0) + margin).to(torch.float32)


def _kth_lower_bound(ft, cols, lower, k, radius, dims, groups):
    """``(N*H*W,)`` float32 lower bounds of each pixel's k-th best soft depth key, or None.

    Every face of ``cols`` with a vertex or its centroid within ``radius`` of a pixel centre
    is a candidate there (those points are in the face, so each edge line is nearer than
    them), with a key of at least its vertex keys' minimum (``lower``, per table column,
    from :func:`_key_bounds`). The faces are dealt into
    ``groups`` (a power of two >= k) by face id; per pixel cell and group the largest such
    minimum among the faces with one of those points in the cell is kept (the vertices reach
    the cells near the edge of the blur disk, where the nearest faces of a tilted surface
    lie: a third fewer candidates pass than with the centroids alone), spread by a max filter over
    the cells that lie wholly within the radius, and the k-th largest of a pixel's group
    maxima is the bound: ``k`` distinct faces reach it. None when no cell fits in the radius.
    """
    N, F, height, width = dims
    r = radius * (1 - 1e-4) - 1e-3  # margin for the rounding of the centroid and edge test
    # cell (dx, dy) from a pixel lies within r of its centre iff
    # (|dx| + 1/2)^2 + (|dy| + 1/2)^2 <= r^2: a union of rectangles |dx| <= a, |dy| <= h(a)
    half = []
    a = 0
    while (a + 0.5) ** 2 + 0.25 <= r * r:
        h = math.floor(math.sqrt(r * r - (a + 0.5) ** 2) - 0.5)
        if half and half[-1][1] == h:  # a wider rectangle of the same height contains it
            half[-1] = (a, h)
        else:
            half.append((a, h))
        a += 1
    if not half:
        return None
    vx, vy = ft.x.index_select(1, cols), ft.y.index_select(1, cols)
    cx = torch.cat((vx, vx.sum(0, keepdim=True) / 3)).view(-1)  # vertices and centroid
    cy = torch.cat((vy, vy.sum(0, keepdim=True) / 3)).view(-1)
    ix, iy = torch.floor(cx), torch.floor(cy)
    ok = torch.nonzero((ix >= 0) & (ix < width) & (iy >= 0) & (iy < height)).squeeze(-1)
    lb = torch.full((N, height, width), -math.inf, dtype=torch.float32, device=cx.device)
    if ok.numel() == 0:
        return lb.view(-1)
    ix, iy = ix.index_select(0, ok).long(), iy.index_select(0, ok).long()
    # the filters run on the cells' bounding box (grown by the filter's reach) only
    ax, ay = half[-1][0], half[0][1]
    x0, x1 = max(int(ix.min()) - ax, 0), min(int(ix.max()) + ax + 1, width)
    y0, y1 = max(int(iy.min()) - ay, 0), min(int(iy.max()) + ay + 1, height)
    w, h = x1 - x0, y1 - y0
    lower = lower.index_select(0, cols).repeat(4).index_select(0, ok)
    gid = ft.gid.index_select(0, cols).repeat(4).index_select(0, ok)
    cam = torch.div(gid, F, rounding_mode="floor")
    slot = (((gid & (groups - 1)) * N + cam) * h + (iy - y0)) * w + (ix - x0)  # group-major
    cells = torch.full((groups * N * h * w,), -math.inf, dtype=torch.float32,
                       device=gid.device)
    cells.scatter_reduce_(0, slot, lower, "amax")
    cells = cells.view(groups * N, 1, h, w)
    spread = None
    for a, b in half:  # the union of the rectangles: separable max filters
        m = _window_max(_window_max(cells, a, a, 3), b, b, 2)
        spread = m if spread is None else torch.maximum(spread, m)
    lb[:, y0:y1, x0:x1] = _kth_largest(spread.view(groups, -1), k).view(N, h, w)
    return lb.view(-1)


def _sorting_network(n):
    """Comparator pairs ``(i, j)``, ``i < j``, of Batcher's odd-even merge sort of ``n`` (a
    power of two) wires."""
    pairs, p = [], 1
    while p < n:
        k = p
        while k >= 1:
            for j in range(k % p, n - k, 2 * k):
                for i in range(min(k, n - j - k)):
                    if (i + j) // (2 * p) == (i + j + k) // (2 * p):
                        pairs.append((i + j, i + j + k))
            k //= 2
        p *= 2
    return pairs


def _kth_largest(rows: torch.Tensor, k: int) -> torch.Tensor:
    """The k-th largest along dim 0 of ``rows (G, P)``, G a power of two: a sorting network
    of elementwise max / min over the ``G`` contiguous rows (several times faster on a CPU
    than ``topk`` or ``sort`` along a short dimension)."""
    G = rows.shape[0]
    if k == G:
        return rows.amin(0)
    if compiled_kernels_enabled():  # the whole network in one loop over P
        return maybe_compiled(_network_kth, parallel=True)(rows, k)
    return _network_kth(rows, k)


def _selection_network(n: int, k: int):
    """``[(i, j, max_needed, min_needed)]``: the comparators of :func:`_sorting_network` on
    which wire ``k - 1``'s output depends, each with which of its two outputs a later
    comparator (or the result) reads (for 16 wires and k = 8, 91 of the 126 operations)."""
    key = (n, k)
    if key not in _SELECTION_NETWORKS:
        need, out = {k - 1}, []
        for i, j in reversed(_sorting_network(n)):
            hi, lo = i in need, j in need
            if hi or lo:
                out.append((i, j, hi, lo))
                need |= {i, j}
        _SELECTION_NETWORKS[key] = out[::-1]
    return _SELECTION_NETWORKS[key]


_SELECTION_NETWORKS: dict = {}


def _network_kth(rows, k: int):
    w = list(rows.unbind(0))
    for i, j, hi, lo in _selection_network(rows.shape[0], k):
        a, b = w[i], w[j]
        if hi:
            w[i] = torch.maximum(a, b)
        if lo:
            w[j] = torch.minimum(a, b)
    return w[k - 1]


def _window_max(x, before, after, dim):
    """Maximum over the window ``[i - before, i + after]`` along ``dim`` (-inf beyond the
    ends), by doubling spans of shifted maxima (max_pool2d is many times slower on a CPU)."""
    n = before + after + 1
    if n == 1:
        return x
    pad = [0, 0] * (x.dim() - 1 - dim) + [before, after]
    w = torch.nn.functional.pad(x, pad, value=-math.inf)
    span = 1
    while span < n:
        step = min(span, n - span)
        length = w.shape[dim] - step
        w = torch.maximum(w.narrow(dim, 0, length), w.narrow(dim, step, length))
        span += step
    return w


def _hidden_faces(ft, cols, upper, kth, dims, soft, max_window=32):
    """Mask of the table columns ``cols`` that cannot enter any pixel's top-k given the k-th
    best keys ``kth``.

    A face's depth key at any pixel is at most ``upper`` (per table column, from
    :func:`_key_bounds`: its vertex keys' maximum plus a rounding margin); the face is hidden
    when that bound is below the smallest k-th best key (compared in float32, the code's
    resolution) over a ``B x B`` window from its box's first pixel, ``B`` the largest box size
    (at most ``max_window``; larger boxes are never hidden), which holds the whole box: a
    separable sliding-window minimum of ``kth``. Hard-mode keys divide by the face's area, so
    there only well-shaped faces (area >= longest edge^2 / 64) are tested.
    """
    N, F, height, width = dims
    if cols.numel() == 0:
        return torch.zeros(0, dtype=torch.bool, device=cols.device)
    nb = ft.nb.index_select(1, cols)
    B = min(int(nb.max()), max_window)
    neg = -kth.reshape(N, 1, height, width).to(torch.float32)
    # min over [y, y + B) x [x, x + B)
    wmin = -_window_max(_window_max(neg, 0, B - 1, 3), 0, B - 1, 2)
    bound = wmin.reshape(-1).index_select(0, ft.base.index_select(0, cols))
    hidden = (nb <= B).all(0) & (upper.index_select(0, cols) < bound)
    if not soft:
        x, y = ft.x.index_select(1, cols), ft.y.index_select(1, cols)
        ex, ey = x.roll(-1, 0) - x, y.roll(-1, 0) - y
        hidden &= 64 * ft.area2.index_select(0, cols).abs() >= (ex * ex + ey * ey).amax(0)
    return hidden


def _select_faces(ft, dims, k, radius, soft, chunk, by_distance):
    """Front-to-back top-k faces per pixel without autograd: ``(N*H*W, K)`` global face ids.

    See :func:`_evaluate_faces` for the evaluation. In soft mode, depth order, with at least
    ``_TWO_PASS_MIN_FACES`` faces, the faces of the orientation nearer the camera on average
    go first, all of them with the face-group filter of :class:`_Sink` (a blur disk of a dense
    mesh holds many faces, of which only ``K`` are kept) and with the pair prefilter of
    :func:`_kth_lower_bound` (pairs whose face lies wholly behind a proven lower bound of the
    pixel's k-th best key get no key formed); the others are then skipped where
    :func:`_hidden_faces` proves them behind every pixel's k-th best, and their remaining
    pairs are filtered by it before their keys are formed, as with the lower bound (the hard
    rasteriser's few pairs per face make these passes cost more than they save).
    """
    N, F, height, width = dims
    npix = N * height * width
    if get_backend() == "native" and ft.rows.device.type == "cpu":
        lib = _native.load("mesh_select")
        if lib is not None:
            return _select_faces_native(lib, ft, dims, k, radius, soft, by_distance)
    best = (torch.full((npix, k), -math.inf, dtype=ft.x.dtype, device=ft.x.device),
            torch.full((npix, k), -1, dtype=torch.long, device=ft.x.device))
    live = torch.arange(ft.gid.numel(), device=ft.gid.device)
    args = (best, dims, radius, soft, chunk, by_distance)
    if by_distance or not soft or live.numel() < _TWO_PASS_MIN_FACES:
        _evaluate_faces(ft, live, *args, fresh=True)
        return best[1]
    pos = ft.area2 > 0
    near = ft.kz.amax(0)
    first = pos if bool(near[pos].mean() >= near[~pos].mean()) else ~pos
    front = live[first]
    groups = _GROUPS_PER_K << (k - 1).bit_length() if k > 1 else 0  # a power of two >= 2 k
    lower, upper = _key_bounds(ft)  # per table column (live is every column)
    lb = _kth_lower_bound(ft, front, lower, k, radius, dims, max(groups, 1))
    bound = None if lb is None else (lb, upper)
    _evaluate_faces(ft, front, *args, groups=groups, bound=bound, fresh=True)
    rest = live[~first]
    kth = best[0][:, -1].to(torch.float32).contiguous()  # (a compiled kernel reads it)
    rest = rest[~_hidden_faces(ft, rest, upper, kth, dims, soft)]
    _evaluate_faces(ft, rest, *args, kth=kth, bound=(kth, upper))
    return best[1]


def _select_faces_native(lib, ft, dims, k, radius, soft, by_distance):
    """:func:`_select_faces` by the C kernel ``torchcam3d/_csrc/mesh_select.c``: every face's
    box evaluated pixel by pixel with the same arithmetic (bitwise the same keys) into per-pixel
    sorted top-k lists.  In soft depth order the faces go nearest first with a bound on their
    keys, so that the pairs of a face behind a pixel's k-th best are skipped before their edge
    functions (the hard rasteriser's few pairs per face make the sort cost more than it
    saves).  Bands of image rows are taken in turn by :func:`torch.get_num_threads`
    threads."""
    N, _, height, width = dims
    npix, nrows = N * height * width, N * height
    dev = ft.rows.device
    best_key = torch.empty(npix, k, dtype=torch.float64, device=dev)
    best_code = torch.empty(npix, k, dtype=torch.int32, device=dev)  # uint32 in the kernel
    best_face = torch.empty(npix, k, dtype=torch.long, device=dev)
    rows, nb = ft.rows.contiguous(), ft.nb.contiguous()
    base, gid = ft.base.contiguous(), ft.gid.contiguous()
    top = torch.div(base, width, rounding_mode="floor")
    order = upper = None
    if soft and not by_distance:
        upper = _key_bounds(ft)[1].contiguous()
        order = torch.sort(upper, descending=True).indices
    threads = _native.thread_count(npix)
    fn = _native.typed(lib, "torchcam3d_select_faces", rows.dtype)
    args = (rows.data_ptr(), rows.shape[1], nb.data_ptr(), base.data_ptr(), gid.data_ptr(),
            top.data_ptr(), None if order is None else order.data_ptr(),
            None if upper is None else upper.data_ptr(), width)
    rest = (k, int(soft), int(by_distance), float(radius), best_key.data_ptr(),
            best_code.data_ptr(), best_face.data_ptr())
    # bands of rows taken by the threads in turn (each call visits every face's box rows
    # inside its band)
    bands = 1 if threads == 1 else min(nrows, _NATIVE_BANDS_PER_THREAD * threads)
    _native.parallel_ranges(lambda r0, r1: fn(*args, r0, r1, *rest), nrows, threads, bands)
    return best_face


#: Row bands per thread of the native face selection: more bands balance the threads' work
#: (and a thread held back on a busy machine delays only its band); each band costs one pass
#: over the faces.
_NATIVE_BANDS_PER_THREAD = 4
