"""Blender / NeRF / nerfstudio / instant-ngp ``transforms.json`` files.

A ``transforms.json`` holds, per frame, a ``file_path`` and a ``transform_matrix``: the
camera-to-world 4x4 of a Blender/OpenGL camera (looks along -z, +y up). Intrinsics are either
NeRF's ``camera_angle_x`` (horizontal field of view, square pixels, centred principal point) or
nerfstudio's ``fl_x``, ``fl_y``, ``cx``, ``cy``, ``w``, ``h`` with optional distortion ``k1``,
``k2``, ``k3``, ``p1``, ``p2`` (``camera_model`` ``"OPENCV"`` / ``"PINHOLE"``) or ``k1..k4``
(``"OPENCV_FISHEYE"``), or instant-ngp's ``is_fisheye`` with ``k1..k4``, ``p1``, ``p2`` read
in instant-ngp's slot order; each may be given at the top level or per frame. Frames of
different image sizes or camera models come back as separate camera batches
(:attr:`TransformsJson.camera_groups`). nerfstudio's ``applied_transform`` can be undone
(``undo_applied_transform=True``); instant-ngp's ``aabb_scale``, ``scale`` and ``offset`` are
kept in ``meta`` and not applied. nerfstudio's and instant-ngp's ``cx``, ``cy`` use the
pixel-corner convention of torchcam3d, so they are taken as they are; the axis flip happens in
:mod:`torchcam3d.cameras.conventions`. :func:`write_transforms_json` writes files that follow
nerfstudio's dataparser rules (a key at the top level applies to every frame) and that
instant-ngp reads alike.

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
#: nerfstudio's ``distortion_params`` order (``camera_utils.get_distortion_params``).
_DISTORTION_PARAMS = ("k1", "k2", "k3", "k4", "p1", "p2")
#: nerfstudio camera_model values with the perspective (Brown-Conrady) camera.
_PERSPECTIVE_MODELS = ("OPENCV", "PINHOLE", "SIMPLE_PINHOLE", "SIMPLE_RADIAL", "RADIAL")
_SUPPORTED_MODELS = (*_PERSPECTIVE_MODELS, "OPENCV_FISHEYE")
_INTRINSIC_KEYS = ("fl_x", "fl_y", "cx", "cy", "w", "h", "camera_angle_x", "camera_angle_y",
                   "k1", "k2", "k3", "k4", "p1", "p2", "camera_model", "is_fisheye",
                   "distortion_params")
#: Per-frame files of nerfstudio, kept resolved in :class:`TransformsJson`.
_MAX_JSON_BYTES = 256 * 2**20
_FRAME_FILES = (("mask_path", "mask_paths"), ("depth_file_path", "depth_paths"))


@dataclass
class TransformsJson:
    """Result of :func:`read_transforms_json`.

    Attributes:
        camera_groups: ``[(frame_indices, cameras), ...]``: the frames split by image size and
            camera class (a camera batch holds one image size), each group's frame indices in
            file order and its :class:`PinholeCamera` / :class:`FisheyeCamera` batch in the
            same order; groups in the order of their first frame. One group for most files.
        image_paths: image file of each frame, resolved against the json's folder (``.png``
            appended when ``file_path`` has no suffix, as in the NeRF synthetic data).
        frames: the raw frame dicts (nerfstudio's ``mask_path``, ``depth_file_path``, ...
            included), in file order.
        meta: the top-level entries other than ``frames`` (``camera_angle_x``, nerfstudio's
            ``applied_transform``, ``ply_file_path``, instant-ngp's ``aabb_scale``, ``scale``,
            ``offset``, ...), as stored.
        path: the json file read.
        mask_paths, depth_paths: nerfstudio's per-frame ``mask_path`` / ``depth_file_path``
            resolved against the json's folder, or ``None`` when no frame has one.
        applied_transform: nerfstudio's ``applied_transform`` as a ``(4, 4)`` float64 tensor
            (``None`` if absent): the file's poses are ``applied_transform @ original``.
        applied_transform_undone: whether the cameras had it undone
            (``undo_applied_transform=True``), i.e. are in the original (e.g. COLMAP) world.
    """

    camera_groups: list[tuple[list[int], Any]]
    image_paths: list[Path]
    frames: list[dict]
    meta: dict = field(default_factory=dict)
    path: Path | None = None
    mask_paths: list[Path] | None = None
    depth_paths: list[Path] | None = None
    applied_transform: torch.Tensor | None = None
    applied_transform_undone: bool = False

    @property
    def cameras(self):
        """The one camera batch of all frames, in file order.

        Raises:
            ValueError: when the frames need several batches (different image sizes or camera
                models); use :attr:`camera_groups` then.
        """
        if len(self.camera_groups) == 1:
            return self.camera_groups[0][1]
        desc = "; ".join(f"{len(idx)} {type(cams).__name__} frames of {cams.height}x{cams.width}"
                         for idx, cams in self.camera_groups)
        raise ValueError(f"{self.path}: the frames need {len(self.camera_groups)} camera batches "
                         f"({desc}); a camera batch shares one image size and camera model: use "
                         ".camera_groups, a list of (frame indices, cameras)")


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


def _focal(entries: dict, where: str, height: int, width: int) -> tuple[float, float]:
    """``(fx, fy)``: ``fl_x`` / ``fl_y``, else NeRF's ``camera_angle_x`` / ``camera_angle_y``;
    ``fy = fx`` when neither y key is there."""

    def axis(name: str, size: int) -> float | None:
        if f"fl_{name}" in entries:
            return _number(entries[f"fl_{name}"], f"{where}fl_{name}", positive=True)
        if f"camera_angle_{name}" in entries:
            key = f"camera_angle_{name}"
            angle = _number(entries[key], f"{where}{key}", positive=True)
            if angle >= math.pi:
                raise ValueError(f"{where}{key} must be below pi radians, got {angle}")
            return 0.5 * size / math.tan(0.5 * angle)
        return None

    fx = axis("x", width)
    if fx is None:
        raise ValueError(f"{where}: missing key 'camera_angle_x' (or nerfstudio's 'fl_x')")
    fy = axis("y", height)
    return fx, (fx if fy is None else fy)


def _expand_distortion_params(entries: dict, where: str) -> dict:
    """nerfstudio's ``distortion_params`` ``[k1, k2, k3, k4, p1, p2]`` -> the named keys."""
    if "distortion_params" not in entries:
        return entries
    e = dict(entries)
    value = e.pop("distortion_params")
    if not (isinstance(value, list) and len(value) == 6):
        raise ValueError(f"{where}distortion_params must be a list of 6 numbers "
                         "(k1, k2, k3, k4, p1, p2)")
    for j, (name, v) in enumerate(zip(_DISTORTION_PARAMS, value, strict=True)):
        v = _number(v, f"{where}distortion_params[{j}]")
        if name in e and _number(e[name], f"{where}{name}") != v:
            raise ValueError(f"{where}{name} = {e[name]!r} contradicts distortion_params[{j}] = "
                             f"{v!r}")
        e[name] = v
    return e


def _instant_ngp_lens(e: dict, where: str, fisheye: bool) -> tuple[bool, list[float]]:
    """instant-ngp's reading of ``k1..k4, p1, p2`` with ``is_fisheye`` (``nerf_loader.cu``,
    ``read_lens``): four lens slots, ``k1 -> 0, k2 -> 1, k3 -> 2, k4 -> 3``, then
    ``p1 -> 2, p2 -> 3`` (a present ``p1``/``p2`` key overwrites ``k3``/``k4``); a lens with all
    slots zero stays a perspective camera. Slots 0..3 are ``(k1, k2, k3, k4)`` of the OpenCV
    fisheye with ``is_fisheye``, else ``(k1, k2, p1, p2)`` of the OpenCV perspective lens. Mapped
    exactly where the keys mean what they say; refused where instant-ngp reads them otherwise.
    """
    v = {k: _number(e.get(k, 0.0), f"{where}{k}") for k in _DISTORTION_PARAMS}
    if fisheye:
        for p, k in (("p1", "k3"), ("p2", "k4")):
            if v[p] != 0:
                raise ValueError(f"{where}{p}: instant-ngp reads {p} into the {k} slot of an "
                                 "is_fisheye lens; a fisheye camera has no tangential terms")
            if p in e and v[k] != 0:
                raise ValueError(f"{where}{k}: with the {p} key present (even 0) instant-ngp "
                                 f"overwrites {k} with {p}, so it uses {k} = 0; drop the {p} "
                                 f"key to keep {k}")
        if not any(v[k] for k in _FISHEYE):
            raise ValueError(f"{where}is_fisheye: instant-ngp treats a fisheye lens with k1..k4 "
                             "all zero as a perspective camera, not an equidistant fisheye; use "
                             "nerfstudio's camera_model 'OPENCV_FISHEYE' for an ideal fisheye")
        return True, [v[k] for k in _FISHEYE]
    for k, p in (("k3", "p1"), ("k4", "p2")):
        if v[k] != 0:
            raise ValueError(f"{where}{k}: instant-ngp's perspective lens has k1, k2, p1, p2 only "
                             f"(it reads {k} into the {p} slot or drops it); give "
                             "camera_model 'OPENCV' for nerfstudio's reading of k3")
    return False, [v["k1"], v["k2"], v["p1"], v["p2"], 0.0]


def _lens(entries: dict, where: str, top_level_model: bool) -> tuple[bool, list[float]]:
    """``(fisheye, distortion)`` of one frame: nerfstudio's ``camera_model`` with the
    coefficients by name, instant-ngp's ``is_fisheye`` (:func:`_instant_ngp_lens`), or neither
    (a perspective camera, coefficients by name)."""
    e = _expand_distortion_params(entries, where)
    flag = e.get("is_fisheye")
    if flag is not None and not isinstance(flag, bool):
        raise ValueError(f"{where}is_fisheye must be true or false, got {flag!r}")
    model = e.get("camera_model")
    if model is None and flag is not None:
        return _instant_ngp_lens(e, where, flag)
    model = "OPENCV" if model is None else model
    if not isinstance(model, str) or model not in _SUPPORTED_MODELS:
        level = " (top-level key, read for every frame)" if top_level_model else ""
        raise ValueError(f"{where}camera_model {model!r} is not supported{level}: torchcam3d "
                         "reads OPENCV, OPENCV_FISHEYE and PINHOLE (and nerfstudio's other "
                         "perspective names SIMPLE_PINHOLE, SIMPLE_RADIAL, RADIAL); "
                         "equirectangular, omnidirectional-stereo, VR180, orthophoto and "
                         "FISHEYE624 cameras have no torchcam3d model")
    fisheye = model == "OPENCV_FISHEYE"
    if flag is not None and flag != fisheye:
        raise ValueError(f"{where}is_fisheye {str(flag).lower()} contradicts camera_model "
                         f"{model!r}")
    num = {k: _number(e.get(k, 0.0), f"{where}{k}") for k in _DISTORTION_PARAMS}
    if fisheye:
        for p in ("p1", "p2"):
            if num[p] != 0:
                raise ValueError(f"{where}{p}: an OPENCV_FISHEYE camera has no tangential terms "
                                 "(nerfstudio ignores them)")
        return True, [num[k] for k in _FISHEYE]
    if num["k4"] != 0:
        raise ValueError(f"{where}k4: nerfstudio's r^8 term of a perspective camera is not a "
                         "Brown-Conrady coefficient and is not supported")
    return False, [num[k] for k in _PERSPECTIVE]


def _frame_size(entries: dict, where: str) -> tuple[int | None, int | None]:
    h = _size(entries["h"], f"{where}h") if "h" in entries else None
    w = _size(entries["w"], f"{where}w") if "w" in entries else None
    return h, w


def _check_size(found: tuple, given: tuple, where: str) -> None:
    for name, a, b in zip(("height", "width"), found, given, strict=True):
        if a is not None and b is not None and a != b:
            raise ValueError(f"{where}: {name} {a} differs from {name}={b} (the argument)")


def _frame_files(path: Path, frames: list[dict], key: str) -> list[Path] | None:
    present = [i for i, f in enumerate(frames) if key in f]
    if not present:
        return None
    if len(present) != len(frames):
        missing = next(i for i, f in enumerate(frames) if key not in f)
        raise ValueError(f"{path}: frames[{missing}] has no {key!r} but frames[{present[0]}] "
                         "has; nerfstudio needs it on every frame or on none")
    out = []
    for i, f in enumerate(frames):
        if not isinstance(f[key], str) or not f[key]:
            raise ValueError(f"{path}: frames[{i}].{key} must be a non-empty string")
        out.append((path.parent / f[key]).resolve())
    return out


def _rigid_4x4(rows: list[list[float]], where: str) -> torch.Tensor:
    A = torch.tensor(rows, dtype=torch.float64)
    R = A[:3, :3]
    err = float((R.T @ R - torch.eye(3, dtype=torch.float64)).abs().max())
    if err > 1e-6 or float(torch.linalg.det(R)) <= 0:
        raise ValueError(f"{where} must be a rigid transform (rotation error {err:.3g}); a scaled "
                         "or mirrored applied_transform cannot be undone on camera poses")
    return A


def read_transforms_json(
    path: str | Path,
    *,
    split: str | None = None,
    height: int | None = None,
    width: int | None = None,
    dtype: torch.dtype = torch.float64,
    undo_applied_transform: bool = False,
    **camera_kwargs: Any,
) -> TransformsJson:
    """Read a NeRF / nerfstudio / instant-ngp ``transforms.json`` into camera batches.

    Intrinsics come from the top level, overridden per frame (instant-ngp's precedence;
    nerfstudio's loader instead reads a key from the top level whenever it is there, so the two
    differ only for files that give a key at both levels with different values). Frames whose
    image sizes (``w``/``h``) or camera classes differ go to separate batches
    (:attr:`TransformsJson.camera_groups`); :attr:`TransformsJson.cameras` is the single batch
    when there is one. Frames are kept in file order (nerfstudio and instant-ngp sort them by
    file name when they load).

    Variants:

    * NeRF: ``camera_angle_x`` (and instant-ngp's ``camera_angle_y``), square pixels, centred
      principal point.
    * nerfstudio: ``fl_x``, ``fl_y``, ``cx``, ``cy``, ``w``, ``h``; ``camera_model`` ``OPENCV``
      / ``PINHOLE`` (and ``SIMPLE_PINHOLE``, ``SIMPLE_RADIAL``, ``RADIAL``, which nerfstudio
      treats alike): Brown-Conrady ``k1, k2, p1, p2, k3``; ``OPENCV_FISHEYE``: equidistant
      fisheye ``k1..k4``; its ``distortion_params`` list ``[k1, k2, k3, k4, p1, p2]`` too.
      ``EQUIRECTANGULAR`` and the other nerfstudio models are refused. ``applied_transform``
      (the 3 x 4 world transform nerfstudio's ``ns-process-data`` applied to the original
      poses: ``stored = applied_transform @ original``) and ``ply_file_path`` stay in ``meta``;
      ``mask_path`` / ``depth_file_path`` stay in the frames and are resolved into
      ``.mask_paths`` / ``.depth_paths``.
    * instant-ngp: ``is_fisheye`` with top-level or per-frame ``k1, k2, k3, k4, p1, p2``, read
      as instant-ngp's ``nerf_loader`` does: ``is_fisheye`` true -> :class:`FisheyeCamera`
      ``(k1, k2, k3, k4)``, false -> :class:`PinholeCamera` ``(k1, k2, p1, p2)``. instant-ngp
      stores ``p1``/``p2`` in the slots of ``k3``/``k4``, so files where that changes the
      meaning (a non-zero ``k3``/``k4`` of a perspective lens; a fisheye with non-zero
      ``p1``/``p2``, or with ``k3``/``k4`` beside present ``p1``/``p2`` keys, as
      ``colmap2nerf.py`` writes; a fisheye with all ``k`` zero, which instant-ngp renders as
      perspective) are refused with a message saying what instant-ngp would do.
      ``aabb_scale``, ``scale`` and ``offset`` stay in ``meta``: instant-ngp applies
      ``scale``/``offset`` to the poses when it loads them; they are **not** applied here.

    Args:
        path: the json file, or a folder holding ``transforms_{split}.json`` (or
            ``transforms.json`` when ``split`` is None).
        split: ``"train"``, ``"val"``, ``"test"``... with a folder ``path``.
        height, width: image size; default from the json's ``h``/``w``, else from the first
            frame's image file header. Must agree with the json when both are present.
        dtype: floating dtype of the cameras (float64 keeps the file's numbers exactly).
        undo_applied_transform: map the cameras back to the world before nerfstudio's
            ``applied_transform`` (``cam_from_world @ applied_transform``, exact for its axis
            permutations), e.g. COLMAP's world for ``ns-process-data`` output; no-op without the
            key. The points of ``ply_file_path`` are in the stored (transformed) world. (For
            COLMAP data processed before nerfstudio wrote the key, nerfstudio assumes the
            transform ``[[0, 1, 0, 0], [1, 0, 0, 0], [0, 0, -1, 0]]``; it is not assumed here.)
        **camera_kwargs: forwarded to the camera constructors (``learn_pose=True``, ...).

    Returns:
        :class:`TransformsJson` with ``.cameras`` (or ``.camera_groups``), ``.image_paths``,
        ``.frames``, ``.meta``.

    Raises:
        ValueError: naming the file and key for invalid JSON, a missing ``frames`` /
            ``transform_matrix`` / ``file_path`` / ``camera_angle_x``, non-numeric values,
            non-rigid poses, an unsupported ``camera_model`` or distortion, ``mask_path`` /
            ``depth_file_path`` on some frames only, or sizes contradicting ``height=`` /
            ``width=``.

    Examples:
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
    if not path.is_file():
        raise FileNotFoundError(f"no transforms file {path}")
    if path.stat().st_size > _MAX_JSON_BYTES:
        raise ValueError(f"{path}: {path.stat().st_size} bytes, more than a transforms file "
                         f"holds (limit {_MAX_JSON_BYTES})")
    try:
        doc = json.loads(path.read_bytes().decode("utf-8"))
    except json.JSONDecodeError as err:
        raise ValueError(f"{path}:{err.lineno}: invalid JSON: {err.msg}") from None
    except UnicodeDecodeError as err:
        raise ValueError(f"{path}: not UTF-8 text ({err.reason} at byte {err.start})") from None
    except RecursionError:
        raise ValueError(f"{path}: JSON nested too deeply to be a transforms file") from None
    if not isinstance(doc, dict):
        raise ValueError(f"{path}: top level must be a JSON object")
    frames = doc.get("frames")
    if not isinstance(frames, list) or not frames:
        raise ValueError(f"{path}: missing key 'frames' (a non-empty list)")
    top = {k: v for k, v in doc.items() if k in _INTRINSIC_KEYS}
    given = (height, width)
    image_paths, poses, merged, sizes, outside = [], [], [], [], []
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
        p = (p if p.suffix else p.with_suffix(".png")).resolve()
        if not Path(frame["file_path"]).is_absolute() and not p.is_relative_to(
                path.parent.resolve()):
            outside.append(i)  # a relative path out of the scene folder
        image_paths.append(p)
        poses.append(_matrix(frame["transform_matrix"], f"{where}transform_matrix"))
        entries = {**top, **{k: v for k, v in frame.items() if k in _INTRINSIC_KEYS}}
        found = _frame_size(entries, where)
        _check_size(found, given, where[:-1])
        sizes.append(tuple(a if a is not None else b for a, b in zip(found, given, strict=True)))
        merged.append(entries)
    if any(s is None for hw in sizes for s in hw):
        if not image_paths[0].is_file():
            raise ValueError(f"{path}: no 'w'/'h' keys, no height=/width= and no image "
                             f"{image_paths[0]} to read the size from")
        from_file = image_size(image_paths[0])
        sizes = [tuple(a if a is not None else b for a, b in zip(hw, from_file, strict=True))
                 for hw in sizes]
    focal, lenses = [], []
    for i, (e, (H, W)) in enumerate(zip(merged, sizes, strict=True)):
        where = f"{path}: frames[{i}]."
        fx, fy = _focal(e, where, H, W)
        cx = _number(e.get("cx", W / 2.0), f"{where}cx")
        cy = _number(e.get("cy", H / 2.0), f"{where}cy")
        focal.append([fx, fy, cx, cy])
        lenses.append(_lens(e, where, "camera_model" in top and "camera_model" not in frames[i]))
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
    applied = None
    if "applied_transform" in doc:
        applied = torch.tensor(_matrix(doc["applied_transform"], f"{path}: applied_transform"),
                               dtype=torch.float64)
    undone = bool(undo_applied_transform and applied is not None)
    if undone:
        A = _rigid_4x4(applied.tolist(), f"{path}: applied_transform")
        cam_from_world = cam_from_world @ A.to(dtype)
    p = torch.tensor(focal, dtype=dtype)
    K = torch.zeros(len(frames), 3, 3, dtype=dtype)
    K[:, 0, 0], K[:, 1, 1], K[:, 0, 2], K[:, 1, 2] = p.unbind(-1)
    K[:, 2, 2] = 1.0
    grouped: dict[tuple[int, int, bool], list[int]] = {}
    for i, (hw, (fisheye, _)) in enumerate(zip(sizes, lenses, strict=True)):
        grouped.setdefault((*hw, fisheye), []).append(i)
    groups = []
    for (H, W, fisheye), idx in grouped.items():
        dist = torch.tensor([lenses[i][1] for i in idx], dtype=dtype)
        distortion = dist if (fisheye or bool((dist != 0).any())) else None
        cls = FisheyeCamera if fisheye else PinholeCamera
        groups.append((idx, cls(K=K[idx], cam_from_world=cam_from_world[idx], height=H, width=W,
                                distortion=distortion, **camera_kwargs)))
    files = {attr: _frame_files(path, frames, key) for key, attr in _FRAME_FILES}
    meta = {k: v for k, v in doc.items() if k != "frames"}
    if outside:
        import warnings

        warnings.warn(f"{path}: the image files of {len(outside)} frame(s) (frames[{outside[0]}]: "
                      f"{frames[outside[0]]['file_path']!r}) lie outside the file's folder "
                      "(relative paths with '..')", UserWarning, stacklevel=2)
    return TransformsJson(groups, image_paths, frames, meta, path, applied_transform=applied,
                          applied_transform_undone=undone, **files)


def _intrinsics_entries(K: torch.Tensor, dist: torch.Tensor | None, fisheye: bool) -> dict:
    out = {"fl_x": float(K[0, 0]), "fl_y": float(K[1, 1]), "cx": float(K[0, 2]),
           "cy": float(K[1, 2])}
    names = _FISHEYE if fisheye else _PERSPECTIVE
    if dist is None:
        out.update({k: 0.0 for k in names})
        return out
    values = dist.tolist()
    if not fisheye and any(values[5:]):
        raise ValueError("transforms.json cannot hold rational distortion k4..k6; use COLMAP "
                         "FULL_OPENCV (torchcam3d.io.colmap)")
    out.update({k: 0.0 for k in names})
    out.update({k: float(v) for k, v in zip(names, values, strict=False)})
    return out


def _camera_groups(cameras) -> list[tuple[list[int], Any]]:
    from ..cameras import FisheyeCamera, PinholeCamera

    if isinstance(cameras, TransformsJson):
        cameras = cameras.camera_groups
    if isinstance(cameras, (PinholeCamera, FisheyeCamera)):
        return [(list(range(len(cameras))), cameras)]
    if not isinstance(cameras, (list, tuple)) or not cameras:
        raise TypeError("need a PinholeCamera or FisheyeCamera, or camera groups "
                        f"[(frame indices, cameras), ...], got {type(cameras).__name__}")
    groups = []
    for item in cameras:
        if not (isinstance(item, (list, tuple)) and len(item) == 2
                and isinstance(item[1], (PinholeCamera, FisheyeCamera))):
            raise TypeError("camera groups must be (frame indices, PinholeCamera or "
                            "FisheyeCamera) pairs")
        idx = [int(i) for i in item[0]]
        if len(idx) != len(item[1]):
            raise ValueError(f"a camera group has {len(idx)} frame indices for "
                             f"{len(item[1])} cameras")
        groups.append((idx, item[1]))
    flat = sorted(i for idx, _ in groups for i in idx)
    if flat != list(range(len(flat))):
        raise ValueError("the camera groups' frame indices must be 0..N-1, each once")
    return groups


def write_transforms_json(
    path: str | Path,
    cameras,
    image_paths: Sequence[str | Path],
    *,
    extra: dict | None = None,
    applied_transform: Any = None,
    frame_extra: Sequence[dict] | None = None,
) -> None:
    """Write cameras as a ``transforms.json`` that nerfstudio's and instant-ngp's loaders read.

    Each intrinsic key (``fl_x``, ``fl_y``, ``cx``, ``cy``, ``w``, ``h``) goes to the top level
    when every frame has the same value, else into every frame; the distortion terms likewise,
    as one block (nerfstudio takes all of them from the top level as soon as one is there).
    ``camera_model`` (``OPENCV`` or ``OPENCV_FISHEYE``) is written once at the top level, the
    only place nerfstudio reads it; a fisheye file also gets ``is_fisheye: true`` and no
    ``p1``/``p2`` keys, so instant-ngp reads ``k1..k4`` as they are. Frames with their own
    ``cx``/``cy`` also get ``w``/``h`` (instant-ngp divides a frame's ``cx`` by that frame's
    ``w``). NeRF's ``camera_angle_x`` is added when the intrinsics are shared, ``fx == fy``, the
    principal point is centred and there is no distortion. ``file_path`` is written relative
    to the json's folder. :func:`read_transforms_json` (float64) gives the cameras back up to
    rounding of the rigid inverse.

    Loader behaviour to know: nerfstudio (``nerfstudio_dataparser``) sorts the frames by file
    name, and by default re-orients, centres and rescales the poses (``orientation_method``,
    ``center_method``, ``auto_scale_poses``), recording that in its
    ``dataparser_transforms.json``; when the data folder holds ``colmap/sparse/0`` and the json
    has no ``applied_transform``, it assumes COLMAP's legacy transform: pass
    ``applied_transform=torch.eye(4)[:3]`` to state that none was applied. instant-ngp ignores
    ``k3`` of a perspective camera (its lens has ``k1, k2, p1, p2``) and renders a fisheye with
    all-zero coefficients as a perspective camera.

    Args:
        path: output json file.
        cameras: a :class:`PinholeCamera` or :class:`FisheyeCamera` with N cameras, or camera
            groups ``[(frame_indices, cameras), ...]`` covering frames ``0..N-1`` (a
            :attr:`TransformsJson.camera_groups`, for frames of several image sizes; one camera
            class for all, since nerfstudio reads one ``camera_model`` per file).
        image_paths: N image files, in frame order.
        extra: more top-level entries (e.g. ``{"aabb_scale": 16}``, ``"ply_file_path"``).
        applied_transform: ``(3, 4)`` or ``(4, 4)`` rigid world transform ``A``: the frames
            store ``A @ world_from_cam`` and the file records ``applied_transform = A[:3]``
            (nerfstudio's meaning), so ``read_transforms_json(..., undo_applied_transform=True)``
            gives these cameras back.
        frame_extra: N dicts of more per-frame entries (``mask_path``, ``depth_file_path``...).

    Raises:
        ValueError: cameras of mixed classes, rational distortion, a non-rigid
            ``applied_transform``, or mismatched counts.
    """
    from ..cameras import FisheyeCamera

    groups = _camera_groups(cameras)
    n = sum(len(idx) for idx, _ in groups)
    if len(image_paths) != n:
        raise ValueError(f"{n} cameras but {len(image_paths)} image paths")
    if frame_extra is not None and len(frame_extra) != n:
        raise ValueError(f"{n} cameras but {len(frame_extra)} frame_extra entries")
    kinds = {isinstance(c, FisheyeCamera) for _, c in groups}
    if len(kinds) > 1:
        raise ValueError("the camera groups mix FisheyeCamera and PinholeCamera; nerfstudio reads "
                         "one camera_model per transforms.json")
    fisheye = kinds.pop()
    path = Path(path)
    per_frame: list[dict] = [{}] * n
    cam_from_world = [None] * n
    for idx, cams in groups:
        K = cams.K.detach().to(torch.float64)
        dist = cams.distortion
        dist = None if dist is None else dist.detach().to(torch.float64)
        T = cams.cam_from_world.detach().to(torch.float64)
        for r, i in enumerate(idx):
            e = _intrinsics_entries(K[r], None if dist is None else dist[r], fisheye)
            per_frame[i] = {**e, "w": cams.width, "h": cams.height}
            cam_from_world[i] = T[r]
    dist_names = _FISHEYE if fisheye else _PERSPECTIVE
    doc: dict[str, Any] = {"camera_model": "OPENCV_FISHEYE" if fisheye else "OPENCV"}
    if fisheye:
        doc["is_fisheye"] = True
    frame_keys: set[str] = set()
    for key in ("fl_x", "fl_y", "cx", "cy", "w", "h"):
        if all(e[key] == per_frame[0][key] for e in per_frame):
            doc[key] = per_frame[0][key]
        else:
            frame_keys.add(key)
    if frame_keys & {"cx", "cy"}:
        frame_keys |= {"w", "h"}
    blocks = [tuple(e[k] for k in dist_names) for e in per_frame]
    has_distortion = any(any(b) for b in blocks)
    if all(b == blocks[0] for b in blocks):
        if has_distortion:
            doc.update(zip(dist_names, blocks[0], strict=True))
    else:
        frame_keys |= set(dist_names)
    if not frame_keys and not has_distortion:
        e = per_frame[0]
        W, H = e["w"], e["h"]
        if e["fl_x"] == e["fl_y"] and e["cx"] == W / 2 and e["cy"] == H / 2:
            doc["camera_angle_x"] = float(_fov_from_focal(torch.tensor(e["fl_x"]), W))
    poses = cam_from_world_to_blender(torch.stack(cam_from_world))
    if applied_transform is not None:
        A = torch.as_tensor(applied_transform, dtype=torch.float64)
        if tuple(A.shape) not in ((3, 4), (4, 4)):
            raise ValueError(f"applied_transform must be 3 x 4 or 4 x 4, got {tuple(A.shape)}")
        A = _rigid_4x4(_matrix(A.tolist(), "applied_transform"), "applied_transform")
        poses = A @ poses
        doc["applied_transform"] = A[:3].tolist()
    doc.update(extra or {})
    order = [k for k in ("fl_x", "fl_y", "cx", "cy", "w", "h", *dist_names) if k in frame_keys]
    frames = []
    for i, image in enumerate(image_paths):
        absolute = Path(image).resolve()
        rel = Path(os.path.relpath(absolute, path.parent.resolve()))
        # inside the json's folder: relative (the folder moves as a whole); outside: absolute
        # (a relative path out of the folder is what a reader warns about)
        name = absolute if rel.parts and rel.parts[0] == ".." else rel
        frame = {"file_path": name.as_posix(), "transform_matrix": poses[i].tolist()}
        frame.update({k: per_frame[i][k] for k in order})
        if frame_extra is not None:
            clash = {"file_path", "transform_matrix"} & set(frame_extra[i])
            if clash:
                raise ValueError(f"frame_extra[{i}] must not set {sorted(clash)}")
            frame.update(frame_extra[i])
        frames.append(frame)
    doc["frames"] = frames
    path.write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
