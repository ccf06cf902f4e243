"""Input validation and small helpers of the camera modules."""

from __future__ import annotations

import math
import operator
from typing import Any

import torch

from .._checks import (
    ShapeError,
    check_finite,
    check_floating,
    check_positive,
    check_shape,
    check_supported_float,
)

_ROTATION_TOL = 1e-4


def _batched(x: torch.Tensor, core: tuple[int, ...], name: str) -> tuple[torch.Tensor, int | None]:
    """Accept ``core`` or ``(N, *core)``; return ``(N, *core)`` and N (None when unbatched)."""
    if not isinstance(x, torch.Tensor):
        check_shape(x, core, name)  # raises ShapeError naming the argument
    if x.dim() == len(core):
        check_shape(x, core, name)
        return x.unsqueeze(0), None
    check_shape(x, ("N", *core), name)
    if x.shape[0] == 0:
        raise ShapeError(
            f"{name} has shape {tuple(x.shape)}: an empty camera batch (N = 0); a camera "
            "module holds at least one camera"
        )
    return x, x.shape[0]


def _check_image_size(value: Any, name: str) -> int:
    try:
        if isinstance(value, bool):
            raise TypeError
        value = operator.index(value)
    except TypeError:
        raise ValueError(f"{name} must be a positive int (pixels), got {value!r}") from None
    if value <= 0:
        raise ValueError(f"{name} must be a positive int (pixels), got {value}")
    return value


def _validate_K(K: torch.Tensor) -> None:
    check_floating(K, "K")
    check_supported_float(K, "K")
    if K.device.type == "meta":  # no values to check
        return
    check_finite(K, "K")
    check_positive(K[..., 0, 0], "focal length fx = K[..., 0, 0]")
    check_positive(K[..., 1, 1], "focal length fy = K[..., 1, 1]")
    if bool((K[..., 0, 1] != 0).any()):
        raise ValueError("K has a non-zero skew K[..., 0, 1]; skewed pixels are not supported")
    bottom = torch.tensor([0.0, 0.0, 1.0], dtype=K.dtype, device=K.device)
    if bool((K[..., 1, 0] != 0).any()) or not bool((K[..., 2, :] == bottom).all()):
        raise ValueError("K must have the form [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]")


def _validate_pose(T: torch.Tensor) -> None:
    if T.device.type == "meta":  # no values to check
        return
    check_finite(T, "cam_from_world")
    bottom = torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=T.dtype, device=T.device)
    if not bool((T[..., 3, :] == bottom).all()):
        raise ValueError("cam_from_world must have the last row [0, 0, 0, 1]")
    R = T[..., :3, :3].detach()
    eye = torch.eye(3, dtype=T.dtype, device=T.device)
    err = (R @ R.transpose(-1, -2) - eye).abs().amax()
    if float(err) > _ROTATION_TOL or bool((torch.linalg.det(R) <= 0).any()):
        raise ValueError(
            "cam_from_world[..., :3, :3] must be a rotation (orthonormal, det +1) to "
            f"{_ROTATION_TOL}; "
            f"max |R R^T - I| = {float(err):.3g}"
        )


def _check_pose_frame(frame: Any, name: str) -> str:
    """``frame`` if it names a pose residual's frame (``"camera"`` or ``"world"``, see
    :func:`~torchcam3d.cameras.compose_pose_delta`), else ``ValueError`` naming ``name``."""
    if frame not in ("camera", "world"):
        raise ValueError(f"{name} must be 'camera' or 'world', got {frame!r}")
    return frame


def _check_pose_pivot(pivot: Any, name: str) -> tuple[float, float, float]:
    """``pivot`` as a tuple of three finite floats (``None``: the origin), else
    ``ValueError`` naming ``name``."""
    if pivot is None:
        return (0.0, 0.0, 0.0)
    if isinstance(pivot, torch.Tensor):
        pivot = pivot.detach().cpu().reshape(-1).tolist()
    try:
        values = tuple(float(v) for v in pivot)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be 3 numbers (x, y, z), got {pivot!r}") from None
    if len(values) != 3 or not all(math.isfinite(v) for v in values):
        raise ValueError(f"{name} must be 3 finite numbers (x, y, z), got {pivot!r}")
    return values


def _check_finite_fast(x: torch.Tensor, name: str) -> None:
    """``check_finite`` in one reduction pass: NaN propagates through min/max, inf shows there."""
    if x.numel() == 0:
        return
    lo, hi = torch.aminmax(x.detach())
    if not bool(torch.isfinite(lo) & torch.isfinite(hi)):
        raise ValueError(f"{name} contains non-finite values (NaN or inf)")


def _to_cam(T: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """``(N, 4, 4)`` and ``(P, 3)`` / ``(N, P, 3)`` -> ``(N, P, 3)`` in one batched GEMM."""
    n = T.shape[0]
    points = points.expand(n, *points.shape[-2:]) if points.dim() == 2 else points
    return torch.baddbmm(T[:, None, :3, 3], points, T[:, :3, :3].transpose(-1, -2))


