"""Camera objects to and from the parameters of OpenCV, Blender/NeRF, PyTorch3D and kornia.

These build or read torchcam3d camera modules; every axis flip and pixel shift they need is a
call into :mod:`torchcam3d.cameras.conventions` (the formulas are in its docstring).
"""

from __future__ import annotations

import math  # noqa: F401  (used by the doctests)
from typing import Any

import torch

from .._checks import ShapeError, check_shape
from ..lie import se3_from_rt, so3_exp, so3_log
from .conventions import (
    K_from_opencv,
    K_from_pytorch3d,
    K_to_opencv,
    K_to_pytorch3d,
    _as_tensor,
    _check_inputs,
    blender_to_cam_from_world,
    cam_from_world_to_blender,
    cam_from_world_to_pytorch3d,
    focal_from_fov,
    fov_from_focal,
    pytorch3d_to_cam_from_world,
)
from .fisheye import FisheyeCamera
from .orthographic import OrthographicCamera
from .pinhole import PinholeCamera

__all__ = [
    "from_opencv",
    "to_opencv",
    "from_blender",
    "to_blender",
    "from_pytorch3d",
    "to_pytorch3d",
    "from_kornia",
    "to_kornia",
]


def _broadcast_camera(cls, K, cam_from_world, n: int, height: int, width: int, **camera_kwargs):
    """``cls`` with ``n`` cameras from ``K (1 | n, 3, 3)`` and ``cam_from_world (1 | n, 4, 4)``."""
    return cls(
        K=K.expand(n, 3, 3).contiguous(),
        cam_from_world=cam_from_world.expand(n, 4, 4).contiguous(),
        height=height,
        width=width,
        **camera_kwargs,
    )


# ----------------------------------------------------------------------------- OpenCV


def _as_rotation(R: torch.Tensor) -> torch.Tensor:
    """Rotation matrices from matrices or Rodrigues vectors (see :func:`from_opencv`)."""
    if R.shape[-2:] == (3, 3):
        return R
    if R.shape[-1:] == (1,) and R.ndim >= 2:
        R = R[..., 0]
    if R.shape[-1:] == (3,) and R.ndim <= 2:
        return so3_exp(R)
    raise ShapeError(
        "R must be a rotation matrix (3, 3) / (N, 3, 3) or a Rodrigues vector (3,) / (3, 1) / "
        f"(N, 3) / (N, 3, 1), got {tuple(R.shape)}"
    )


def from_opencv(
    K: Any,
    dist_coeffs: Any,
    R: Any,
    t: Any,
    *,
    height: int,
    width: int,
    fisheye: bool = False,
    **camera_kwargs: Any,
):
    """Build a camera from OpenCV calibration results.

    Args:
        K: ``(3, 3)`` or ``(N, 3, 3)`` OpenCV camera matrix (integer coordinates at pixel
            centres); ``cx, cy`` are shifted by +0.5 px (:func:`K_from_opencv`).
        dist_coeffs: ``None``, ``(D,)``, ``(1, D)`` or ``(N, D)`` in OpenCV's order: Brown-Conrady
            ``(k1, k2, p1, p2[, k3[, k4, k5, k6]])`` or, with ``fisheye=True``, ``(k1, k2, k3,
            k4)``. ``None`` or ``D = 0`` means no distortion.
        R: rotation ``cam_from_world``: matrix ``(3, 3)`` / ``(N, 3, 3)`` or Rodrigues vector
            ``(3,)`` / ``(3, 1)`` / ``(N, 3)`` / ``(N, 3, 1)`` (radians). A ``(3, 3)`` input is
            always a matrix; pass three Rodrigues vectors as ``(3, 3, 1)``.
        t: translation ``(3,)`` / ``(3, 1)`` / ``(N, 3)`` / ``(N, 3, 1)``, world units.
        height, width: image size in pixels.
        fisheye: build a :class:`FisheyeCamera` (OpenCV ``cv2.fisheye`` model).
        **camera_kwargs: forwarded to the camera (``learn_pose=``, ...).

    numpy arrays are accepted; the dtype of ``K`` is kept (float64 from OpenCV).

    Returns:
        :class:`PinholeCamera` or :class:`FisheyeCamera` with N cameras.

    Examples:
        >>> K_cv = torch.tensor([[500.0, 0, 319.5], [0, 500, 239.5], [0, 0, 1]])
        >>> cam = from_opencv(K_cv, None, torch.zeros(3), torch.tensor([0.0, 0, 2]),
        ...                   height=480, width=640)
        >>> cam.cx, cam.cam_from_world[0, 2, 3]
        (tensor([320.]), tensor(2.))
    """
    K = _as_tensor(K, "K")
    R, t = _as_tensor(R, "R", like=K), _as_tensor(t, "t", like=K)
    if t.shape[-1:] == (1,) and t.ndim >= 2:
        t = t[..., 0]
    check_shape(K, ("...", 3, 3), "K")
    check_shape(t, ("...", 3), "t")
    for name, x in (("K", K), ("R", R), ("t", t)):
        if x.ndim > 1 and x.shape[0] == 0:
            raise ShapeError(f"{name} has shape {tuple(x.shape)}: an empty camera batch (N = 0); "
                             "a camera module holds at least one camera")
    _check_inputs([("K", K), ("R", R), ("t", t)])
    K, cam_from_world = K_from_opencv(K), se3_from_rt(_as_rotation(R), t)
    if cam_from_world.ndim > 3 or K.ndim > 3:
        raise ShapeError(
            f"expected at most one batch dimension, got K {tuple(K.shape)}, "
            f"R {tuple(R.shape)}, t {tuple(t.shape)}"
        )
    if cam_from_world.ndim == 3 and K.ndim == 3 and len(K) not in (1, len(cam_from_world)):
        raise ShapeError(f"K has {len(K)} cameras but R, t have {len(cam_from_world)}")
    n = max(len(x) if x.ndim == 3 else 1 for x in (K, cam_from_world))
    distortion = _opencv_distortion(dist_coeffs, K, n, fisheye)
    return _broadcast_camera(FisheyeCamera if fisheye else PinholeCamera, K, cam_from_world, n,
                             height, width, distortion=distortion, **camera_kwargs)


def _opencv_distortion(dist_coeffs: Any, K: torch.Tensor, n: int, fisheye: bool):
    """``(n, D)`` coefficients (or None) from OpenCV's ``None``/``(D,)``/``(D, 1)``/``(n, D)``."""
    if dist_coeffs is None:
        return None
    dist = _as_tensor(dist_coeffs, "dist_coeffs", like=K)
    if dist.ndim == 2 and dist.shape[1] == 1:  # OpenCV's (D, 1) column
        dist = dist[:, 0]
    _check_inputs([("K", K), ("dist_coeffs", dist)])
    if dist.numel() == 0:
        return None
    if dist.ndim not in (1, 2) or (dist.ndim == 2 and len(dist) not in (1, n)):
        raise ShapeError(f"dist_coeffs must have shape (D,) or ({n}, D), got {tuple(dist.shape)}")
    allowed = (4,) if fisheye else (4, 5, 8)
    if dist.shape[-1] not in allowed:
        raise ShapeError(
            f"dist_coeffs must have {' or '.join(map(str, allowed))} coefficients, "
            f"got {dist.shape[-1]}"
        )
    return dist.expand(n, -1).contiguous()


def to_opencv(cam, *, rodrigues: bool = False):
    """OpenCV ``(K, dist_coeffs, R, t)`` of a pinhole or fisheye camera batch.

    Args:
        cam: :class:`PinholeCamera` or :class:`FisheyeCamera` with N cameras.
        rodrigues: return Rodrigues vectors ``(N, 3)`` instead of matrices ``(N, 3, 3)``.

    Returns:
        ``K (N, 3, 3)`` in OpenCV's pixel-centre convention (``cx - 0.5``), ``dist_coeffs
        (N, D)`` (``D = 0`` for an undistorted camera; OpenCV accepts an empty array), ``R``
        and ``t (N, 3)`` of ``cam_from_world``. Pass ``cam.to_opencv()`` pieces for camera
        ``i`` to ``cv2.projectPoints(points, R[i], t[i], K[i], dist[i])`` (as numpy).

    Examples:
        >>> cam = from_blender(torch.eye(4), camera_angle_x=math.pi / 2, height=30, width=40)
        >>> K_cv, dist, R, t = to_opencv(cam)
        >>> K_cv[0, 0, 2], dist.shape, R.diagonal(dim1=-2, dim2=-1)
        (tensor(19.5000), torch.Size([1, 0]), tensor([[ 1., -1., -1.]]))
    """
    if not isinstance(cam, (PinholeCamera, FisheyeCamera)):
        raise TypeError(
            f"to_opencv needs a PinholeCamera or FisheyeCamera, got {type(cam).__name__}"
        )
    K = K_to_opencv(cam.K)
    T = cam.cam_from_world
    dist = cam.distortion
    if dist is None:
        dist = K.new_zeros(len(K), 0)
    R = T[..., :3, :3]
    return K, dist, (so3_log(R) if rodrigues else R), T[..., :3, 3]


# ----------------------------------------------------------------------------- Blender / NeRF


def from_blender(
    world_from_cam_blender: torch.Tensor,
    *,
    camera_angle_x: float | torch.Tensor,
    height: int,
    width: int,
    **camera_kwargs: Any,
):
    """Pinhole cameras from NeRF ``transforms.json`` poses (OpenGL camera-to-world).

    ``fx = fy = W / (2 tan(camera_angle_x / 2))`` (square pixels), principal point at the image
    centre ``(W / 2, H / 2)`` in torchcam3d's corner convention, as nerfstudio does. (The
    original NeRF code casts rays through integer pixel indices, half a pixel away from the
    pixel centres torchcam3d uses.)

    Args:
        world_from_cam_blender: ``(4, 4)`` or ``(N, 4, 4)`` rigid camera-to-world, Blender
            camera axes (looks along -z, +y up).
        camera_angle_x: horizontal field of view in radians, float or ``(N,)``.
        height, width: image size in pixels.
        **camera_kwargs: forwarded to :class:`PinholeCamera`.

    Examples:
        >>> cam = from_blender(torch.eye(4), camera_angle_x=math.pi / 2, height=30, width=40)
        >>> cam.fx, cam.cx
        (tensor([20.]), tensor([20.]))
    """
    T = _as_tensor(world_from_cam_blender, "world_from_cam_blender")
    check_shape(T, ("...", 4, 4), "world_from_cam_blender")
    if T.ndim > 3:
        raise ShapeError(
            f"world_from_cam_blender must be (4, 4) or (N, 4, 4), got {tuple(T.shape)}"
        )
    cam_from_world = blender_to_cam_from_world(T.reshape(-1, 4, 4))
    if isinstance(camera_angle_x, torch.Tensor):
        _check_inputs([("world_from_cam_blender", T), ("camera_angle_x", camera_angle_x)])
    angle = torch.as_tensor(camera_angle_x, dtype=T.dtype, device=T.device)
    f = focal_from_fov(angle, width).expand(len(cam_from_world))
    K = torch.zeros_like(cam_from_world[:, :3, :3])
    K[:, 0, 0] = f
    K[:, 1, 1] = f
    K[:, 0, 2] = width / 2.0
    K[:, 1, 2] = height / 2.0
    K[:, 2, 2] = 1.0
    return PinholeCamera(
        K=K, cam_from_world=cam_from_world, height=height, width=width, **camera_kwargs
    )


def _close(a: torch.Tensor, b: torch.Tensor | float, scale: float) -> bool:
    tol = 64 * torch.finfo(a.dtype).eps * scale
    return bool(((a - b).abs() <= tol).all())


def to_blender(cam) -> tuple[torch.Tensor, torch.Tensor]:
    """``(world_from_cam_blender (N, 4, 4), camera_angle_x (N,))`` of a pinhole camera batch.

    Raises:
        ValueError: if the camera is not representable by ``camera_angle_x`` alone (so the
            conversion would lose information): distortion, skew, ``fx != fy`` or a principal
            point off the image centre. Write such cameras with
            :func:`torchcam3d.io.blender.write_transforms_json` (``fl_x``/``fl_y``/``cx``/``cy``).

    Examples:
        >>> cam = from_blender(torch.eye(4), camera_angle_x=0.5, height=30, width=40)
        >>> world_from_cam_blender, angle = to_blender(cam)
        >>> world_from_cam_blender.diagonal(dim1=-2, dim2=-1), angle
        (tensor([[1., 1., 1., 1.]]), tensor([0.5000]))
    """
    if not isinstance(cam, PinholeCamera):
        raise TypeError(f"to_blender needs a PinholeCamera, got {type(cam).__name__}")
    K = cam.K
    W, H = cam.width, cam.height
    dist = cam.distortion
    if dist is not None and bool((dist != 0).any()):
        raise ValueError("camera has distortion; camera_angle_x cannot represent it")
    if not _close(K[:, 0, 1], 0.0, float(K[:, 0, 0].abs().max())):
        raise ValueError("camera has skew; camera_angle_x cannot represent it")
    if not _close(K[:, 0, 0], K[:, 1, 1], float(K[:, 0, 0].abs().max())):
        raise ValueError("camera has fx != fy; camera_angle_x cannot represent it")
    if not (_close(K[:, 0, 2], W / 2.0, W) and _close(K[:, 1, 2], H / 2.0, H)):
        raise ValueError(
            f"principal point is not the image centre ({W / 2}, {H / 2}); camera_angle_x "
            "cannot represent it"
        )
    return cam_from_world_to_blender(cam.cam_from_world), fov_from_focal(K[:, 0, 0], W)


# ----------------------------------------------------------------------------- PyTorch3D


def to_pytorch3d(cam, *, in_ndc: bool = True) -> dict[str, torch.Tensor]:
    """Keyword arguments for ``pytorch3d.renderer.PerspectiveCameras`` of a pinhole camera.

    An :class:`OrthographicCamera` gives the arguments of PyTorch3D's ``OrthographicCameras``
    (same formulas without the perspective divide: ``x_ndc = fx X_view + px``).

    ``PerspectiveCameras(**to_pytorch3d(cam), in_ndc=True)`` projects every world point to
    the same place as ``cam`` (see :func:`K_to_pytorch3d`, :func:`cam_from_world_to_pytorch3d`).
    Note that PyTorch3D's own ``cameras_from_opencv_projection`` does not shift OpenCV's
    principal point by 0.5 px, so it differs from this by half a pixel.

    Returns:
        dict with ``R (N, 3, 3)``, ``T (N, 3)``, ``focal_length (N, 2)``,
        ``principal_point (N, 2)`` and ``image_size (N, 2)`` (``(height, width)``, int64).

    Raises:
        ValueError: if the camera has non-zero distortion or skew.

    Examples:
        >>> cam = from_blender(torch.eye(4), camera_angle_x=math.pi / 2, height=30, width=40)
        >>> kwargs = to_pytorch3d(cam)
        >>> kwargs["focal_length"], kwargs["principal_point"], kwargs["image_size"]
        (tensor([[1.3333, 1.3333]]), tensor([[0., 0.]]), tensor([[30, 40]]))
    """
    if not isinstance(cam, (PinholeCamera, OrthographicCamera)):
        raise TypeError(
            f"to_pytorch3d needs a PinholeCamera or OrthographicCamera, got {type(cam).__name__}"
        )
    if cam.distortion is not None and bool((cam.distortion != 0).any()):
        raise ValueError("PyTorch3D PerspectiveCameras has no lens distortion; camera has some")
    R, T = cam_from_world_to_pytorch3d(cam.cam_from_world)
    focal, principal = K_to_pytorch3d(cam.K, height=cam.height, width=cam.width, in_ndc=in_ndc)
    size = torch.tensor([[cam.height, cam.width]], device=R.device).expand(len(R), 2)
    return {"R": R, "T": T, "focal_length": focal, "principal_point": principal, "image_size": size}


def _image_size(image_size: Any) -> tuple[int, int]:
    size = torch.as_tensor(image_size).reshape(-1, 2)
    if not bool((size == size[0]).all()):
        raise ValueError(
            f"all cameras of a batch must share one image_size, got {size.unique(dim=0).tolist()}"
        )
    return int(size[0, 0]), int(size[0, 1])


def from_pytorch3d(
    R: torch.Tensor,
    T: torch.Tensor,
    focal_length: torch.Tensor,
    principal_point: torch.Tensor,
    *,
    image_size: Any,
    in_ndc: bool = True,
    orthographic: bool = False,
    **camera_kwargs: Any,
):
    """Pinhole camera batch from PyTorch3D ``PerspectiveCameras`` parameters.

    With ``orthographic=True`` the parameters are those of ``OrthographicCameras`` and an
    :class:`OrthographicCamera` is returned.

    Args:
        R: ``(N, 3, 3)`` world-to-view rotation, row-vector convention.
        T: ``(N, 3)`` world-to-view translation.
        focal_length: float, ``(N,)``, ``(N, 1)`` (one focal length per camera, as PyTorch3D
            reads them) or ``(N, 2)``; NDC units if ``in_ndc`` else pixels.
        principal_point: ``(N, 2)``; NDC units if ``in_ndc`` else pixels.
        image_size: ``(height, width)`` or ``(N, 2)`` with one shared size.
        in_ndc: whether the intrinsics are in NDC (PyTorch3D's default) or screen space.
        orthographic: read ``OrthographicCameras`` parameters.
        **camera_kwargs: forwarded to the camera.

    Examples:
        >>> cam = from_pytorch3d(torch.eye(3)[None], torch.tensor([[0.0, 0, 2]]),
        ...                      torch.tensor([[2.0, 2.0]]), torch.zeros(1, 2), image_size=(30, 40))
        >>> cam.K[0]
        tensor([[30.,  0., 20.],
                [ 0., 30., 15.],
                [ 0.,  0.,  1.]])
        >>> cam.cam_from_world[0].diagonal()  # PyTorch3D's identity view: OpenCV x, y flipped
        tensor([-1., -1.,  1.,  1.])
    """
    R, T = _as_tensor(R, "R"), _as_tensor(T, "T")
    focal_length = _as_tensor(focal_length, "focal_length", like=R)
    principal_point = _as_tensor(principal_point, "principal_point", like=R)
    if focal_length.ndim <= 1:  # a float or (N,): one focal length per camera, as in PyTorch3D
        focal_length = focal_length.reshape(-1, 1)
    _check_inputs(
        [("R", R), ("T", T), ("focal_length", focal_length), ("principal_point", principal_point)]
    )
    height, width = _image_size(image_size)
    K = K_from_pytorch3d(focal_length, principal_point, height=height, width=width, in_ndc=in_ndc)
    cam_from_world = pytorch3d_to_cam_from_world(R, T).reshape(-1, 4, 4)
    K = K.reshape(-1, 3, 3)
    n = max(len(K), len(cam_from_world))
    if {len(K), len(cam_from_world)} - {1, n}:
        raise ShapeError(f"intrinsics have {len(K)} cameras but R, T have {len(cam_from_world)}")
    return _broadcast_camera(OrthographicCamera if orthographic else PinholeCamera, K,
                             cam_from_world, n, height, width, **camera_kwargs)


# ----------------------------------------------------------------------------- kornia


def to_kornia(cam):
    """``kornia.geometry.camera.PinholeCamera`` of an undistorted pinhole camera batch.

    kornia puts integer coordinates at pixel centres like OpenCV, so its intrinsics are
    ``K_to_opencv(cam.K)`` embedded in a 4x4; its extrinsics are ``cam_from_world``.

    Raises:
        ValueError: if the camera has non-zero distortion (kornia's camera has none).

    Examples:
        >>> cam = from_blender(torch.eye(4), camera_angle_x=math.pi / 2, height=30, width=40)
        >>> to_kornia(cam).intrinsics[0, :2, 2]  # pixel-centre convention
        tensor([19.5000, 14.5000])
    """
    from kornia.geometry.camera import PinholeCamera as KorniaPinhole

    if not isinstance(cam, PinholeCamera):
        raise TypeError(f"to_kornia needs a PinholeCamera, got {type(cam).__name__}")
    if cam.distortion is not None and bool((cam.distortion != 0).any()):
        raise ValueError("kornia's PinholeCamera has no lens distortion; camera has some")
    T = cam.cam_from_world
    intrinsics = torch.eye(4, dtype=T.dtype, device=T.device).repeat(len(T), 1, 1)
    intrinsics[:, :3, :3] = K_to_opencv(cam.K)
    size = torch.ones(len(T), dtype=T.dtype, device=T.device)
    return KorniaPinhole(intrinsics, T.clone(), size * cam.height, size * cam.width)


def from_kornia(kcam, **camera_kwargs: Any):
    """torchcam3d :class:`PinholeCamera` from a ``kornia.geometry.camera.PinholeCamera``.

    Raises:
        ValueError: if the batch does not share one image size or the 4x4 intrinsics are not
            of the form ``[[K, 0], [0, 1]]``.

    Examples:
        >>> cam = from_blender(torch.eye(4), camera_angle_x=math.pi / 2, height=30, width=40)
        >>> from_kornia(to_kornia(cam)).cx
        tensor([20.])
    """
    intrinsics, extrinsics = kcam.intrinsics, kcam.extrinsics
    check_shape(intrinsics, ("N", 4, 4), "kcam.intrinsics")
    check_shape(extrinsics, ("N", 4, 4), "kcam.extrinsics")
    embed = torch.eye(4, dtype=intrinsics.dtype, device=intrinsics.device)
    if not bool((intrinsics[:, :3, 3] == 0).all() & (intrinsics[:, 3] == embed[3]).all()):
        raise ValueError("kcam.intrinsics must be [[K, 0], [0, 1]]")
    heights, widths = kcam.height.reshape(-1), kcam.width.reshape(-1)
    if not bool((heights == heights[0]).all() & (widths == widths[0]).all()):
        raise ValueError(
            "all cameras of a torchcam3d batch share one image size; kcam has "
            f"heights {heights.tolist()} and widths {widths.tolist()}"
        )
    height, width = float(heights[0]), float(widths[0])
    if height != int(height) or width != int(width):
        raise ValueError(f"kcam image size must be integral, got {height} x {width}")
    return PinholeCamera(
        K=K_from_opencv(intrinsics[:, :3, :3]).contiguous(),
        cam_from_world=extrinsics.contiguous(),
        height=int(height),
        width=int(width),
        **camera_kwargs,
    )
