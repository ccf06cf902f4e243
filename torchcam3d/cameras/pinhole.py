"""Pinhole camera with optional Brown-Conrady distortion."""

from __future__ import annotations

import torch

from .._checks import ShapeError, check_finite, check_floating
from . import _planar
from .base import CameraBase, _check_image_size
from .distortion import BROWN_CONRADY_SIZES
from .jacobians import pinhole_project_jacobians
from .projection import pinhole_project, pinhole_ray_directions, pinhole_unproject
from .transforms import as_vectors, look_at_cam_from_world, tensor_like_of

__all__ = ["PinholeCamera", "K_from_fov"]


def _as_scalar_or_vector(x, name: str, dtype, device) -> torch.Tensor:
    """A number or ``(N,)`` tensor (tensors keep their device; dtype only if given)."""
    if isinstance(x, torch.Tensor):
        check_floating(x, name)
        t = x if dtype is None else x.to(dtype)
    else:
        t = torch.as_tensor(x, dtype=dtype or torch.get_default_dtype(), device=device)
    if t.dim() > 1:
        raise ShapeError(f"{name} must be a number or have shape (N,), got {tuple(t.shape)}")
    check_finite(t, name)
    return t


def _K_from_focal(fx: torch.Tensor, fy: torch.Tensor, cx: float, cy: float) -> torch.Tensor:
    """``(..., 3, 3)`` from ``(...)`` focal lengths and a principal point (differentiable)."""
    o = torch.zeros_like(fx)
    row0 = torch.stack((fx, o, o + cx), dim=-1)
    row1 = torch.stack((o, fy, o + cy), dim=-1)
    row2 = torch.stack((o, o, o + 1), dim=-1)
    return torch.stack((row0, row1, row2), dim=-2)


def K_from_fov(fov_y_deg, *, height: int, width: int, dtype=None, device=None) -> torch.Tensor:
    """Intrinsics from a vertical field of view (degrees): square pixels, centred principal point.

    ``fy = fx = (H / 2) / tan(fov_y / 2)``, ``cx = W / 2``, ``cy = H / 2``.

    Returns:
        ``(3, 3)`` for a number, ``(N, 3, 3)`` for an ``(N,)`` tensor.

    Examples:
        >>> K_from_fov(90.0, height=100, width=200)
        tensor([[ 50.,   0., 100.],
                [  0.,  50.,  50.],
                [  0.,   0.,   1.]])
    """
    height = _check_image_size(height, "height")
    width = _check_image_size(width, "width")
    fov = _as_scalar_or_vector(fov_y_deg, "fov_y_deg", dtype, device)
    if not bool(((fov > 0) & (fov < 180)).all()):
        raise ValueError(f"fov_y_deg must be in (0, 180) degrees, got {fov.tolist()}")
    f = (height / 2) / torch.tan(torch.deg2rad(fov) / 2)
    return _K_from_focal(f, f, width / 2, height / 2)


class PinholeCamera(CameraBase):
    """Batch of pinhole cameras, optional Brown-Conrady distortion (OpenCV 4, 5 or 8 coefficients).

    ``u = fx x_d + cx``, ``v = fy y_d + cy`` with ``(x_d, y_d)`` the distorted normalised
    coordinates of ``(x/z, y/z)`` (:mod:`torchcam3d.cameras.distortion`).  See
    :class:`~torchcam3d.cameras.base.CameraBase` for the constructor and the learnable residuals.

    Examples:
        >>> K = torch.tensor([[100.0, 0, 64], [0, 100.0, 48], [0, 0, 1]])
        >>> cam = PinholeCamera(K=K, cam_from_world=torch.eye(4), height=96, width=128)
        >>> pixels, depth = cam.project(torch.tensor([[0.0, 0.0, 2.0]]))
        >>> pixels
        tensor([[[64., 48.]]])
        >>> cam.unproject(pixels, depth)
        tensor([[[0., 0., 2.]]])
    """

    model = "pinhole"
    model_distortion = "brown_conrady"
    distortion_sizes = BROWN_CONRADY_SIZES

    _has_planar = True

    def _project_cam(self, points_cam):
        intr, dist = self._params()
        return pinhole_project(points_cam, intr, dist)

    def _project_planar(self, points_world):
        intr, dist = self._params()
        return _planar.project_planar(self.cam_from_world, points_world, intr, dist)

    def _unproject_planar(self, pixels, depth):
        intr, dist = self._params()
        return _planar.unproject_planar(self.cam_from_world, pixels, depth, intr, dist)

    def _unproject_cam(self, pixels, depth):
        intr, dist = self._params()
        return pinhole_unproject(pixels, depth, intr, dist)

    def _jacobians_cam(self, points_cam):
        intr, dist = self._params()
        return pinhole_project_jacobians(points_cam, intr, dist)

    def _rays_cam(self, pixels, index=None):
        intr, dist = self._params(index)
        dirs, valid = pinhole_ray_directions(pixels, intr, dist)
        return torch.zeros_like(dirs), dirs, valid

    @classmethod
    def from_fov(
        cls,
        fov_y_deg,
        *,
        height: int,
        width: int,
        cam_from_world: torch.Tensor | None = None,
        dtype: torch.dtype | None = None,
        device=None,
        **kwargs,
    ) -> PinholeCamera:
        """Cameras from a vertical field of view in degrees (float or ``(N,)``), square pixels.

        ``dtype``/``device`` default to ``cam_from_world``'s when it is given.  Other keyword
        arguments go to the constructor (``distortion``, ``learn_*``).

        Examples:
            >>> cam = PinholeCamera.from_fov(60.0, height=480, width=640)
            >>> round(float(cam.fov_y[0]), 4)
            60.0
        """
        if cam_from_world is not None:
            dtype, device = dtype or cam_from_world.dtype, device or cam_from_world.device
        K = K_from_fov(fov_y_deg, height=height, width=width, dtype=dtype, device=device)
        return cls(K=K, cam_from_world=cam_from_world, height=height, width=width, **kwargs)

    @classmethod
    def look_at(
        cls, eye, at, up, *, fov: float, height: int, width: int, dtype=None, device=None, **kwargs
    ) -> PinholeCamera:
        """Cameras at ``eye`` looking at ``at``, ``up`` up in the image, vertical ``fov`` degrees.

        Args:
            eye, at, up: ``(3,)`` or ``(N, 3)`` world points / direction (sequences or tensors).
            fov: vertical field of view in degrees.
            height, width: image size.
            dtype, device: for sequences; tensors given for ``eye``, ``at``, ``up`` must share
                one dtype and device unless ``dtype`` / ``device`` is given (then they are
                converted), else a ``ValueError`` names two of them.

        Examples:
            >>> eye, at, up = [0.0, 0.0, -4.0], [0.0, 0.0, 0.0], [0.0, 1.0, 0.0]
            >>> cam = PinholeCamera.look_at(eye, at, up, fov=60.0, height=64, width=64)
            >>> cam.centers + 0.0
            tensor([[ 0.,  0., -4.]])
        """
        dtype, device = tensor_like_of([("eye", eye), ("at", at), ("up", up)], dtype, device)
        eye = as_vectors(eye, "eye", dtype, device)
        at = as_vectors(at, "at", eye.dtype, eye.device)
        up = as_vectors(up, "up", eye.dtype, eye.device)
        T = look_at_cam_from_world(eye, at, up)
        return cls.from_fov(fov, height=height, width=width, cam_from_world=T, **kwargs)
