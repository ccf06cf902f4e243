"""Orthographic camera: ``u = fx x + cx``, ``v = fy y + cy`` (``fx``, ``fy`` in pixels per unit)."""

from __future__ import annotations

import torch

from .._checks import check_positive
from .base import CameraBase, _check_image_size
from .jacobians import orthographic_project_jacobians
from .pinhole import _as_scalar_or_vector, _K_from_focal
from .projection import orthographic_project, orthographic_unproject

__all__ = ["OrthographicCamera"]


class OrthographicCamera(CameraBase):
    """Batch of orthographic cameras (no distortion).

    ``K`` maps camera-frame ``(x, y)`` to pixels: ``u = fx x + cx``, ``v = fy y + cy``; depth is
    the camera-frame ``z`` and ``valid`` is ``z > 0`` (in front of the image plane ``z = 0``).
    Rays are parallel to the camera's +z axis and start on the image plane ``z = 0``.

    Examples:
        >>> cam = OrthographicCamera.from_scale(10.0, height=40, width=60)
        >>> cam.project(torch.tensor([[1.0, -1.0, 3.0]]))[0]
        tensor([[[40., 10.]]])
    """

    model = "orthographic"
    distortion_sizes = ()

    def _project_cam(self, points_cam):
        return orthographic_project(points_cam, self.intrinsics.unsqueeze(1))

    def _unproject_cam(self, pixels, depth):
        points = orthographic_unproject(pixels, depth, self.intrinsics.unsqueeze(1))
        return points, torch.ones(points.shape[:-1], dtype=torch.bool, device=points.device)

    def _jacobians_cam(self, points_cam):
        return orthographic_project_jacobians(points_cam, self.intrinsics.unsqueeze(1))

    def _rays_cam(self, pixels, index=None):
        intr, _ = self._params(index)
        origins = orthographic_unproject(pixels, torch.zeros_like(pixels[..., 0]), intr)
        dirs = torch.zeros_like(origins)
        dirs[..., 2] = 1
        return (
            origins,
            dirs,
            torch.ones(origins.shape[:-1], dtype=torch.bool, device=origins.device),
        )

    @classmethod
    def from_scale(
        cls,
        scale,
        *,
        height: int,
        width: int,
        cam_from_world: torch.Tensor | None = None,
        dtype: torch.dtype | None = None,
        device=None,
        **kwargs,
    ) -> OrthographicCamera:
        """Cameras with ``fx = fy = scale`` pixels per world unit, principal point at the centre.

        Args:
            scale: float or ``(N,)`` pixels per unit (positive).
            height, width: image size in pixels.
            cam_from_world: ``(4, 4)`` / ``(N, 4, 4)`` or ``None`` (identity).

        Examples:
            >>> OrthographicCamera.from_scale(2.0, height=10, width=20).K[0] + 0.0
            tensor([[ 2.,  0., 10.],
                    [ 0.,  2.,  5.],
                    [ 0.,  0.,  1.]])
        """
        height = _check_image_size(height, "height")
        width = _check_image_size(width, "width")
        if cam_from_world is not None:
            dtype, device = dtype or cam_from_world.dtype, device or cam_from_world.device
        s = _as_scalar_or_vector(scale, "scale", dtype, device)
        check_positive(s, "scale")
        K = _K_from_focal(s, s, width / 2, height / 2)
        return cls(K=K, cam_from_world=cam_from_world, height=height, width=width, **kwargs)
