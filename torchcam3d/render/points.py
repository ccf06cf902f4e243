"""Differentiable point / 3D Gaussian splatting with front-to-back alpha compositing.

Each point is a 3D Gaussian with covariance ``Sigma = R S S^T R^T`` (``scales`` and a
``(w, x, y, z)`` quaternion) or ``radius^2 I`` (isotropic, ``radius`` in world units). It is
projected by EWA splatting (Zwicker et al. 2001; Kerbl et al. 2023, eq. 5):
``Sigma_2d = J W Sigma W^T J^T + dilation I`` with ``W`` the camera rotation and ``J`` the
Jacobian of the camera's projection at the point (distortion included), plus gsplat's 0.3 px^2
low-pass dilation. A pixel centre ``p`` sees the splat with
``alpha = min(max_alpha, opacity * exp(-0.5 d^T Sigma_2d^-1 d))``, ``d = p - mean_2d``, if the
pixel lies within the splat's 3-sigma ellipse (``d^T Sigma_2d^-1 d <= 9``) and
``alpha >= alpha_threshold`` (1/255 as in 3DGS). Splats are composited front to back in
order of camera-frame depth: ``C = sum_i c_i alpha_i T_i + T_final * background`` with
``T_i = prod_{j<i} (1 - alpha_j)``.

Implementation (tile binning as in 3DGS/gsplat, vectorised for a CPU): splats are sorted by
depth, every splat's 3-sigma bounding box is enumerated into the 4x4-pixel tiles it touches,
and a stable sort by tile gives per-tile front-to-back lists. Tiles are grouped by list length
(padded up to at most 1/8 more slots) and composited in chunks of at most ``chunk_size``
(slot, pixel) elements by an ``autograd.Function``: ``-maha/2`` over a tile is one matmul of
per-slot quadratic coefficients with the 16 pixel-offset monomials, transmittances are a
cumulative sum of ``log(1 - alpha)`` along each pixel's list, and the backward is analytic
(suffix sums from one more cumulative sum), so no per-pair autograd graph is built.
Gradients reach positions, colours, opacities, scales, rotations and the camera (pose,
intrinsics, distortion).
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch.autograd.function import once_differentiable

from .._checks import ShapeError, check_finite, check_floating, check_positive
from ..lie import quaternion_to_matrix

__all__ = ["PointsRender", "render_points", "project_gaussians", "ProjectedGaussians"]

_SIGMA_CUTOFF2 = 9.0  # 3-sigma ellipse
_DISK_CUTOFF2 = 1.0  # hard disks: the 1-sigma ellipse


class PointsRender(NamedTuple):
    """Result of :func:`render_points`."""

    image: torch.Tensor  #: ``(N, C, H, W)``
    alpha: torch.Tensor  #: ``(N, H, W)`` accumulated opacity ``1 - T_final``
    depth: torch.Tensor  #: ``(N, H, W)`` expected depth ``sum w_i z_i / alpha`` (0 if empty)


class ProjectedGaussians(NamedTuple):
    """Screen-space splats (:func:`project_gaussians`), all ``(N, P, ...)``."""

    means2d: torch.Tensor  #: ``(N, P, 2)`` pixels
    conics: torch.Tensor  #: ``(N, P, 3)`` ``(a, b, c)`` of ``Sigma_2d^-1 = [[a, b], [b, c]]``
    radii: torch.Tensor  #: ``(N, P, 2)`` 3-sigma half extents (x, y) in pixels (0: culled)
    depth: torch.Tensor  #: ``(N, P)`` camera-frame z
    valid: torch.Tensor  #: ``(N, P)`` bool: in front of ``znear`` and projectable


def _per_camera(x: torch.Tensor | None, n: int, p: int, last: tuple[int, ...], name: str):
    if x is None:
        return None
    core = (p, *last)
    if tuple(x.shape) == core:
        return x.unsqueeze(0).expand(n, *core)
    if tuple(x.shape) == (n, *core):
        return x
    lt = ", ".join(map(str, last))
    raise ShapeError(f"{name} must have shape ({p}{', ' + lt if lt else ''}) or ({n}, {p}"
                     f"{', ' + lt if lt else ''}), got {tuple(x.shape)}")


def _covariances(scales, rotations, radius, shape, like):
    """World-frame 3D covariances ``(..., P, 3, 3)``."""
    if radius is not None:
        r = torch.as_tensor(radius, dtype=like.dtype, device=like.device)
        check_positive(r, "radius")
        eye = torch.eye(3, dtype=like.dtype, device=like.device)
        return (r * r).reshape(*r.shape, 1, 1).expand(*shape, 1, 1) * eye
    R = quaternion_to_matrix(torch.nn.functional.normalize(rotations, dim=-1))
    M = R * scales.unsqueeze(-2)  # R @ diag(s)
    return M @ M.transpose(-1, -2)


def project_gaussians(
    cameras, points_cam: torch.Tensor, cov_cam: torch.Tensor, *, znear: float, dilation: float
) -> ProjectedGaussians:
    """EWA projection of camera-frame Gaussians ``(N, P, 3)`` / ``(N, P, 3, 3)``."""
    z = points_cam[..., 2]
    valid = z > znear
    safe = torch.where(valid.unsqueeze(-1), points_cam, torch.ones_like(points_cam))
    means2d = cameras.project_cam(safe)
    J = cameras._jacobians_cam(safe).d_points_cam  # (N, P, 2, 3), exact and differentiable
    cov2d = J @ cov_cam @ J.transpose(-1, -2)
    a = cov2d[..., 0, 0] + dilation
    b = cov2d[..., 0, 1]
    c = cov2d[..., 1, 1] + dilation
    det = a * c - b * b
    valid = valid & (det > 0) & torch.isfinite(means2d).all(-1)
    det = torch.where(valid, det, torch.ones_like(det))
    conics = torch.stack((c / det, -b / det, a / det), dim=-1)
    # the ellipse d^T Sigma_2d^-1 d <= 9 spans exactly 3 sqrt(Sigma_xx) in x, 3 sqrt(Sigma_yy) in y
    with torch.no_grad():
        ext = 3.0 * torch.stack((a, c), dim=-1).clamp(min=0).sqrt()
        radii = torch.where(valid.unsqueeze(-1), ext, torch.zeros_like(ext))
    return ProjectedGaussians(means2d, conics, radii, z, valid)


def _take(x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """``x[idx]`` along dim 0 for a 1-D int64 index (index_select is much faster on CPU)."""
    return torch.index_select(x, 0, idx)


_TILE = 4  # tile side in pixels
_CHUNK = 1 << 18  # (tile slot, pixel) elements per compositing chunk (fits the L2 cache)


def _tile_basis(dtype, device):
    """``(6, TILE^2)`` monomials ``(1, qx, qy, qx^2, qx qy, qy^2)`` of the in-tile offsets."""
    q = torch.arange(_TILE * _TILE, device=device)
    qx, qy = (q % _TILE).to(dtype), torch.div(q, _TILE, rounding_mode="floor").to(dtype)
    return torch.stack((torch.ones_like(qx), qx, qy, qx * qx, qx * qy, qy * qy))


def _quadratic(rows, origin):
    """``-maha / 2`` as a quadratic in the in-tile pixel offsets: ``(Tc, L, 6)`` coefficients.

    ``rows (Tc, L, >=5)`` hold ``(mean x, mean y, a, b, c)``; ``origin (Tc, 2)`` is the centre
    of each tile's first pixel. With ``(u, v) = origin - mean`` and offsets ``(qx, qy)``,
    ``maha = a (u+qx)^2 + 2 b (u+qx)(v+qy) + c (v+qy)^2``.
    """
    u = origin[:, None, 0] - rows[..., 0]
    v = origin[:, None, 1] - rows[..., 1]
    a, b, c = rows[..., 2], rows[..., 3], rows[..., 4]
    au_bv, bu_cv = a * u + b * v, b * u + c * v
    coef = torch.stack((u * au_bv + v * bu_cv, 2 * au_bv, 2 * bu_cv, a, 2 * b, c), -1)
    return coef.mul_(-0.5), u, v, au_bv, bu_cv


def _alphas(m, op, alpha_threshold, max_alpha, disk):
    """Alphas ``(Tc, L, TILE^2)`` from ``m = -maha/2`` (overwritten), the kernel ``e`` of the
    kept pixels (``exp(m)``, or 1 inside a disk) and ``op * e`` before the clamp."""
    # kept: inside the cut-off ellipse and op * e >= threshold (a per-row bound on m)
    with torch.no_grad():
        if disk:
            lo = torch.where(op >= alpha_threshold, -0.5 * _DISK_CUTOFF2, torch.inf)
        else:
            lo = (torch.log(alpha_threshold / op) if alpha_threshold > 0
                  else torch.full_like(op, -torch.inf))
            lo = torch.clamp(lo, min=-0.5 * _SIGMA_CUTOFF2)
    if disk:
        e = (m >= lo.unsqueeze(-1)).to(m.dtype)
    else:
        m.masked_fill_(m < lo.unsqueeze(-1), -torch.inf)
        e = torch.exp_(m)
    ar = e * op.unsqueeze(-1)
    alpha = ar.clamp(max=max_alpha) if bool((op > max_alpha).any()) else ar
    return e, ar, alpha


class _TileComposite(torch.autograd.Function):
    """Front-to-back compositing of depth-ordered splat lists of ``Tc`` tiles, padded to ``L``.

    Inputs: ``rows (Tc, L, 6 + F)`` = ``(mean x, mean y, conic a, b, c, opacity, features)``
    (opacity 0 on padding) with ``F`` composited features (colour channels and depth), and
    ``origin (Tc, 2)``, the centre of each tile's first pixel. Outputs ``sum_i w_i feat_i`` per
    pixel ``(Tc, TILE^2, F)`` and ``log T_final`` ``(Tc, TILE^2)``. ``-maha/2`` is one matmul of
    per-row quadratic coefficients with the offset monomials. The backward is analytic
    (from the saved alphas and log-transmittances), with the suffix sums
    ``sum_{j > i} w_j g_j`` from one cumulative sum per pixel list and the chain rule to the
    means and conics through the same monomials.
    """

    @staticmethod
    def forward(ctx, rows, origin, basis, alpha_threshold, max_alpha, disk):
        Tc, L, _ = rows.shape
        coef = _quadratic(rows, origin)[0]
        m = (coef.reshape(-1, 6) @ basis).reshape(Tc, L, -1)
        _, _, alpha = _alphas(m, rows[..., 5], alpha_threshold, max_alpha, disk)
        la = torch.log1p(alpha.neg())
        incl = torch.cumsum(la, 1)
        w = torch.exp_(incl - la).mul_(alpha)
        out = torch.bmm(w.transpose(1, 2), rows[..., 6:])
        ctx.save_for_backward(rows, origin, basis, alpha, incl)
        ctx.params = (alpha_threshold, max_alpha, disk)
        return out, incl[:, -1]

    @staticmethod
    @once_differentiable
    def backward(ctx, g_out, g_logt):
        rows, origin, basis, alpha, incl = ctx.saved_tensors
        alpha_threshold, max_alpha, disk = ctx.params
        Tc, L, _ = rows.shape
        op, feat = rows[..., 5], rows[..., 6:]
        coef, u, v, au_bv, bu_cv = _quadratic(rows, origin)
        la = torch.log1p(alpha.neg())
        if alpha_threshold > 0 and not bool((op > max_alpha).any()):
            ar = alpha  # nothing clamped, every kept opacity > 0: exp(m) = alpha / opacity
            e = alpha / torch.where(op > 0, op, 1.0).unsqueeze(-1)
        else:  # recompute exp(m) (clamped alphas, or zero opacities that count as kept)
            m = (coef.reshape(-1, 6) @ basis).reshape(Tc, L, -1)
            e, ar, _ = _alphas(m, op, alpha_threshold, max_alpha, disk)
        T = torch.exp(incl - la)
        w = T * alpha
        g_rows = torch.empty_like(rows)
        g_rows[..., 6:] = torch.bmm(w, g_out)
        gw = torch.bmm(feat, g_out.transpose(1, 2))  # dL/dw (Tc, L, TILE^2)
        cum = torch.cumsum(w.mul_(gw), 1)
        after = torch.sub(cum[:, -1:] + g_logt.unsqueeze(1), cum)  # sum_{j>i} w_j g_j + dL/dlog T
        g_alpha = gw.mul_(T).sub_(after.mul_(torch.exp_(la.neg_())))
        if alpha is not ar:  # clamped alphas pass no gradient
            e = torch.where(ar <= max_alpha, e, 0.0)
        g_rows[..., 5] = (g_alpha * e).sum(-1)
        if disk:  # hard edges: no gradient to the means and conics
            g_rows[..., :5] = 0.0
            return g_rows, None, None, None, None, None
        g_m = g_alpha.mul_(e).mul_(op.unsqueeze(-1))
        G = (g_m.reshape(-1, g_m.shape[-1]) @ basis.T).reshape(Tc, L, 6).mul_(-0.5)
        G0, G1, G2, G3, G4, G5 = G.unbind(-1)
        g_rows[..., 2] = G0 * u * u + 2 * G1 * u + G3
        g_rows[..., 3] = 2 * (G0 * u * v + G1 * v + G2 * u + G4)
        g_rows[..., 4] = G0 * v * v + 2 * G2 * v + G5
        a, b, c = rows[..., 2], rows[..., 3], rows[..., 4]
        g_u = 2 * (G0 * au_bv + G1 * a + G2 * b)
        g_v = 2 * (G0 * bu_cv + G1 * b + G2 * c)
        g_rows[..., 0] = -g_u
        g_rows[..., 1] = -g_v
        return g_rows, None, None, None, None, None


def _tile_entries(proj, height, width, extent=1.0):
    """Depth-sorted (splat, tile) entries grouped by tile: ``(splat ids, tile ids)``.

    ``extent`` scales the 3-sigma half extents ``proj.radii`` (1/3 for 1-sigma disks)."""
    N, P = proj.depth.shape
    device = proj.depth.device
    zkey = torch.where(proj.valid, proj.depth, torch.full_like(proj.depth, torch.inf))
    order = (torch.argsort(zkey.detach(), dim=1) + torch.arange(N, device=device)[:, None] * P)
    order = order.reshape(-1)
    m = proj.means2d.detach().reshape(-1, 2)[order]
    r = proj.radii.reshape(-1, 2)[order] * extent
    j0 = torch.ceil(m - r - 0.5).clamp(min=0)
    j1 = torch.minimum(torch.floor(m + r - 0.5), m.new_tensor([width - 1.0, height - 1.0]))
    ok = (j0 <= j1).all(-1) & (r > 0).all(-1)
    order, j0, j1 = order[ok], j0[ok].long(), j1[ok].long()
    t0 = torch.div(j0, _TILE, rounding_mode="floor")
    nt = torch.div(j1, _TILE, rounding_mode="floor") - t0 + 1
    counts = nt[:, 0] * nt[:, 1]
    k = torch.repeat_interleave(torch.arange(order.numel(), device=device), counts)
    local = torch.arange(k.numel(), device=device) - _take(torch.cumsum(counts, 0) - counts, k)
    ntx = _take(nt[:, 0], k)
    oy = torch.div(local, ntx, rounding_mode="floor")
    tiles_y, tiles_x = -(-height // _TILE), -(-width // _TILE)
    cam = torch.div(_take(order, k), P, rounding_mode="floor")
    tile = ((cam * tiles_y + _take(t0[:, 1], k) + oy) * tiles_x + _take(t0[:, 0], k)
            + (local - oy * ntx))
    tile, perm = torch.sort(tile.to(torch.int32), stable=True)
    return _take(order, _take(k, perm)), tile.long(), N * tiles_y * tiles_x


def _bucket(L):
    """Padded list length: exact up to 8, then rounded up to 1/8 of the power of two below."""
    step = torch.where(L <= 8, torch.ones_like(L), 2 ** (torch.log2(L.double()).floor().long() - 3))
    return -(-L // step) * step


def render_points(
    cameras,
    points: torch.Tensor,
    colors: torch.Tensor,
    *,
    height: int | None = None,
    width: int | None = None,
    radius: float | torch.Tensor | None = None,
    scales: torch.Tensor | None = None,
    rotations: torch.Tensor | None = None,
    opacities: torch.Tensor | None = None,
    background=0.0,
    znear: float = 0.01,
    dilation: float = 0.3,
    alpha_threshold: float = 1.0 / 255.0,
    max_alpha: float = 0.99,
    chunk_size: int = _CHUNK,
    kernel: str = "gaussian",
) -> PointsRender:
    """Splat 3D Gaussians (isotropic with ``radius``, or ``scales`` + ``rotations``).

    Args:
        cameras: camera module with ``N`` cameras (pose, intrinsics, distortion learnable).
        points: ``(P, 3)`` or ``(N, P, 3)`` world-frame means.
        colors: ``(P, C)`` or ``(N, P, C)`` colours (any number of channels).
        height, width: image size (default: the cameras').
        radius: isotropic standard deviation in world units, scalar or ``(P,)``.
        scales: ``(P, 3)`` standard deviations along the Gaussian's axes (world units), with
            rotations: ``(P, 4)`` quaternions ``(w, x, y, z)`` (normalised internally).
        opacities: ``(P,)`` in [0, 1] (default 1).
        background: scalar or ``(C,)``.
        znear: splats with camera z <= znear are dropped (no NaN gradients).
        dilation: added to the 2D covariance (px^2), 0.3 as in 3DGS/gsplat.
        alpha_threshold, max_alpha: 3DGS's 1/255 skip threshold and 0.99 clamp.
        chunk_size: (list slot, pixel) elements composited at once; bounds the memory.
        kernel: ``"gaussian"`` (default) or ``"disk"``: hard-edged disks/ellipses, alpha =
            ``opacity`` inside the 1-sigma ellipse of ``Sigma_2d`` (for ``radius=r``: a disk of
            world radius ``r``, plus the dilation) and 0 outside. Disks pass gradients to
            colours, opacities and depth only (their edges are hard).

    Returns:
        :class:`PointsRender` ``(image (N, C, H, W), alpha (N, H, W), depth (N, H, W))``.

    Example:
        >>> from torchcam3d.cameras import PinholeCamera
        >>> cam = PinholeCamera.look_at([0.0, 0, -3], [0.0, 0, 0], [0.0, -1, 0], fov=40.0,
        ...                             height=16, width=16)
        >>> out = render_points(cam, torch.zeros(1, 3), torch.ones(1, 3), radius=0.1)
        >>> out.image.shape, round(float(out.alpha[0, 8, 8]), 2)
        (torch.Size([1, 3, 16, 16]), 0.74)
    """
    T = cameras.cam_from_world
    N = T.shape[0]
    check_floating(points, "points")
    if points.dim() not in (2, 3) or points.shape[-1] != 3:
        raise ShapeError(f"points must have shape (P, 3) or ({N}, P, 3), got {tuple(points.shape)}")
    P = points.shape[-2]
    pts = _per_camera(points, N, P, (3,), "points")
    if colors.dim() not in (2, 3):
        raise ShapeError(f"colors must have shape ({P}, C) or ({N}, {P}, C), got "
                         f"{tuple(colors.shape)}")
    col = _per_camera(colors, N, P, (colors.shape[-1],), "colors")
    if (radius is None) == (scales is None):
        raise ValueError("give exactly one of radius= (isotropic) or scales= (with rotations=)")
    if scales is not None and rotations is None:
        raise ValueError("scales= needs rotations= (quaternions (w, x, y, z))")
    sc = _per_camera(scales, N, P, (3,), "scales")
    rot = _per_camera(rotations, N, P, (4,), "rotations")
    op = _per_camera(opacities, N, P, (), "opacities")
    if op is None:
        op = torch.ones_like(pts[..., 0])
    for name, t in (("points", pts), ("colors", col), ("opacities", op)):
        check_finite(t, name)
    if radius is not None and torch.is_tensor(radius) and radius.dim() == 1:
        radius = _per_camera(radius, N, P, (), "radius")
    height = cameras.height if height is None else height
    width = cameras.width if width is None else width
    if chunk_size < 1:
        raise ValueError(f"chunk_size must be >= 1, got {chunk_size}")
    if kernel not in ("gaussian", "disk"):
        raise ValueError(f"kernel must be 'gaussian' or 'disk', got {kernel!r}")
    R, t = T[:, :3, :3], T[:, None, :3, 3]
    points_cam = pts @ R.transpose(-1, -2) + t
    cov = _covariances(sc, rot, radius, pts.shape[:-1], pts)
    cov_cam = R.unsqueeze(1) @ cov @ R.transpose(-1, -2).unsqueeze(1)
    proj = project_gaussians(cameras, points_cam, cov_cam, znear=znear, dilation=dilation)
    return _rasterize_gaussians(proj, col, op, height, width, background, alpha_threshold,
                                max_alpha, chunk_size, kernel)


def _chunks(Lb, chunk_size):
    """``(first, end, padded length)`` runs of tiles (sorted by padded length) per chunk."""
    out, i = [], 0
    values, counts = torch.unique_consecutive(Lb, return_counts=True)
    for lb, cnt in zip(values.tolist(), counts.tolist(), strict=True):
        per = max(1, chunk_size // (lb * _TILE * _TILE))
        for a in range(i, i + cnt, per):
            out.append((a, min(a + per, i + cnt), lb))
        i += cnt
    return out


def _composite_tiles(proj, col, op, splat, L, slots, tiles_x, tiles_y, alpha_threshold,
                     max_alpha, disk):
    """Composite every chunk of tiles; returns per-chunk outputs of :class:`_TileComposite`."""
    N, P, C = col.shape
    dtype, device = col.dtype, col.device
    start = torch.cumsum(L, 0) - L
    with torch.no_grad():
        idx = torch.cat([(start[tl].unsqueeze(1) + torch.arange(lb, device=device)).reshape(-1)
                         for tl, lb in slots])
        pad = torch.cat([(torch.arange(lb, device=device) >= L[tl].unsqueeze(1)).reshape(-1)
                         for tl, lb in slots])
        idx = torch.where(pad, N * P, _take(splat, idx.clamp(max=max(splat.numel() - 1, 0))))
        rem = torch.cat([tl for tl, _ in slots]) % (tiles_y * tiles_x)
        ty = torch.div(rem, tiles_x, rounding_mode="floor")
        origin = torch.stack(((rem - ty * tiles_x) * _TILE, ty * _TILE), -1).to(dtype) + 0.5
    table = torch.cat((proj.means2d.reshape(-1, 2), proj.conics.reshape(-1, 3), op.reshape(-1, 1),
                       col.reshape(-1, C), proj.depth.reshape(-1, 1)), 1)
    table = torch.cat((table, table.new_zeros(1, table.shape[1])))  # padding row, opacity 0
    rows = _take(table, idx)
    basis = _tile_basis(dtype, device)
    outs, logts = [], []
    sizes = [len(tl) * lb for tl, lb in slots]
    for (tl, lb), r, o in zip(slots, rows.split(sizes), origin.split([len(tl) for tl, _ in slots]),
                              strict=True):
        out, logt = _TileComposite.apply(r.reshape(len(tl), lb, -1), o, basis, alpha_threshold,
                                         max_alpha, disk)
        outs.append(out)
        logts.append(logt)
    return outs, logts


def _rasterize_gaussians(proj, col, op, height, width, background, alpha_threshold, max_alpha,
                         chunk_size, kernel="gaussian"):
    N, P, C = col.shape
    dtype, device = col.dtype, col.device
    with torch.no_grad():
        disk = kernel == "disk"
        extent = (_DISK_CUTOFF2 / _SIGMA_CUTOFF2) ** 0.5 if disk else 1.0
        splat, tile, ntiles = _tile_entries(proj, height, width, extent)
        L = torch.bincount(tile, minlength=ntiles)
        nonempty = torch.nonzero(L).squeeze(1)
        Lb = _bucket(L[nonempty])
        Lb, o = torch.sort(Lb, stable=True)
        tiles = nonempty[o]
    tiles_y, tiles_x = -(-height // _TILE), -(-width // _TILE)
    slots = [(tiles[i:j], lb) for i, j, lb in _chunks(Lb, chunk_size)]
    outs, logts = _composite_tiles(proj, col, op, splat, L, slots, tiles_x, tiles_y,
                                   alpha_threshold, max_alpha, disk) if slots else ([], [])
    npix_t = _TILE * _TILE
    feat = torch.zeros(ntiles, npix_t, C + 1, dtype=dtype, device=device)
    log_t = torch.zeros(ntiles, npix_t, dtype=dtype, device=device)
    if outs:
        done = torch.cat([tl for tl, _ in slots])
        feat = feat.index_copy(0, done, torch.cat(outs))
        log_t = log_t.index_copy(0, done, torch.cat(logts))
    else:  # nothing visible: keep the outputs in the autograd graph (zero gradients)
        feat = feat + 0.0 * (col.sum() + op.sum())

    def image(x):  # (ntiles, TILE^2, ...) -> (N, H, W, ...)
        x = x.reshape(N, tiles_y, tiles_x, _TILE, _TILE, *x.shape[2:]).transpose(2, 3)
        return x.reshape(N, tiles_y * _TILE, tiles_x * _TILE, *x.shape[5:])[:, :height, :width]

    feat, log_t = image(feat), image(log_t)
    t_final = torch.exp(log_t)
    alpha = 1 - t_final
    bg = torch.as_tensor(background, dtype=dtype, device=device).expand(C)
    img = feat[..., :C] + t_final.unsqueeze(-1) * bg
    has = alpha > 0
    depth = torch.where(has, feat[..., C] / torch.where(has, alpha, torch.ones_like(alpha)), 0.0)
    return PointsRender(img.permute(0, 3, 1, 2), alpha, depth)
