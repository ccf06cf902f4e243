"""Multi-view data for refinement, read through :mod:`torchcam3d.io`.

Two kinds of scene folder: a Blender / NeRF-synthetic folder of ``transforms_<split>.json``
files (:func:`load_blender`: the cameras from :func:`torchcam3d.io.read_transforms_json`, the
images composited over the background with straight alpha, as in BARF), and any captured scene
:func:`torchcam3d.io.load_scene` reads (:func:`load_multiview`: a ``transforms.json``, an LLFF
``poses_bounds.npy`` folder or a COLMAP model; real images without alpha, the file's
intrinsics and distortion, the depth bounds where the format has them). Every axis flip
happens in :mod:`torchcam3d.cameras.conventions`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import torch

from ..cameras.base import CameraBase

__all__ = ["MultiViewData", "load_blender", "load_multiview", "resolve_data_path",
           "with_distortion"]

_DATA_ROOT = Path(__file__).resolve().parent.parent / "data"


@dataclass
class MultiViewData:
    """Images and true cameras of a multi-view scene.

    Attributes:
        images: ``(N, 3, H, W)`` float images in [0, 1], composited over the background.
        cameras: the ``N`` true cameras (a camera module, OpenCV camera frame, intrinsics and
            distortion as the file gives them).
        names: per-view file stems.
        bounds: ``(N, 2)`` near and far depth of the scene content per view, or None.
        image_paths: the image files, or None.
        world_from_file: ``(scale, R (3, 3), t (3,))``: the similarity ``X = scale (R X_file +
            t)`` from the file's world to the run's (``DataConfig.rescale``; the identity when
            the world is the file's).
    """

    images: torch.Tensor
    cameras: CameraBase
    names: list[str]
    bounds: torch.Tensor | None = None
    image_paths: list[Path] | None = None
    world_from_file: tuple[float, torch.Tensor, torch.Tensor] | None = None

    def to_file_frame(self, cam_from_world: torch.Tensor) -> torch.Tensor:
        """``(N, 4, 4)`` cameras of the run's world expressed in the file's world (metric
        units of the file): the inverse of :attr:`world_from_file`."""
        if self.world_from_file is None:
            return cam_from_world
        s, A, b = self.world_from_file
        T = cam_from_world.detach().clone()
        A, b = A.to(T), b.to(T)
        R, t = T[..., :3, :3], T[..., :3, 3]
        T[..., :3, 3] = (R @ b) + t / s
        T[..., :3, :3] = R @ A
        return T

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


def with_distortion(data: MultiViewData, coefficients: Sequence[float]) -> MultiViewData:
    """``data`` with the lens distortion of each of its ``N`` views set to ``coefficients``
    (``D`` floats, shared by the views: the ``(N, D)`` distortion of the cameras, which keep
    their intrinsics and ``cam_from_world`` poses; the camera model's own coefficients:
    Brown-Conrady ``k1 k2 p1 p2 [k3 [k4 k5 k6]]`` for a
    :class:`~torchcam3d.cameras.PinholeCamera`, Kannala-Brandt ``k1..k4`` for a
    :class:`~torchcam3d.cameras.FisheyeCamera`), replacing what the files gave
    (``DataConfig.distortion``).

    Raises:
        ValueError: a camera model without distortion, or (``ShapeError``) a number of
            coefficients the model does not take: the camera constructor's checks.

    Examples:
        >>> from torchcam3d.cameras import PinholeCamera
        >>> cams = PinholeCamera(K=torch.tensor([[50.0, 0, 32], [0, 50, 24], [0, 0, 1]]),
        ...                      cam_from_world=torch.eye(4).expand(2, 4, 4), height=48, width=64)
        >>> data = MultiViewData(torch.zeros(2, 3, 48, 64), cams, ["a", "b"])
        >>> with_distortion(data, [0.02, 0.0, 0.0, 0.0]).cameras.distortion.tolist()
        [[0.019999999552965164, 0.0, 0.0, 0.0], [0.019999999552965164, 0.0, 0.0, 0.0]]
    """
    cams = data.cameras
    dist = torch.tensor([float(v) for v in coefficients], dtype=cams.K.dtype,
                        device=cams.K.device).expand(len(cams), -1).clone()
    return dataclasses.replace(data, cameras=cams._like(cams.K.detach(),
                                                        cams.cam_from_world.detach(), dist))


def resolve_data_path(name: str | Path) -> Path:
    """A bundled scene name (``lego_100``, ``lego_200``, ``llff_fern``) or a path -> path."""
    path = Path(name)
    if path.exists():
        return path
    bundled = _DATA_ROOT / str(name)
    if bundled.is_dir():
        return bundled
    bundled_names = sorted(p.name for p in _DATA_ROOT.iterdir() if p.is_dir())
    raise FileNotFoundError(f"no scene {name!r} (neither a file or folder nor one of the "
                            f"bundled scenes {bundled_names})")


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
    return MultiViewData(images, cameras, names, image_paths=list(scene.image_paths))


def load_multiview(data: str | Path, split: str = "train", *, factor: int = 1,
                   background: float = 1.0, dtype: torch.dtype = torch.float32) -> MultiViewData:
    """Read a scene for refinement: a Blender folder, or anything
    :func:`torchcam3d.io.load_scene` reads.

    Args:
        data: a folder, a file, or a bundled scene name (:func:`resolve_data_path`).
        split: the ``transforms_<split>.json`` of a Blender folder (other scenes have one set
            of views).
        factor: image downsampling factor of LLFF / COLMAP folders (``images_<factor>``).
        background: grey level behind transparent pixels.
        dtype: dtype of images and cameras.

    Raises:
        FileNotFoundError: no such scene, or missing images.
        ValueError: malformed files, or views of several image sizes or camera models (a
            refinement trains one camera batch).
    """
    from ..io import load_scene

    path = resolve_data_path(data)
    if path.is_dir() and (path / f"transforms_{split}.json").is_file():
        if factor != 1:
            raise ValueError(f"{path}: factor={factor} does not apply to a Blender folder")
        return load_blender(path, split, background, dtype=dtype)
    scene = load_scene(path, factor=None if factor == 1 else factor, background=background,
                       dtype=torch.float64, image_dtype=dtype)
    if len(scene.groups) != 1:
        raise ValueError(f"{path}: the views have {len(scene.groups)} image sizes or camera "
                         "models; a refinement trains one camera batch (pick views of one size)")
    cameras = scene.cameras.to(dtype)
    return MultiViewData(scene.images, cameras, [p.stem for p in scene.image_paths],
                         None if scene.bounds is None else scene.bounds.to(dtype),
                         list(scene.image_paths))
