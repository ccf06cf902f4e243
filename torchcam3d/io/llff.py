"""LLFF ``poses_bounds.npy`` scene folders (the NeRF "real forward-facing" data).

A folder holds ``poses_bounds.npy`` (written by LLFF's ``imgs2poses.py`` from a COLMAP
reconstruction), the full-resolution photos in ``images/`` and, usually, downsampled copies in
``images_{factor}/`` (``images_4``, ``images_8``, ...). The array is ``(N, 17)``: per image a
3 x 5 matrix flattened row-major, ``[R | t | (h, w, f)]``, then the near and far depth bounds
of the scene content seen by that image. ``[R | t]`` is COLMAP's camera-to-world pose with the
rotation's columns in LLFF's axis order (down, right, backward); ``h``, ``w``, ``f`` are the
height, width and focal length in pixels of the *full-resolution* images, with square pixels
and the principal point at the image centre. The images are matched to the rows in sorted
file-name order (as LLFF and NeRF's ``load_llff`` do).

The LLFF -> OpenCV axis change is :func:`torchcam3d.cameras.conventions.llff_to_cam_from_world`
(the only place it happens). NeRF's further processing of these poses (recentring, rescaling by
``bd_factor``, ``spherify``) is a choice of that training code and is not applied here: the
cameras are COLMAP's, in COLMAP's world frame and scale.

The file is read with ``numpy.load(..., allow_pickle=False)`` (nothing is evaluated).
Malformed folders raise ``ValueError`` naming the file (and the row for a bad pose).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..cameras.conventions import cam_from_world_to_llff, llff_to_cam_from_world
from .blender import image_size

__all__ = ["LLFFScene", "read_llff", "write_llff", "llff_image_files"]

#: Image suffixes listed as images (NeRF's ``load_llff`` takes ``png``, ``jpg`` and ``JPG``;
#: the test here is case-insensitive and adds ``.jpeg``).
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")


@dataclass
class LLFFScene:
    """Result of :func:`read_llff`.

    Attributes:
        cameras: :class:`~torchcam3d.cameras.PinholeCamera` batch, one camera per image, in the
            rows' order; OpenCV camera frame, COLMAP's world; intrinsics scaled to the image
            folder's size.
        image_paths: the image files, sorted by name (row ``i`` of the array is image ``i``);
            empty with ``images=None``.
        bounds: ``(N, 2)`` near and far depth bounds (along each camera's optical axis, in the
            poses' units).
        poses_bounds: the raw ``(N, 17)`` array as stored.
        image_folder: the folder the images were listed from (``None`` with ``images=None``).
        path: the ``poses_bounds.npy`` read.
    """

    cameras: Any
    image_paths: list[Path]
    bounds: torch.Tensor
    poses_bounds: np.ndarray
    image_folder: Path | None
    path: Path


def llff_image_files(folder: str | Path) -> list[Path]:
    """The image files of ``folder`` in LLFF's order: sorted by file name (plain string order,
    as ``sorted(os.listdir(...))``), non-image files and sub-folders skipped.

    Examples:
        >>> import tempfile, pathlib
        >>> d = pathlib.Path(tempfile.mkdtemp())
        >>> for name in ("b.png", "a.JPG", "notes.txt", "c.jpeg"):
        ...     _ = (d / name).write_bytes(b"")
        >>> [p.name for p in llff_image_files(d)]
        ['a.JPG', 'b.png', 'c.jpeg']
    """
    folder = Path(folder)
    files = [p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES]
    return sorted(files, key=lambda p: p.name)


def _load_array(path: Path) -> np.ndarray:
    if not path.is_file():
        raise FileNotFoundError(f"{path} does not exist")
    try:
        arr = np.load(path, allow_pickle=False)
    except (ValueError, OSError, EOFError) as err:
        raise ValueError(f"{path}: not a readable .npy array ({err})") from None
    if not isinstance(arr, np.ndarray) or arr.ndim != 2 or arr.shape[1] != 17 or arr.shape[0] < 1:
        shape = getattr(arr, "shape", None)
        raise ValueError(f"{path}: poses_bounds must have shape (N, 17) with N >= 1 (a 3 x 5 "
                         f"[R | t | hwf] and near, far per image), got {shape}")
    if not np.issubdtype(arr.dtype, np.floating):
        raise ValueError(f"{path}: poses_bounds must be floating point, got dtype {arr.dtype}")
    bad = ~np.isfinite(arr).all(axis=1)
    if bad.any():
        raise ValueError(f"{path}: row {int(np.nonzero(bad)[0][0])} has non-finite values")
    return arr


def _image_folder(folder: Path, factor: int | None, images: Any) -> Path | None:
    if factor is not None and (isinstance(factor, bool) or not isinstance(factor, int)
                               or factor < 1):
        raise ValueError(f"factor must be a positive integer or None, got {factor!r}")
    if images is None:
        return None
    if isinstance(images, str) and images == "auto":
        name = f"images_{factor}" if factor not in (None, 1) else "images"
        sub = folder / name
        if not sub.is_dir():
            found = sorted(p.name for p in folder.iterdir()
                           if p.is_dir() and p.name.startswith("images"))
            raise FileNotFoundError(
                f"{folder}: no image folder {name}/ (factor={factor}); found {found or 'none'}"
                "; pass factor= for images_{factor}/, images= for another folder, or "
                "images=None for cameras without images")
        return sub
    if factor is not None:
        raise ValueError("pass factor= (to pick images_{factor}/) or images= (a folder), not "
                         "both: the focal length is scaled to the images' size either way")
    sub = Path(images)
    sub = sub if sub.is_absolute() else folder / sub
    if not sub.is_dir():
        raise FileNotFoundError(f"image folder {sub} does not exist")
    return sub


def _scaled_size(path: Path, h: float, w: float, factor: int | None) -> tuple[int, int]:
    """``images=None``: the stored size divided by ``factor`` (must divide exactly)."""
    k = factor or 1
    H, W = h / k, w / k
    if H != int(H) or W != int(W):
        raise ValueError(f"{path}: stored size {int(h)}x{int(w)} (h x w) is not divisible by "
                         f"factor={k}; give the image folder so its size is read")
    return int(H), int(W)


def read_llff(
    folder: str | Path,
    *,
    factor: int | None = None,
    images: str | Path | None = "auto",
    dtype: torch.dtype = torch.float64,
    **camera_kwargs: Any,
) -> LLFFScene:
    """Read an LLFF scene folder (``poses_bounds.npy`` + image folders) into a camera batch.

    The focal length is scaled from the stored full-resolution size ``(h, w)`` to the image
    folder's size ``(H, W)`` per axis, ``fx = f W / w``, ``fy = f H / h`` (the resampled image
    maps the original extent onto its own exactly; ``f / factor`` when the size divides, as in
    NeRF's ``load_llff``), and the principal point is the image centre ``(W / 2, H / 2)``.

    Args:
        folder: the scene folder (or its ``poses_bounds.npy``).
        factor: downsampling factor: the images of ``images_{factor}/`` (``None`` or 1:
            ``images/``). With ``images=None``, the stored size divided by ``factor``.
        images: ``"auto"`` (the folder ``factor`` names), a folder (relative to ``folder`` or
            absolute; then ``factor`` must be ``None``), or ``None`` for cameras without
            images.
        dtype: floating dtype of the cameras and bounds (float64 keeps the file's numbers).
        **camera_kwargs: forwarded to :class:`~torchcam3d.cameras.PinholeCamera`
            (``learn_pose=True``, ``shared_intrinsics=True``, ...).

    Returns:
        :class:`LLFFScene` with ``.cameras``, ``.image_paths``, ``.bounds``, ``.poses_bounds``.

    Raises:
        FileNotFoundError: no ``poses_bounds.npy`` or no such image folder (listing the
            ``images*`` folders found).
        ValueError: naming the file: an array not ``(N, 17)`` or non-finite, a non-rigid pose
            (with its row), stored sizes that differ between rows or a non-positive focal,
            bounds not ``0 < near <= far``, a number of images different from the number of
            rows, images of different sizes, or images whose aspect ratio differs from the
            stored one by more than a pixel of rounding.

    Examples:
        >>> from importlib.resources import files
        >>> scene = read_llff(files("torchcam3d") / "data" / "llff_fern", factor=8)
        >>> len(scene.cameras), scene.cameras.height, scene.cameras.width
        (20, 378, 504)
        >>> scene.image_paths[0].name, tuple(scene.bounds.shape)
        ('image000.png', (20, 2))
    """
    from ..cameras import PinholeCamera

    folder = Path(folder)
    if folder.is_file():
        path, folder = folder, folder.parent
    else:
        path = folder / "poses_bounds.npy"
    arr = _load_array(path)
    n = arr.shape[0]
    mats = arr[:, :15].reshape(n, 3, 5)
    hwf = mats[:, :, 4]
    h, w = float(hwf[0, 0]), float(hwf[0, 1])
    if not ((hwf[:, 0] == h).all() and (hwf[:, 1] == w).all()):
        i = int(np.nonzero((hwf[:, 0] != h) | (hwf[:, 1] != w))[0][0])
        raise ValueError(f"{path}: row {i} stores image size {hwf[i, 0]:g}x{hwf[i, 1]:g} but row "
                         f"0 {h:g}x{w:g}; an LLFF scene has one image size")
    if h <= 0 or w <= 0 or h != int(h) or w != int(w):
        raise ValueError(f"{path}: stored image size must be positive integers, got {h}x{w}")
    if not (hwf[:, 2] > 0).all():
        i = int(np.nonzero(hwf[:, 2] <= 0)[0][0])
        raise ValueError(f"{path}: row {i} has focal length {hwf[i, 2]:g}, must be positive")
    bounds = arr[:, 15:17]
    bad = ~((bounds[:, 0] > 0) & (bounds[:, 0] <= bounds[:, 1]))
    if bad.any():
        i = int(np.nonzero(bad)[0][0])
        raise ValueError(f"{path}: row {i} has bounds near={bounds[i, 0]:g}, "
                         f"far={bounds[i, 1]:g}; need 0 < near <= far")

    image_folder = _image_folder(folder, factor, images)
    if image_folder is None:
        image_paths: list[Path] = []
        H, W = _scaled_size(path, h, w, factor)
    else:
        image_paths = [p.resolve() for p in llff_image_files(image_folder)]
        if len(image_paths) != n:
            raise ValueError(f"{path}: {n} poses but {len(image_paths)} images in "
                             f"{image_folder} (.png/.jpg/.jpeg); rows and images must match "
                             "one to one")
        sizes = [image_size(p) for p in image_paths]
        for p, s in zip(image_paths, sizes, strict=True):
            if s != sizes[0]:
                raise ValueError(f"{p}: image size {s[0]}x{s[1]} differs from "
                                 f"{image_paths[0].name}'s {sizes[0][0]}x{sizes[0][1]}; an LLFF "
                                 "scene has one image size")
        H, W = sizes[0]
        if abs(H - h * W / w) > 1.0 or abs(W - w * H / h) > 1.0:
            raise ValueError(f"{path}: images in {image_folder} are {H}x{W} (h x w), not a "
                             f"scaled copy of the stored {int(h)}x{int(w)} (aspect ratio "
                             f"{W / H:.4f} vs {w / h:.4f})")

    world_from_cam = torch.as_tensor(mats[:, :, :4], dtype=dtype)
    try:
        cam_from_world = llff_to_cam_from_world(world_from_cam)
    except ValueError:
        for i in range(n):  # find the offending row for the message
            try:
                llff_to_cam_from_world(world_from_cam[i])
            except ValueError as err:
                raise ValueError(f"{path}: row {i}: {err}") from None
        raise
    f = torch.as_tensor(hwf[:, 2], dtype=dtype)
    K = torch.zeros(n, 3, 3, dtype=dtype)
    K[:, 0, 0] = f * (W / w)
    K[:, 1, 1] = f * (H / h)
    K[:, 0, 2] = W / 2.0
    K[:, 1, 2] = H / 2.0
    K[:, 2, 2] = 1.0
    cameras = PinholeCamera(K=K, cam_from_world=cam_from_world, height=H, width=W,
                            **camera_kwargs)
    return LLFFScene(cameras, image_paths, torch.as_tensor(bounds, dtype=dtype).clone(), arr,
                     image_folder, path)


def write_llff(
    folder: str | Path,
    cameras,
    bounds: torch.Tensor | np.ndarray | Sequence[Sequence[float]],
    *,
    factor: int = 1,
) -> Path:
    """Write ``folder/poses_bounds.npy`` (float64) for a camera batch; images are not written.

    LLFF stores one focal length, square pixels and a centred principal point, at the
    full-resolution size: with ``factor`` the cameras are those of ``images_{factor}/`` and
    ``h, w, f`` are stored multiplied by ``factor``, so :func:`read_llff` with the same
    ``factor`` (and images of the cameras' size) gives the cameras back up to rounding of the
    matrix inverse.

    Args:
        folder: output folder (created if missing).
        cameras: :class:`~torchcam3d.cameras.PinholeCamera` with N cameras, no distortion,
            ``fx == fy`` and the principal point at the image centre (within 1e-9 relative).
        bounds: ``(N, 2)`` near and far depths, ``0 < near <= far``.
        factor: the cameras' downsampling factor relative to the stored size.

    Returns:
        The path written.

    Raises:
        ValueError: cameras LLFF cannot represent, or bounds of the wrong shape or order.
    """
    from ..cameras import PinholeCamera

    if not isinstance(cameras, PinholeCamera):
        raise TypeError(f"need a PinholeCamera, got {type(cameras).__name__}")
    if isinstance(factor, bool) or not isinstance(factor, int) or factor < 1:
        raise ValueError(f"factor must be a positive integer, got {factor!r}")
    if cameras.distortion is not None and bool((cameras.distortion != 0).any()):
        raise ValueError("LLFF poses_bounds.npy has no distortion; undistort the images first")
    K = cameras.K.detach().to(torch.float64)
    fx, fy, cx, cy = K[:, 0, 0], K[:, 1, 1], K[:, 0, 2], K[:, 1, 2]
    H, W = cameras.height, cameras.width
    tol = 1e-9
    if bool(((fx - fy).abs() > tol * fx).any()):
        raise ValueError("LLFF stores one focal length per image: the cameras have fx != fy")
    if bool(((cx - W / 2).abs() > tol * W).any() or ((cy - H / 2).abs() > tol * H).any()):
        raise ValueError("LLFF assumes the principal point at the image centre "
                         f"({W / 2}, {H / 2}); the cameras' differs")
    b = torch.as_tensor(np.asarray(bounds, dtype=np.float64))
    if tuple(b.shape) != (len(cameras), 2):
        raise ValueError(f"bounds must have shape ({len(cameras)}, 2), got {tuple(b.shape)}")
    if not bool((torch.isfinite(b).all() & (b[:, 0] > 0) & (b[:, 0] <= b[:, 1])).all()):
        raise ValueError("bounds must be finite with 0 < near <= far")
    pose = cam_from_world_to_llff(cameras.cam_from_world.detach().to(torch.float64))
    hwf = torch.stack((torch.full_like(fx, float(H * factor)),
                       torch.full_like(fx, float(W * factor)), fx * factor), dim=-1)
    mats = torch.cat((pose, hwf.unsqueeze(-1)), dim=-1)  # (N, 3, 5)
    arr = torch.cat((mats.reshape(len(cameras), 15), b), dim=-1).numpy()
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    out = folder / "poses_bounds.npy"
    np.save(out, arr)
    return out
