"""Random cameras and points shared by the camera tests."""

from __future__ import annotations

import torch

from torchcam3d.lie import se3_exp


def random_poses(n: int, generator: torch.Generator, dtype=torch.float64, scale: float = 0.3) -> torch.Tensor:
    return se3_exp(scale * torch.randn(n, 6, generator=generator, dtype=dtype))


def random_K(n: int, generator: torch.Generator, dtype=torch.float64, height: int = 48, width: int = 64) -> torch.Tensor:
    u = torch.rand(n, 4, generator=generator, dtype=dtype)
    K = torch.zeros(n, 3, 3, dtype=dtype)
    K[:, 0, 0] = 40 + 30 * u[:, 0]
    K[:, 1, 1] = 40 + 30 * u[:, 1]
    K[:, 0, 2] = width / 2 + 4 * (u[:, 2] - 0.5)
    K[:, 1, 2] = height / 2 + 4 * (u[:, 3] - 0.5)
    K[:, 2, 2] = 1
    return K


def points_in_front(n_cams_T: torch.Tensor, p: int, generator: torch.Generator, spread: float = 0.4) -> torch.Tensor:
    """``(N, P, 3)`` world points with camera-frame z in [2, 4] and |x/z|, |y/z| < spread."""
    n = n_cams_T.shape[0]
    dtype = n_cams_T.dtype
    z = 2 + 2 * torch.rand(n, p, 1, generator=generator, dtype=dtype)
    xy = spread * (2 * torch.rand(n, p, 2, generator=generator, dtype=dtype) - 1) * z
    points_cam = torch.cat((xy, z), -1)
    R, t = n_cams_T[:, :3, :3], n_cams_T[:, None, :3, 3]
    return (points_cam - t) @ R


BC5 = (0.08, -0.03, 0.001, -0.0015, 0.01)
BC8 = (0.12, -0.04, 0.0012, -0.0008, 0.01, 0.05, -0.01, 0.004)
KB4 = (0.05, -0.01, 0.002, -0.0005)
