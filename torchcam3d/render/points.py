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
and a stable sort by tile gives per-tile front-to-back lists. The lists are walked in slabs of
32 slots for all still-active tiles at once by an ``autograd.Function``
(:mod:`~torchcam3d.render._points_composite`): ``-maha/2`` over a tile is one matmul of
per-slot quadratic coefficients with the 16 pixel-offset monomials, transmittances a
cumulative product of ``1 - alpha`` carried from slab to slab, and the backward is analytic,
so no per-pair autograd graph is built. A pixel's list ends where its transmittance would
drop below ``min_transmittance`` (3DGS's early termination; 3DGS uses 1e-4), and always below
``sqrt(tiny)`` of the dtype (1e-19 in float32, a change far below float noise that keeps the
products out of the slow subnormal range); a tile leaves the walk once all its pixels ended.
Gradients reach positions, colours, opacities, scales, rotations and the camera (pose,
intrinsics, distortion).
"""

from __future__ import annotations

from typing import NamedTuple

import torch

from .._checks import (
    ShapeError,
    check_finite,
    check_floating,
    check_in_range,
    check_positive,
    check_same_device_dtype,
    check_shape,
)
from ..lie import quaternion_to_matrix
from ._points_composite import DISK_CUTOFF2, SIGMA_CUTOFF2, TILE, Plan, SlabComposite, tile_basis

__all__ = ["PointsRender", "render_points", "project_gaussians", "ProjectedGaussians"]

_CHUNK = 1 << 18  # (list slot, pixel) elements per compositing step (fits the L2 cache)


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
    if not isinstance(x, torch.Tensor):
        raise ShapeError(f"{name} must be a torch.Tensor, got {type(x).__name__}")
    core = (p, *last)
    if tuple(x.shape) == core:
        return x.unsqueeze(0).expand(n, *core)
    if tuple(x.shape) == (n, *core):
        return x
    lt = ", ".join(map(str, last))
    source = "" if name == "points" else f" (P = {p} points, N = {n} cameras)"
    raise ShapeError(f"{name} must have shape ({p}{', ' + lt if lt else ''}) or ({n}, {p}"
                     f"{', ' + lt if lt else ''}){source}, got {tuple(x.shape)}")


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
    sizes = check_shape(points_cam, ("N", "P", 3), "points_cam")
    try:
        check_shape(cov_cam, (sizes["N"], sizes["P"], 3, 3), "cov_cam")
    except ShapeError as e:
        raise ShapeError(f"{e} (N, P of points_cam {tuple(points_cam.shape)})") from None
    check_floating(points_cam, "points_cam")
    check_floating(cov_cam, "cov_cam")
    check_same_device_dtype(("cameras", cameras.K), ("points_cam", points_cam),
                            ("cov_cam", cov_cam))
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
    t0 = torch.div(j0, TILE, rounding_mode="floor")
    nt = torch.div(j1, TILE, rounding_mode="floor") - t0 + 1
    counts = nt[:, 0] * nt[:, 1]
    k = torch.repeat_interleave(torch.arange(order.numel(), device=device), counts)
    local = torch.arange(k.numel(), device=device) - _take(torch.cumsum(counts, 0) - counts, k)
    ntx = _take(nt[:, 0], k)
    oy = torch.div(local, ntx, rounding_mode="floor")
    tiles_y, tiles_x = -(-height // TILE), -(-width // TILE)
    cam = torch.div(_take(order, k), P, rounding_mode="floor")
    tile = ((cam * tiles_y + _take(t0[:, 1], k) + oy) * tiles_x + _take(t0[:, 0], k)
            + (local - oy * ntx))
    tile, perm = torch.sort(tile.to(torch.int32), stable=True)
    return _take(order, _take(k, perm)), tile.long(), N * tiles_y * tiles_x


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
    min_transmittance: float = 0.0,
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
        opacities: ``(P,)`` in [0, 1] (default 1); values outside raise ``ValueError``.
        background: scalar or ``(C,)``.
        znear: splats with camera z <= znear are dropped (no NaN gradients).
        dilation: added to the 2D covariance (px^2), 0.3 as in 3DGS/gsplat.
        alpha_threshold, max_alpha: 3DGS's 1/255 skip threshold and 0.99 clamp.
        min_transmittance: early termination as in 3DGS (which uses 1e-4): a pixel's list
            ends at the first splat that would bring its transmittance below this value
            (that splat is skipped too); 0 (default) composites every splat.
        chunk_size: (list slot, pixel) elements composited at once; bounds the memory.
        kernel: ``"gaussian"`` (default) or ``"disk"``: hard-edged disks/ellipses, alpha =
            ``opacity`` inside the 1-sigma ellipse of ``Sigma_2d`` (for ``radius=r``: a disk of
            world radius ``r``, plus the dilation) and 0 outside. Disks pass gradients to
            colours, opacities and depth only (their edges are hard).

    Returns:
        :class:`PointsRender` ``(image (N, C, H, W), alpha (N, H, W), depth (N, H, W))``.

    Raises:
        ShapeError: shapes (``colors``, ``opacities``, ... not of ``points``' length ``P``).
        ValueError: tensors of another dtype / device than the cameras, non-finite values,
            opacities outside [0, 1], a negative radius, bad options.

    Examples:
        >>> from torchcam3d.cameras import PinholeCamera
        >>> cam = PinholeCamera.look_at([0.0, 0, -3], [0.0, 0, 0], [0.0, -1, 0], fov=40.0,
        ...                             height=16, width=16)
        >>> out = render_points(cam, torch.zeros(1, 3), torch.ones(1, 3), radius=0.1)
        >>> out.image.shape, round(float(out.alpha[0, 8, 8]), 2)
        (torch.Size([1, 3, 16, 16]), 0.74)
    """
    T = cameras.cam_from_world
    N = T.shape[0]
    if not isinstance(points, torch.Tensor):
        raise ShapeError(f"points must be a torch.Tensor of shape (P, 3), got "
                         f"{type(points).__name__}")
    if not isinstance(colors, torch.Tensor):
        raise ShapeError(f"colors must be a torch.Tensor of shape (P, C), got "
                         f"{type(colors).__name__}")
    check_floating(points, "points")
    check_same_device_dtype(
        ("cameras", T), ("points", points), ("colors", colors), ("scales", scales),
        ("rotations", rotations), ("opacities", opacities), ("radius", radius),
        ("background", background),
    )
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
    for name, t in (("points", pts), ("colors", col), ("opacities", op), ("scales", sc),
                    ("rotations", rot)):
        if t is not None:
            check_finite(t, name)
    if opacities is not None:
        check_in_range(opacities, "opacities", 0.0, 1.0)
    if radius is not None and torch.is_tensor(radius) and radius.dim() == 1:
        radius = _per_camera(radius, N, P, (), "radius")
    height = cameras.height if height is None else height
    width = cameras.width if width is None else width
    if chunk_size < 1:
        raise ValueError(f"chunk_size must be >= 1, got {chunk_size}")
    if not 0.0 <= min_transmittance < 1.0:
        raise ValueError(f"min_transmittance must be in [0, 1), got {min_transmittance}")
    if kernel not in ("gaussian", "disk"):
        raise ValueError(f"kernel must be 'gaussian' or 'disk', got {kernel!r}")
    R, t = T[:, :3, :3], T[:, None, :3, 3]
    points_cam = pts @ R.transpose(-1, -2) + t
    cov = _covariances(sc, rot, radius, pts.shape[:-1], pts)
    cov_cam = R.unsqueeze(1) @ cov @ R.transpose(-1, -2).unsqueeze(1)
    proj = project_gaussians(cameras, points_cam, cov_cam, znear=znear, dilation=dilation)
    return _rasterize_gaussians(proj, col, op, height, width, background, alpha_threshold,
                                max_alpha, chunk_size, kernel, min_transmittance)


def _rasterize_gaussians(proj, col, op, height, width, background, alpha_threshold, max_alpha,
                         chunk_size, kernel="gaussian", min_transmittance=0.0):
    N, P, C = col.shape
    dtype, device = col.dtype, col.device
    disk = kernel == "disk"
    tiles_y, tiles_x = -(-height // TILE), -(-width // TILE)
    with torch.no_grad():
        extent = (DISK_CUTOFF2 / SIGMA_CUTOFF2) ** 0.5 if disk else 1.0
        splat, tile, ntiles = _tile_entries(proj, height, width, extent)
        L = torch.bincount(tile, minlength=ntiles)
        start = torch.cumsum(L, 0) - L
        nonempty = torch.nonzero(L).squeeze(1)
        length, o = torch.sort(L[nonempty], descending=True, stable=True)
        tiles = nonempty[o]
        rem = tiles % (tiles_y * tiles_x)
        ty = torch.div(rem, tiles_x, rounding_mode="floor")
        origin = torch.stack(((rem - ty * tiles_x) * TILE, ty * TILE), -1).to(dtype) + 0.5
    # lists always end where T < sqrt(tiny) (1e-19 in float32): a change below float noise
    # that keeps the products out of the (slow) subnormal range
    t_min = max(min_transmittance, torch.finfo(dtype).tiny ** 0.5)
    plan = Plan(splat, start[tiles], length, origin, alpha_threshold, max_alpha, t_min, disk,
                chunk_size)
    table = torch.cat((proj.means2d.reshape(-1, 2), proj.conics.reshape(-1, 3), op.reshape(-1, 1),
                       col.reshape(-1, C), proj.depth.reshape(-1, 1)), 1)
    table = torch.cat((table, table.new_zeros(1, table.shape[1])))  # padding row, opacity 0
    npix_t = TILE * TILE
    feat = torch.zeros(ntiles, npix_t, C + 1, dtype=dtype, device=device)
    t_final = torch.ones(ntiles, npix_t, dtype=dtype, device=device)
    if tiles.numel():
        out, t_tiles = SlabComposite.apply(table, plan, tile_basis(dtype, device))
        feat = feat.index_copy(0, tiles, out)
        t_final = t_final.index_copy(0, tiles, t_tiles)
    else:  # nothing visible: keep the outputs in the autograd graph (zero gradients)
        feat = feat + 0.0 * table.sum()

    def image(x):  # (ntiles, TILE^2, ...) -> (N, H, W, ...)
        x = x.reshape(N, tiles_y, tiles_x, TILE, TILE, *x.shape[2:]).transpose(2, 3)
        return x.reshape(N, tiles_y * TILE, tiles_x * TILE, *x.shape[5:])[:, :height, :width]

    feat, t_final = image(feat), image(t_final)
    alpha = 1 - t_final
    bg = torch.as_tensor(background, dtype=dtype, device=device).expand(C)
    img = feat[..., :C] + t_final.unsqueeze(-1) * bg
    has = alpha > 0
    depth = torch.where(has, feat[..., C] / torch.where(has, alpha, torch.ones_like(alpha)), 0.0)
    return PointsRender(img.permute(0, 3, 1, 2), alpha, depth)
