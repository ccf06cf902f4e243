"""Validation and parameter layout of :func:`torchcam3d.optim.bundle_adjust`."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch

from .._checks import ShapeError, check_finite, check_same_device_dtype, check_shape
from ._ba_model import DISTORTION_NAMES

__all__ = ["Layout", "camera_tensors", "make_layout", "resolve_intrinsic_names", "validate"]

_INTRINSIC_BASE = ("focal", "fx", "fy", "cx", "cy")


def camera_tensors(cameras) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
    """``(K (N,3,3), cam_from_world (N,4,4), distortion (N,D) or None)``, detached."""
    if getattr(cameras, "model", None) != "pinhole" or not hasattr(cameras, "cam_from_world"):
        raise TypeError(
            "cameras must be a torchcam3d PinholeCamera (Brown-Conrady or no distortion), got "
            f"{type(cameras).__name__}"
        )
    K = cameras.K.detach()
    T = cameras.cam_from_world.detach()
    dist = getattr(cameras, "distortion", None)
    dist = None if dist is None else dist.detach()
    if K.dim() == 2:
        K = K.unsqueeze(0)
    if T.dim() == 2:
        T = T.unsqueeze(0)
    N = T.shape[0]
    check_shape(K, (N, 3, 3), "cameras.K")
    check_shape(T, (N, 4, 4), "cameras.cam_from_world")
    if dist is not None:
        if dist.dim() == 1:
            dist = dist.expand(N, -1)
        check_shape(dist, (N, None), "cameras.distortion")
        if dist.shape[-1] > len(DISTORTION_NAMES):
            raise ShapeError(
                f"cameras.distortion must have at most {len(DISTORTION_NAMES)} Brown-Conrady "
                f"coefficients, got {dist.shape[-1]}"
            )
    return K, T, dist


def resolve_intrinsic_names(optimize_intrinsics, num_distortion: int) -> tuple[str, ...]:
    """Expand ``optimize_intrinsics`` (bool or names) into a tuple of parameter names."""
    present = DISTORTION_NAMES[:num_distortion]
    if optimize_intrinsics is False or optimize_intrinsics is None:
        return ()
    if optimize_intrinsics is True:
        return ("focal", "cx", "cy", *present)
    if isinstance(optimize_intrinsics, str):
        optimize_intrinsics = (optimize_intrinsics,)
    names: list[str] = []
    for name in optimize_intrinsics:
        expanded = {"principal_point": ("cx", "cy"), "distortion": present}.get(name, (name,))
        for n in expanded:
            if n not in _INTRINSIC_BASE + DISTORTION_NAMES:
                raise ValueError(
                    f"optimize_intrinsics: unknown parameter {n!r}; expected names among "
                    f"{_INTRINSIC_BASE + DISTORTION_NAMES + ('principal_point', 'distortion')}"
                )
            if n in DISTORTION_NAMES and n not in present:
                raise ValueError(
                    f"optimize_intrinsics: {n!r} is not among the cameras' {num_distortion} "
                    f"distortion coefficients {present}"
                )
            if n not in names:
                names.append(n)
    if "focal" in names and ("fx" in names or "fy" in names):
        raise ValueError("optimize_intrinsics: 'focal' (shared fx, fy scale) excludes 'fx'/'fy'")
    return tuple(names)


def validate(K, T, dist, points_world, camera_index, point_index, pixels) -> None:
    """Shapes, dtypes, devices, index ranges and finiteness of the inputs."""
    N = T.shape[0]
    check_shape(points_world, ("P", 3), "points_world")
    P = points_world.shape[0]
    for name, idx in (("camera_index", camera_index), ("point_index", point_index)):
        if not isinstance(idx, torch.Tensor) or idx.dim() != 1:
            raise ShapeError(f"{name} must be a 1-D integer tensor (M,), got {_describe(idx)}")
        if idx.is_floating_point() or idx.is_complex() or idx.dtype == torch.bool:
            raise TypeError(f"{name} must have an integer dtype, got {idx.dtype}")
        if idx.device != points_world.device:
            raise ValueError(f"{name} is on {idx.device} but points_world on {points_world.device}")
    M = camera_index.shape[0]
    if point_index.shape[0] != M:
        raise ShapeError(
            f"camera_index and point_index must have the same length, got {M} and "
            f"{point_index.shape[0]}"
        )
    check_shape(pixels, (M, 2), "pixels")
    if M == 0:
        raise ValueError("camera_index, point_index and pixels are empty: bundle_adjust needs at "
                         "least one observation")
    if points_world.shape[0] == 0:
        raise ValueError("points_world is empty: bundle_adjust needs at least one point")
    check_same_device_dtype(
        ("points_world", points_world), ("pixels", pixels), ("cameras.K", K),
        ("cameras.cam_from_world", T),
    )
    if not points_world.is_floating_point():
        raise TypeError(f"points_world must have a floating-point dtype, got {points_world.dtype}")
    for name, idx, size in (("camera_index", camera_index, N), ("point_index", point_index, P)):
        lo, hi = int(idx.min()), int(idx.max())
        if lo < 0 or hi >= size:
            raise ValueError(f"{name} must lie in [0, {size}), got values in [{lo}, {hi}]")
    for name, x in (("points_world", points_world), ("pixels", pixels), ("cameras.K", K),
                    ("cameras.cam_from_world", T)):
        check_finite(x, name)
    if dist is not None:
        check_same_device_dtype(("points_world", points_world), ("cameras.distortion", dist))
        check_finite(dist, "cameras.distortion")
    if bool((K[:, 0, 0] <= 0).any()) or bool((K[:, 1, 1] <= 0).any()):
        raise ValueError("cameras.K: focal lengths must be positive")


def _describe(x) -> str:
    if isinstance(x, torch.Tensor):
        return f"a tensor of shape {tuple(x.shape)}"
    return type(x).__name__


@dataclass
class Layout:
    """Where each camera-side parameter lives (see :mod:`torchcam3d.optim._schur`).

    Attributes:
        num_cameras, num_groups: ``N``, ``G``.
        names: intrinsic parameter names (``q = len(names)``).
        group: ``(N,)`` group of each camera.
        free: ``(6 N + q G,)`` bool.
        fixed_cameras: sorted indices whose pose is fixed.
        scale_camera: camera whose centre coordinate ``scale_axis`` is fixed, or None.
    """

    num_cameras: int
    num_groups: int
    names: tuple[str, ...]
    group: torch.Tensor
    free: torch.Tensor
    fixed_cameras: tuple[int, ...]
    scale_camera: int | None
    scale_axis: int | None

    @property
    def size(self) -> int:
        return 6 * self.num_cameras + len(self.names) * self.num_groups

    def camera_layout(self) -> torch.Tensor:
        """``(N, 6 + q)`` camera-side index of each camera's parameters (pose, intrinsics)."""
        q, N = len(self.names), self.num_cameras
        dev = self.group.device
        pose = 6 * torch.arange(N, device=dev)[:, None] + torch.arange(6, device=dev)
        intr = 6 * N + q * self.group[:, None] + torch.arange(q, device=dev)
        return torch.cat((pose, intr), dim=1)


def make_layout(
    T: torch.Tensor,
    camera_index: torch.Tensor,
    point_index: torch.Tensor,
    num_points: int,
    names: tuple[str, ...],
    intrinsics_groups,
    fix_cameras: Sequence[int],
    fix_scale: bool,
) -> Layout:
    """Check the observation graph and the gauge options, and lay out the camera side."""
    N = T.shape[0]
    dev = T.device
    fixed = sorted({int(i) for i in fix_cameras})
    if fixed and (fixed[0] < 0 or fixed[-1] >= N):
        raise ValueError(f"fix_cameras must lie in [0, {N}), got {fixed}")
    cam_counts = torch.bincount(camera_index, minlength=N)
    unseen = [i for i in torch.nonzero(cam_counts == 0).flatten().tolist() if i not in fixed]
    if unseen:
        raise ValueError(
            f"cameras {unseen[:10]} have no observations: their poses are undetermined; "
            "remove them or list them in fix_cameras"
        )
    pt_counts = torch.bincount(point_index, minlength=num_points)
    few = torch.nonzero(pt_counts < 2).flatten()
    if few.numel():
        raise ValueError(
            f"{few.numel()} points have fewer than 2 observations (e.g. points "
            f"{few[:5].tolist()} with {pt_counts[few[:5]].tolist()}): a point seen once is not "
            "triangulated; remove such points first"
        )
    if intrinsics_groups is None:
        group = torch.arange(N, device=dev)
    elif isinstance(intrinsics_groups, str):
        if intrinsics_groups != "all":
            raise ValueError(
                f"intrinsics_groups must be None, 'all' or (N,) ids, got {intrinsics_groups!r}"
            )
        group = torch.zeros(N, dtype=torch.long, device=dev)
    else:
        ids = torch.as_tensor(intrinsics_groups, device=dev)
        if ids.shape != (N,) or ids.is_floating_point():
            raise ShapeError(f"intrinsics_groups must be an integer tensor of shape ({N},), got "
                             f"{_describe(ids)} of dtype {ids.dtype}")
        group = torch.unique(ids, return_inverse=True)[1]
    G = int(group.max()) + 1
    q = len(names)
    free = torch.ones(6 * N + q * G, dtype=torch.bool, device=dev)
    for i in fixed:
        free[6 * i : 6 * i + 6] = False
    scale_camera = scale_axis = None
    if fix_scale:
        if len(fixed) != 1:
            raise ValueError(
                "fix_scale=True needs exactly one camera in fix_cameras (the reference; two fixed "
                f"cameras already fix the scale), got fix_cameras={fixed}"
            )
        candidates = [i for i in range(N) if i != fixed[0]]
        if not candidates:
            raise ValueError("fix_scale=True needs at least two cameras")
        scale_camera = candidates[0]
        centres = -(T[:, :3, :3].transpose(-1, -2) @ T[:, :3, 3:])[..., 0]
        baseline = centres[scale_camera] - centres[fixed[0]]
        if float(baseline.abs().max()) == 0.0:
            raise ValueError(
                f"fix_scale=True: cameras {fixed[0]} and {scale_camera} share one centre, the "
                "baseline that fixes the scale is zero"
            )
        scale_axis = int(baseline.abs().argmax())
        free[6 * scale_camera + scale_axis] = False
    return Layout(N, G, names, group, free, tuple(fixed), scale_camera, scale_axis)
