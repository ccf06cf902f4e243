"""2D image fields for planar alignment.

They map normalised image coordinates ``(..., 2)`` to ``rgb (..., 3)``; both expose
``set_progress(p)`` for BARF's coarse-to-fine schedule.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from .encoding import CoarseToFineEncoding
from .fields import FeatureGrid, mlp

__all__ = ["ImageMLP", "ImageGridField"]


class ImageMLP(nn.Module):
    """BARF's planar image field: encoded 2D point -> ReLU MLP -> sigmoid RGB.

    BARF's planar experiment uses ``L = 8`` (input 34), four hidden layers of 256 and the
    coarse-to-fine range ``(0, 0.4)``.

    Examples:
        >>> ImageMLP(width=16)(torch.zeros(4, 2)).shape
        torch.Size([4, 3])
    """

    def __init__(
        self,
        num_freqs: int = 8,
        width: int = 256,
        depth: int = 4,
        coarse_to_fine: tuple[float, float] | None = (0.0, 0.4),
    ):
        super().__init__()
        self.encoding = CoarseToFineEncoding(2, num_freqs, coarse_to_fine)
        self.mlp = mlp([self.encoding.out_dim] + [width] * depth + [3], nn.Sigmoid())

    def set_progress(self, progress: float) -> None:
        """Set training progress for the coarse-to-fine schedule."""
        self.encoding.set_progress(progress)

    def forward(self, xy: torch.Tensor) -> torch.Tensor:
        """``xy (..., 2)`` normalised image coordinates -> ``rgb (..., 3)``."""
        return self.mlp(self.encoding(xy))


class ImageGridField(nn.Module):
    """Fast planar image field: :class:`FeatureGrid` (2D) followed by a tiny MLP to RGB.

    Examples:
        >>> ImageGridField(resolutions=[4, 8], features=2, hidden=8)(torch.zeros(3, 2)).shape
        torch.Size([3, 3])
    """

    def __init__(
        self,
        resolutions: Sequence[int] = (8, 16, 32, 64, 128, 256, 512),
        features: int = 4,
        bounds: tuple[float, float] = (-1.0, 1.0),
        coarse_to_fine: tuple[float, float] | None = (0.0, 0.4),
        hidden: int = 64,
        init_scale: float = 1e-1,
    ):
        super().__init__()
        self.grid = FeatureGrid(2, resolutions, features, bounds, coarse_to_fine, init_scale)
        self.mlp = mlp([self.grid.out_dim, hidden, 3], nn.Sigmoid())

    def set_progress(self, progress: float) -> None:
        """Set training progress for the coarse-to-fine schedule."""
        self.grid.set_progress(progress)

    def forward(self, xy: torch.Tensor) -> torch.Tensor:
        """``xy (..., 2)`` normalised image coordinates -> ``rgb (..., 3)``."""
        return self.mlp(self.grid(xy))
