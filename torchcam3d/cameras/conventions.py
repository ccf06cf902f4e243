"""Conversions between torchcam3d's camera conventions and those of other libraries.

This is the ONLY module of torchcam3d where camera axes flip or the principal point shifts
between conventions (docs/conventions.md). It works on plain tensors; the converters of whole
camera objects (``from_opencv``, ``to_blender``, ...) live in :mod:`torchcam3d.cameras.interop`
and call these (they are also importable from here and from :mod:`torchcam3d.cameras`). Every
converter is lossless: converting there and back returns the same camera up to floating-point
rounding (axis flips, transposes and the 0.5 px shift are exact; only matrix inverses and the
field-of-view <-> focal-length formulas round).

Pixel origins: torchcam3d, COLMAP, nerfstudio and PyTorch3D's screen space put ``(0, 0)`` at
the top-left image *corner*; OpenCV and kornia at the centre of the top-left pixel. Camera
axes: torchcam3d, OpenCV, COLMAP and kornia +x right, +y down, +z forward; Blender/OpenGL
+x right, +y up, +z backward; LLFF +x down, +y right, +z backward; PyTorch3D +x left, +y up,
+z forward (row vectors).

Formulas (``F_gl = diag(1, -1, -1)``, ``F_p3d = diag(-1, -1, 1)``, ``s = min(H, W) / 2``):

* OpenCV:   ``cx = cx_cv + 0.5``, ``cy = cy_cv + 0.5``; ``R``, ``t`` unchanged.
* Blender:  ``world_from_cam = world_from_cam_blender @ diag(1, -1, -1, 1)``;
  ``fx = fy = W / (2 tan(camera_angle_x / 2))``, ``cx = W / 2``, ``cy = H / 2``.
* LLFF (``poses_bounds.npy``, camera axes down, right, backward):
  ``world_from_cam = world_from_cam_llff @ P`` with ``P`` the column map
  ``[down, right, back] -> [right, down, forward] = [c1, c0, -c2]`` (its own inverse).
* PyTorch3D: ``R_p3d = R^T F_p3d``, ``T_p3d = F_p3d t``; screen space: ``focal = (fx, fy)``,
  ``principal_point = (cx, cy)``; NDC: ``focal = (fx, fy) / s``,
  ``principal_point = ((W / 2 - cx) / s, (H / 2 - cy) / s)``.
* kornia: ``intrinsics = [[K_cv, 0], [0, 1]]`` (4x4), ``extrinsics = cam_from_world``.

See ``docs/conventions.md`` for the derivations and the COLMAP models.
"""

from __future__ import annotations

import math
from typing import Any

import torch

from .._checks import broadcast_batch, check_finite, check_floating, check_shape
from ..lie import se3_from_rt

__all__ = [
    "K_from_opencv",
    "K_to_opencv",
    "blender_to_cam_from_world",
    "cam_from_world_to_blender",
    "llff_to_cam_from_world",
    "cam_from_world_to_llff",
    "focal_from_fov",
    "fov_from_focal",
    "pytorch3d_to_cam_from_world",
    "cam_from_world_to_pytorch3d",
    "K_from_pytorch3d",
    "K_to_pytorch3d",
]

#: OpenCV camera axes from OpenGL/Blender camera axes (y and z flip); its own inverse.
_OPENCV_FROM_OPENGL = (1.0, -1.0, -1.0)
#: OpenCV camera axes from PyTorch3D view axes (x and y flip); its own inverse.
_OPENCV_FROM_PYTORCH3D = (-1.0, -1.0, 1.0)


def _as_tensor(x: Any, name: str, like: torch.Tensor | None = None) -> torch.Tensor:
    """numpy arrays / sequences -> tensor (dtype kept; on ``like``'s device if given)."""
    if isinstance(x, torch.Tensor):
        return x
    try:
        t = torch.as_tensor(x)
    except (TypeError, ValueError, RuntimeError) as err:
        raise TypeError(f"{name} must be a tensor or array, got {type(x).__name__}") from err
    if like is not None:
        if not t.is_floating_point():
            t = t.to(like.dtype)
        t = t.to(like.device)
    return t


def _check_inputs(named: list[tuple[str, torch.Tensor]]) -> None:
    first_name, first = named[0]
    for name, t in named:
        check_floating(t, name)
        if t.dtype != first.dtype or t.device != first.device:
            raise ValueError(
                f"{name} has dtype {t.dtype} on {t.device} but {first_name} has dtype "
                f"{first.dtype} on {first.device}; torchcam3d never casts silently"
            )
    for name, t in named:
        check_finite(t, name)


def _shift_principal_point(K: torch.Tensor, shift: float) -> torch.Tensor:
    offset = torch.zeros_like(K)
    offset[..., 0, 2] = shift
    offset[..., 1, 2] = shift
    return K + offset


def _check_K(K: torch.Tensor, name: str) -> None:
    check_shape(K, ("...", 3, 3), name)
    last = torch.tensor([0.0, 0.0, 1.0], dtype=K.dtype, device=K.device)
    if not bool((K[..., 2, :] == last).all()):
        raise ValueError(f"{name} must have last row (0, 0, 1), got {K[..., 2, :].tolist()}")


def K_from_opencv(K_opencv: torch.Tensor) -> torch.Tensor:
    """torchcam3d intrinsics from OpenCV's (integer coordinates at pixel centres).

    OpenCV puts pixel ``(i, j)``'s centre at ``(j, i)``; torchcam3d (like COLMAP) at
    ``(j + 0.5, i + 0.5)``. So ``cx = cx_cv + 0.5`` and ``cy = cy_cv + 0.5``; focal lengths and
    skew are unchanged.

    Args:
        K_opencv: ``(..., 3, 3)`` OpenCV camera matrix, pixels.

    Returns:
        ``(..., 3, 3)`` torchcam3d ``K``.

    Examples:
        >>> K_from_opencv(torch.tensor([[100.0, 0, 49.5], [0, 100, 39.5], [0, 0, 1]]))[:2, 2]
        tensor([50., 40.])
    """
    _check_K(K_opencv, "K_opencv")
    return _shift_principal_point(K_opencv, 0.5)


def K_to_opencv(K: torch.Tensor) -> torch.Tensor:
    """OpenCV camera matrix from torchcam3d ``K`` ``(..., 3, 3)``: ``cx_cv = cx - 0.5``.

    Examples:
        >>> K_to_opencv(torch.tensor([[100.0, 0, 50], [0, 100, 40], [0, 0, 1]]))[:2, 2]
        tensor([49.5000, 39.5000])
    """
    _check_K(K, "K")
    return _shift_principal_point(K, -0.5)


def _flip_columns(T: torch.Tensor, signs: tuple[float, float, float]) -> torch.Tensor:
    """``T @ diag(*signs, 1)`` done by exact sign flips."""
    scale = T.new_tensor((*signs, 1.0))
    return T * scale


def _inverse(T: torch.Tensor) -> torch.Tensor:
    """Exact inverse of ``[[A, t], [0, 1]]`` (``A`` near-orthonormal); bottom row exactly kept."""
    A_inv = torch.linalg.inv(T[..., :3, :3])
    t = -(A_inv @ T[..., :3, 3:])[..., 0]
    return se3_from_rt(A_inv, t)


def _check_rigid(T: torch.Tensor, name: str, tol: float) -> None:
    check_shape(T, ("...", 4, 4), name)
    R = T[..., :3, :3]
    eye = torch.eye(3, dtype=T.dtype, device=T.device)
    err = (R.transpose(-1, -2) @ R - eye).abs().amax(dim=(-1, -2))
    bottom = T.new_tensor((0.0, 0.0, 0.0, 1.0))
    bad = (err > tol) | ~(T[..., 3, :] == bottom).all(-1)
    if bool(bad.any()):
        idx = torch.nonzero(bad.flatten())[0].item()
        raise ValueError(
            f"{name}[{idx}] is not a rigid transform (rotation error {err.flatten()[idx]:.3g} > "
            f"{tol:g} or bottom row is not (0, 0, 0, 1))"
        )


def blender_to_cam_from_world(world_from_cam_blender: torch.Tensor) -> torch.Tensor:
    """OpenCV-frame ``cam_from_world`` from a Blender/NeRF/OpenGL camera-to-world matrix.

    Blender's camera looks along its -z with +y up; the OpenCV camera frame has +y down and +z
    forward, so ``world_from_cam = world_from_cam_blender @ diag(1, -1, -1, 1)`` (an exact
    sign flip of two columns) and ``cam_from_world`` is its inverse. The inverse is the exact
    matrix inverse, not the rigid shortcut ``(R^T, -R^T t)``: files store rotations rounded to
    float32 (orthonormal only to ~1e-7), and the rigid shortcut would move translations by
    ~1e-7 x their size on a round trip, while the matrix inverse round-trips to float64
    rounding.

    Args:
        world_from_cam_blender: ``(..., 4, 4)`` rigid transforms (``transform_matrix`` of a
            NeRF ``transforms.json`` frame); rotation orthonormal within 1e-4.

    Returns:
        ``(..., 4, 4)`` ``cam_from_world`` in the OpenCV camera frame.

    Examples:
        >>> blender_to_cam_from_world(torch.eye(4)).diagonal()
        tensor([ 1., -1., -1.,  1.])
    """
    check_floating(world_from_cam_blender, "world_from_cam_blender")
    check_finite(world_from_cam_blender, "world_from_cam_blender")
    _check_rigid(world_from_cam_blender, "world_from_cam_blender", 1e-4)
    return _inverse(_flip_columns(world_from_cam_blender, _OPENCV_FROM_OPENGL))


def cam_from_world_to_blender(cam_from_world: torch.Tensor) -> torch.Tensor:
    """Blender/NeRF camera-to-world ``(..., 4, 4)`` from an OpenCV ``cam_from_world``.

    Inverse of :func:`blender_to_cam_from_world` (exact matrix inverse, see there).

    Examples:
        >>> cam_from_world_to_blender(torch.eye(4)).diagonal()
        tensor([ 1., -1., -1.,  1.])
    """
    check_shape(cam_from_world, ("...", 4, 4), "cam_from_world")
    return _flip_columns(_inverse(cam_from_world), _OPENCV_FROM_OPENGL)


def _llff_columns(T: torch.Tensor) -> torch.Tensor:
    """``T @ P`` for ``P`` the LLFF <-> OpenCV column map ``[c0, c1, c2, c3] -> [c1, c0, -c2, c3]``.

    ``P`` swaps the first two axes and negates the third (a proper rotation, ``det P = +1``) and
    is its own inverse, so the same exact permutation serves both directions.
    """
    return torch.stack((T[..., 1], T[..., 0], -T[..., 2], T[..., 3]), dim=-1)


def _as_4x4(T: torch.Tensor, name: str) -> torch.Tensor:
    if T.shape[-2:] == (3, 4):
        bottom = T.new_tensor((0.0, 0.0, 0.0, 1.0)).expand(*T.shape[:-2], 1, 4)
        return torch.cat((T, bottom), dim=-2)
    check_shape(T, ("...", 4, 4), name)
    return T


def llff_to_cam_from_world(world_from_cam_llff: torch.Tensor) -> torch.Tensor:
    """OpenCV-frame ``cam_from_world`` from an LLFF ``poses_bounds.npy`` camera-to-world pose.

    LLFF (``imgs2poses.py``) stores COLMAP's camera-to-world pose with its rotation columns
    reordered to the camera axes (down, right, backward); the OpenCV camera axes (right, down,
    forward) are the columns ``[c1, c0, -c2]``:
    ``world_from_cam = world_from_cam_llff @ P``, ``P = [[0, 1, 0], [1, 0, 0], [0, 0, -1]]``
    (an exact column permutation and sign flip), and ``cam_from_world`` is its exact matrix
    inverse (see :func:`blender_to_cam_from_world`). NeRF's ``load_llff`` reaches the OpenGL
    axes (right, up, backward) by ``[c1, -c0, c2]``; both agree:
    ``llff_to_cam_from_world(T) == blender_to_cam_from_world(T_gl)``.

    Args:
        world_from_cam_llff: ``(..., 3, 4)`` (the first four columns of LLFF's 3 x 5 matrix, as
            stored) or ``(..., 4, 4)``; rotation orthonormal within 1e-4 with determinant +1.

    Returns:
        ``(..., 4, 4)`` ``cam_from_world`` in the OpenCV camera frame.

    Raises:
        ValueError: a wrong shape, non-finite values, or a non-rigid / reflecting pose (naming
            the first offending index).

    Examples:
        >>> # columns (down, right, back) = world (y, x, -z): OpenCV axes = world axes
        >>> T = torch.tensor([[0.0, 1, 0, 1], [1, 0, 0, 2], [0, 0, -1, 3]])
        >>> llff_to_cam_from_world(T)[:3] + 0.0
        tensor([[ 1.,  0.,  0., -1.],
                [ 0.,  1.,  0., -2.],
                [ 0.,  0.,  1., -3.]])
    """
    check_floating(world_from_cam_llff, "world_from_cam_llff")
    check_finite(world_from_cam_llff, "world_from_cam_llff")
    T = _as_4x4(world_from_cam_llff, "world_from_cam_llff")
    _check_rigid(T, "world_from_cam_llff", 1e-4)
    det = torch.linalg.det(T[..., :3, :3])
    if bool((det <= 0).any()):
        idx = torch.nonzero((det <= 0).flatten())[0].item()
        raise ValueError(f"world_from_cam_llff[{idx}] is a reflection (rotation determinant "
                         f"{det.flatten()[idx]:.3g}), not a rigid transform")
    return _inverse(_llff_columns(T))


def cam_from_world_to_llff(cam_from_world: torch.Tensor) -> torch.Tensor:
    """LLFF camera-to-world ``(..., 3, 4)`` (axes down, right, backward) from an OpenCV
    ``cam_from_world (..., 4, 4)``.

    Inverse of :func:`llff_to_cam_from_world` (exact matrix inverse, then the exact column map
    ``[c0, c1, c2] -> [c1, c0, -c2]``); the result is what ``poses_bounds.npy`` stores in the
    first four columns of each 3 x 5 matrix.

    Examples:
        >>> cam_from_world_to_llff(torch.eye(4)) + 0.0
        tensor([[ 0.,  1.,  0.,  0.],
                [ 1.,  0.,  0.,  0.],
                [ 0.,  0., -1.,  0.]])
    """
    check_shape(cam_from_world, ("...", 4, 4), "cam_from_world")
    return _llff_columns(_inverse(cam_from_world))[..., :3, :]


def focal_from_fov(fov: torch.Tensor | float, size: int | float) -> torch.Tensor:
    """Focal length in pixels of a full field of view ``fov`` (radians) across ``size`` pixels.

    ``f = size / (2 tan(fov / 2))``.

    Examples:
        >>> round(float(focal_from_fov(torch.tensor(math.pi / 2), 100)), 6)
        50.0
    """
    fov = torch.as_tensor(fov)
    if not fov.is_floating_point():
        fov = fov.to(torch.get_default_dtype())
    if not bool(((fov > 0) & (fov < math.pi)).all()):
        raise ValueError(f"field of view must lie in (0, pi) radians, got {fov.tolist()}")
    return 0.5 * size / torch.tan(0.5 * fov)


def fov_from_focal(focal: torch.Tensor, size: int | float) -> torch.Tensor:
    """Full field of view in radians across ``size`` pixels: ``2 atan(size / (2 f))``.

    Examples:
        >>> fov_from_focal(torch.tensor(50.0), 100)
        tensor(1.5708)
    """
    return 2.0 * torch.atan(0.5 * size / focal)


def cam_from_world_to_pytorch3d(cam_from_world: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """PyTorch3D world-to-view ``(R, T)`` from an OpenCV ``cam_from_world``.

    PyTorch3D uses row vectors, ``X_view = X_world @ R + T``, and view axes +x left, +y up,
    +z forward, i.e. ``X_view = F x_cam`` with ``F = diag(-1, -1, 1)``. Hence
    ``R = R_cv^T F`` and ``T = F t_cv`` (exact sign flips and a transpose).

    Args:
        cam_from_world: ``(..., 4, 4)``.

    Returns:
        ``R (..., 3, 3)`` and ``T (..., 3)`` in PyTorch3D's convention.

    Examples:
        >>> R, T = cam_from_world_to_pytorch3d(se3_from_rt(torch.eye(3), torch.tensor([1.0, 2, 3])))
        >>> R.diagonal(), T
        (tensor([-1., -1.,  1.]), tensor([-1., -2.,  3.]))
    """
    check_shape(cam_from_world, ("...", 4, 4), "cam_from_world")
    flip = cam_from_world.new_tensor(_OPENCV_FROM_PYTORCH3D)
    R_cv, t_cv = cam_from_world[..., :3, :3], cam_from_world[..., :3, 3]
    return R_cv.transpose(-1, -2) * flip, t_cv * flip


def pytorch3d_to_cam_from_world(R: torch.Tensor, T: torch.Tensor) -> torch.Tensor:
    """OpenCV ``cam_from_world (..., 4, 4)`` from PyTorch3D's ``R (..., 3, 3)``, ``T (..., 3)``.

    Inverse of :func:`cam_from_world_to_pytorch3d`: ``R_cv = (R F)^T``, ``t_cv = F T``.

    Examples:
        >>> pytorch3d_to_cam_from_world(torch.eye(3), torch.zeros(3)).diagonal()
        tensor([-1., -1.,  1.,  1.])
    """
    check_shape(R, ("...", 3, 3), "R")
    check_shape(T, ("...", 3), "T")
    flip = R.new_tensor(_OPENCV_FROM_PYTORCH3D)
    return se3_from_rt((R * flip).transpose(-1, -2), T * flip)


def K_to_pytorch3d(
    K: torch.Tensor, *, height: int, width: int, in_ndc: bool = True
) -> tuple[torch.Tensor, torch.Tensor]:
    """PyTorch3D ``(focal_length, principal_point)`` ``(..., 2)`` each from torchcam3d ``K``.

    PyTorch3D's screen space has its origin at the top-left *corner* (its docs: "(0,0) is the
    top left corner of the top left pixel"), like torchcam3d, so screen-space parameters are
    ``(fx, fy)`` and ``(cx, cy)`` unchanged. Its NDC space has +x left, +y up and spans
    ``[-1, 1]`` along the shorter image side (``[-W/H, W/H]`` along the longer one), so with
    ``s = min(H, W) / 2``: ``focal = (fx, fy) / s`` and
    ``principal_point = ((W / 2 - cx) / s, (H / 2 - cy) / s)``.

    Raises:
        ValueError: if ``K`` has skew (PyTorch3D's ``PerspectiveCameras`` has none).

    Examples:
        >>> K = torch.tensor([[100.0, 0, 50], [0, 100, 20], [0, 0, 1]])
        >>> K_to_pytorch3d(K, height=40, width=100)
        (tensor([5., 5.]), tensor([0., 0.]))
    """
    _check_K(K, "K")
    if bool((K[..., 0, 1] != 0).any()):
        raise ValueError("K has non-zero skew K[0, 1]; PyTorch3D PerspectiveCameras has no skew")
    focal = torch.stack((K[..., 0, 0], K[..., 1, 1]), dim=-1)
    principal = K[..., :2, 2]
    if not in_ndc:
        return focal, principal
    s = min(height, width) / 2.0
    centre = principal.new_tensor((width / 2.0, height / 2.0))
    return focal / s, (centre - principal) / s


def K_from_pytorch3d(
    focal_length: torch.Tensor,
    principal_point: torch.Tensor,
    *,
    height: int,
    width: int,
    in_ndc: bool = True,
) -> torch.Tensor:
    """torchcam3d ``K (..., 3, 3)`` from PyTorch3D ``focal_length``, ``principal_point``.

    Inverse of :func:`K_to_pytorch3d`. ``focal_length`` may be ``(..., 1)`` (one focal length
    for both axes, as PyTorch3D accepts) or ``(..., 2)``.

    Examples:
        >>> K_from_pytorch3d(torch.tensor([5.0, 5.0]), torch.zeros(2), height=40, width=100)
        tensor([[100.,   0.,  50.],
                [  0., 100.,  20.],
                [  0.,   0.,   1.]])
    """
    check_shape(principal_point, ("...", 2), "principal_point")
    if focal_length.shape[-1:] == (1,):
        focal_length = focal_length.expand(*focal_length.shape[:-1], 2)
    check_shape(focal_length, ("...", 2), "focal_length")
    if in_ndc:
        s = min(height, width) / 2.0
        centre = principal_point.new_tensor((width / 2.0, height / 2.0))
        focal_length, principal_point = focal_length * s, centre - principal_point * s
    batch = broadcast_batch(("focal_length", focal_length.shape[:-1]),
                            ("principal_point", principal_point.shape[:-1]))
    K = torch.zeros(*batch, 3, 3, dtype=focal_length.dtype, device=focal_length.device)
    K[..., 0, 0] = focal_length[..., 0]
    K[..., 1, 1] = focal_length[..., 1]
    K[..., :2, 2] = principal_point
    K[..., 2, 2] = 1.0
    return K
