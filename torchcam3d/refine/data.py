"""Multi-view data for refinement: Blender/NeRF-synthetic folders read through :mod:`torchcam3d.io`.

A Blender folder holds ``transforms_<split>.json`` and the image files. The cameras come from
:func:`torchcam3d.io.read_transforms_json` (its checks, and the OpenGL-to-OpenCV axis flip of
:mod:`torchcam3d.cameras.conventions`); the images from :func:`torchcam3d.io.read_images`,
composited over the background (straight alpha, as in BARF).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch

from ..cameras.base import CameraBase

__all__ = ["MultiViewData", "load_blender", "resolve_data_path"]

_DATA_ROOT = Path(__file__).resolve().parent.parent / "data"


@dataclass
class MultiViewData:
    """Images and true cameras of a multi-view scene.

    Attributes:
        images: ``(N, 3, H, W)`` float images in [0, 1], composited over the background.
        cameras: the ``N`` true cameras (a camera module, OpenCV camera frame, intrinsics and
            distortion as the file gives them).
        names: per-view file stems.
    """

    images: torch.Tensor
    cameras: CameraBase
    names: list[str]

    @property
    def cam_from_world(self) -> torch.Tensor:
        """``(N, 4, 4)`` true world-to-camera transforms."""
        return self.cameras.cam_from_world.detach()

    @property
    def focal(self) -> float:
        """Focal length ``fx`` of the first view in pixels (the data's focal)."""
        return float(self.cameras.fx[0])

    @property
    def height(self) -> int:
        return self.cameras.height

    @property
    def width(self) -> int:
        return self.cameras.width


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
        premultiplied: the PNG colour is premultiplied by alpha; by default PNG's straight
            alpha (the bundled lego PNGs are straight: their edge colours exceed alpha).
        dtype: dtype of images and cameras.

    Returns:
        :class:`MultiViewData`.

    Raises:
        FileNotFoundError: no such folder or transforms file, or a missing image.
        ValueError: a malformed transforms file (naming the file and key) or unreadable images.
    """
    from ..io import read_images, read_transforms_json

    folder = resolve_data_path(folder)
    meta_path = folder / f"transforms_{split}.json"
    if not meta_path.is_file():
        raise FileNotFoundError(f"{meta_path} does not exist")
    scene = read_transforms_json(meta_path, dtype=torch.float64)
    images = read_images(scene.image_paths, background=background, premultiplied=premultiplied,
                         dtype=dtype)
    h, w = images.shape[-2:]
    if (h, w) != (scene.cameras.height, scene.cameras.width):
        raise ValueError(f"{meta_path}: images are {h}x{w}, the file says "
                         f"{scene.cameras.height}x{scene.cameras.width}")
    cameras = scene.cameras.to(dtype)
    names = [Path(f["file_path"]).stem for f in scene.frames]
    return MultiViewData(images, cameras, names)
