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

Implementation: splats are sorted by depth (no autograd), every splat's 3-sigma bounding box
is enumerated into (splat, pixel) pairs, a stable sort by pixel turns them into per-pixel
front-to-back lists, and the transmittances are a segmented cumulative sum of
``log(1 - alpha)``. Splats are processed in depth-ordered chunks of at most ``chunk_size``
pairs, carrying each pixel's transmittance from chunk to chunk, so memory stays bounded.
Backward is autograd through this vectorised code; gradients reach positions, colours,
opacities, scales, rotations and the camera (pose, intrinsics, distortion).
"""

from __future__ import annotations

from typing import NamedTuple

import torch

from .._checks import ShapeError, check_finite, check_floating, check_positive
from ..lie import quaternion_to_matrix

__all__ = ["PointsRender", "render_points", "project_gaussians", "ProjectedGaussians"]

_CHUNK = 1 << 22
_SIGMA_CUTOFF2 = 9.0  # 3-sigma ellipse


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


def _pairs(mean, radii, order, height, width):
    """Enumerate (splat, pixel) pairs of the depth-sorted splats ``order`` (global ids)."""
    m, r = mean[order], radii[order]
    j0 = torch.ceil(m - r - 0.5).clamp(min=0)
    j1 = torch.minimum(torch.floor(m + r - 0.5), m.new_tensor([width - 1.0, height - 1.0]))
    ok = (j0 <= j1).all(-1) & (r > 0).all(-1)
    j0 = torch.where(ok[:, None], j0, 0.0).long()
    n = torch.where(ok[:, None], j1 - j0 + 1, 0.0).long()
    return j0, n


def _take(x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """``x[idx]`` along dim 0 for a 1-D int64 index (index_select is much faster on CPU)."""
    return torch.index_select(x, 0, idx)


def _composite_chunk(table, attrs, s, px, py, pid, log_t, alpha_threshold, max_alpha):
    """Weights of one depth-ordered chunk of pairs, sorted by pixel.

    Returns ``pid`` (sorted), weights ``w``, splat ids and the chunk's per-pixel
    ``sum log(1 - alpha)``. Pairs outside the 3-sigma ellipse or below the threshold get
    ``alpha = 0``, which leaves every sum and product unchanged.
    """
    pid_sorted, order = torch.sort(pid.to(torch.int32), stable=True)
    pid = pid_sorted.long()
    s = _take(s, order)
    g = _take(table, s)  # (M, 5): mean x, mean y, conic a, b, c
    dx = _take(px, order).to(g.dtype) + 0.5 - g[:, 0]
    dy = _take(py, order).to(g.dtype) + 0.5 - g[:, 1]
    maha = g[:, 2] * dx * dx + 2 * g[:, 3] * dx * dy + g[:, 4] * dy * dy
    alpha = (_take(attrs[1], s) * torch.exp(-0.5 * maha)).clamp(max=max_alpha)
    keep = (maha <= _SIGMA_CUTOFF2) & (alpha >= alpha_threshold)
    alpha = torch.where(keep, alpha, torch.zeros_like(alpha))
    la = torch.log1p(-alpha)
    cs = torch.cumsum(la.double(), 0)
    new = torch.ones_like(pid, dtype=torch.bool)
    new[1:] = pid[1:] != pid[:-1]
    seg = torch.cumsum(new, 0) - 1  # segment (pixel) number of every pair
    start_cs = (cs - la.double())[new]  # cumulative sum before each segment
    excl = cs - la.double() - _take(start_cs, seg)  # log T in front, within this chunk
    w = torch.exp(excl.to(alpha.dtype) + _take(log_t, pid)) * alpha
    seg_total = torch.zeros_like(log_t).index_add(0, pid, la)
    return pid, w, s, seg_total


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
        chunk_size: (splat, pixel) pairs processed at once; bounds the memory.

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
    R, t = T[:, :3, :3], T[:, None, :3, 3]
    points_cam = pts @ R.transpose(-1, -2) + t
    cov = _covariances(sc, rot, radius, pts.shape[:-1], pts)
    cov_cam = R.unsqueeze(1) @ cov @ R.transpose(-1, -2).unsqueeze(1)
    proj = project_gaussians(cameras, points_cam, cov_cam, znear=znear, dilation=dilation)
    return _rasterize_gaussians(proj, col, op, height, width, background, alpha_threshold,
                                max_alpha, chunk_size)


def _rasterize_gaussians(proj, col, op, height, width, background, alpha_threshold, max_alpha,
                         chunk_size):
    N, P, C = col.shape
    dtype, device = col.dtype, col.device
    npix = N * height * width
    with torch.no_grad():
        zkey = torch.where(proj.valid, proj.depth, torch.full_like(proj.depth, torch.inf))
        order = (torch.argsort(zkey.detach(), dim=1) + torch.arange(N, device=device)[:, None] * P)
        order = order.reshape(-1)
        radii = proj.radii.reshape(-1, 2)
        j0, n = _pairs(proj.means2d.detach().reshape(-1, 2), radii, order, height, width)
        counts = n[:, 0] * n[:, 1]
        cum = torch.cumsum(counts, 0)
    total = int(cum[-1]) if cum.numel() else 0
    table = torch.cat((proj.means2d, proj.conics), -1).reshape(-1, 5)
    attrs = (col.reshape(-1, C), op.reshape(-1))
    depth_flat = proj.depth.reshape(-1)
    log_t = torch.zeros(npix, dtype=dtype, device=device)
    img = torch.zeros(npix, C, dtype=dtype, device=device)
    dep = torch.zeros(npix, dtype=dtype, device=device)
    a = 0
    while a < total:
        # chunk boundaries on whole splats so that the depth order is kept across chunks
        b_splat = int(torch.searchsorted(cum, torch.tensor(a + chunk_size, device=device),
                                         right=True))
        a_splat = int(torch.searchsorted(cum, torch.tensor(a, device=device), right=True))
        b_splat = max(b_splat, a_splat + 1)
        b = int(cum[b_splat - 1])
        with torch.no_grad():
            rng = torch.arange(a_splat, b_splat, device=device)
            k = torch.repeat_interleave(rng, counts[a_splat:b_splat])
            local = torch.arange(a, b, device=device) - _take(cum - counts, k)
            nx = _take(n[:, 0], k)
            py = torch.div(local, nx, rounding_mode="floor")
            px = _take(j0[:, 0], k) + (local - py * nx)
            py = py + _take(j0[:, 1], k)
            s = _take(order, k)
            pid = (torch.div(s, P, rounding_mode="floor") * height + py) * width + px
        pid, w, s, seg = _composite_chunk(table, attrs, s, px, py, pid, log_t, alpha_threshold,
                                          max_alpha)
        img = img.index_add(0, pid, w.unsqueeze(-1) * _take(attrs[0], s))
        dep = dep.index_add(0, pid, w * _take(depth_flat, s))
        log_t = log_t + seg
        a = b
    t_final = torch.exp(log_t)
    alpha = 1 - t_final
    bg = torch.as_tensor(background, dtype=dtype, device=device).expand(C)
    img = img + t_final.unsqueeze(-1) * bg
    has = alpha > 0
    depth = torch.where(has, dep / torch.where(has, alpha, torch.ones_like(alpha)), 0.0)
    image = img.reshape(N, height, width, C).permute(0, 3, 1, 2)
    return PointsRender(image, alpha.reshape(N, height, width), depth.reshape(N, height, width))
