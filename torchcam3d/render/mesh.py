"""Differentiable triangle-mesh rasterisation: exact z-buffer and SoftRas-style soft mode.

Conventions (see ``docs/render.md``):

* Pixels follow torchcam3d's convention: the centre of pixel (row i, col j) is the continuous
  point (j + 0.5, i + 0.5); faces are rasterised in pixel space after the camera's projection
  (distortion included: edges are straight between the projected vertices).
* ``depth`` is the camera-frame z (OpenCV: +z forward) of the surface point seen through the
  pixel centre, interpolated perspective-correctly (``1/z`` is affine in screen space).
* ``dist`` is the signed Euclidean distance in pixels from the pixel centre to the face's
  boundary, **negative inside** the face (PyTorch3D's sign); ``dist2`` is ``dist * |dist|``.
* ``blur_sigma`` is in **squared pixels**. PyTorch3D's tutorials use ``sigma = 1e-4`` in
  squared NDC units (NDC spans 2 across the shorter image side): convert with
  :func:`sigma_from_ndc`.

Algorithm. Faces are grouped by the size of their screen bounding box (expanded by the blur
radius in soft mode; sizes above 12 px are padded up to a multiple of 8), and each group is
evaluated on a dense ``(faces, ny, nx)`` grid of pixel centres with broadcasting, in pieces of
at most ``chunk_size`` pairs so memory stays bounded; the edge functions and the depth key are
evaluated per (face, pixel-centre) pair, and the ``faces_per_pixel`` nearest candidates per
pixel are kept with a ``scatter_reduce`` z-buffer (K = 1) or a segmented sort (K > 1), merged
across pieces; candidates behind the current K-th best of their pixel are dropped before the
sort, and equal keys (to float32 resolution) are ordered by face id. Small
triangles (the common case for scanned meshes) cost a handful of pairs each, so this beats
screen tiles on a CPU. This selection runs without autograd; the barycentrics, depth and
distances of the selected (pixel, face) pairs are then recomputed differentiably from the
projected vertices, so the backward pass costs O(N H W K) and gradients reach the vertices and,
through the camera's projection, its pose, intrinsics and distortion.

Soft mode keeps, per pixel, the ``K`` faces nearest in depth among the faces that contain the
pixel centre or lie within the blur radius ``r = sqrt(sigma * ln(1/1e-4 - 1))`` (where
``sigmoid(-d^2/sigma)`` drops below 1e-4) of it, measured by two lower bounds of the true
distance: the distance to every edge *line* and to the face's bounding box. The depth of a
pixel outside a face is that of the face point with the clamped, renormalised barycentrics
(PyTorch3D's ``clip_barycentric_coords``).

Near plane: :func:`rasterize_mesh` clips faces that cross ``z = znear`` to their part in
front (:mod:`torchcam3d.render.clip`; fragments refer to the original face, with its
barycentrics) and culls faces wholly behind it; :func:`rasterize_mesh_screen` culls every face
with a vertex at ``z <= znear``. Slivers whose doubled area is below ``16 eps`` times their
longest squared edge are culled.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from .._checks import ShapeError, check_finite, check_floating, check_shape
from .clip import clip_near_plane, unclip_fragments

__all__ = ["Fragments", "rasterize_mesh", "rasterize_mesh_screen", "sigma_from_ndc"]

# Faces whose probability sigmoid(-d^2 / sigma) is below this are not candidates (SoftRas).
_SOFT_CUTOFF_PROB = 1e-4
_CHUNK = 1 << 22  # default number of (face, pixel) pairs evaluated at once
_TWO_PASS_MIN_FACES = 4096  # soft depth order: hidden-face culling from this many faces on


@dataclass
class Fragments:
    """Per-pixel rasterisation result, ``K`` faces per pixel sorted front to back.

    Attributes:
        face_index: ``(N, H, W, K)`` int64 index into ``faces`` (``-1`` where empty).
        bary: ``(N, H, W, K, 3)`` perspective-correct barycentric coordinates (0 where empty;
            for pixels outside a face, in soft mode, those of the screen-space barycentrics
            clamped to >= 0 and renormalised).
        depth: ``(N, H, W, K)`` camera-frame z of the surface point (0 where empty).
        dist: ``(N, H, W, K)`` signed distance in pixels from the pixel centre to the face's
            boundary, negative inside (0 where empty).
        dist2: ``(N, H, W, K)`` ``dist * |dist|``, the signed squared distance (px^2) used by
            the soft shaders; free of the square root's infinite slope at the edge.
    """

    face_index: torch.Tensor
    bary: torch.Tensor
    depth: torch.Tensor
    dist: torch.Tensor
    dist2: torch.Tensor

    @property
    def mask(self) -> torch.Tensor:
        """``(N, H, W, K)`` bool, True where a face was found."""
        return self.face_index >= 0


def sigma_from_ndc(sigma_ndc2: float, height: int, width: int) -> float:
    """Convert a SoftRas/PyTorch3D blur sigma from squared NDC units to squared pixels.

    PyTorch3D's NDC spans 2 units across the image's shorter side, so one NDC unit is
    ``min(height, width) / 2`` pixels.

    Example:
        >>> sigma_from_ndc(1e-4, 256, 256)
        1.6384
    """
    s = min(height, width) / 2.0
    return float(sigma_ndc2) * s * s


def _cross2(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _face_tables(pix, z, faces, *, znear, perspective_correct):
    """Per (camera, face) screen data and a validity mask, without autograd.

    Returns ``tri (N,F,3,2)``, ``key_z (N,F,3)`` (1/z, or -z for orthographic cameras: a
    quantity affine in screen space that grows towards the camera), ``area2 (N,F)``,
    ``valid (N,F)``.
    """
    tri = pix[:, faces]  # (N, F, 3, 2)
    tz = z[:, faces]  # (N, F, 3)
    e = tri.roll(-1, dims=2) - tri  # edge i: v_i -> v_{i+1}
    area2 = _cross2(tri[:, :, 1] - tri[:, :, 0], tri[:, :, 2] - tri[:, :, 0])
    edge2 = (e * e).sum(-1).amax(-1)
    # Slivers whose height is below the dtype's resolution have no usable barycentrics.
    tol = 16.0 * torch.finfo(pix.dtype).eps
    valid = (area2.abs() > tol * edge2) & (tz > znear).all(-1)
    valid &= torch.isfinite(tri).all(-1).all(-1)
    tz = torch.where(valid.unsqueeze(-1), tz, torch.ones_like(tz))
    return tri, (tz.reciprocal() if perspective_correct else -tz), area2, valid


def _face_bounds(tri, valid, radius, height, width):
    """Pixel-centre index ranges ``[j0, j1]`` (x, y) covered by each face's bounding box."""
    lo = tri.amin(2) - radius  # (N, F, 2)
    hi = tri.amax(2) + radius
    # pixel centres j + 0.5 in [lo, hi]  <=>  j in [ceil(lo - 0.5), floor(hi - 0.5)]
    j0 = torch.ceil(lo - 0.5).clamp(min=0)
    j1 = torch.minimum(torch.floor(hi - 0.5), tri.new_tensor([width - 1.0, height - 1.0]))
    ok = valid & (j0 <= j1).all(-1)
    j0 = torch.where(ok.unsqueeze(-1), j0, torch.zeros_like(j0)).long()
    j1 = torch.where(ok.unsqueeze(-1), j1, torch.zeros_like(j1)).long()
    n = (j1 - j0 + 1) * ok.unsqueeze(-1)  # (N, F, 2)
    return j0.reshape(-1, 2), n.reshape(-1, 2)


def _descending_code(key: torch.Tensor) -> torch.Tensor:
    """int64 in [0, 2^32) that orders like ``-key`` (float32 resolution of the key)."""
    bits = key.to(torch.float32).view(torch.int32).long()
    mono = torch.where(bits < 0, bits ^ 0x7FFFFFFF, bits)  # signed order == float order
    return 0x7FFFFFFF - mono  # >= 0, smaller for larger keys


def _topk_by_pixel(pid, key, face, k, best_key, best_face, code=None):
    """Write the k largest keys per pixel (sorted, descending) into ``best_*`` (in place).

    One int64 sort of ``pid * 2^32 + code(key)``; keys equal to float32 resolution are ordered
    by face id (only the runs of such ties that reach into the top k are re-sorted).
    """
    code = _descending_code(key) if code is None else code
    packed, order = torch.sort((pid << 32) | code)
    ps = packed >> 32
    idx = torch.arange(ps.numel())
    new_group = torch.ones_like(ps, dtype=torch.bool)
    new_group[1:] = ps[1:] != ps[:-1]
    start = torch.cummax(torch.where(new_group, idx, torch.zeros_like(idx)), 0).values
    rank = idx - start
    tie = torch.zeros_like(new_group)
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


def _grid_candidates(tri, key_z, area2, sel, j0, nb, radius, soft, by_distance):
    """Evaluate the faces ``sel`` (all with the same padded grid shape) on their pixel grids.

    The edge functions are formed from the vertices relative to the pixel centres exactly as
    a per-pair evaluation would (``v - p`` then cross products), but on broadcast
    ``(G, 1, nx)`` / ``(G, ny, 1)`` differences. Returns the flat indices of the candidates
    into the ``(G, ny, nx)`` grid, their depth keys (larger is closer) and the grid shape.
    """
    n = nb[sel]  # (G, 2) true sizes
    nx, ny = int(n[:, 0].max()), int(n[:, 1].max())
    v = tri[sel]  # (G, 3, 2)
    o = j0[sel].to(tri.dtype)
    px = (o[:, 0, None] + torch.arange(nx, dtype=tri.dtype)) + 0.5  # (G, nx)
    py = (o[:, 1, None] + torch.arange(ny, dtype=tri.dtype)) + 0.5  # (G, ny)
    x = [(v[:, i, 0, None] - px)[:, None, :] for i in range(3)]  # (G, 1, nx)
    y = [(v[:, i, 1, None] - py)[:, :, None] for i in range(3)]  # (G, ny, 1)
    s = area2[sel].sign()[:, None, None]
    sw = [(x[1] * y[2] - y[1] * x[2]) * s, (x[2] * y[0] - y[2] * x[0]) * s,
          (x[0] * y[1] - y[0] * x[1]) * s]
    inside_box = ((torch.arange(nx) < n[:, 0, None])[:, None, :]
                  & (torch.arange(ny) < n[:, 1, None])[:, :, None])
    kz = key_z[sel]
    if soft:
        e = tri[sel].roll(-2, dims=1) - tri[sel].roll(-1, dims=1)
        inv = torch.where(area2[sel, None] != 0, (e * e).sum(-1), torch.ones_like(kz)).rsqrt()
        line = torch.maximum(torch.maximum(sw[0] * -inv[:, 0, None, None],
                                           sw[1] * -inv[:, 1, None, None]),
                             sw[2] * -inv[:, 2, None, None])
        cand = (line < radius) & inside_box
        idx = torch.nonzero(cand.reshape(-1)).squeeze(-1)
        if by_distance:
            return idx, -line.reshape(-1).index_select(0, idx), (ny, nx)
        bc = [w.reshape(-1).index_select(0, idx).clamp(min=0) for w in sw]
        g = torch.div(idx, ny * nx, rounding_mode="floor")
        kzg = kz.index_select(0, g)
        num = bc[0] * kzg[:, 0] + bc[1] * kzg[:, 1] + bc[2] * kzg[:, 2]
        return idx, num / (bc[0] + bc[1] + bc[2]), (ny, nx)
    cand = (torch.minimum(torch.minimum(sw[0], sw[1]), sw[2]) >= 0) & inside_box
    idx = torch.nonzero(cand.reshape(-1)).squeeze(-1)
    g = torch.div(idx, ny * nx, rounding_mode="floor")
    kzg = kz.index_select(0, g)
    w = [t.reshape(-1).index_select(0, idx) for t in sw]
    num = w[0] * kzg[:, 0] + w[1] * kzg[:, 1] + w[2] * kzg[:, 2]
    return idx, num / area2[sel].abs().index_select(0, g), (ny, nx)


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


def _prune_topk(pid, code, k, npix, shifts=(18, 12, 6), bins=64):
    """Indices of a superset of each pixel's ``k`` smallest codes (ties at the cut all kept).

    Radix-select on the code relative to the pixel's best one: per level, count the candidates
    per (pixel, bin of width ``2^shift``) and drop those in bins above the first bin where a
    pixel's running count reaches ``k`` (the last bin gathers everything beyond it). Costs a
    few passes over the candidates, so the exact sort only sees the survivors.
    """
    best = torch.full((npix,), 1 << 32, dtype=code.dtype)
    best = best.scatter_reduce(0, pid, code, "amin", include_self=True)
    keep = torch.arange(pid.numel())
    rel = code - best.index_select(0, pid)
    for s in shifts:
        if keep.numel() <= 2 * k * int(torch.count_nonzero(best < (1 << 32))):
            break
        b = (rel >> s).clamp_(max=bins - 1)
        count = torch.bincount(pid * bins + b, minlength=npix * bins).view(npix, bins)
        cut = (count.cumsum_(1) < k).sum(1)  # first bin whose running count reaches k
        ok = torch.nonzero(b <= cut.index_select(0, pid)).squeeze(-1)
        keep, pid, rel = keep.index_select(0, ok), pid.index_select(0, ok), rel.index_select(0, ok)
    return keep


def _merge_topk(parts, k, best_key, best_face):
    """Merge candidate lists ``[(pid, key, face)]`` into the per-pixel top-k (in place)."""
    old = best_face >= 0
    parts.append((torch.nonzero(old)[:, 0], best_key[old], best_face[old]))
    pid, key, face = (torch.cat(t) for t in zip(*parts, strict=True))
    code = _descending_code(key)
    keep = _prune_topk(pid, code, k, best_key.shape[0])
    pid, code, key, face = (t.index_select(0, keep) for t in (pid, code, key, face))
    _topk_by_pixel(pid, key, face, k, best_key, best_face, code=code)


def _evaluate_faces(live, tri, key_z, area2, j0, nb, best, dims, radius, soft, chunk,
                    by_distance):
    """Rasterise the faces ``live`` into the running top-k ``best = (key, face)`` (in place)."""
    N, F, height, width = dims
    best_key, best_face = best
    if live.numel() == 0:
        return
    pad = _bucket(nb.index_select(0, live))
    code = pad[:, 1] * (int(pad[:, 0].max()) + 1) + pad[:, 0]
    code, order = torch.sort(code, stable=True)
    live, pad = live.index_select(0, order), pad.index_select(0, order)
    _, counts = torch.unique_consecutive(code, return_counts=True)
    parts, pending = [], 0
    start = 0
    for c in counts.tolist():
        faces_g = live[start:start + c]
        per = int(pad[start, 0] * pad[start, 1])
        start += c
        step = max(1, chunk // per)
        for a in range(0, c, step):
            sel = faces_g[a:a + step]
            idx, key, (ny, nx) = _grid_candidates(tri, key_z, area2, sel, j0, nb, radius,
                                                  soft, by_distance)
            o = j0.index_select(0, sel)
            base = ((sel // F) * height + o[:, 1]) * width + o[:, 0]
            grid = base[:, None, None] + (torch.arange(ny) * width)[:, None] + torch.arange(nx)
            pid = grid.reshape(-1).index_select(0, idx)
            face = sel.index_select(0, torch.div(idx, ny * nx, rounding_mode="floor"))
            parts.append((pid, key, face))
            pending += idx.numel()
            if pending >= chunk:
                _merge(parts, best_key, best_face, N * F)
                parts, pending = [], 0
    if parts:
        _merge(parts, best_key, best_face, N * F)


def _merge(parts, best_key, best_face, nf):
    if best_key.shape[1] == 1:
        pid, key, face = (torch.cat(t) for t in zip(*parts, strict=True))
        _merge_k1(pid, key, face, best_key, best_face, nf)
    else:
        _merge_topk(parts, best_key.shape[1], best_key, best_face)


def _hidden_faces(faces, tri, key_z, area2, j0, nb, kth, dims, soft, tile=8):
    """Mask of ``faces`` that cannot enter any pixel's top-k given the k-th best keys ``kth``.

    A face's depth key at any pixel is a convex combination of its vertex keys, so it is at
    most their maximum (plus a rounding margin); the face is hidden when that bound is below
    the smallest k-th best key (compared in float32, the code's resolution) over the 8x8
    tiles its bounding box touches. Hard-mode keys divide by the face's area, so there only
    well-shaped faces (area >= longest edge^2 / 64) are tested.
    """
    N, F, height, width = dims
    thr = kth.reshape(N, 1, height, width).to(torch.float32)
    tmin = -torch.nn.functional.max_pool2d(-thr, tile, tile, ceil_mode=True)[:, 0]
    ht, wt = tmin.shape[1:]
    t0 = torch.div(j0.index_select(0, faces), tile, rounding_mode="floor")
    t1 = torch.div(j0.index_select(0, faces) + nb.index_select(0, faces) - 1, tile,
                   rounding_mode="floor")
    base = (faces // F) * ht
    bound = torch.full(faces.shape, math.inf, dtype=torch.float32)
    flat = tmin.reshape(-1)
    for dy in range(3):
        ty = torch.minimum(t0[:, 1] + dy, t1[:, 1])
        for dx in range(3):
            tx = torch.minimum(t0[:, 0] + dx, t1[:, 0])
            bound = torch.minimum(bound, flat.index_select(0, (base + ty) * wt + tx))
    small = ((t1 - t0) <= 2).all(-1)
    kz = key_z.index_select(0, faces)
    eps = torch.finfo(kz.dtype).eps
    upper = (kz.amax(-1) + 1024 * eps * kz.abs().amax(-1)).to(torch.float32)
    hidden = small & (upper < bound)
    if not soft:
        t = tri.index_select(0, faces)
        e = t.roll(-1, dims=1) - t
        hidden &= 64 * area2.index_select(0, faces).abs() >= (e * e).sum(-1).amax(-1)
    return hidden


def _select_faces(tri, key_z, area2, valid, height, width, k, radius, soft, chunk, by_distance):
    """Front-to-back top-k faces per pixel without autograd: ``(N*H*W, K)`` global face ids.

    Faces are grouped by the (padded) size of their pixel bounding box, so each group is
    evaluated on a dense ``(faces, ny, nx)`` grid with broadcasting instead of gathered
    per-pair rows; groups are cut into pieces of at most ``chunk`` pairs. In soft mode, depth
    order, the faces of the orientation nearer the camera on average go first; the others
    are then skipped where :func:`_hidden_faces` proves them behind every pixel's k-th best
    (the hard rasteriser's few pairs per face make that pass cost more than it saves).
    """
    N, F = valid.shape
    dims = (N, F, height, width)
    npix = N * height * width
    tri, key_z, area2 = tri.reshape(-1, 3, 2), key_z.reshape(-1, 3), area2.reshape(-1)
    j0, nb = _face_bounds(tri.view(N, F, 3, 2), valid, radius, height, width)
    best = (torch.full((npix, k), -math.inf, dtype=tri.dtype),
            torch.full((npix, k), -1, dtype=torch.long))
    live = torch.nonzero(nb.prod(-1) > 0).squeeze(-1)
    args = (tri, key_z, area2, j0, nb, best, dims, radius, soft, chunk, by_distance)
    if by_distance or not soft or live.numel() < _TWO_PASS_MIN_FACES:
        _evaluate_faces(live, *args)
        return best[1]
    pos = area2.index_select(0, live) > 0
    near = key_z.index_select(0, live).amax(-1)
    first = pos if bool(near[pos].mean() >= near[~pos].mean()) else ~pos
    _evaluate_faces(live[first], *args)
    rest = live[~first]
    rest = rest[~_hidden_faces(rest, tri, key_z, area2, j0, nb, best[0][:, -1], dims, soft)]
    _evaluate_faces(rest, *args)
    return best[1]


def _fragments_from_faces(pix, z, faces, face_g, height, width, perspective_correct):
    """Differentiable barycentrics, depth and distances of the selected (pixel, face) pairs."""
    N, V, _ = pix.shape
    F = faces.shape[0]
    k = face_g.shape[-1]
    shape = (N, height, width, k)
    sel = torch.nonzero(face_g.reshape(-1) >= 0).squeeze(-1)
    fg = face_g.reshape(-1)[sel]
    n = fg // F
    pix_id = sel // k
    px = (pix_id % width).to(pix.dtype) + 0.5
    py = ((pix_id // width) % height).to(pix.dtype) + 0.5
    p = torch.stack((px, py), -1)  # (M, 2)
    vid = faces[fg % F] + (n * V)[:, None]  # (M, 3)
    v = pix.reshape(-1, 2)[vid]  # (M, 3, 2)
    vz = z.reshape(-1)[vid]  # (M, 3)
    va, vb = v.roll(-1, dims=1), v.roll(-2, dims=1)
    w = _cross2(vb - va, p[:, None] - va)  # (M, 3), w_i opposite vertex i
    area2 = _cross2(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    b = w / area2[:, None]
    inside = (b >= 0).all(-1)
    e = vb - va
    t = ((p[:, None] - va) * e).sum(-1) / (e * e).sum(-1)
    q = va + t.clamp(0, 1).unsqueeze(-1) * e - p[:, None]
    d2 = (q * q).sum(-1).amin(-1)  # (M,) squared distance to the boundary
    pos = d2 > 0
    d = torch.where(pos, torch.where(pos, d2, torch.ones_like(d2)).sqrt(), torch.zeros_like(d2))
    dist = torch.where(inside, -d, d)
    dist2 = torch.where(inside, -d2, d2)
    bc = b.clamp(min=0)
    bc = bc / bc.sum(-1, keepdim=True)
    if perspective_correct:
        qz = bc / vz
        depth = qz.sum(-1).reciprocal()
        bary = qz * depth.unsqueeze(-1)
    else:
        bary = bc
        depth = (bc * vz).sum(-1)
    total = N * height * width * k
    out = []
    for val, extra in ((bary, (3,)), (depth, ()), (dist, ()), (dist2, ())):
        buf = val.new_zeros((total, *extra))
        out.append(buf.index_put((sel,), val).reshape(*shape, *extra))
    face_local = torch.where(face_g >= 0, face_g % F, face_g).reshape(shape)
    return Fragments(face_local, *out)


def rasterize_mesh_screen(
    pixels: torch.Tensor,
    depth: torch.Tensor,
    faces: torch.Tensor,
    *,
    height: int,
    width: int,
    faces_per_pixel: int = 1,
    blur_sigma: float = 0.0,
    znear: float = 1e-4,
    perspective_correct: bool = True,
    chunk_size: int = _CHUNK,
    valid_faces: torch.Tensor | None = None,
    order: str = "depth",
) -> Fragments:
    """Rasterise triangles given their projected vertices (the functional core).

    Args:
        pixels: ``(N, V, 2)`` projected vertices in pixels (torchcam3d convention).
        depth: ``(N, V)`` camera-frame z of the vertices.
        faces: ``(F, 3)`` int64 vertex indices.
        height, width: image size in pixels.
        faces_per_pixel: ``K``, the number of nearest faces kept per pixel.
        blur_sigma: SoftRas sigma in squared pixels; 0 gives the exact hard rasteriser.
        znear: faces with a vertex at ``z <= znear`` are culled.
        perspective_correct: interpolate in ``1/z`` (pinhole); False for orthographic cameras.
        chunk_size: (face, pixel) pairs evaluated at once; bounds the memory.
        valid_faces: optional ``(N, F)`` bool mask of faces to consider (e.g. backface culling).
        order: which ``K`` candidates a pixel keeps: ``"depth"`` (nearest first, for colour
            blending) or ``"distance"`` (soft mode only: those whose edge lines are farthest
            inside / nearest outside, i.e. the largest SoftRas probabilities, for silhouettes
            with a small ``K``); the kept faces are listed in that order.

    Returns:
        :class:`Fragments`.

    Example:
        >>> pix = torch.tensor([[[1.0, 1.0], [7.0, 1.0], [1.0, 7.0]]])
        >>> frags = rasterize_mesh_screen(pix, torch.ones(1, 3), torch.tensor([[0, 1, 2]]),
        ...                               height=8, width=8)
        >>> int(frags.mask.sum())
        21
    """
    dims = check_shape(pixels, ("N", "V", 2), "pixels")
    check_shape(depth, (dims["N"], dims["V"]), "depth")
    check_shape(faces, ("F", 3), "faces")
    check_floating(pixels, "pixels")
    if faces.dtype not in (torch.int32, torch.int64):
        raise TypeError(f"faces must be an integer tensor, got {faces.dtype}")
    faces = faces.long()
    V = pixels.shape[1]
    if faces.numel() and (int(faces.min()) < 0 or int(faces.max()) >= V):
        raise ValueError(f"faces index vertices outside [0, {V}) ")
    if faces_per_pixel < 1:
        raise ValueError(f"faces_per_pixel must be >= 1, got {faces_per_pixel}")
    if not (blur_sigma >= 0 and math.isfinite(blur_sigma)):
        raise ValueError(f"blur_sigma must be finite and >= 0, got {blur_sigma}")
    if height < 1 or width < 1:
        raise ValueError(f"height and width must be positive, got {height}x{width}")
    soft = blur_sigma > 0
    radius = math.sqrt(blur_sigma * math.log(1 / _SOFT_CUTOFF_PROB - 1)) if soft else 0.0
    if chunk_size < 1:
        raise ValueError(f"chunk_size must be >= 1, got {chunk_size}")
    if order not in ("depth", "distance"):
        raise ValueError(f"order must be 'depth' or 'distance', got {order!r}")
    device = pixels.device
    with torch.no_grad():
        tri, key_z, area2, valid = _face_tables(
            pixels.detach(), depth.detach(), faces, znear=znear,
            perspective_correct=perspective_correct,
        )
        if valid_faces is not None:
            valid &= valid_faces
        with torch.device(device):  # index tensors follow the inputs' device
            face_g = _select_faces(
                tri, key_z, area2, valid, height, width, faces_per_pixel, radius, soft,
                chunk_size, order == "distance",
            )
    return _fragments_from_faces(pixels, depth, faces, face_g, height, width, perspective_correct)


def _expand_verts(verts: torch.Tensor, n: int) -> torch.Tensor:
    """``(V, 3)`` or ``(n, V, 3)`` -> ``(n, V, 3)``, raising :class:`ShapeError` otherwise."""
    ok = isinstance(verts, torch.Tensor) and verts.shape[-1:] == (3,)
    ok = ok and (verts.dim() == 2 or (verts.dim() == 3 and verts.shape[0] == n))
    if not ok:
        got = tuple(verts.shape) if isinstance(verts, torch.Tensor) else type(verts).__name__
        raise ShapeError(f"verts must have shape (V, 3) or ({n}, V, 3), got {got}")
    return verts.expand(n, -1, -1) if verts.dim() == 2 else verts


def _is_orthographic(cameras) -> bool:
    from ..cameras import OrthographicCamera

    return isinstance(cameras, OrthographicCamera)


def rasterize_mesh(
    cameras,
    verts: torch.Tensor,
    faces: torch.Tensor,
    *,
    height: int | None = None,
    width: int | None = None,
    faces_per_pixel: int = 1,
    blur_sigma: float = 0.0,
    cull_backfaces: bool = False,
    znear: float = 1e-4,
    clip_near: bool = True,
    perspective_correct: bool | None = None,
    chunk_size: int = _CHUNK,
    order: str = "depth",
) -> Fragments:
    """Rasterise a triangle mesh seen by a batch of cameras.

    Args:
        cameras: a camera module (``PinholeCamera``, ...) with ``N`` cameras; its
            ``cam_from_world`` and ``project_cam`` are used, so gradients reach its learnable
            pose, intrinsics and distortion.
        verts: ``(V, 3)`` world-frame vertices shared by all cameras, or ``(N, V, 3)``.
        faces: ``(F, 3)`` int64 vertex indices, counter-clockwise seen from the outside.
        height, width: image size (default: the cameras' size).
        faces_per_pixel: ``K`` nearest faces kept per pixel.
        blur_sigma: SoftRas sigma in squared pixels (0: exact hard z-buffer). PyTorch3D's
            ``1e-4`` NDC^2 is ``sigma_from_ndc(1e-4, height, width)``.
        cull_backfaces: drop faces whose normal points away from the camera.
        znear: the near plane (camera z): faces wholly behind it are culled.
        clip_near: clip faces that cross the near plane to their part in front (else they
            are culled). Clipped vertices project far outside the image when ``znear`` is
            tiny: set ``znear`` on the scene's scale for float32 accuracy along such edges.
        perspective_correct: default True, False for orthographic cameras.
        chunk_size: (face, pixel) pairs evaluated at once; bounds the memory.
        order: ``"depth"`` or ``"distance"`` (see :func:`rasterize_mesh_screen`).

    Returns:
        :class:`Fragments` with ``(N, height, width, K)`` buffers.

    Example:
        >>> from torchcam3d.cameras import PinholeCamera
        >>> K = torch.tensor([[20.0, 0, 8], [0, 20.0, 8], [0, 0, 1]])
        >>> T = torch.eye(4); T[2, 3] = 3.0
        >>> cam = PinholeCamera(K=K, cam_from_world=T, height=16, width=16)
        >>> verts = torch.tensor([[-1.0, -1, 0], [1, -1, 0], [0, 1, 0]])
        >>> frags = rasterize_mesh(cam, verts, torch.tensor([[0, 1, 2]]))
        >>> frags.face_index.shape, float(frags.depth[0, 8, 8, 0])
        (torch.Size([1, 16, 16, 1]), 3.0)
    """
    T = cameras.cam_from_world  # (N, 4, 4)
    N = T.shape[0]
    check_floating(verts, "verts")
    verts = _expand_verts(verts, N)
    check_finite(verts, "verts")
    height = cameras.height if height is None else height
    width = cameras.width if width is None else width
    verts_cam = verts @ T[:, :3, :3].transpose(-1, -2) + T[:, None, :3, 3]  # (N, V, 3)
    if clip_near and not znear > 0:
        raise ValueError(f"clip_near needs znear > 0, got {znear}")
    clipped = clip_near_plane(verts_cam, faces.long(), znear) if clip_near else None
    num_faces = faces.shape[0]
    if clipped is not None:  # sub-triangles lie on the plane: test them at znear / 2
        verts_cam, faces, znear = clipped.verts_cam, clipped.faces, 0.5 * znear
    pixels = cameras.project_cam(verts_cam)
    if perspective_correct is None:
        perspective_correct = not _is_orthographic(cameras)
    valid = None
    if cull_backfaces:
        with torch.no_grad():
            vc = verts_cam.detach()[:, faces.long()]
            normal = torch.linalg.cross(vc[:, :, 1] - vc[:, :, 0], vc[:, :, 2] - vc[:, :, 0])
            if perspective_correct:
                valid = (normal * vc[:, :, 0]).sum(-1) < 0
            else:
                valid = normal[..., 2] < 0
    if clipped is not None:
        valid = clipped.valid if valid is None else valid & clipped.valid
    frags = rasterize_mesh_screen(
        pixels, verts_cam[..., 2], faces, height=height, width=width,
        faces_per_pixel=faces_per_pixel, blur_sigma=blur_sigma, znear=znear,
        perspective_correct=perspective_correct, chunk_size=chunk_size, valid_faces=valid,
        order=order,
    )
    return frags if clipped is None else unclip_fragments(frags, num_faces, clipped)
