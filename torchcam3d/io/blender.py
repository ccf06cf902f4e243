"""Blender / NeRF / nerfstudio ``transforms.json`` files.

A ``transforms.json`` holds, per frame, a ``file_path`` and a ``transform_matrix``: the
camera-to-world 4x4 of a Blender/OpenGL camera (looks along -z, +y up). Intrinsics are either
NeRF's ``camera_angle_x`` (horizontal field of view, square pixels, centred principal point) or
nerfstudio's ``fl_x``, ``fl_y``, ``cx``, ``cy``, ``w``, ``h`` with optional distortion ``k1``,
``k2``, ``k3``, ``p1``, ``p2`` (``camera_model`` ``"OPENCV"``) or ``k1..k4``
(``"OPENCV_FISHEYE"``); each may be given at the top level or per frame. nerfstudio's ``cx``,
``cy`` use the pixel-corner convention of torchcam3d, so they are taken as they are; the
axis flip happens in :mod:`torchcam3d.cameras.conventions`.

Files are parsed with :mod:`json` (nothing is evaluated). Malformed files raise
``ValueError`` naming the file and the offending key (``frames[3].transform_matrix``), or the
line for JSON syntax errors.
"""

from __future__ import annotations

import json
import math
import os
import struct
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from ..cameras.conventions import blender_to_cam_from_world, cam_from_world_to_blender
from ..cameras.conventions import fov_from_focal as _fov_from_focal

__all__ = ["TransformsJson", "read_transforms_json", "write_transforms_json", "image_size"]

_PERSPECTIVE = ("k1", "k2", "p1", "p2", "k3")
_FISHEYE = ("k1", "k2", "k3", "k4")
_INTRINSIC_KEYS = ("fl_x", "fl_y", "cx", "cy", "w", "h", "camera_angle_x", "camera_angle_y",
                   "k1", "k2", "k3", "k4", "p1", "p2", "camera_model")


@dataclass
class TransformsJson:
    """Result of :func:`read_transforms_json`.

    Attributes:
        cameras: :class:`PinholeCamera` (or :class:`FisheyeCamera` for ``OPENCV_FISHEYE``),
            one camera per frame, in file order.
        image_paths: image file of each frame, resolved against the json's folder (``.png``
            appended when ``file_path`` has no suffix, as in the NeRF synthetic data).
        frames: the raw frame dicts.
        meta: the top-level entries other than ``frames``.
        path: the json file read.
    """

    cameras: Any
    image_paths: list[Path]
    frames: list[dict]
    meta: dict = field(default_factory=dict)
    path: Path | None = None


def image_size(path: str | Path) -> tuple[int, int]:
    """``(height, width)`` of an image file, from the PNG header (stdlib) or via PIL.

    Raises:
        ValueError: if the file is not a PNG and PIL is not installed or cannot read it.
    """
    path = Path(path)
    with open(path, "rb") as f:
        head = f.read(24)
    if head[:8] == b"\x89PNG\r\n\x1a\n" and head[12:16] == b"IHDR":
        width, height = struct.unpack(">II", head[16:24])
        return int(height), int(width)
    try:
        from PIL import Image
    except ImportError:  # pragma: no cover - PIL ships with matplotlib
        raise ValueError(f"{path}: not a PNG and PIL is not installed; pass height= and width=") \
            from None
    try:
        with Image.open(path) as im:
            width, height = im.size
    except OSError as err:
        raise ValueError(f"{path}: cannot read the image size ({err}); pass height= and width=") \
            from None
    return int(height), int(width)


def _number(value: Any, where: str, positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f"{where} must be a finite number, got {value!r}")
    if positive and value <= 0:
        raise ValueError(f"{where} must be positive, got {value!r}")
    return float(value)


def _size(value: Any, where: str) -> int:
    v = _number(value, where, positive=True)
    if v != int(v):
        raise ValueError(f"{where} must be an integer, got {value!r}")
    return int(v)


def _matrix(value: Any, where: str) -> list[list[float]]:
    if not (isinstance(value, list) and len(value) in (3, 4)
            and all(isinstance(r, list) and len(r) == 4 for r in value)):
        raise ValueError(f"{where} must be a 4 x 4 (or 3 x 4) list of numbers")
    rows = [[_number(v, f"{where}[{i}][{j}]") for j, v in enumerate(r)]
            for i, r in enumerate(value)]
    return rows if len(rows) == 4 else rows + [[0.0, 0.0, 0.0, 1.0]]


def _resolve_path(path: Path, split: str | None) -> Path:
    if path.is_dir():
        return path / (f"transforms_{split}.json" if split else "transforms.json")
    if split is not None:
        raise ValueError(f"split={split!r} needs a folder holding transforms_{split}.json, got the "
                         f"file {path}")
    return path


def _intrinsics(
    entries: dict, where: str, height: int, width: int
) -> tuple[list[float], str, list[float]]:
    """``([fx, fy, cx, cy], camera_model, distortion)`` of one frame (top level merged in)."""
    if "fl_x" in entries:
        fx = _number(entries["fl_x"], f"{where}fl_x", positive=True)
    elif "camera_angle_x" in entries:
        angle = _number(entries["camera_angle_x"], f"{where}camera_angle_x", positive=True)
        if angle >= math.pi:
            raise ValueError(f"{where}camera_angle_x must be below pi radians, got {angle}")
        fx = 0.5 * width / math.tan(0.5 * angle)
    else:
        raise ValueError(f"{where}: missing key 'camera_angle_x' (or nerfstudio's 'fl_x')")
    if "fl_y" in entries:
        fy = _number(entries["fl_y"], f"{where}fl_y", positive=True)
    elif "camera_angle_y" in entries:
        angle = _number(entries["camera_angle_y"], f"{where}camera_angle_y", positive=True)
        fy = 0.5 * height / math.tan(0.5 * angle)
    else:
        fy = fx
    cx = _number(entries.get("cx", width / 2.0), f"{where}cx")
    cy = _number(entries.get("cy", height / 2.0), f"{where}cy")
    model = entries.get("camera_model", "OPENCV")
    if model not in ("OPENCV", "PINHOLE", "OPENCV_FISHEYE"):
        raise ValueError(f"{where}camera_model {model!r} is not supported (OPENCV, PINHOLE, "
                         "OPENCV_FISHEYE)")
    names = _FISHEYE if model == "OPENCV_FISHEYE" else _PERSPECTIVE
    if model != "OPENCV_FISHEYE" and entries.get("k4", 0) != 0:
        raise ValueError(f"{where}k4: nerfstudio's r^8 term of a perspective camera is not a "
                         "Brown-Conrady coefficient and is not supported")
    dist = [_number(entries.get(k, 0.0), f"{where}{k}") for k in names]
    return [fx, fy, cx, cy], model, dist


def _frame_size(entries: dict, where: str) -> tuple[int | None, int | None]:
    h = _size(entries["h"], f"{where}h") if "h" in entries else None
    w = _size(entries["w"], f"{where}w") if "w" in entries else None
    return h, w


def _check_size(found: tuple, given: tuple, where: str) -> None:
    for name, a, b in zip(("height", "width"), found, given, strict=True):
        if a is not None and b is not None and a != b:
            raise ValueError(f"{where}: {name} {a} differs from {name}={b}; a camera batch "
                             "shares one image size")


def read_transforms_json(
    path: str | Path,
    *,
    split: str | None = None,
    height: int | None = None,
    width: int | None = None,
    dtype: torch.dtype = torch.float64,
    **camera_kwargs: Any,
) -> TransformsJson:
    """Read a NeRF / nerfstudio ``transforms.json`` into a camera batch.

    Args:
        path: the json file, or a folder holding ``transforms_{split}.json`` (or
            ``transforms.json`` when ``split`` is None).
        split: ``"train"``, ``"val"``, ``"test"``... with a folder ``path``.
        height, width: image size; default from the json's ``h``/``w``, else from the first
            frame's image file header. Must agree with the json when both are present.
        dtype: floating dtype of the cameras (float64 keeps the file's numbers exactly).
        **camera_kwargs: forwarded to the camera constructor (``learn_pose=True``, ...).

    Returns:
        :class:`TransformsJson` with ``.cameras``, ``.image_paths``, ``.frames``, ``.meta``.

    Raises:
        ValueError: naming the file and key for invalid JSON, a missing ``frames`` /
            ``transform_matrix`` / ``file_path`` / ``camera_angle_x``, non-numeric values,
            non-rigid poses, or frames with different image sizes or camera models.

    Example:
        >>> import json, tempfile, pathlib
        >>> path = pathlib.Path(tempfile.mkdtemp()) / "transforms.json"
        >>> eye = [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 4], [0, 0, 0, 1]]
        >>> _ = path.write_text(json.dumps({"camera_angle_x": 1.0, "w": 64, "h": 48,
        ...     "frames": [{"file_path": "./train/r_0", "transform_matrix": eye}]}))
        >>> scene = read_transforms_json(path)
        >>> len(scene.cameras), scene.cameras.height, float(scene.cameras.centers[0, 2])
        (1, 48, 4.0)
        >>> scene.image_paths[0].name
        'r_0.png'
    """
    from ..cameras import FisheyeCamera, PinholeCamera

    path = _resolve_path(Path(path), split)
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as err:
        raise ValueError(f"{path}:{err.lineno}: invalid JSON: {err.msg}") from None
    if not isinstance(doc, dict):
        raise ValueError(f"{path}: top level must be a JSON object")
    frames = doc.get("frames")
    if not isinstance(frames, list) or not frames:
        raise ValueError(f"{path}: missing key 'frames' (a non-empty list)")
    top = {k: v for k, v in doc.items() if k in _INTRINSIC_KEYS}
    size = (height, width)
    image_paths, poses, merged = [], [], []
    for i, frame in enumerate(frames):
        where = f"{path}: frames[{i}]."
        if not isinstance(frame, dict):
            raise ValueError(f"{path}: frames[{i}] must be an object")
        for key in ("file_path", "transform_matrix"):
            if key not in frame:
                raise ValueError(f"{where[:-1]}: missing key {key!r}")
        if not isinstance(frame["file_path"], str) or not frame["file_path"]:
            raise ValueError(f"{where}file_path must be a non-empty string")
        p = path.parent / frame["file_path"]
        image_paths.append((p if p.suffix else p.with_suffix(".png")).resolve())
        poses.append(_matrix(frame["transform_matrix"], f"{where}transform_matrix"))
        entries = {**top, **{k: v for k, v in frame.items() if k in _INTRINSIC_KEYS}}
        found = _frame_size(entries, where)
        _check_size(found, size, where[:-1])
        size = tuple(a if a is not None else b for a, b in zip(size, found, strict=True))
        merged.append(entries)
    if size[0] is None or size[1] is None:
        if not image_paths[0].is_file():
            raise ValueError(f"{path}: no 'w'/'h' keys, no height=/width= and no image "
                             f"{image_paths[0]} to read the size from")
        from_file = image_size(image_paths[0])
        size = tuple(a if a is not None else b for a, b in zip(size, from_file, strict=True))
    H, W = int(size[0]), int(size[1])
    intr = [_intrinsics(e, f"{path}: frames[{i}].", H, W) for i, e in enumerate(merged)]
    models = {m == "OPENCV_FISHEYE" for _, m, _ in intr}
    if len(models) > 1:
        raise ValueError(f"{path}: frames mix fisheye and perspective camera_model values")
    fisheye = models.pop()
    world_from_cam = torch.tensor(poses, dtype=dtype)
    try:
        cam_from_world = blender_to_cam_from_world(world_from_cam)
    except ValueError:
        for i in range(len(frames)):  # find the offending frame for the message
            try:
                blender_to_cam_from_world(world_from_cam[i])
            except ValueError as err:
                raise ValueError(f"{path}: frames[{i}].transform_matrix: {err}") from None
        raise
    p = torch.tensor([x for x, _, _ in intr], dtype=dtype)
    K = torch.zeros(len(frames), 3, 3, dtype=dtype)
    K[:, 0, 0], K[:, 1, 1], K[:, 0, 2], K[:, 1, 2] = p.unbind(-1)
    K[:, 2, 2] = 1.0
    dist = torch.tensor([d for _, _, d in intr], dtype=dtype)
    distortion = dist if (fisheye or bool((dist != 0).any())) else None
    cls = FisheyeCamera if fisheye else PinholeCamera
    cameras = cls(K=K, cam_from_world=cam_from_world, height=H, width=W, distortion=distortion,
                  **camera_kwargs)
    meta = {k: v for k, v in doc.items() if k != "frames"}
    return TransformsJson(cameras, image_paths, frames, meta, path)


def _intrinsics_entries(K: torch.Tensor, dist: torch.Tensor | None, fisheye: bool) -> dict:
    out = {"fl_x": float(K[0, 0]), "fl_y": float(K[1, 1]), "cx": float(K[0, 2]),
           "cy": float(K[1, 2])}
    if dist is not None:
        names = _FISHEYE if fisheye else _PERSPECTIVE
        values = dist.tolist()
        if not fisheye and any(values[5:]):
            raise ValueError("transforms.json cannot hold rational distortion k4..k6; use COLMAP "
                             "FULL_OPENCV (torchcam3d.io.colmap)")
        out.update({k: float(v) for k, v in zip(names, values, strict=False)})
    return out


def write_transforms_json(
    path: str | Path,
    cameras,
    image_paths: Sequence[str | Path],
    *,
    extra: dict | None = None,
) -> None:
    """Write a camera batch as a nerfstudio-compatible ``transforms.json``.

    Shared intrinsics go to the top level (``fl_x``, ``fl_y``, ``cx``, ``cy``, ``w``, ``h``,
    ``camera_model`` and distortion terms, plus NeRF's ``camera_angle_x`` when ``fx == fy``
    and the principal point is centred), per-camera intrinsics into each frame. ``file_path``
    is written relative to the json's folder. :func:`read_transforms_json` (float64) gives
    the cameras back up to rounding of the rigid inverse.

    Args:
        path: output json file.
        cameras: :class:`PinholeCamera` or :class:`FisheyeCamera` with N cameras.
        image_paths: N image files.
        extra: more top-level entries (e.g. ``{"aabb_scale": 16}``).
    """
    from ..cameras import FisheyeCamera, PinholeCamera

    if not isinstance(cameras, (PinholeCamera, FisheyeCamera)):
        raise TypeError(f"need a PinholeCamera or FisheyeCamera, got {type(cameras).__name__}")
    if len(image_paths) != len(cameras):
        raise ValueError(f"{len(cameras)} cameras but {len(image_paths)} image paths")
    path = Path(path)
    fisheye = isinstance(cameras, FisheyeCamera)
    K = cameras.K.detach().to(torch.float64)
    dist = cameras.distortion
    dist = None if dist is None else dist.detach().to(torch.float64)
    per_frame = [_intrinsics_entries(K[i], None if dist is None else dist[i], fisheye)
                 for i in range(len(cameras))]
    shared = all(e == per_frame[0] for e in per_frame)
    W, H = cameras.width, cameras.height
    doc: dict[str, Any] = {"camera_model": "OPENCV_FISHEYE" if fisheye else "OPENCV",
                           "w": W, "h": H}
    if shared:
        doc.update(per_frame[0])
        e = per_frame[0]
        if e["fl_x"] == e["fl_y"] and e["cx"] == W / 2 and e["cy"] == H / 2 and dist is None:
            doc["camera_angle_x"] = float(_fov_from_focal(torch.tensor(e["fl_x"]), W))
    doc.update(extra or {})
    poses = cam_from_world_to_blender(cameras.cam_from_world.detach().to(torch.float64))
    frames = []
    for i, image in enumerate(image_paths):
        rel = os.path.relpath(Path(image).resolve(), path.parent.resolve())
        frame = {"file_path": Path(rel).as_posix(), "transform_matrix": poses[i].tolist()}
        if not shared:
            frame.update(per_frame[i])
        frames.append(frame)
    doc["frames"] = frames
    path.write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
