"""Image undistortion by remapping, OpenCV-style new camera matrices, chessboard detection.

Pixels are in torchcam3d's convention (origin at the image's top-left corner, pixel centres at
``(j + 0.5, i + 0.5)``), so a pixel coordinate ``u`` maps to ``grid_sample``'s normalised
coordinate ``2 u / W - 1`` with ``align_corners=False`` exactly.
"""

from __future__ import annotations

import torch
import torch.nn.functional as tnf

from .._checks import (
    check_floating,
    check_same_device_dtype,
    check_shape,
    check_supported_float,
)
from ..cameras.distortion import brown_conrady_distort, brown_conrady_undistort

__all__ = [
    "undistort_image",
    "undistort_maps",
    "optimal_new_camera_matrix",
    "find_chessboard_corners",
]


def _check_K_dist(K: torch.Tensor, distortion: torch.Tensor | None) -> torch.Tensor:
    check_shape(K, (3, 3), "K")
    check_supported_float(K, "K")
    if distortion is None:
        return torch.zeros(5, dtype=K.dtype, device=K.device)
    check_shape(distortion, (None,), "distortion")
    check_same_device_dtype(("K", K), ("distortion", distortion))
    if distortion.shape[0] not in (4, 5, 8):
        raise ValueError(f"distortion must have 4, 5 or 8 coefficients, got {distortion.shape[0]}")
    return distortion


def undistort_maps(
    K: torch.Tensor,
    distortion: torch.Tensor | None,
    *,
    height: int,
    width: int,
    new_K: torch.Tensor | None = None,
) -> torch.Tensor:
    """Source pixel of every output pixel centre: ``(height, width, 2)`` (u, v), our convention.

    For output pixel centre ``p``: ``x = new_K^-1 p`` (normalised, undistorted), then
    ``K distort(x)`` is where it is sampled in the distorted input (as
    ``cv2.initUndistortRectifyMap``).
    """
    dist = _check_K_dist(K, distortion)
    new_K = K if new_K is None else new_K
    check_shape(new_K, (3, 3), "new_K")
    check_same_device_dtype(("K", K), ("new_K", new_K))
    v, u = torch.meshgrid(
        torch.arange(height, dtype=K.dtype, device=K.device) + 0.5,
        torch.arange(width, dtype=K.dtype, device=K.device) + 0.5,
        indexing="ij",
    )
    x = (u - new_K[0, 2]) / new_K[0, 0]
    y = (v - new_K[1, 2]) / new_K[1, 1]
    xd = brown_conrady_distort(torch.stack([x, y], -1), dist)
    us = K[0, 0] * xd[..., 0] + K[0, 2]
    vs = K[1, 1] * xd[..., 1] + K[1, 2]
    return torch.stack([us, vs], -1)


def undistort_image(
    image: torch.Tensor,
    K: torch.Tensor,
    distortion: torch.Tensor | None,
    *,
    new_K: torch.Tensor | None = None,
    alpha: float | None = None,
    mode: str = "bilinear",
) -> torch.Tensor:
    """Undistort ``image (..., C, H, W)`` by remapping with :func:`torch.nn.functional.grid_sample`.

    Args:
        image: float image(s), any leading batch dims.
        K: ``(3, 3)`` intrinsics of the distorted image; distortion: ``(D,)`` Brown-Conrady.
        new_K: intrinsics of the output; default ``K`` (as ``cv2.undistort``), or from
            ``alpha`` via :func:`optimal_new_camera_matrix` (0: only valid pixels, 1: all
            source pixels kept).
        mode: "bilinear" or "nearest"; pixels sampling outside the input are 0.

    Returns:
        ``(..., C, H, W)``, differentiable in the image (and in K / distortion).

    Examples:
        >>> img = torch.rand(1, 8, 10, dtype=torch.float64)
        >>> K = torch.tensor([[10.0, 0, 5], [0, 10, 4], [0, 0, 1]], dtype=torch.float64)
        >>> bool(torch.allclose(undistort_image(img, K, None), img))
        True
    """
    check_shape(image, ("...", None, "H", "W"), "image")
    check_floating(image, "image")
    check_same_device_dtype(("image", image), ("K", K), ("distortion", distortion),
                            ("new_K", new_K))
    H, W = image.shape[-2:]
    if new_K is None and alpha is not None:
        new_K = optimal_new_camera_matrix(K, distortion, height=H, width=W, alpha=alpha)
    src = undistort_maps(K, distortion, height=H, width=W, new_K=new_K)
    grid = torch.stack([2 * src[..., 0] / W - 1, 2 * src[..., 1] / H - 1], -1).to(image.dtype)
    lead = image.shape[:-3]
    flat = image.reshape(-1, *image.shape[-3:])
    out = tnf.grid_sample(
        flat,
        grid.expand(flat.shape[0], H, W, 2),
        mode=mode,
        padding_mode="zeros",
        align_corners=False,
    )
    return out.reshape(*lead, *out.shape[-3:])


def optimal_new_camera_matrix(
    K: torch.Tensor,
    distortion: torch.Tensor | None,
    *,
    height: int,
    width: int,
    alpha: float,
    new_height: int | None = None,
    new_width: int | None = None,
) -> torch.Tensor:
    """New intrinsics for undistortion with free scaling ``alpha`` in [0, 1].

    As ``cv2.getOptimalNewCameraMatrix`` (``centerPrincipalPoint=False``), expressed in our
    pixel convention: a 9 x 9 grid over the pixel-centre extent of the image is undistorted;
    ``alpha = 0`` maps the largest inner rectangle (no invalid pixels) and ``alpha = 1`` the
    bounding box of all points (no source pixel lost) onto the output; intermediate values
    interpolate the two intrinsics.
    """
    if not 0.0 <= float(alpha) <= 1.0:
        raise ValueError(f"alpha must be in [0, 1], got {alpha}")
    dist = _check_K_dist(K, distortion)
    nh, nw = new_height or height, new_width or width
    n = 9
    ii, jj = torch.meshgrid(
        torch.arange(n, dtype=K.dtype, device=K.device),
        torch.arange(n, dtype=K.dtype, device=K.device),
        indexing="ij",
    )
    u = 0.5 + jj * (width - 1) / (n - 1)
    v = 0.5 + ii * (height - 1) / (n - 1)
    xd = torch.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1]], -1)
    xu, _ = brown_conrady_undistort(xd, dist)
    x, y = xu[..., 0], xu[..., 1]
    outer = (x.min(), y.min(), x.max(), y.max())
    inner = (x[:, 0].max(), y[0, :].max(), x[:, -1].min(), y[-1, :].min())

    def fit(rect):
        x0, y0, x1, y1 = rect
        fx, fy = (nw - 1) / (x1 - x0), (nh - 1) / (y1 - y0)
        return fx, fy, 0.5 - fx * x0, 0.5 - fy * y0

    a = float(alpha)
    p0, p1 = fit(inner), fit(outer)
    fx, fy, cx, cy = (c0 * (1 - a) + c1 * a for c0, c1 in zip(p0, p1, strict=True))
    out = torch.zeros(3, 3, dtype=K.dtype, device=K.device)
    out[0, 0], out[1, 1], out[0, 2], out[1, 2], out[2, 2] = fx, fy, cx, cy, 1.0
    return out


def find_chessboard_corners(
    image, pattern_size: tuple[int, int], *, refine: bool = True, window: tuple[int, int] = (11, 11)
) -> torch.Tensor | None:
    """Detect the inner corners of a chessboard with OpenCV (optional dependency).

    Args:
        image: grey image as a ``(H, W)`` uint8 numpy array, or a ``(H, W)`` / ``(1, H, W)``
            float tensor in [0, 1].
        pattern_size: inner corners ``(columns, rows)``, e.g. ``(9, 6)``.
        refine: refine with ``cv2.cornerSubPix`` (``window``, 30 iterations / 1e-3).

    Returns:
        ``(columns * rows, 2)`` float64 pixels in torchcam3d's convention (OpenCV's + 0.5),
        in OpenCV's order (see :func:`chessboard_points`), or ``None`` if not found.

    Raises:
        ImportError: OpenCV (``opencv-python-headless``) is not installed.
    """
    try:
        import cv2
        import numpy as np
    except ImportError as e:  # pragma: no cover - exercised only without OpenCV
        raise ImportError(
            "find_chessboard_corners needs OpenCV: pip install opencv-python-headless"
        ) from e
    if isinstance(image, torch.Tensor):
        img = image.detach().cpu()
        if img.dim() == 3 and img.shape[0] == 1:
            img = img[0]
        check_shape(img, (None, None), "image")
        arr = (
            (img.clamp(0, 1) * 255).round().to(torch.uint8).numpy()
            if img.is_floating_point()
            else img.numpy()
        )
    else:
        arr = np.asarray(image)
    if arr.ndim != 2:
        raise ValueError(f"image must be a single-channel (H, W) image, got shape {arr.shape}")
    ok, corners = cv2.findChessboardCorners(arr, tuple(pattern_size))
    if not ok:
        return None
    if refine:
        crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 0.001)
        corners = cv2.cornerSubPix(arr, corners, tuple(window), (-1, -1), crit)
    return torch.from_numpy(corners.reshape(-1, 2).astype(np.float64)) + 0.5
