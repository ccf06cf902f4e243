"""One entry point for captured scenes: :func:`load_scene` recognises the folder and reads it.

Four kinds of folder are recognised, in this order when a folder holds several:

* ``transforms``: a NeRF / nerfstudio / instant-ngp ``transforms.json`` (or
  ``transforms_{split}.json``), read by :func:`~torchcam3d.io.read_transforms_json`;
* ``llff``: an LLFF folder with ``poses_bounds.npy``, read by :func:`~torchcam3d.io.read_llff`
  (it has depth bounds);
* ``colmap``: a COLMAP model, binary or text, in the folder itself, in ``sparse/0``,
  ``sparse`` or ``colmap/sparse/0``, read by :func:`~torchcam3d.io.read_colmap_model` (it has
  sparse points; the depth bounds are computed from them as LLFF does). The images are in
  ``images/`` beside ``sparse`` (or ``images_{factor}/``).

The result is a :class:`Scene`: the image files, the cameras as camera modules (with
distortion), grouped by image size and model because a camera batch holds one image size, the
images themselves (optional), the sparse points and the depth bounds where the format has
them, and the reader's own result in ``source``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch

__all__ = ["Scene", "SceneGroup", "load_scene", "scene_kind"]

SceneKind = Literal["transforms", "llff", "colmap"]
_COLMAP_PLACES = (".", "sparse/0", "sparse", "colmap/sparse/0")


@dataclass
class SceneGroup:
    """Views that share one image size and camera model.

    Attributes:
        indices: the views' positions in :attr:`Scene.image_paths` (ascending).
        cameras: one camera batch over those views.
        images: ``(len(indices), 3, H, W)`` float images, or None when not loaded.
    """

    indices: list[int]
    cameras: Any
    images: torch.Tensor | None = None


@dataclass
class Scene:
    """A captured scene read by :func:`load_scene`.

    Attributes:
        kind: ``"transforms"``, ``"llff"`` or ``"colmap"``.
        path: the file or folder the cameras came from.
        image_paths: one image file per view, in the scene's order.
        groups: the views grouped by image size and camera model (usually one group).
        points_world: ``(P, 3)`` sparse points (COLMAP), or None.
        point_colors: ``(P, 3)`` uint8 colours of ``points_world``, or None.
        bounds: ``(N, 2)`` near and far depth of the scene content per view (LLFF's bounds,
            or computed from COLMAP's points), or None.
        source: the reader's result (:class:`~torchcam3d.io.TransformsJson`,
            :class:`~torchcam3d.io.llff.LLFFScene` or :class:`~torchcam3d.io.ColmapModel`).
    """

    kind: str
    path: Path
    image_paths: list[Path]
    groups: list[SceneGroup]
    points_world: torch.Tensor | None = None
    point_colors: torch.Tensor | None = None
    bounds: torch.Tensor | None = None
    source: Any = field(default=None, repr=False)

    def __len__(self) -> int:
        return len(self.image_paths)

    def _single(self) -> SceneGroup:
        if len(self.groups) != 1:
            sizes = ", ".join(f"{len(g.indices)} views of {g.cameras.height}x{g.cameras.width} "
                              f"({type(g.cameras).__name__})" for g in self.groups)
            raise ValueError(f"{self.path}: the views need {len(self.groups)} camera batches "
                             f"({sizes}); use scene.groups")
        return self.groups[0]

    @property
    def cameras(self):
        """The camera batch of all views (when they share one image size and camera model)."""
        return self._single().cameras

    @property
    def images(self) -> torch.Tensor:
        """``(N, 3, H, W)`` images of all views (when loaded, and of one size)."""
        group = self._single()
        if group.images is None:
            raise ValueError("the images were not loaded; call load_scene(..., images=True)")
        return group.images


def _colmap_folder(folder: Path) -> Path | None:
    for place in _COLMAP_PLACES:
        candidate = folder / place
        if any((candidate / f"cameras.{ext}").is_file() and (candidate / f"images.{ext}").is_file()
               for ext in ("bin", "txt")):
            return candidate.resolve()
    return None


def scene_kind(path: str | Path, split: str | None = None) -> SceneKind:
    """Which kind of scene :func:`load_scene` would read at ``path``.

    Raises:
        FileNotFoundError: nothing at ``path``, or a folder of no recognised kind (the message
            lists what was looked for).
    """
    path = Path(path)
    if path.is_file():
        if path.suffix == ".json":
            return "transforms"
        if path.name.endswith(".npy"):
            return "llff"
        raise FileNotFoundError(f"{path}: not a transforms .json or a poses_bounds.npy file")
    if not path.is_dir():
        raise FileNotFoundError(f"no file or folder {path}")
    name = f"transforms_{split}.json" if split else "transforms.json"
    if (path / name).is_file():
        return "transforms"
    if (path / "poses_bounds.npy").is_file():
        return "llff"
    if _colmap_folder(path) is not None:
        return "colmap"
    raise FileNotFoundError(
        f"{path}: no {name}, no poses_bounds.npy and no COLMAP model (cameras and images .bin "
        f"or .txt in {', '.join(_COLMAP_PLACES)})")


def _read_group_images(scene: Scene, background: float, dtype: torch.dtype) -> None:
    from .images import read_images

    for group in scene.groups:
        paths = [scene.image_paths[i] for i in group.indices]
        images = read_images(paths, background=background, dtype=dtype)
        H, W = images.shape[-2:]
        if (H, W) != (group.cameras.height, group.cameras.width):
            raise ValueError(f"{paths[0]}: image is {H}x{W} but its camera is "
                             f"{group.cameras.height}x{group.cameras.width}; pass the factor= "
                             "whose images the cameras describe")
        group.images = images


def _colmap_bounds(model, camera_order: list[tuple[int, int]]) -> torch.Tensor | None:
    """Per view, the 0.1 and 99.9 percentiles of the depths of its points (LLFF's recipe)."""
    if model.points is None or len(model.points) == 0:
        return None
    row = {pid: j for j, pid in enumerate(model.points.point3d_ids.tolist())}
    X = model.points.points_world
    out = torch.full((len(camera_order), 2), float("nan"), dtype=torch.float64)
    for v, (camera_id, k) in enumerate(camera_order):
        im = model.images[model.image_ids[camera_id][k]]
        ids = im.point3d_ids[im.point3d_ids >= 0].tolist()
        if not ids:
            continue
        T = model.cameras[camera_id].cam_from_world[k].detach().to(torch.float64)
        z = (X[[row[i] for i in ids]] @ T[2, :3] + T[2, 3]).numpy()
        z = z[z > 0]
        if len(z):
            out[v] = torch.tensor(np.percentile(z, [0.1, 99.9]))
    return out


def _load_colmap(path: Path, factor: int | None, image_folder: str | Path | None,
                 dtype: torch.dtype, camera_kwargs: dict) -> Scene:
    from .colmap import read_colmap_model

    model_dir = _colmap_folder(path) if path.is_dir() else None
    if model_dir is None:
        raise FileNotFoundError(f"{path}: no COLMAP model")
    model = read_colmap_model(model_dir, dtype=dtype)
    root = path.resolve()
    folder_name = "images" if factor in (None, 1) else f"images_{factor}"
    images_dir = Path(image_folder) if image_folder is not None else root / folder_name
    if image_folder is not None and not images_dir.is_absolute():
        images_dir = root / images_dir
    # One view per registered image whose camera has a module, in ascending image id. Views
    # of COLMAP cameras that can share one batch (class, image size, distortion size) go into
    # one group, unless the intrinsics are to be shared, which holds per COLMAP camera only.
    order = sorted((image_id, camera_id, k) for camera_id, ids in model.image_ids.items()
                   for k, image_id in enumerate(ids))
    image_paths = [images_dir / model.images[image_id].name for image_id, _, _ in order]
    per_camera = {cid: cams if factor in (None, 1) else cams.downscaled(factor)
                  for cid, cams in model.cameras.items()}
    shared = bool(camera_kwargs.get("shared_intrinsics", False))
    buckets: dict[tuple, list[int]] = {}
    for v, (_, camera_id, _) in enumerate(order):
        c = per_camera[camera_id]
        key = (camera_id,) if shared else (type(c), c.height, c.width,
                                           None if c.distortion is None else c.distortion.shape[-1])
        buckets.setdefault(key, []).append(v)
    groups = []
    for views in buckets.values():
        parts = [per_camera[order[v][1]][order[v][2]] for v in views]
        first = parts[0]
        dist = None if first.distortion is None else torch.cat([c.distortion for c in parts])
        cams = type(first)(K=torch.cat([c.K for c in parts]),
                           cam_from_world=torch.cat([c.cam_from_world for c in parts]),
                           height=first.height, width=first.width, distortion=dist,
                           **camera_kwargs)
        groups.append(SceneGroup(views, cams))
    bounds = _colmap_bounds(model, [(cid, k) for _, cid, k in order])
    points = model.points
    return Scene("colmap", model_dir, image_paths, groups,
                 None if points is None else points.points_world.to(dtype),
                 None if points is None else points.colors, bounds, model)


def load_scene(
    path: str | Path,
    *,
    kind: SceneKind | None = None,
    images: bool = True,
    factor: int | None = None,
    split: str | None = None,
    image_folder: str | Path | None = None,
    background: float = 1.0,
    dtype: torch.dtype = torch.float64,
    image_dtype: torch.dtype = torch.float32,
    **camera_kwargs: Any,
) -> Scene:
    """Read a captured scene: NeRF / nerfstudio / instant-ngp, LLFF or COLMAP.

    Args:
        path: the scene folder (or a ``transforms.json`` / ``poses_bounds.npy`` file).
        kind: force one reader; None recognises the folder (:func:`scene_kind`).
        images: also read the images (``(n, 3, H, W)`` per group, in ``[0, 1]``).
        factor: downsampling factor of the images to use (LLFF's and nerfstudio's
            ``images_{factor}`` folders); the cameras are scaled to match. Not for
            ``transforms`` scenes, whose json names its image files.
        split: ``"train"``, ``"test"``... for folders of ``transforms_{split}.json``.
        image_folder: the COLMAP images' folder when it is not ``images/`` beside ``sparse``.
        background: grey level composited behind transparent pixels.
        dtype: floating dtype of the cameras, points and bounds.
        image_dtype: floating dtype of the images.
        **camera_kwargs: forwarded to the camera constructors (``learn_pose=True``, ...).

    Returns:
        :class:`Scene`.

    Raises:
        FileNotFoundError: nothing recognisable at ``path``, or a missing image.
        ValueError: from the format's reader (naming the file and line or key), or images whose
            size is not their camera's.

    Examples:
        >>> import torchcam3d
        >>> from importlib.resources import files
        >>> fern = load_scene(files("torchcam3d") / "data" / "llff_fern", factor=16)
        >>> fern.kind, len(fern), tuple(fern.images.shape), tuple(fern.bounds.shape)
        ('llff', 20, (20, 3, 189, 252), (20, 2))
    """
    path = Path(path)
    kind = kind or scene_kind(path, split)
    if kind == "transforms":
        from .blender import read_transforms_json

        if factor not in (None, 1):
            raise ValueError("factor= does not apply to transforms.json scenes (the json names "
                             "its image files)")
        tj = read_transforms_json(path, split=split, dtype=dtype, **camera_kwargs)
        groups = [SceneGroup(list(idx), cams) for idx, cams in tj.camera_groups]
        scene = Scene("transforms", tj.path, list(tj.image_paths), groups, source=tj)
    elif kind == "llff":
        from .llff import read_llff

        folder = path.parent if path.is_file() else path
        ll = read_llff(folder, factor=factor, dtype=dtype, **camera_kwargs)
        scene = Scene("llff", ll.path, list(ll.image_paths),
                      [SceneGroup(list(range(len(ll.image_paths))), ll.cameras)],
                      bounds=ll.bounds, source=ll)
    elif kind == "colmap":
        scene = _load_colmap(path, factor, image_folder, dtype, camera_kwargs)
    else:
        raise ValueError(f"kind must be 'transforms', 'llff' or 'colmap', got {kind!r}")
    if images:
        missing = [p for p in scene.image_paths if not p.is_file()]
        if missing:
            raise FileNotFoundError(f"{len(missing)} of the scene's {len(scene)} images are "
                                    f"missing, the first {missing[0]}")
        _read_group_images(scene, background, image_dtype)
    return scene
