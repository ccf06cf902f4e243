"""A learnable 3D Gaussian cloud rendered by :func:`torchcam3d.render.render_points`.

Each of the ``P`` Gaussians has a world-frame mean, per-axis standard deviations stored as
log-scales (so they stay positive), a rotation stored as an unnormalised ``(w, x, y, z)``
quaternion (normalised on use, as in 3DGS), an opacity stored as a logit (sigmoid keeps it in
``(0, 1)``) and an RGB colour stored as a logit (sigmoid, no view dependence). The raw
parameters are unconstrained, so any optimiser step leaves a valid cloud.

Initialisation needs no knowledge of the true geometry: :meth:`GaussianCloud.random` fills a
box, and :func:`carve_visual_hull` votes the foreground masks of the (possibly perturbed)
training cameras over a voxel grid and returns the voxel centres most views agree on, with
the mean colour they see there; :meth:`GaussianCloud.from_points` turns those into Gaussians.
"""

from __future__ import annotations

import torch
from torch import nn

from .._checks import (
    ShapeError,
    check_finite,
    check_floating,
    check_positive,
    check_same_device_dtype,
    check_shape,
)
from ..lie import quaternion_to_matrix
from ..render.points import PointsRender, render_points

__all__ = ["GaussianCloud", "carve_visual_hull", "foreground_masks"]


def _logit(p: torch.Tensor) -> torch.Tensor:
    return torch.log(p) - torch.log1p(-p)


class GaussianCloud(nn.Module):
    """``P`` anisotropic 3D Gaussians with opacities and RGB colours.

    Args:
        means: ``(P, 3)`` world-frame centres.
        scales: ``(P, 3)`` positive standard deviations (world units) or a positive scalar.
        colors: ``(P, 3)`` RGB in ``(0, 1)`` (clamped to ``[1e-3, 1 - 1e-3]`` before the logit).
        opacities: ``(P,)`` in ``(0, 1)`` (clamped like ``colors``) or a scalar.
        rotations: ``(P, 4)`` quaternions ``(w, x, y, z)``; default identity.

    Attributes:
        means: ``(P, 3)`` parameter. ``log_scales (P, 3)``, ``quaternions (P, 4)``,
        ``opacity_logits (P,)``, ``color_logits (P, 3)``: the other raw parameters.

    Examples:
        >>> cloud = GaussianCloud(torch.zeros(5, 3), 0.1, torch.full((5, 3), 0.5), 0.5)
        >>> len(cloud), cloud.scales.shape, round(float(cloud.opacities[0]), 3)
        (5, torch.Size([5, 3]), 0.5)
    """

    def __init__(self, means: torch.Tensor, scales, colors: torch.Tensor, opacities,
                 rotations: torch.Tensor | None = None):
        super().__init__()
        if not isinstance(means, torch.Tensor) or means.dim() != 2 or means.shape[-1] != 3:
            got = tuple(means.shape) if isinstance(means, torch.Tensor) else type(means).__name__
            raise ShapeError(f"means must have shape (P, 3), got {got}")
        if not isinstance(colors, torch.Tensor):
            raise ShapeError(f"colors must be a torch.Tensor, got {type(colors).__name__}")
        named = (("means", means), ("scales", scales), ("colors", colors),
                 ("opacities", opacities), ("rotations", rotations))
        for name, t in named:
            if isinstance(t, torch.Tensor):
                check_floating(t, name)
        check_same_device_dtype(*named)
        p = means.shape[0]
        like = means.detach()
        scales = torch.as_tensor(scales, dtype=like.dtype, device=like.device)
        opacities = torch.as_tensor(opacities, dtype=like.dtype, device=like.device)
        scales = scales.expand(p, 3) if scales.dim() == 0 else scales
        opacities = opacities.expand(p) if opacities.dim() == 0 else opacities
        for name, t, shape in (("scales", scales, (p, 3)), ("colors", colors, (p, 3)),
                               ("opacities", opacities, (p,))):
            if tuple(t.shape) != shape:
                raise ShapeError(f"{name} must have shape {shape} (P = {p} rows of means), got "
                                 f"{tuple(t.shape)}")
        if rotations is None:
            rotations = like.new_zeros(p, 4)
            rotations[:, 0] = 1
        elif tuple(rotations.shape) != (p, 4):
            raise ShapeError(f"rotations must have shape ({p}, 4) (P = {p} rows of means), got "
                             f"{tuple(rotations.shape)}")
        for name, t in (("means", means), ("scales", scales), ("colors", colors),
                        ("opacities", opacities), ("rotations", rotations)):
            check_finite(t, name)
        check_positive(scales, "scales")
        if rotations.device.type != "meta" and bool((rotations.detach().norm(dim=-1) == 0).any()):
            raise ValueError("rotations: every quaternion must be non-zero")
        lo, hi = 1e-3, 1 - 1e-3
        self.means = nn.Parameter(like.clone())
        self.log_scales = nn.Parameter(torch.log(scales.detach()).clone())
        self.quaternions = nn.Parameter(rotations.detach().to(like).clone())
        self.opacity_logits = nn.Parameter(_logit(opacities.detach().to(like).clamp(lo, hi)))
        self.color_logits = nn.Parameter(_logit(colors.detach().to(like).clamp(lo, hi)))

    def __len__(self) -> int:
        return self.means.shape[0]

    @property
    def scales(self) -> torch.Tensor:
        """``(P, 3)`` standard deviations, world units (``exp(log_scales)``)."""
        return torch.exp(self.log_scales)

    @property
    def rotations(self) -> torch.Tensor:
        """``(P, 4)`` unit quaternions ``(w, x, y, z)``."""
        return torch.nn.functional.normalize(self.quaternions, dim=-1)

    @property
    def opacities(self) -> torch.Tensor:
        """``(P,)`` opacities in ``(0, 1)``."""
        return torch.sigmoid(self.opacity_logits)

    @property
    def colors(self) -> torch.Tensor:
        """``(P, 3)`` RGB in ``(0, 1)``."""
        return torch.sigmoid(self.color_logits)

    def forward(self, cameras, *, height: int | None = None, width: int | None = None,
                background=1.0, dilation: float = 0.3) -> PointsRender:
        """Render the cloud into every camera of ``cameras`` (see :func:`render_points`).

        Args:
            cameras: camera module with ``N`` cameras; gradients reach its pose/intrinsics.
            height, width: image size (default: the cameras').
            background: scalar or ``(3,)`` grey level behind the cloud.
            dilation: screen-space low-pass (px^2) added to every 2D covariance.

        Returns:
            :class:`~torchcam3d.render.points.PointsRender` with ``image (N, 3, H, W)``.
        """
        return render_points(cameras, self.means, self.colors, height=height, width=width,
                             scales=self.scales, rotations=self.quaternions,
                             opacities=self.opacities, background=background,
                             dilation=dilation)

    def split(self, generator: torch.Generator | None = None,
              shrink: float = 1.6) -> GaussianCloud:
        """A new cloud in which every Gaussian is replaced by two smaller ones (3DGS's split).

        The children's means are drawn from the parent's Gaussian, their scales are the
        parent's divided by ``shrink``; rotation, opacity and colour are copied. Used for
        coarse-to-fine growth: few large Gaussians early, twice as many finer ones later.

        Examples:
            >>> cloud = GaussianCloud(torch.zeros(3, 3), 0.16, torch.full((3, 3), 0.5), 0.5)
            >>> child = cloud.split()
            >>> len(child), round(float(child.scales[0, 0]), 3)
            (6, 0.1)
        """
        if shrink <= 0:
            raise ValueError(f"shrink must be > 0, got {shrink}")
        with torch.no_grad():
            p = len(self)
            noise = torch.randn(2, p, 3, generator=generator, dtype=self.means.dtype)
            R = quaternion_to_matrix(self.rotations)  # (P, 3, 3)
            offset = (R @ (noise.to(R.device) * self.scales).unsqueeze(-1)).squeeze(-1)
            child = GaussianCloud(
                (self.means + offset).reshape(2 * p, 3), (self.scales / shrink).repeat(2, 1),
                self.colors.repeat(2, 1), self.opacities.repeat(2),
                self.rotations.repeat(2, 1))
            child.color_logits.copy_(self.color_logits.repeat(2, 1))
            child.opacity_logits.copy_(self.opacity_logits.repeat(2))
        return child

    @classmethod
    def from_state_dict(cls, state: dict) -> GaussianCloud:
        """A cloud of the size and values stored in ``state`` (a :meth:`state_dict`)."""
        means = state["means"]
        p = means.shape[0]
        cloud = cls(torch.zeros_like(means), 1.0, torch.full_like(means, 0.5),
                    torch.full((p,), 0.5, dtype=means.dtype, device=means.device))
        cloud.load_state_dict(state)
        return cloud

    @classmethod
    def random(cls, num: int, bounds: tuple[float, float], *, scale: float,
               opacity: float = 0.1, generator: torch.Generator | None = None,
               dtype: torch.dtype | None = None) -> GaussianCloud:
        """``num`` Gaussians uniform in the cube ``[lo, hi]^3`` with random grey-ish colours.

        Examples:
            >>> cloud = GaussianCloud.random(100, (-1.0, 1.0), scale=0.05)
            >>> bool(cloud.means.abs().max() <= 1.0)
            True
        """
        if num < 1:
            raise ValueError(f"num must be >= 1, got {num}")
        lo, hi = bounds
        if not hi > lo:
            raise ValueError(f"bounds must satisfy lo < hi, got {bounds}")
        dtype = dtype or torch.get_default_dtype()
        means = lo + (hi - lo) * torch.rand(num, 3, generator=generator, dtype=dtype)
        colors = 0.4 + 0.2 * torch.rand(num, 3, generator=generator, dtype=dtype)
        return cls(means, scale, colors, opacity)

    @classmethod
    def from_points(cls, points: torch.Tensor, colors: torch.Tensor, *, scale: float,
                    opacity: float = 0.1, jitter: float = 0.0,
                    generator: torch.Generator | None = None) -> GaussianCloud:
        """Isotropic Gaussians at ``points (P, 3)`` (each moved by ``U(-jitter, jitter)^3``).

        Examples:
            >>> cloud = GaussianCloud.from_points(torch.zeros(3, 3), torch.ones(3, 3), scale=0.1)
            >>> cloud.colors.shape
            torch.Size([3, 3])
        """
        if points.dim() != 2 or points.shape[-1] != 3:
            raise ShapeError(f"points must have shape (P, 3), got {tuple(points.shape)}")
        offset = (2 * torch.rand(points.shape, generator=generator, dtype=points.dtype) - 1)
        return cls(points + jitter * offset.to(points.device), scale, colors, opacity)


def foreground_masks(images: torch.Tensor, background: float = 1.0,
                     threshold: float = 2.0 / 255.0) -> torch.Tensor:
    """``(N, H, W)`` bool: pixels whose colour differs from the plain background.

    Args:
        images: ``(N, 3, H, W)`` images in [0, 1] composited over ``background``.
        background: background grey level.
        threshold: largest per-channel difference that still counts as background.
    """
    check_shape(images, (None, None, None, None), "images")
    check_floating(images, "images")
    return (images - background).abs().amax(1) > threshold


def carve_visual_hull(cameras, masks: torch.Tensor, images: torch.Tensor, *,
                      bounds: tuple[float, float], resolution: int,
                      min_fraction: float = 0.9) -> tuple[torch.Tensor, torch.Tensor]:
    """Voxel centres that most cameras see as foreground, and their mean observed colour.

    A voxel centre of the ``resolution^3`` grid over ``[lo, hi]^3`` gets one vote from every
    camera in whose image it lands on a foreground pixel; points behind a camera or outside
    its image count as background for that camera. Voxels with at least
    ``min_fraction * N`` votes are kept (``min_fraction < 1`` tolerates wrong cameras: with
    perturbed poses the exact intersection would carve the object away).

    Args:
        cameras: camera module with ``N`` cameras and the masks' image size.
        masks: ``(N, H, W)`` bool foreground masks (:func:`foreground_masks`).
        images: ``(N, 3, H, W)`` images giving the colours.
        bounds: ``(lo, hi)`` of the carved cube, world units.
        resolution: voxels per axis.
        min_fraction: fraction of the cameras that must agree, in ``(0, 1]``.

    Returns:
        ``points (M, 3)`` world-frame voxel centres and ``colors (M, 3)``.

    Raises:
        ValueError: for a bad ``min_fraction`` or when no voxel is kept.

    Examples:
        >>> from torchcam3d.cameras import PinholeCamera
        >>> cam = PinholeCamera.look_at([0.0, 0, -3], [0.0, 0, 0], [0.0, -1, 0], fov=40.0,
        ...                             height=8, width=8)
        >>> masks = torch.zeros(1, 8, 8, dtype=torch.bool); masks[:, 3:5, 3:5] = True
        >>> pts, col = carve_visual_hull(cam, masks, torch.ones(1, 3, 8, 8),
        ...                              bounds=(-1.0, 1.0), resolution=9)
        >>> bool(pts[:, :2].abs().max() < 0.3)
        True
    """
    n = len(cameras)
    if not isinstance(masks, torch.Tensor) or tuple(masks.shape) != (
            n, cameras.height, cameras.width):
        got = tuple(masks.shape) if isinstance(masks, torch.Tensor) else type(masks).__name__
        raise ShapeError(f"masks must have shape ({n}, {cameras.height}, {cameras.width}), "
                         f"got {got}")
    check_shape(images, (n, 3, cameras.height, cameras.width), "images")
    check_floating(images, "images")
    if masks.dtype != torch.bool:
        raise TypeError(f"masks must be a bool tensor, got {masks.dtype}")
    like = cameras.cam_from_world
    if images.device != like.device:  # the colours are converted to the cameras' dtype
        raise ValueError(f"images is on {images.device} but cameras is on {like.device}; move "
                         "them to one device")
    if masks.device != images.device:
        raise ValueError(f"masks is on {masks.device} but images is on {images.device}; move "
                         "them to one device")
    if not 0 < min_fraction <= 1:
        raise ValueError(f"min_fraction must be in (0, 1], got {min_fraction}")
    lo, hi = bounds
    like = cameras.cam_from_world.detach()
    axis = torch.linspace(lo, hi, resolution + 1, dtype=like.dtype, device=like.device)
    axis = (axis[1:] + axis[:-1]) / 2
    grid = torch.stack(torch.meshgrid(axis, axis, axis, indexing="ij"), -1).reshape(-1, 3)
    votes = torch.zeros(grid.shape[0], dtype=torch.long, device=like.device)
    color_sum = torch.zeros(grid.shape[0], 3, dtype=like.dtype, device=like.device)
    with torch.no_grad():
        for i in range(n):  # one camera at a time bounds the memory at R^3 points
            pix, _, valid = cameras[i].project(grid, return_valid=True)
            col = torch.floor(pix[0, :, 0]).long()
            row = torch.floor(pix[0, :, 1]).long()
            inside = valid[0] & (col >= 0) & (col < cameras.width) & (row >= 0) \
                & (row < cameras.height)
            r, c = row.clamp(0, cameras.height - 1), col.clamp(0, cameras.width - 1)
            fg = inside & masks[i, r, c]
            votes += fg.long()
            color_sum += fg.unsqueeze(-1) * images[i, :, r, c].t().to(like)
    keep = votes >= min_fraction * n
    if not bool(keep.any()):
        raise ValueError("carve_visual_hull kept no voxel: lower min_fraction or check bounds")
    return grid[keep], color_sum[keep] / votes[keep].unsqueeze(-1)
