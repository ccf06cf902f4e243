"""Common base class of the learnable camera modules (docs/cameras.md).

A camera module holds a batch of ``N`` cameras sharing one image size.  Initial values are
buffers; the learnable parts are zero-initialised :class:`torch.nn.Parameter` residuals:

=================  ===============  =====================================================
parameter          shape            meaning
=================  ===============  =====================================================
``delta``          ``(N, 6)``       se(3) ``(rho, omega)``;
                                    ``cam_from_world = se3_exp(delta) @ init_cam_from_world``
                                    (``pose_frame="world"``: ``init_cam_from_world @
                                    se3_exp(delta)``)
``dlog_focal``     ``(N, 2)``       ``(fx, fy) = init_focal * exp(dlog_focal)``; ``(N, 1)``
                                    with ``shared_focal=True`` (one factor for fx and fy)
``dprincipal``     ``(N, 2)``       ``(cx, cy) = init_principal + dprincipal``
``ddistortion``    ``(N, D)``       ``distortion = init_distortion + ddistortion``
=================  ===============  =====================================================

With ``shared_intrinsics=True`` the batch is the ``N`` views of one physical camera: the
intrinsics and distortion residuals have one row (``(1, 2)``, ``(1, 1)``, ``(1, D)``) that every
view's initial values share, so a learned focal length, principal point or distortion stays one
value for the whole batch (BARF-style data, COLMAP models with one camera).

``pose_frame`` says where ``delta`` acts. ``"camera"`` (the default, a left perturbation:
the camera turns about its own centre) is what bundle adjusters and the analytic Jacobians use.
``"world"`` (a right perturbation, as in BARF's code) moves the world about its origin in the
camera's view: for cameras orbiting an object at the origin, one rotation then undoes an orbit
error that the camera frame has to express as a rotation plus a translation, which conditions
joint pose + scene refinement better (measured in docs/barf.md). Both frames reach the same
cameras; only the parametrisation of the residual differs. ``pose_pivot`` moves the centre of
the residual's rotation from the frame's origin to a point (:func:`compose_pose_delta`).

``learn_pose``/``learn_intrinsics``/``learn_distortion`` set ``requires_grad`` of the matching
residuals (:meth:`CameraBase.set_learnable` changes them later).  ``se3_exp(0)`` is exactly the
identity and ``exp(0) = 1``, so a fresh module reproduces its inputs bit for bit.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, NamedTuple

import torch
from torch import nn

from .._checks import (
    ShapeError,
    check_finite,
    check_floating,
    check_same_device_dtype,
    check_shape,
)
from ..lie import se3_exp, se3_inverse, se3_log
from ._validate import (
    _batched,
    _check_finite_fast,
    _check_image_size,
    _check_pose_frame,
    _check_pose_pivot,
    _to_cam,
    _validate_K,
    _validate_pose,
)

__all__ = ["CameraBase", "CameraJacobians", "compose_pose_delta"]


def compose_pose_delta(
    init_cam_from_world: torch.Tensor, delta: torch.Tensor, frame: str = "camera",
    pivot: Sequence[float] | None = None,
) -> torch.Tensor:
    """``(..., 4, 4)`` cameras ``se3_exp(delta) @ init`` (``frame="camera"``) or
    ``init @ se3_exp(delta)`` (``frame="world"``), the two pose residuals of the camera modules.

    With a ``pivot`` ``p``, ``se3_exp(delta)`` is replaced by ``S @ se3_exp(delta) @ S^-1``,
    ``S`` the translation by ``p``: the rotation part of ``delta`` then turns about ``p``
    instead of the frame's origin (the same cameras are reachable; only the parametrisation
    of the residual changes).

    Args:
        init_cam_from_world: ``(..., 4, 4)`` world -> camera (OpenCV camera frame).
        delta: ``(..., 6)`` se(3) residuals ``(rho, omega)``, broadcast against the cameras.
        frame: ``"camera"`` (left perturbation, the camera turns about its centre) or
            ``"world"`` (right perturbation, the world turns about its origin).
        pivot: ``(x, y, z)`` centre of the residual's rotation, in the frame where it acts
            (camera coordinates for ``"camera"``, world coordinates for ``"world"``);
            ``None`` or zeros: the origin.

    Raises:
        ShapeError: ``init_cam_from_world`` not ``(..., 4, 4)`` or ``delta`` not ``(..., 6)``.
        ValueError: another ``frame``.

    Examples:
        >>> T0 = torch.eye(4).expand(2, 4, 4)
        >>> torch.equal(compose_pose_delta(T0, torch.zeros(2, 6), "world"), T0)
        True
    """
    check_shape(init_cam_from_world, ("...", 4, 4), "init_cam_from_world")
    check_shape(delta, ("...", 6), "delta")
    check_floating(init_cam_from_world, "init_cam_from_world")
    check_floating(delta, "delta")
    check_same_device_dtype(("init_cam_from_world", init_cam_from_world), ("delta", delta))
    frame = _check_pose_frame(frame, "frame")
    pivot = _check_pose_pivot(pivot, "pivot")
    if (
        not (torch.is_grad_enabled() and delta.requires_grad)
        and delta.device.type == "cpu"
        and delta.shape[:-1] == init_cam_from_world.shape[:-2]
        and not bool(delta.any())
    ):  # se3_exp(0) is the identity, and the product with it is exact: skip both
        return init_cam_from_world.clone()
    E = _about_pivot(se3_exp(delta), pivot)
    if frame == "world":
        return init_cam_from_world @ E
    return E @ init_cam_from_world


def _about_pivot(E: torch.Tensor, pivot: tuple[float, float, float],
                 inverse: bool = False) -> torch.Tensor:
    """``S @ E @ S^-1`` (``inverse``: ``S^-1 @ E @ S``) for rigid ``E (..., 4, 4)``, ``S`` the
    translation by ``pivot``: ``[R, t +- (p - R p)]``. ``E`` itself for the origin."""
    if not any(pivot):
        return E
    p = E.new_tensor(pivot)
    R, t = E[..., :3, :3], E[..., :3, 3]
    shift = p - (R @ p.unsqueeze(-1)).squeeze(-1)
    t = t - shift if inverse else t + shift
    return torch.cat((torch.cat((R, t.unsqueeze(-1)), -1), E[..., 3:, :]), -2)


def _pose_delta_reaching(init_cam_from_world: torch.Tensor, target: torch.Tensor, frame: str,
                         pivot: tuple[float, float, float]) -> torch.Tensor:
    """The ``(..., 6)`` residual with which :func:`compose_pose_delta` turns
    ``init_cam_from_world (..., 4, 4)`` into ``target (..., 4, 4)`` (its inverse)."""
    rel = (se3_inverse(init_cam_from_world) @ target if frame == "world"
           else target @ se3_inverse(init_cam_from_world))
    return se3_log(_about_pivot(rel, pivot, inverse=True))


class CameraBase(nn.Module):
    """Batch of ``N`` cameras with one image size; learnable residuals as in the module docstring.

    Subclasses implement ``_project_cam``, ``_unproject_cam`` and ``_rays_cam`` and set
    ``model`` (a name) and ``distortion_sizes`` (accepted numbers of coefficients; empty for a
    model without distortion).

    Args:
        K: ``(3, 3)`` or ``(N, 3, 3)`` intrinsics ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`` in
            pixels, torchcam3d pixel convention (origin at the top-left image corner).
        cam_from_world: ``(4, 4)`` or ``(N, 4, 4)`` world -> camera (OpenCV camera frame);
            identity if ``None``.
        height, width: image size in pixels (keywords).
        distortion: ``None``, ``(D,)`` or ``(N, D)`` coefficients of the model.
        learn_pose, learn_intrinsics, learn_distortion: ``requires_grad`` of the residuals.
        shared_focal: learn one log-focal residual for fx and fy (keeps their ratio).
        shared_intrinsics: one intrinsics and distortion residual for all ``N`` views (one
            physical camera; see the module docstring).
        pose_frame: ``"camera"`` (``se3_exp(delta) @ init``) or ``"world"``
            (``init @ se3_exp(delta)``); see the module docstring.
        pose_pivot: ``(x, y, z)`` point about which the pose residual's rotation turns, in
            the frame named by ``pose_frame`` (:func:`compose_pose_delta`); default the
            origin. For a forward-facing capture in the mean camera's frame, a point at the
            scene's depth on the optical axis makes the rotation an orbit about the scene.

    Raises:
        ShapeError: wrong shapes or inconsistent N.
        ValueError: non-finite values, non-positive focal or image size, a non-rotation,
            mismatched dtype/device, an unknown ``pose_frame``, a ``pose_pivot`` that is not
            3 finite numbers.
    """

    model: str = "base"
    distortion_sizes: tuple[int, ...] = ()

    def __init__(
        self,
        K: torch.Tensor,
        cam_from_world: torch.Tensor | None = None,
        *,
        height: int,
        width: int,
        distortion: torch.Tensor | None = None,
        learn_pose: bool = False,
        learn_intrinsics: bool = False,
        learn_distortion: bool = False,
        shared_focal: bool = False,
        shared_intrinsics: bool = False,
        pose_frame: str = "camera",
        pose_pivot: Sequence[float] | None = None,
    ) -> None:
        super().__init__()
        self.pose_frame = _check_pose_frame(pose_frame, "pose_frame")
        self.pose_pivot = _check_pose_pivot(pose_pivot, "pose_pivot")
        self.height = _check_image_size(height, "height")
        self.width = _check_image_size(width, "width")
        K, n_k = _batched(K, (3, 3), "K")
        if cam_from_world is None:
            cam_from_world = torch.eye(4, dtype=K.dtype, device=K.device)
        T, n_t = _batched(cam_from_world, (4, 4), "cam_from_world")
        check_same_device_dtype(("K", K), ("cam_from_world", T), ("distortion", distortion))
        _validate_K(K)
        _validate_pose(T)
        sizes = {"K": n_k, "cam_from_world": n_t}
        if distortion is not None:
            distortion, sizes["distortion"] = self._check_distortion(distortion, K)
        elif self.model == "fisheye":
            raise ShapeError(
                "FisheyeCamera needs distortion (k1, k2, k3, k4) of shape (4,) or (N, 4)"
            )
        n = self._batch_size(sizes)
        self.shared_focal = bool(shared_focal)
        self.shared_intrinsics = bool(shared_intrinsics)
        m = 1 if self.shared_intrinsics else n  # rows of the intrinsics residuals
        self.register_buffer("init_cam_from_world", T.expand(n, 4, 4).clone())
        self.register_buffer(
            "init_focal", torch.stack((K[:, 0, 0], K[:, 1, 1]), -1).expand(n, 2).clone()
        )
        self.register_buffer(
            "init_principal", torch.stack((K[:, 0, 2], K[:, 1, 2]), -1).expand(n, 2).clone()
        )
        like = dict(dtype=K.dtype, device=K.device)
        self.delta = nn.Parameter(torch.zeros(n, 6, **like))
        self.dlog_focal = nn.Parameter(torch.zeros(m, 1 if shared_focal else 2, **like))
        self.dprincipal = nn.Parameter(torch.zeros(m, 2, **like))
        if distortion is None:
            self.register_buffer("init_distortion", None)
            self.register_parameter("ddistortion", None)
        else:
            D = distortion.shape[-1]
            self.register_buffer("init_distortion", distortion.expand(n, D).clone())
            self.ddistortion = nn.Parameter(torch.zeros(m, D, **like))
        self.set_learnable(
            pose=learn_pose, intrinsics=learn_intrinsics, distortion=learn_distortion
        )

    # ------------------------------------------------------------------ construction helpers

    def _check_distortion(
        self, distortion: torch.Tensor, K: torch.Tensor
    ) -> tuple[torch.Tensor, int | None]:
        if not self.distortion_sizes:
            raise ValueError(f"{type(self).__name__} has no distortion model; pass distortion=None")
        if not isinstance(distortion, torch.Tensor) or distortion.dim() not in (1, 2):
            got = (
                tuple(distortion.shape)
                if isinstance(distortion, torch.Tensor)
                else type(distortion).__name__
            )
            raise ShapeError(f"distortion must have shape (D,) or (N, D), got {got}")
        if distortion.shape[-1] not in self.distortion_sizes:
            raise ShapeError(
                f"distortion for {type(self).__name__} must have D in {self.distortion_sizes} "
                f"coefficients, got shape {tuple(distortion.shape)}"
            )
        check_same_device_dtype(("K", K), ("distortion", distortion))
        check_finite(distortion, "distortion")
        if distortion.dim() == 1:
            return distortion.unsqueeze(0), None
        return distortion, distortion.shape[0]

    @staticmethod
    def _batch_size(sizes: dict[str, int | None]) -> int:
        given = {k: v for k, v in sizes.items() if v is not None}
        if len(set(given.values())) > 1:
            detail = ", ".join(f"{k}: N={v}" for k, v in given.items())
            raise ShapeError(f"inconsistent camera batch sizes ({detail})")
        return next(iter(given.values()), 1)

    def _like(
        self, K, cam_from_world, distortion, height: int | None = None, width: int | None = None
    ) -> CameraBase:
        """A new camera of this class with the same image size (unless given), focal sharing
        and pose frame and pivot."""
        return type(self)(
            K=K,
            cam_from_world=cam_from_world,
            height=self.height if height is None else height,
            width=self.width if width is None else width,
            distortion=distortion,
            shared_focal=self.shared_focal,
            shared_intrinsics=self.shared_intrinsics,
            pose_frame=self.pose_frame,
            pose_pivot=self.pose_pivot,
        )

    # ------------------------------------------------------------------ learnable switches

    def set_learnable(
        self,
        *,
        pose: bool | None = None,
        intrinsics: bool | None = None,
        distortion: bool | None = None,
    ) -> CameraBase:
        """Switch parameter groups on/off (``requires_grad``); ``None`` leaves a group as it is.

        Returns ``self`` so it can be chained.

        Raises:
            ValueError: ``distortion=True`` on a camera without distortion coefficients.
        """
        if pose is not None:
            self.delta.requires_grad_(bool(pose))
        if intrinsics is not None:
            self.dlog_focal.requires_grad_(bool(intrinsics))
            self.dprincipal.requires_grad_(bool(intrinsics))
        if distortion is not None:
            if self.ddistortion is None:
                if distortion:
                    raise ValueError(
                        f"learn_distortion=True but this {type(self).__name__} has no distortion"
                    )
            else:
                self.ddistortion.requires_grad_(bool(distortion))
        return self

    @property
    def learn_pose(self) -> bool:
        return self.delta.requires_grad

    @property
    def learn_intrinsics(self) -> bool:
        return self.dlog_focal.requires_grad

    @property
    def learn_distortion(self) -> bool:
        return self.ddistortion is not None and self.ddistortion.requires_grad

    # ------------------------------------------------------------------ current values

    @property
    def dtype(self) -> torch.dtype:
        return self.init_focal.dtype

    @property
    def device(self) -> torch.device:
        return self.init_focal.device

    @property
    def focal(self) -> torch.Tensor:
        """``(N, 2)`` ``(fx, fy)`` in pixels."""
        return self.init_focal * torch.exp(self.dlog_focal)

    @property
    def principal_point(self) -> torch.Tensor:
        """``(N, 2)`` ``(cx, cy)`` in pixels (torchcam3d convention, corner origin)."""
        return self.init_principal + self.dprincipal

    @property
    def intrinsics(self) -> torch.Tensor:
        """``(N, 4)`` packed ``(fx, fy, cx, cy)`` as used by the functional core."""
        return torch.cat((self.focal, self.principal_point), dim=-1)

    @property
    def fx(self) -> torch.Tensor:
        return self.focal[:, 0]

    @property
    def fy(self) -> torch.Tensor:
        return self.focal[:, 1]

    @property
    def cx(self) -> torch.Tensor:
        return self.principal_point[:, 0]

    @property
    def cy(self) -> torch.Tensor:
        return self.principal_point[:, 1]

    @property
    def K(self) -> torch.Tensor:
        """``(N, 3, 3)`` intrinsic matrices."""
        fx, fy = self.focal.unbind(-1)
        cx, cy = self.principal_point.unbind(-1)
        o, one = torch.zeros_like(fx), torch.ones_like(fx)
        return torch.stack((fx, o, cx, o, fy, cy, o, o, one), dim=-1).unflatten(-1, (3, 3))

    @property
    def distortion(self) -> torch.Tensor | None:
        """``(N, D)`` distortion coefficients (OpenCV order) or ``None``."""
        if self.init_distortion is None:
            return None
        return self.init_distortion + self.ddistortion

    @property
    def cam_from_world(self) -> torch.Tensor:
        """``(N, 4, 4)`` world -> camera: ``se3_exp(delta) @ init_cam_from_world``, or
        ``init_cam_from_world @ se3_exp(delta)`` with ``pose_frame="world"``."""
        return compose_pose_delta(self.init_cam_from_world, self.delta, self.pose_frame,
                                  self.pose_pivot)

    @property
    def world_from_cam(self) -> torch.Tensor:
        """``(N, 4, 4)`` camera -> world (exact rigid inverse)."""
        return se3_inverse(self.cam_from_world)

    @property
    def centers(self) -> torch.Tensor:
        """``(N, 3)`` camera centres in world coordinates (``-R^T t``)."""
        T = self.cam_from_world
        R, t = T[:, :3, :3], T[:, :3, 3]
        return -(R.transpose(-1, -2) @ t.unsqueeze(-1)).squeeze(-1)

    @property
    def projection_matrix(self) -> torch.Tensor:
        """``(N, 3, 4)`` ``K [R | t]`` (ignores distortion; pinhole meaning for pinhole cameras)."""
        return self.K @ self.cam_from_world[:, :3, :]

    @property
    def fov_x(self) -> torch.Tensor:
        """``(N,)`` horizontal field of view in degrees from the intrinsics (ignoring distortion).

        ``atan(cx / fx) + atan((W - cx) / fx)``, which is ``2 atan(W / (2 fx))`` for a centred
        principal point.
        """
        fx, cx = self.fx, self.cx
        return torch.rad2deg(torch.atan(cx / fx) + torch.atan((self.width - cx) / fx))

    @property
    def fov_y(self) -> torch.Tensor:
        """``(N,)`` vertical field of view in degrees (see :attr:`fov_x`)."""
        fy, cy = self.fy, self.cy
        return torch.rad2deg(torch.atan(cy / fy) + torch.atan((self.height - cy) / fy))

    # ------------------------------------------------------------------ batching

    def __len__(self) -> int:
        return self.init_focal.shape[0]

    def __getitem__(self, index: int | slice | Sequence[int] | torch.Tensor) -> CameraBase:
        """Cameras ``index`` (int, slice, sequence or tensor of indices / bool mask).

        The result is a new module of the same class whose *initial* values are this batch's
        current values at ``index``, still attached to the autograd graph: projecting through
        ``cam[i]`` back-propagates into this module's residuals.  Its own residuals are zero and
        frozen.  Index again after each optimiser step (a stored sub-camera keeps a stale
        graph); use ``cam[i].detach()`` for an independent copy.  An int keeps the batch
        dimension (``len(cam[0]) == 1``).

        Raises:
            IndexError: an int out of range.
            ShapeError: an index that selects no camera (``cam[[]]``, an all-False mask): a
                camera module holds at least one camera.
        """
        n = len(self)
        if isinstance(index, int):
            if not -n <= index < n:
                raise IndexError(f"camera index {index} out of range for a batch of {n}")
            index = slice(index, index + 1 if index != -1 else None)
        dist = self.distortion
        K = self.K[index]
        if K.dim() != 3 or K.shape[0] == 0:
            raise ShapeError(
                f"camera index {index!r} selects no camera (batch of {n}); an empty camera "
                "batch is not a camera module"
            )
        return self._like(K, self.cam_from_world[index], None if dist is None else dist[index])

    def detach(self) -> CameraBase:
        """An independent copy with the current values as initial values (no autograd graph).

        Learnable switches are kept; residuals are zero again.
        """
        dist = self.distortion
        sub = self._like(
            self.K.detach(), self.cam_from_world.detach(), None if dist is None else dist.detach()
        )
        return sub.set_learnable(
            pose=self.learn_pose, intrinsics=self.learn_intrinsics, distortion=self.learn_distortion
        )

    def at_poses(
        self, cam_from_world: torch.Tensor, *, view: int = 0, **kwargs: Any
    ) -> CameraBase:
        """New cameras of this class with view ``view``'s current intrinsics and distortion
        (detached) at the poses ``cam_from_world (V, 4, 4)``: the same physical camera placed
        elsewhere (held-out views, pose hypotheses, novel views).

        ``kwargs`` go to the constructor (``learn_pose=True``, ``pose_frame="world"``, ...);
        the image size is this batch's.

        Examples:
            >>> from torchcam3d.cameras import PinholeCamera
            >>> K = torch.tensor([[50.0, 0, 32], [0, 40, 24], [0, 0, 1]])
            >>> cam = PinholeCamera(K=K, height=48, width=64)
            >>> moved = cam.at_poses(torch.eye(4).expand(3, 4, 4), learn_pose=True)
            >>> len(moved), moved.learn_pose, bool(torch.equal(moved.K[2], K))
            (3, True, True)
        """
        n = len(self)
        if not -n <= view < n:
            raise IndexError(f"view {view} out of range for a batch of {n}")
        T, _ = _batched(cam_from_world, (4, 4), "cam_from_world")
        v = T.shape[0]
        dist = self.distortion
        return type(self)(
            K=self.K[view].detach().expand(v, 3, 3),
            cam_from_world=T,
            height=self.height,
            width=self.width,
            distortion=None if dist is None else dist[view].detach().expand(v, -1),
            **kwargs,
        )

    def downscaled(self, factor: int) -> CameraBase:
        """The cameras of the image downsampled by an integer ``factor`` (``H // factor`` by
        ``W // factor`` pixels, each the average of ``factor x factor`` pixels): ``fx, fy, cx,
        cy`` divided by ``factor`` (corner-origin pixels scale exactly), distortion and poses
        unchanged. Like :meth:`__getitem__`, the result is attached to this module's autograd
        graph; its own residuals are zero and frozen.

        Examples:
            >>> from torchcam3d.cameras import PinholeCamera
            >>> K = torch.tensor([[50.0, 0, 32], [0, 40, 24], [0, 0, 1]])
            >>> half = PinholeCamera(K=K, height=48, width=64).downscaled(2)
            >>> half.height, half.width, half.K[0, 0, 0].item(), half.K[0, 1, 2].item()
            (24, 32, 25.0, 12.0)
        """
        if isinstance(factor, bool) or not isinstance(factor, int) or factor < 1:
            raise ValueError(f"factor must be a positive int, got {factor!r}")
        if factor == 1:
            return self
        scale = torch.tensor([1.0 / factor, 1.0 / factor, 1.0], dtype=self.dtype,
                             device=self.device).reshape(3, 1)
        return self._like(self.K * scale, self.cam_from_world, self.distortion,
                          self.height // factor, self.width // factor)

    # ------------------------------------------------------------------ other conventions

    def to_opencv(self, **kwargs):
        """OpenCV ``K`` (pixel-centre convention), distortion, ``R``, ``t``; see
        :func:`torchcam3d.cameras.interop.to_opencv`."""
        from .interop import to_opencv

        return to_opencv(self, **kwargs)

    def to_blender(self):
        """Blender/NeRF ``world_from_cam`` (OpenGL axes) and ``camera_angle_x``; see
        :func:`torchcam3d.cameras.interop.to_blender`."""
        from .interop import to_blender

        return to_blender(self)

    def to_pytorch3d(self, **kwargs):
        """PyTorch3D ``PerspectiveCameras`` arguments; see
        :func:`torchcam3d.cameras.interop.to_pytorch3d`."""
        from .interop import to_pytorch3d

        return to_pytorch3d(self, **kwargs)

    def to_kornia(self):
        """A ``kornia.geometry.camera.PinholeCamera``; see
        :func:`torchcam3d.cameras.interop.to_kornia`."""
        from .interop import to_kornia

        return to_kornia(self)

    # ------------------------------------------------------------------ state and printing

    def get_extra_state(self) -> dict[str, Any]:
        return {
            "model": self.model,
            "height": self.height,
            "width": self.width,
            "shared_focal": self.shared_focal,
            "shared_intrinsics": self.shared_intrinsics,
            "pose_frame": self.pose_frame,
            "pose_pivot": list(self.pose_pivot),
        }

    def set_extra_state(self, state: dict[str, Any]) -> None:
        # state dicts written before pose_frame / shared_intrinsics / pose_pivot existed
        state = {"pose_frame": "camera", "shared_intrinsics": False,
                 "pose_pivot": [0.0, 0.0, 0.0], **state}
        mine = self.get_extra_state()
        if state != mine:
            raise ValueError(f"state_dict is for a camera {state}, this camera is {mine}")

    def __repr__(self) -> str:
        dist = (
            "none"
            if self.init_distortion is None
            else f"{self.model_distortion}({self.init_distortion.shape[-1]})"
        )
        groups = [
            n
            for n, on in (
                ("pose", self.learn_pose),
                ("intrinsics", self.learn_intrinsics),
                ("distortion", self.learn_distortion),
            )
            if on
        ]
        return (
            f"{type(self).__name__}(N={len(self)}, height={self.height}, width={self.width}, "
            f"dtype={self.dtype}, device={self.device}, distortion={dist}, "
            f"learnable=[{', '.join(groups)}]{', shared_focal' if self.shared_focal else ''}"
            f"{', shared_intrinsics' if self.shared_intrinsics else ''}"
            f"{', pose_frame=world' if self.pose_frame == 'world' else ''}"
            f"{f', pose_pivot={list(self.pose_pivot)}' if any(self.pose_pivot) else ''})"
        )

    model_distortion: str = "none"

    # ------------------------------------------------------------------ geometry

    def _check_points(self, points: torch.Tensor, name: str, last: int) -> torch.Tensor:
        """``(P, last)`` (shared) or ``(N, P, last)`` with this camera's dtype/device."""
        if (
            not isinstance(points, torch.Tensor)
            or points.dim() not in (2, 3)
            or points.shape[-1] != last
        ):
            got = tuple(points.shape) if isinstance(points, torch.Tensor) else type(points).__name__
            raise ShapeError(
                f"{name} must have shape (P, {last}) or (N={len(self)}, P, {last}), got {got}"
            )
        if points.dim() == 3 and points.shape[0] != len(self):
            raise ShapeError(
                f"{name} must have shape (P, {last}) or (N={len(self)}, P, {last}), "
                f"got {tuple(points.shape)}"
            )
        check_same_device_dtype(("camera", self.init_focal), (name, points))
        _check_finite_fast(points, name)
        return points

    def _params(
        self, index: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Intrinsics ``(N, 1, 4)`` and distortion ``(N, 1, D)`` broadcasting over points; with
        ``index (P,)``, those of cameras ``index`` (``(P, 1, 4)``, ``(P, 1, D)``)."""
        intr, dist = self.intrinsics, self.distortion
        if index is not None:
            intr, dist = intr[index], None if dist is None else dist[index]
        return intr.unsqueeze(1), None if dist is None else dist.unsqueeze(1)

    def project(self, points_world: torch.Tensor, return_valid: bool = False):
        """Project world points to pixels.

        Args:
            points_world: ``(P, 3)`` (the same points for every camera) or ``(N, P, 3)``.
            return_valid: also return the validity mask.

        Returns:
            ``pixels (N, P, 2)`` (torchcam3d convention), ``depth (N, P)`` (camera-frame ``z``),
            and with ``return_valid`` a bool mask ``(N, P)``: in front of the camera and inside
            the model's valid region (not an in-image test).  Invalid points have finite pixels
            and finite gradients.
        """
        fast = self._project_planar(points_world) if self._planar_ok(points_world, 3) else None
        if fast is not None:
            pixels, depth, valid = fast
        else:
            points_world = self._check_points(points_world, "points_world", 3)
            points_cam = _to_cam(self.cam_from_world, points_world)  # (N, P, 3)
            pixels, depth, valid = self._project_cam(points_cam)
        return (pixels, depth, valid) if return_valid else (pixels, depth)

    def _planar_ok(self, points: Any, last: int, depth: Any = None) -> bool:
        """Whether the planar no-grad kernels of :mod:`._planar` may run (``True``: the
        structural checks of the checking path would pass; the value checks are folded into
        the kernels, which return ``None`` to hand over to the checking path)."""
        if not self._has_planar:
            return False
        if (
            not isinstance(points, torch.Tensor)
            or points.dim() not in (2, 3)
            or points.shape[-1] != last
            or points.shape[-2] == 0
            or (points.dim() == 3 and points.shape[0] != len(self))
            or points.dtype not in (torch.float32, torch.float64)
            or points.dtype != self.dtype
            or points.device != self.device
            or points.device.type == "meta"
        ):
            return False
        tensors = [points]
        if depth is not None:
            if (
                not isinstance(depth, torch.Tensor)
                or depth.shape != points.shape[:-1]
                or depth.dtype != points.dtype
                or depth.device != points.device
            ):
                return False
            tensors.append(depth)
        if torch.is_grad_enabled():
            for t in (*tensors, *self.parameters(), *self.buffers()):
                if t is not None and t.requires_grad:
                    return False
        return True

    #: Whether the model has the planar no-grad kernels (``_project_planar``,
    #: ``_unproject_planar``).
    _has_planar = False

    def _project_planar(self, points_world: torch.Tensor):  # pragma: no cover - abstract
        raise NotImplementedError

    def _unproject_planar(self, pixels: torch.Tensor, depth: torch.Tensor):  # pragma: no cover
        raise NotImplementedError

    def project_cam(self, points_cam: torch.Tensor, return_valid: bool = False):
        """Project camera-frame points ``(P, 3)`` or ``(N, P, 3)`` to pixels ``(N, P, 2)``.

        Returns ``pixels``, or ``(pixels, valid)`` with ``return_valid``.
        """
        points_cam = self._check_points(points_cam, "points_cam", 3)
        if points_cam.dim() == 2:
            points_cam = points_cam.expand(len(self), *points_cam.shape)
        pixels, _, valid = self._project_cam(points_cam)
        return (pixels, valid) if return_valid else pixels

    def project_jacobians(self, points_world: torch.Tensor) -> CameraJacobians:
        """Pixels and analytic Jacobians for bundle adjustment / calibration.

        Conventions of :mod:`torchcam3d.cameras.jacobians`: ``d_pose`` is w.r.t. a left
        perturbation ``cam_from_world <- se3_exp(xi) @ cam_from_world`` at ``xi = 0`` (equal to
        ``d/d delta`` when ``delta = 0`` and ``pose_frame="camera"``; for a right perturbation
        ``cam_from_world @ se3_exp(xi)``, as ``pose_frame="world"`` uses, multiply by
        ``se3_adjoint(cam_from_world)``), ``d_intrinsics`` w.r.t. ``(fx, fy, cx, cy)`` (not the
        log-focal residuals), ``d_distortion`` w.r.t. the coefficients; rows of invalid points
        are zero.

        Args:
            points_world: ``(P, 3)`` or ``(N, P, 3)``.

        Returns:
            :class:`CameraJacobians` with ``pixels (N, P, 2)``, ``depth``/``valid`` ``(N, P)``,
            ``d_pose (N, P, 2, 6)``, ``d_points_world (N, P, 2, 3)``, ``d_intrinsics
            (N, P, 2, 4)``, ``d_distortion (N, P, 2, D)`` or ``None``.
        """
        from .jacobians import pose_jacobian_from_point_jacobian

        points_world = self._check_points(points_world, "points_world", 3)
        T = self.cam_from_world
        R = T[:, :3, :3]
        points_cam = points_world @ R.transpose(-1, -2) + T[:, None, :3, 3]
        J = self._jacobians_cam(points_cam)
        return CameraJacobians(
            pixels=J.pixels,
            depth=points_cam[..., 2],
            valid=J.valid,
            d_pose=pose_jacobian_from_point_jacobian(J.d_points_cam, points_cam),
            d_points_world=J.d_points_cam @ R.unsqueeze(1),
            d_intrinsics=J.d_intrinsics,
            d_distortion=J.d_distortion,
        )

    def _check_depth(
        self, pixels: torch.Tensor, depth: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        pixels = self._check_points(pixels, "pixels", 2)
        check_shape(depth, pixels.shape[:-1], "depth")
        check_same_device_dtype(("pixels", pixels), ("depth", depth))
        _check_finite_fast(depth, "depth")
        if pixels.dim() == 2:
            pixels, depth = (
                pixels.expand(len(self), *pixels.shape),
                depth.expand(len(self), *depth.shape),
            )
        return pixels, depth

    def unproject_cam(self, pixels: torch.Tensor, depth: torch.Tensor, return_valid: bool = False):
        """Pixels ``(N, P, 2)`` (or shared ``(P, 2)``) and depth to camera points ``(N, P, 3)``."""
        pixels, depth = self._check_depth(pixels, depth)
        points_cam, valid = self._unproject_cam(pixels, depth)
        return (points_cam, valid) if return_valid else points_cam

    def unproject(self, pixels: torch.Tensor, depth: torch.Tensor, return_valid: bool = False):
        """Inverse of :meth:`project` (distortion included).

        Args:
            pixels: ``(N, P, 2)`` or ``(P, 2)`` shared by all cameras.
            depth: ``(N, P)`` or ``(P,)``, camera-frame ``z`` of the points.
            return_valid: also return the validity mask ``(N, P)`` (false where the pixel is
                outside the invertible region of the distortion).

        Returns:
            ``points_world (N, P, 3)`` (and ``valid``).
        """
        if self._planar_ok(pixels, 2, depth):
            fast = self._unproject_planar(pixels, depth)
            if fast is not None:
                return fast if return_valid else fast[0]
        points_cam, valid = self.unproject_cam(pixels, depth, return_valid=True)
        T = self.cam_from_world
        R, t = T[:, :3, :3], T[:, None, :3, 3]
        points_world = (points_cam - t) @ R
        return (points_world, valid) if return_valid else points_world

    def pixel_centers(self) -> torch.Tensor:
        """``(H, W, 2)`` pixel centres ``(j + 0.5, i + 0.5)`` in this camera's dtype/device."""
        like = dict(dtype=self.dtype, device=self.device)
        v = torch.arange(self.height, **like) + 0.5
        u = torch.arange(self.width, **like) + 0.5
        vv, uu = torch.meshgrid(v, u, indexing="ij")
        return torch.stack((uu, vv), dim=-1)

    def rays(
        self,
        pixels: torch.Tensor | None = None,
        return_valid: bool = False,
        *,
        index: torch.Tensor | None = None,
    ):
        """World-frame rays through pixel centres (``pixels=None``) or through given pixels.

        Args:
            pixels: ``None`` (every pixel centre) or ``(N, P, 2)`` / shared ``(P, 2)``; with
                ``index``, ``(P, 2)`` pixels of ``P`` rays.
            return_valid: also return the validity mask.
            index: ``(P,)`` integer camera of each pixel (a batch of rays drawn across the
                views, as NeRF training draws them): ray ``p`` goes through ``pixels[p]`` of
                camera ``index[p]``.

        Returns:
            ``origins, directions``: ``(N, H, W, 3)`` each (or ``(N, P, 3)``, or ``(P, 3)``
            with ``index``); unit directions. Origins are the camera centres (perspective
            models) or points on the image plane ``z = 0`` (orthographic).  With
            ``return_valid`` also ``valid`` ``(N, H, W)`` / ``(N, P)`` / ``(P,)``.

        Raises:
            ShapeError: ``pixels`` not ``(P, 2)`` or ``index`` not ``(P,)`` when ``index`` is
                given.
            ValueError: ``index`` not an integer tensor or on another device.
            IndexError: ``index`` out of range (torch's own, so no host synchronisation).

        Examples:
            >>> K = torch.tensor([[10.0, 0, 5], [0, 10, 5], [0, 0, 1]])
            >>> from torchcam3d.cameras import PinholeCamera
            >>> cam = PinholeCamera(K=K, cam_from_world=torch.eye(4).expand(2, 4, 4).clone(),
            ...                     height=10, width=10)
            >>> o, d = cam.rays(torch.tensor([[5.0, 5.0]]), index=torch.tensor([1]))
            >>> d
            tensor([[0., 0., 1.]])
        """
        if index is not None:
            return self._indexed_rays(pixels, index, return_valid)
        grid = pixels is None
        if grid:
            pixels = self.pixel_centers().reshape(1, -1, 2).expand(len(self), -1, -1)
        else:
            pixels = self._check_points(pixels, "pixels", 2)
            if pixels.dim() == 2:
                pixels = pixels.expand(len(self), *pixels.shape)
        origins_cam, dirs_cam, valid = self._rays_cam(pixels)
        T = self.cam_from_world
        R, t = T[:, :3, :3], T[:, None, :3, 3]
        origins = (origins_cam - t) @ R
        directions = dirs_cam @ R
        if grid:
            shape = (len(self), self.height, self.width)
            origins, directions, valid = (
                origins.reshape(*shape, 3),
                directions.reshape(*shape, 3),
                valid.reshape(shape),
            )
        return (origins, directions, valid) if return_valid else (origins, directions)

    def _indexed_rays(self, pixels: torch.Tensor, index: torch.Tensor, return_valid: bool):
        """:meth:`rays` with one camera per pixel (``index``)."""
        if pixels is None or not isinstance(pixels, torch.Tensor) or pixels.dim() != 2:
            got = tuple(pixels.shape) if isinstance(pixels, torch.Tensor) else pixels
            raise ShapeError(f"pixels must have shape (P, 2) with index, got {got}")
        pixels = self._check_points(pixels, "pixels", 2)
        check_shape(index, (pixels.shape[0],), "index")
        if index.dtype in (torch.bool,) or index.is_floating_point() or index.is_complex():
            raise ValueError(f"index must be an integer tensor, got {index.dtype}")
        if index.device != pixels.device:
            raise ValueError(f"index is on {index.device}, the camera on {pixels.device}")
        origins_cam, dirs_cam, valid = self._rays_cam(pixels.unsqueeze(1), index)
        T = self.cam_from_world[index]  # (P, 4, 4)
        R, t = T[:, :3, :3], T[:, None, :3, 3]
        origins = ((origins_cam - t) @ R).squeeze(1)
        directions = (dirs_cam @ R).squeeze(1)
        valid = valid.squeeze(1)
        return (origins, directions, valid) if return_valid else (origins, directions)

    # ------------------------------------------------------------------ model hooks

    def _project_cam(self, points_cam: torch.Tensor):  # pragma: no cover - abstract
        raise NotImplementedError

    def _unproject_cam(self, pixels: torch.Tensor, depth: torch.Tensor):  # pragma: no cover
        raise NotImplementedError

    def _rays_cam(self, pixels, index=None):  # pragma: no cover - abstract
        raise NotImplementedError

    def _jacobians_cam(self, points_cam: torch.Tensor):  # pragma: no cover
        raise NotImplementedError


class CameraJacobians(NamedTuple):
    """Result of :meth:`CameraBase.project_jacobians` (shapes there)."""

    pixels: torch.Tensor
    depth: torch.Tensor
    valid: torch.Tensor
    d_pose: torch.Tensor
    d_points_world: torch.Tensor
    d_intrinsics: torch.Tensor
    d_distortion: torch.Tensor | None
