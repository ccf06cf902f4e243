"""Multi-view data for refinement: Blender/NeRF-synthetic folders and pinhole rays.

A Blender folder holds ``transforms_<split>.json`` (``camera_angle_x`` and, per frame, a
``file_path`` and an OpenGL ``transform_matrix``: world-from-camera, camera looking along
``-z`` with ``+y`` up) and the RGBA PNG files. Images are composited over the background
(straight alpha, ``rgb * alpha + background * (1 - alpha)``, as in BARF); cameras are
converted to torchcam3d's OpenCV frame by flipping the camera's y and z axes
(``world_from_cam_cv = world_from_cam_gl @ diag(1, -1, -1, 1)``).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from .._checks import check_shape
from ..lie import se3_inverse

__all__ = ["MultiViewData", "load_blender", "resolve_data_path", "pixel_rays", "intrinsics"]

_DATA_ROOT = Path(__file__).resolve().parent.parent / "data"


@dataclass
class MultiViewData:
    """Images and true cameras of a multi-view scene.

    Attributes:
        images: ``(N, 3, H, W)`` float images in [0, 1], composited over the background.
        cam_from_world: ``(N, 4, 4)`` true world-to-camera transforms (OpenCV camera frame).
        focal: focal length in pixels (square pixels).
        height, width: image size.
        names: per-view file stems.
    """

    images: torch.Tensor
    cam_from_world: torch.Tensor
    focal: float
    height: int
    width: int
    names: list[str]


def resolve_data_path(name: str | Path) -> Path:
    """A bundled scene name (``lego_100``, ``lego_200``) or a folder path -> folder path."""
    path = Path(name)
    if path.is_dir():
        return path
    bundled = _DATA_ROOT / str(name)
    if bundled.is_dir():
        return bundled
    raise FileNotFoundError(f"no Blender scene folder {name!r} (neither a folder nor one of the "
                            f"bundled scenes in {_DATA_ROOT})")


def load_blender(folder: str | Path, split: str = "train", background: float = 1.0,
                 premultiplied: bool = False, dtype: torch.dtype = torch.float32) -> MultiViewData:
    """Read a Blender/NeRF-synthetic folder.

    Args:
        folder: folder (or bundled name) holding ``transforms_<split>.json``.
        split: which transforms file.
        background: grey level composited behind transparent pixels (BARF: white, 1).
        premultiplied: the PNG colour is premultiplied by alpha (``rgb + background *
            (1 - alpha)``); by default PNG's straight alpha, ``rgb * alpha + background *
            (1 - alpha)`` (the bundled lego PNGs are straight: their edge colours exceed alpha).
        dtype: dtype of images and cameras.

    Returns:
        :class:`MultiViewData`.
    """
    from PIL import Image

    folder = resolve_data_path(folder)
    meta_path = folder / f"transforms_{split}.json"
    if not meta_path.is_file():
        raise FileNotFoundError(f"{meta_path} does not exist")
    meta = json.loads(meta_path.read_text())
    images, world_from_cam, names = [], [], []
    for frame in meta["frames"]:
        file = folder / frame["file_path"]
        if file.suffix == "":
            file = file.with_suffix(".png")
        rgba = np.asarray(Image.open(file).convert("RGBA"), dtype=np.float64) / 255.0
        rgb, alpha = rgba[..., :3], rgba[..., 3:]
        rgb = rgb + background * (1 - alpha) if premultiplied else \
            rgb * alpha + background * (1 - alpha)
        images.append(torch.from_numpy(rgb).permute(2, 0, 1))
        world_from_cam.append(torch.tensor(frame["transform_matrix"], dtype=torch.float64))
        names.append(Path(frame["file_path"]).stem)
    images_t = torch.stack(images).clamp(0, 1).to(dtype)
    gl_to_cv = torch.diag(torch.tensor([1.0, -1.0, -1.0, 1.0], dtype=torch.float64))
    cam_from_world = se3_inverse(torch.stack(world_from_cam) @ gl_to_cv).to(dtype)
    height, width = images_t.shape[-2:]
    focal = 0.5 * width / math.tan(0.5 * float(meta["camera_angle_x"]))
    return MultiViewData(images_t, cam_from_world, focal, height, width, names)


def intrinsics(focal: torch.Tensor | float, height: int, width: int,
               like: torch.Tensor) -> torch.Tensor:
    """``(3, 3)`` pinhole K with the principal point at the image centre (corner convention)."""
    f = torch.as_tensor(focal, dtype=like.dtype, device=like.device)
    zero, one = torch.zeros_like(f), torch.ones_like(f)
    return torch.stack((
        torch.stack((f, zero, zero + width / 2)),
        torch.stack((zero, f, zero + height / 2)),
        torch.stack((zero, zero, one)),
    ))


def pixel_rays(cam_from_world: torch.Tensor, K: torch.Tensor,
               pixels: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """World-frame rays through pixels, differentiable w.r.t. cameras and intrinsics.

    Args:
        cam_from_world: ``(..., 4, 4)`` one camera per ray (broadcast against ``pixels``).
        K: ``(3, 3)`` or ``(..., 3, 3)`` intrinsics.
        pixels: ``(..., 2)`` pixel coordinates ``(u, v)`` (top-left-corner origin).

    Returns:
        ``origins (..., 3)`` camera centres and ``directions (..., 3)`` unit vectors.

    Example:
        >>> K = torch.tensor([[10.0, 0, 5], [0, 10, 5], [0, 0, 1]])
        >>> o, d = pixel_rays(torch.eye(4), K, torch.tensor([5.0, 5.0]))
        >>> d
        tensor([0., 0., 1.])
    """
    check_shape(cam_from_world, ("...", 4, 4), "cam_from_world")
    check_shape(pixels, ("...", 2), "pixels")
    fx, fy, cx, cy = K[..., 0, 0], K[..., 1, 1], K[..., 0, 2], K[..., 1, 2]
    x = (pixels[..., 0] - cx) / fx
    y = (pixels[..., 1] - cy) / fy
    dirs_cam = torch.stack((x, y, torch.ones_like(x)), dim=-1)
    R, t = cam_from_world[..., :3, :3], cam_from_world[..., :3, 3]
    dirs = (R.transpose(-1, -2) @ dirs_cam.unsqueeze(-1)).squeeze(-1)
    origins = -(R.transpose(-1, -2) @ t.unsqueeze(-1)).squeeze(-1)
    return origins.expand_as(dirs), torch.nn.functional.normalize(dirs, dim=-1)
