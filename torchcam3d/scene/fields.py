"""Learnable scene representations: BARF's MLP fields and fast multi-resolution feature grids.

Every 3D field maps world points ``(..., 3)`` and unit view directions ``(..., 3)`` to
``(rgb (..., 3) in [0, 1], density (..., ) >= 0)`` in inverse scene units, the interface that
:func:`torchcam3d.render.volume.render_rays` expects. All fields expose ``set_progress(p)``
for the coarse-to-fine schedule; the 2D fields of planar alignment are in
:mod:`torchcam3d.scene.image_fields`.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn

from .._checks import ShapeError
from ._grid_kernels import grid_total_variation, sample_grid3
from .encoding import CoarseToFineEncoding, c2f_weights

__all__ = ["NeuralField", "FeatureGrid", "GridField", "NDCField", "mlp"]


def mlp(sizes: Sequence[int], final: nn.Module | None = None) -> nn.Sequential:
    """ReLU MLP with layer widths ``sizes`` and an optional final activation."""
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:], strict=True)):
        layers.append(nn.Linear(a, b))
        if i < len(sizes) - 2:
            layers.append(nn.ReLU())
    if final is not None:
        layers.append(final)
    return nn.Sequential(*layers)


class NeuralField(nn.Module):
    """BARF's radiance-field MLP (Lin et al. 2021, sec. 4 and its ``options/nerf_blender.yaml``).

    Eight ReLU layers of ``width`` units on the encoded point (``L = xyz_freqs``, raw point
    included), the encoded input concatenated again before layer ``skip``; the last layer emits
    the density (softplus) and a feature, which with the encoded view direction
    (``L = view_freqs``) goes through a ``width // 2`` ReLU layer to a sigmoid colour.

    Args:
        xyz_freqs: bands of the point encoding (BARF: 10).
        view_freqs: bands of the view-direction encoding (BARF: 4); ``None`` for no view input.
        width: hidden width (BARF: 256).
        depth: number of point layers (BARF: 8).
        skip: index of the layer that receives the encoded input again (BARF: 4).
        coarse_to_fine: ``(start, end)`` of the schedule (BARF: ``(0.1, 0.5)``) or ``None``.

    Examples:
        >>> field = NeuralField(width=32)
        >>> rgb, density = field(torch.zeros(7, 3), torch.tensor([[0.0, 0.0, 1.0]]).expand(7, 3))
        >>> rgb.shape, density.shape
        (torch.Size([7, 3]), torch.Size([7]))
    """

    def __init__(
        self,
        xyz_freqs: int = 10,
        view_freqs: int | None = 4,
        width: int = 256,
        depth: int = 8,
        skip: int = 4,
        coarse_to_fine: tuple[float, float] | None = (0.1, 0.5),
    ):
        super().__init__()
        self.xyz_encoding = CoarseToFineEncoding(3, xyz_freqs, coarse_to_fine)
        self.view_encoding = (
            None if view_freqs is None else CoarseToFineEncoding(3, view_freqs, coarse_to_fine)
        )
        d_in = self.xyz_encoding.out_dim
        self.skip = skip
        self.layers = nn.ModuleList()
        for i in range(depth):
            a = d_in if i == 0 else width + (d_in if i == skip else 0)
            b = width + 1 if i == depth - 1 else width
            self.layers.append(nn.Linear(a, b))
        d_view = 0 if self.view_encoding is None else self.view_encoding.out_dim
        self.rgb_head = mlp([width + d_view, width // 2, 3], nn.Sigmoid())

    def set_progress(self, progress: float) -> None:
        """Set training progress for the coarse-to-fine schedule."""
        self.xyz_encoding.set_progress(progress)
        if self.view_encoding is not None:
            self.view_encoding.set_progress(progress)

    def forward(self, points: torch.Tensor, directions: torch.Tensor):
        """``points (..., 3)``, ``directions (..., 3)`` -> ``rgb (..., 3)``, ``density (...)``."""
        enc = self.xyz_encoding(points)
        h = enc
        for i, layer in enumerate(self.layers):
            if i == self.skip and i > 0:
                h = torch.cat((h, enc), dim=-1)
            h = layer(h)
            if i < len(self.layers) - 1:
                h = F.relu(h)
        density = F.softplus(h[..., 0])
        feat = h[..., 1:]
        if self.view_encoding is not None:
            feat = torch.cat((feat, self.view_encoding(directions)), dim=-1)
        return self.rgb_head(feat), density


class FeatureGrid(nn.Module):
    """Multi-resolution dense feature grids in 2D or 3D with a coarse-to-fine level schedule.

    Level ``l`` is a ``(C, R_l, R_l[, R_l])`` grid over the box ``[lo, hi]^dim`` sampled with
    bi/trilinear interpolation (``grid_sample``, ``align_corners=True``, border padding; in 3D
    on the ``"native"`` backend a C kernel with the same formula and its gradients, for CPU
    float32 / float64, and the 3D levels are stored channels-last).
    The coarsest level is always on (the analogue of the raw input in BARF's encoding); levels
    ``1 .. n-1`` are weighted with :func:`c2f_weights` ``(progress, n - 1, start, end)`` exactly as
    BARF weights frequency bands, so the fine levels (and their gradients) fade in.

    Args:
        dim: 2 or 3.
        resolutions: grid size per level, coarse to fine.
        features: channels per level ``C``.
        bounds: ``(lo, hi)`` of the box in input units.
        coarse_to_fine: ``(start, end)`` or ``None`` (all levels on).
        init_scale: half-width of the uniform initialisation of the features.

    Examples:
        >>> grid = FeatureGrid(3, [4, 8], features=2, bounds=(-1.0, 1.0))
        >>> grid(torch.zeros(5, 3)).shape
        torch.Size([5, 4])
    """

    def __init__(
        self,
        dim: int,
        resolutions: Sequence[int],
        features: int = 4,
        bounds: tuple[float, float] = (-1.5, 1.5),
        coarse_to_fine: tuple[float, float] | None = (0.1, 0.5),
        init_scale: float = 1e-1,
    ):
        super().__init__()
        if dim not in (2, 3):
            raise ValueError(f"dim must be 2 or 3, got {dim}")
        if len(resolutions) < 1 or min(resolutions) < 2:
            raise ValueError(f"resolutions must be a non-empty list of sizes >= 2, "
                             f"got {resolutions}")
        if not bounds[1] > bounds[0]:
            raise ValueError(f"bounds must satisfy lo < hi, got {bounds}")
        if coarse_to_fine is not None and len(resolutions) > 1:
            c2f_weights(0.0, len(resolutions) - 1, *coarse_to_fine)
        self.dim = dim
        self.bounds = (float(bounds[0]), float(bounds[1]))
        self.coarse_to_fine = None if coarse_to_fine is None else tuple(coarse_to_fine)
        # 3D levels are stored channels-last (shape unchanged): the native lookup then reads
        # and accumulates a corner's channels together
        layout = torch.channels_last_3d if dim == 3 else torch.contiguous_format
        self.grids = nn.ParameterList(
            nn.Parameter(((torch.rand(1, features, *([r] * dim)) * 2 - 1) * init_scale)
                         .contiguous(memory_format=layout))
            for r in resolutions
        )
        self.register_buffer("progress", torch.tensor(1.0))

    @property
    def out_dim(self) -> int:
        """Concatenated feature size ``C * num_levels``."""
        return sum(g.shape[1] for g in self.grids)

    def set_progress(self, progress: float) -> None:
        """Set training progress for the level schedule."""
        self.progress.fill_(float(progress))

    def level_weights(self) -> torch.Tensor:
        """``(num_levels,)`` current weights (coarsest level always 1)."""
        n = len(self.grids)
        one = torch.ones(1, dtype=self.progress.dtype, device=self.progress.device)
        if self.coarse_to_fine is None or n == 1:
            return one.expand(n)
        return torch.cat((one, c2f_weights(self.progress, n - 1, *self.coarse_to_fine)))

    def total_variation(self) -> torch.Tensor:
        """Smoothness penalty of the grids (0-dim): over the levels, the sum of the mean
        squared differences of neighbouring cells along each axis.

        Added to a loss (``grid_tv`` of the refinement) it pulls cells that few rays see
        towards their neighbours, so an under-constrained grid does not grow floaters that
        explain single views (Plenoxels' and DVGO's regulariser of forward-facing scenes). It
        ignores the coarse-to-fine weights: a level that is not yet active is smoothed too.
        In 3D on the ``"native"`` backend a C kernel computes it with its gradient in one pass
        (:func:`~torchcam3d.scene._grid_kernels.grid_total_variation`).

        Examples:
            >>> grid = FeatureGrid(3, [4, 8], features=2, bounds=(-1.0, 1.0))
            >>> _ = [g.data.fill_(0.5) for g in grid.grids]
            >>> float(grid.total_variation().detach())
            0.0
        """
        total = self.grids[0].new_zeros(())
        for grid in self.grids:
            total = total + grid_total_variation(grid)
        return total

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``x (..., dim)`` -> concatenated weighted features ``(..., out_dim)``."""
        if x.shape[-1] != self.dim:
            raise ShapeError(f"x must have shape (..., {self.dim}), got {tuple(x.shape)}")
        lo, hi = self.bounds
        batch = x.shape[:-1]
        coords = ((x.reshape(-1, self.dim) - lo) / (hi - lo) * 2 - 1).to(self.grids[0].dtype)
        coords = coords.view(1, 1, *([1] * (self.dim - 2)), -1, self.dim)
        weights = self.level_weights().to(coords.dtype)
        feats = []
        for level, grid in enumerate(self.grids):
            w = weights[level]
            if w == 0:  # level not yet active: its contribution and gradient are exactly zero
                feats.append(coords.new_zeros(coords.shape[-2], grid.shape[1]))
                continue
            if self.dim == 3:
                f = sample_grid3(grid, coords.view(-1, 3))
            else:
                f = F.grid_sample(grid, coords, mode="bilinear", padding_mode="border",
                                  align_corners=True).reshape(grid.shape[1], -1).t()
            feats.append(f * w)  # (P, C)
        return torch.cat(feats, dim=-1).reshape(*batch, self.out_dim)


class GridField(nn.Module):
    """Fast CPU radiance field: :class:`FeatureGrid` (3D) followed by a tiny MLP.

    The MLP maps the concatenated level features (and, optionally, the encoded view direction)
    through one hidden ReLU layer to a softplus density and a sigmoid colour.

    Args:
        resolutions, features, bounds, coarse_to_fine: see :class:`FeatureGrid`.
        hidden: hidden width of the decoder.
        view_freqs: bands of the view-direction encoding, or ``None`` (view-independent colour).
        density_bias: initial bias of the density logit (negative: starts nearly empty).

    Examples:
        >>> field = GridField(resolutions=[4, 8], features=2, hidden=8)
        >>> rgb, density = field(torch.zeros(6, 3), torch.zeros(6, 3))
        >>> rgb.shape, density.shape
        (torch.Size([6, 3]), torch.Size([6]))
    """

    def __init__(
        self,
        resolutions: Sequence[int] = (16, 24, 32, 48, 64, 96),
        features: int = 4,
        bounds: tuple[float, float] = (-1.5, 1.5),
        coarse_to_fine: tuple[float, float] | None = (0.1, 0.5),
        hidden: int = 64,
        view_freqs: int | None = None,
        density_bias: float = -1.0,
        occupancy_resolution: int = 64,
        occupancy_threshold: float = 0.1,
    ):
        super().__init__()
        self.grid = FeatureGrid(3, resolutions, features, bounds, coarse_to_fine)
        self.occupancy_threshold = float(occupancy_threshold)
        r = max(int(occupancy_resolution), 1)
        self.register_buffer("occupancy", torch.ones(r, r, r, dtype=torch.bool))
        self.view_encoding = (
            None if view_freqs is None else CoarseToFineEncoding(3, view_freqs, None)
        )
        d_view = 0 if self.view_encoding is None else self.view_encoding.out_dim
        self.density_head = nn.Linear(self.grid.out_dim, 1)
        nn.init.constant_(self.density_head.bias, density_bias)
        self.rgb_head = mlp([self.grid.out_dim + d_view, hidden, 3], nn.Sigmoid())

    def set_progress(self, progress: float) -> None:
        """Set training progress for the coarse-to-fine schedule."""
        self.grid.set_progress(progress)

    def total_variation(self) -> torch.Tensor:
        """The feature grids' smoothness penalty (:meth:`FeatureGrid.total_variation`)."""
        return self.grid.total_variation()

    def _evaluate(self, points: torch.Tensor, directions: torch.Tensor):
        feat = self.grid(points)
        density = F.softplus(self.density_head(feat)[..., 0])
        if self.view_encoding is not None:
            feat = torch.cat((feat, self.view_encoding(directions.to(feat.dtype))), dim=-1)
        return self.rgb_head(feat), density

    def _cells(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        lo, hi = self.grid.bounds
        r = self.occupancy.shape[0]
        u = (points - lo) / (hi - lo)  # (P, 3) in [0, 1] inside the box
        inside = ((u >= 0) & (u <= 1)).all(-1)
        ijk = (u.detach() * r).long().clamp(0, r - 1)
        return inside, (ijk[:, 0] * r + ijk[:, 1]) * r + ijk[:, 2]

    @torch.no_grad()
    def update_occupancy(self) -> float:
        """Mark the cells whose centre density exceeds the threshold (dilated by one cell).

        Points in unmarked cells, and every point outside the grid box, get zero density and
        are not evaluated: empty-space skipping, the main saving on a CPU. Returns the occupied
        fraction.
        """
        lo, hi = self.grid.bounds
        r = self.occupancy.shape[0]
        dtype = self.grid.grids[0].dtype
        c = (torch.arange(r, dtype=dtype, device=self.occupancy.device) + 0.5) / r * (hi - lo) + lo
        pts = torch.stack(torch.meshgrid(c, c, c, indexing="ij"), -1).reshape(-1, 3)
        density = torch.cat([self._evaluate(p, torch.zeros_like(p))[1]
                             for p in pts.split(65536)])
        occ = (density > self.occupancy_threshold).reshape(1, 1, r, r, r).to(dtype)
        self.occupancy.copy_(F.max_pool3d(occ, 3, 1, 1)[0, 0] > 0)
        return float(self.occupancy.float().mean())

    def forward(self, points: torch.Tensor, directions: torch.Tensor):
        """``points (..., 3)``, ``directions (..., 3)`` -> ``rgb (..., 3)``, ``density (...)``.

        Points outside the grid box and in cells marked empty by :meth:`update_occupancy` get
        zero density (their colour is irrelevant and returned as zero).
        """
        batch = points.shape[:-1]
        flat, dirs = points.reshape(-1, 3), directions.reshape(-1, 3)
        inside, cell = self._cells(flat)
        keep = (inside & self.occupancy.reshape(-1)[cell]).nonzero().squeeze(1)
        rgb_k, density_k = self._evaluate(flat[keep], dirs[keep])
        rgb = flat.new_zeros(flat.shape[0], 3).index_put((keep,), rgb_k.to(flat.dtype))
        density = flat.new_zeros(flat.shape[0]).index_put((keep,), density_k.to(flat.dtype))
        return rgb.reshape(*batch, 3), density.reshape(batch)


class NDCField(nn.Module):
    """A field evaluated in the normalised device coordinates of a forward-facing scene.

    Forward-facing captures (LLFF) reach to infinity in front of the cameras. NeRF's NDC maps
    the frustum of a reference camera at the world origin looking along ``+z`` (OpenCV axes)
    onto a cube: a world point ``(x, y, z)`` with ``z > 0`` becomes

        ``(2 fx x / (W z), 2 fy y / (H z), 1 - 2 near / z)``,

    which is ``[-1, 1]^3`` for the reference frustum between ``near`` and infinity, so a
    bounded field (:class:`GridField` with bounds a little wider than ``[-1, 1]``) covers the
    whole scene with resolution spread evenly in disparity. Points with ``z <= near / 2`` map
    outside every grid (zero density). View directions are passed through unchanged. Pair it
    with ``render_rays(..., spacing="disparity")``.

    Args:
        field: the wrapped field (``set_progress`` and, if present, ``update_occupancy`` are
            forwarded).
        fx, fy: focal lengths of the reference camera, pixels.
        width, height: its image size, pixels.
        near: depth that maps to ``-1``.
    """

    def __init__(self, field: nn.Module, fx: float, fy: float, width: int, height: int,
                 near: float):
        super().__init__()
        if not (fx > 0 and fy > 0 and width > 0 and height > 0 and near > 0):
            raise ValueError(f"NDCField needs positive fx, fy, width, height and near, got "
                             f"{fx}, {fy}, {width}, {height}, {near}")
        self.field = field
        self.scale = (2.0 * fx / width, 2.0 * fy / height)
        self.near = float(near)

    def set_progress(self, progress: float) -> None:
        self.field.set_progress(progress)

    def update_occupancy(self) -> float:
        return self.field.update_occupancy()

    def total_variation(self) -> torch.Tensor:
        """The wrapped field's ``total_variation()`` (an AttributeError if it has none)."""
        return self.field.total_variation()

    def ndc(self, points: torch.Tensor) -> torch.Tensor:
        """World points ``(..., 3)`` -> NDC ``(..., 3)`` (far outside the cube when behind)."""
        x, y, z = points.unbind(-1)
        front = z > 0.5 * self.near
        inv = 1.0 / torch.where(front, z, torch.ones_like(z))
        q = torch.stack((self.scale[0] * x * inv, self.scale[1] * y * inv,
                         1.0 - 2.0 * self.near * inv), dim=-1)
        return torch.where(front.unsqueeze(-1), q, torch.full_like(q, 1e3))

    def forward(self, points: torch.Tensor, directions: torch.Tensor):
        return self.field(self.ndc(points), directions)
