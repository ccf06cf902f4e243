"""Camera placement: ``look_at`` and PyTorch3D-style ``look_at_view_transform``.

Both return ``cam_from_world`` in torchcam3d's OpenCV camera frame (+x right, +y down,
+z forward): +z points from the eye to the target and ``up`` appears *up* in the image
(towards smaller ``v``).
"""

from __future__ import annotations

import torch

from .._checks import check_finite, check_floating, check_same_device_dtype, check_shape
from ..lie import se3_from_rt

__all__ = ["look_at_cam_from_world", "look_at_view_transform", "as_vectors"]


def tensor_like_of(
    named: list[tuple[str, object]], dtype: torch.dtype | None, device
) -> tuple[torch.dtype | None, object]:
    """The dtype / device that non-tensor arguments get: the explicit ``dtype`` / ``device``,
    else the tensor arguments', which must agree (``ValueError`` naming two of them)."""
    tensors = [(n, v) for n, v in named if isinstance(v, torch.Tensor)]
    if dtype is None and device is None:
        check_same_device_dtype(*tensors)
    if tensors:
        like = tensors[0][1]
        dtype = dtype or like.dtype
        device = device or like.device
    return dtype, device


def as_vectors(x, name: str, dtype: torch.dtype | None, device) -> torch.Tensor:
    """Numbers, sequences or tensors -> ``(..., 3)`` tensor (tensors keep dtype/device)."""
    if isinstance(x, torch.Tensor):
        t = x if dtype is None else x.to(dtype)
    else:
        t = torch.as_tensor(x, dtype=dtype or torch.get_default_dtype(), device=device)
    check_shape(t, ("...", 3), name)
    check_finite(t, name)
    return t


def look_at_cam_from_world(eye: torch.Tensor, at: torch.Tensor, up: torch.Tensor) -> torch.Tensor:
    """World -> camera transforms of cameras at ``eye`` looking at ``at``.

    Camera axes (rows of ``R``): ``z = normalize(at - eye)``, ``x = normalize(z x up)``,
    ``y = z x x`` (so ``-y``, the image's up direction, is ``up`` projected on the image plane).

    Args:
        eye: ``(..., 3)`` camera centres (world).
        at: ``(..., 3)`` target points (world).
        up: ``(..., 3)`` world up direction (need not be unit or orthogonal to the view).

    Returns:
        ``(..., 4, 4)`` ``cam_from_world``.

    Raises:
        ValueError: ``eye == at`` or ``up`` parallel to the viewing direction.

    Examples:
        >>> eye, up = torch.tensor([0.0, 0.0, -5.0]), torch.tensor([0.0, 1.0, 0.0])
        >>> look_at_cam_from_world(eye, torch.zeros(3), up)[:3, 3] + 0.0
        tensor([0., 0., 5.])
    """
    check_shape(eye, ("...", 3), "eye")
    check_shape(at, ("...", 3), "at")
    check_shape(up, ("...", 3), "up")
    check_same_device_dtype(("eye", eye), ("at", at), ("up", up))
    check_floating(eye, "eye")
    eye, at, up = torch.broadcast_tensors(eye, at, up)
    forward = at - eye
    fnorm = torch.linalg.vector_norm(forward, dim=-1, keepdim=True)
    tiny = torch.finfo(eye.dtype).eps
    if bool(
        (
            fnorm.detach()
            <= tiny * (1 + torch.linalg.vector_norm(eye.detach(), dim=-1, keepdim=True))
        ).any()
    ):
        raise ValueError("look_at: eye and at coincide, the viewing direction is undefined")
    z = forward / fnorm
    x = torch.linalg.cross(z, up)
    xnorm = torch.linalg.vector_norm(x, dim=-1, keepdim=True)
    unorm = torch.linalg.vector_norm(up, dim=-1, keepdim=True)
    if bool((xnorm.detach() <= 1e3 * tiny * unorm.detach()).any()):
        raise ValueError("look_at: up is zero or parallel to the viewing direction (at - eye)")
    x = x / xnorm
    y = torch.linalg.cross(z, x)
    R = torch.stack((x, y, z), dim=-2)  # rows: camera axes in world coordinates
    t = -(R @ eye.unsqueeze(-1)).squeeze(-1)
    return se3_from_rt(R, t)


def look_at_view_transform(
    dist=1.0,
    elev=0.0,
    azim=0.0,
    *,
    at=(0.0, 0.0, 0.0),
    up=(0.0, 1.0, 0.0),
    degrees: bool = True,
    dtype: torch.dtype | None = None,
    device=None,
) -> torch.Tensor:
    """``cam_from_world (N, 4, 4)`` of cameras on a sphere around ``at`` (PyTorch3D's placement).

    The eye is ``at + dist (cos(elev) sin(azim), sin(elev), cos(elev) cos(azim))`` -- the same
    position as ``pytorch3d.renderer.look_at_view_transform(dist, elev, azim, at=at, up=up)``
    for the same arguments (angles in degrees unless ``degrees=False``).  PyTorch3D returns
    ``(R, T)`` for its row-vector, +X-left +Y-up view frame; this returns the equivalent
    ``cam_from_world`` in the OpenCV frame (the same physical camera:
    ``torchcam3d.cameras.conventions`` converts between the two).

    Args:
        dist, elev, azim: floats or tensors broadcasting to ``(N,)``.
        at: ``(3,)`` or ``(N, 3)`` target.
        up: ``(3,)`` or ``(N, 3)`` world up.
        degrees: angles in degrees (default) or radians.
        dtype, device: for non-tensor inputs (default dtype otherwise).

    Returns:
        ``(N, 4, 4)`` world -> camera.

    Examples:
        >>> T = look_at_view_transform(2.0, 0.0, 0.0)
        >>> T[0, :3, 3] + 0.0  # the eye is at (0, 0, 2): the world origin is 2 ahead of it
        tensor([0., 0., 2.])
    """
    dtype, device = tensor_like_of(
        [("dist", dist), ("elev", elev), ("azim", azim), ("at", at), ("up", up)], dtype, device
    )
    dtype = dtype or torch.get_default_dtype()
    dist, elev, azim = (
        torch.as_tensor(v, dtype=dtype, device=device).reshape(-1) for v in (dist, elev, azim)
    )
    dist, elev, azim = torch.broadcast_tensors(dist, elev, azim)
    if degrees:
        elev, azim = torch.deg2rad(elev), torch.deg2rad(azim)
    at = as_vectors(at, "at", dtype, device)
    up = as_vectors(up, "up", dtype, device)
    offset = torch.stack(
        (torch.cos(elev) * torch.sin(azim), torch.sin(elev), torch.cos(elev) * torch.cos(azim)),
        dim=-1,
    )
    eye = at + dist.unsqueeze(-1) * offset
    n = eye.shape[0]
    return look_at_cam_from_world(eye, at.expand(n, 3), up.expand(n, 3))
