"""Fisheye camera: Kannala-Brandt / OpenCV fisheye model ``(k1, k2, k3, k4)``."""

from __future__ import annotations

import torch

from .base import CameraBase
from .jacobians import fisheye_project_jacobians
from .projection import fisheye_project, fisheye_ray_directions, fisheye_unproject

__all__ = ["FisheyeCamera"]


class FisheyeCamera(CameraBase):
    """Batch of OpenCV-fisheye (Kannala-Brandt equidistant) cameras.

    ``theta = atan2(r, z)``, ``theta_d = theta (1 + k1 theta^2 + ... + k4 theta^8)``,
    ``u = fx theta_d x / r + cx``, ``v = fy theta_d y / r + cy``.  ``distortion`` ``(4,)`` or
    ``(N, 4)`` is required (zeros give the ideal equidistant lens).  ``depth`` in
    :meth:`project` / :meth:`unproject` is the camera-frame ``z`` (as for the pinhole camera),
    so pixels 90 degrees or more off-axis cannot be unprojected with a depth; :meth:`rays`
    works up to ``theta_max`` (beyond 90 degrees for wide lenses).  Points with ``z <= 0`` are
    invalid in :meth:`project`.

    Examples:
        >>> K = torch.tensor([[100.0, 0, 64], [0, 100.0, 64], [0, 0, 1]])
        >>> cam = FisheyeCamera(K=K, height=128, width=128, distortion=torch.zeros(4))
        >>> cam.project(torch.tensor([[1.0, 0.0, 1.0]]))[0]  # 45 degrees -> fx * pi / 4
        tensor([[[142.5398,  64.0000]]])
    """

    model = "fisheye"
    model_distortion = "kannala_brandt"
    distortion_sizes = (4,)

    def _project_cam(self, points_cam):
        intr, dist = self._params()
        return fisheye_project(points_cam, intr, dist)

    def _unproject_cam(self, pixels, depth):
        intr, dist = self._params()
        return fisheye_unproject(pixels, depth, intr, dist)

    def _jacobians_cam(self, points_cam):
        intr, dist = self._params()
        return fisheye_project_jacobians(points_cam, intr, dist)

    def _rays_cam(self, pixels, index=None):
        intr, dist = self._params(index)
        dirs, valid = fisheye_ray_directions(pixels, intr, dist)
        return torch.zeros_like(dirs), dirs, valid
