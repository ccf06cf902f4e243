"""Concatenation of camera batches."""

from __future__ import annotations

from collections.abc import Sequence

import torch

from .._checks import check_same_device_dtype
from .base import CameraBase

__all__ = ["concat_cameras"]


def concat_cameras(cameras: Sequence[CameraBase]) -> CameraBase:
    """Concatenate camera batches of one class, image size, dtype, device and distortion size.

    Like :meth:`CameraBase.__getitem__`, the result's initial values are the inputs' current
    values (attached to the autograd graph) and its residuals are zero and frozen.

    Raises:
        ValueError: empty list, or cameras that differ in class, image size, dtype, device,
            focal sharing, pose frame or distortion size.
    """
    cameras = list(cameras)
    if not cameras:
        raise ValueError("concat_cameras needs at least one camera")
    first = cameras[0]
    for i, c in enumerate(cameras[1:], start=1):
        if type(c) is not type(first) or (c.height, c.width) != (first.height, first.width):
            raise ValueError(
                f"camera {i} is a {type(c).__name__} of {c.height}x{c.width}, camera 0 a "
                f"{type(first).__name__} of {first.height}x{first.width}; they must match"
            )
        check_same_device_dtype(("cameras[0]", first.init_focal), (f"cameras[{i}]", c.init_focal))
        d0 = None if first.init_distortion is None else first.init_distortion.shape[-1]
        di = None if c.init_distortion is None else c.init_distortion.shape[-1]
        if (d0 != di or c.shared_focal != first.shared_focal or c.pose_frame != first.pose_frame
                or c.shared_intrinsics != first.shared_intrinsics
                or c.pose_pivot != first.pose_pivot):
            raise ValueError(
                f"camera {i} differs from camera 0 in distortion size, shared_focal, "
                "shared_intrinsics, pose_frame or pose_pivot"
            )
    K = torch.cat([c.K for c in cameras])
    T = torch.cat([c.cam_from_world for c in cameras])
    dist = None if first.init_distortion is None else torch.cat([c.distortion for c in cameras])
    return first._like(K, T, dist)
