"""COLMAP models, text and binary: ``cameras``, ``images``, ``points3D`` and their cameras.

COLMAP's conventions are torchcam3d's: OpenCV camera frame, ``cam_from_world`` stored as a
unit quaternion ``(qw, qx, qy, qz)`` and a translation, and pixel coordinates whose origin is
the top-left *corner* of the image (the centre of the top-left pixel is ``(0.5, 0.5)``). So no
axis flips and no principal point shift happen here. Every COLMAP camera model is read; those
with a torchcam3d module map onto it exactly (checked against pycolmap's own projection):

==========================  ================================  ==================================
COLMAP model                params                            torchcam3d
==========================  ================================  ==================================
SIMPLE_PINHOLE              f, cx, cy                         pinhole, no distortion
PINHOLE                     fx, fy, cx, cy                    pinhole, no distortion
SIMPLE_RADIAL               f, cx, cy, k                      Brown-Conrady (k, 0, 0, 0, 0)
RADIAL                      f, cx, cy, k1, k2                 (k1, k2, 0, 0, 0)
OPENCV                      fx, fy, cx, cy, k1, k2, p1, p2    (k1, k2, p1, p2, 0)
FULL_OPENCV                 fx, fy, cx, cy, k1, k2, p1, p2,   (k1, k2, p1, p2, k3..k6)
                            k3, k4, k5, k6
OPENCV_FISHEYE              fx, fy, cx, cy, k1, k2, k3, k4    fisheye (k1, k2, k3, k4)
SIMPLE_RADIAL_FISHEYE       f, cx, cy, k                      fisheye (k, 0, 0, 0)
RADIAL_FISHEYE              f, cx, cy, k1, k2                 fisheye (k1, k2, 0, 0)
SIMPLE_FISHEYE, FISHEYE     f, cx, cy / fx, fy, cx, cy        fisheye (0, 0, 0, 0)
THIN_PRISM_FISHEYE          fx, fy, cx, cy, k1, k2, p1, p2,   fisheye (k1..k4) if p1, p2,
                            k3, k4, sx1, sy1                  sx1, sy1 are 0, else refused
RAD_TAN_THIN_PRISM_FISHEYE  fx, fy, cx, cy, k0..k5, p0,       fisheye (k0..k3) if k4, k5,
                            p1, s0..s3                        p0, p1, s0..s3 are 0, else refused
FOV                         fx, fy, cx, cy, omega             pinhole if omega = 0, else refused
SIMPLE_DIVISION, DIVISION   f, cx, cy, k / fx, fy, cx, cy, k  pinhole if k = 0, else refused
EUCM                        fx, fy, cx, cy, alpha, beta       pinhole if alpha = 0, else refused
EQUIRECTANGULAR             w, h                              refused
==========================  ================================  ==================================

A refused camera does not stop a model from loading: :func:`read_colmap_model` keeps it in
``colmap_cameras``, lists it with the reason in ``unsupported`` and warns once, and builds
the camera modules of all the others. The ``rigs`` and ``frames`` files of COLMAP 3.12 and
later are tolerated (their images' ``cam_from_world`` is in ``images`` as before).

Text files are parsed as plain text (nothing is evaluated); a malformed line raises
``ValueError("<file>:<line>: ...")``. Binary files are checked against their declared counts
before their bodies are read, and a malformed one raises ``ValueError("<file>: byte <offset>:
...")``. Numbers are written with Python's shortest round-trip ``repr`` (text) or as the IEEE
doubles COLMAP stores (binary), so file -> cameras -> file reproduces every parameter bit for
bit in either format.
"""

from __future__ import annotations

import math
import struct
import warnings
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch

from ..cameras import FisheyeCamera, PinholeCamera
from ..lie import matrix_to_quaternion, quaternion_to_matrix, se3_from_rt

__all__ = [
    "COLMAP_MODELS",
    "COLMAP_MODEL_IDS",
    "ColmapCamera",
    "ColmapImage",
    "ColmapModel",
    "ColmapPoints",
    "read_cameras_txt",
    "read_images_txt",
    "read_points3d_txt",
    "write_cameras_txt",
    "write_images_txt",
    "write_points3d_txt",
    "read_cameras_bin",
    "read_images_bin",
    "read_points3d_bin",
    "write_cameras_bin",
    "write_images_bin",
    "write_points3d_bin",
    "colmap_to_camera",
    "camera_to_colmap",
    "read_colmap_model",
    "write_colmap_model",
]

#: Every COLMAP camera model: ``name -> (model_id, number of parameters)`` (COLMAP 3.12).
COLMAP_MODEL_IDS: dict[str, tuple[int, int]] = {
    "SIMPLE_PINHOLE": (0, 3),
    "PINHOLE": (1, 4),
    "SIMPLE_RADIAL": (2, 4),
    "RADIAL": (3, 5),
    "OPENCV": (4, 8),
    "OPENCV_FISHEYE": (5, 8),
    "FULL_OPENCV": (6, 12),
    "FOV": (7, 5),
    "SIMPLE_RADIAL_FISHEYE": (8, 4),
    "RADIAL_FISHEYE": (9, 5),
    "THIN_PRISM_FISHEYE": (10, 12),
    "RAD_TAN_THIN_PRISM_FISHEYE": (11, 16),
    "SIMPLE_DIVISION": (12, 4),
    "DIVISION": (13, 5),
    "SIMPLE_FISHEYE": (14, 3),
    "FISHEYE": (15, 4),
    "EUCM": (16, 6),
    "EQUIRECTANGULAR": (17, 2),
}
_MODEL_NAMES = {model_id: name for name, (model_id, _) in COLMAP_MODEL_IDS.items()}


@dataclass(frozen=True)
class _Spec:
    """How a COLMAP model's params map onto a torchcam3d camera.

    ``intrinsics``: indices of (fx, fy, cx, cy) in the params (fx == fy index for one focal);
    ``distortion``: per torchcam3d coefficient, its index in the params or None (zero);
    ``fixed``: params that must hold this value for the mapping to be exact;
    ``free``: params the camera does not depend on once ``fixed`` hold, and their written value.
    """

    fisheye: bool
    intrinsics: tuple[int, int, int, int]
    distortion: tuple[int | None, ...] = ()
    fixed: tuple[tuple[int, float], ...] = ()
    free: tuple[tuple[int, float], ...] = ()


_N = None
_SPECS: dict[str, _Spec] = {
    "SIMPLE_PINHOLE": _Spec(False, (0, 0, 1, 2)),
    "PINHOLE": _Spec(False, (0, 1, 2, 3)),
    "SIMPLE_RADIAL": _Spec(False, (0, 0, 1, 2), (3, _N, _N, _N, _N)),
    "RADIAL": _Spec(False, (0, 0, 1, 2), (3, 4, _N, _N, _N)),
    "OPENCV": _Spec(False, (0, 1, 2, 3), (4, 5, 6, 7, _N)),
    "FULL_OPENCV": _Spec(False, (0, 1, 2, 3), (4, 5, 6, 7, 8, 9, 10, 11)),
    "OPENCV_FISHEYE": _Spec(True, (0, 1, 2, 3), (4, 5, 6, 7)),
    "SIMPLE_RADIAL_FISHEYE": _Spec(True, (0, 0, 1, 2), (3, _N, _N, _N)),
    "RADIAL_FISHEYE": _Spec(True, (0, 0, 1, 2), (3, 4, _N, _N)),
    "SIMPLE_FISHEYE": _Spec(True, (0, 0, 1, 2), (_N, _N, _N, _N)),
    "FISHEYE": _Spec(True, (0, 1, 2, 3), (_N, _N, _N, _N)),
    "THIN_PRISM_FISHEYE": _Spec(True, (0, 1, 2, 3), (4, 5, 8, 9),
                                fixed=((6, 0.0), (7, 0.0), (10, 0.0), (11, 0.0))),
    "RAD_TAN_THIN_PRISM_FISHEYE": _Spec(True, (0, 1, 2, 3), (4, 5, 6, 7),
                                        fixed=tuple((i, 0.0) for i in range(8, 16))),
    "FOV": _Spec(False, (0, 1, 2, 3), fixed=((4, 0.0),)),
    "SIMPLE_DIVISION": _Spec(False, (0, 0, 1, 2), fixed=((3, 0.0),)),
    "DIVISION": _Spec(False, (0, 1, 2, 3), fixed=((4, 0.0),)),
    "EUCM": _Spec(False, (0, 1, 2, 3), fixed=((4, 0.0),), free=((5, 1.0),)),
}
_PARAM_NAMES = {
    "THIN_PRISM_FISHEYE": ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3", "k4", "sx1",
                           "sy1"),
    "RAD_TAN_THIN_PRISM_FISHEYE": ("fx", "fy", "cx", "cy", "k0", "k1", "k2", "k3", "k4", "k5",
                                   "p0", "p1", "s0", "s1", "s2", "s3"),
    "FOV": ("fx", "fy", "cx", "cy", "omega"),
    "SIMPLE_DIVISION": ("f", "cx", "cy", "k"),
    "DIVISION": ("fx", "fy", "cx", "cy", "k"),
    "EUCM": ("fx", "fy", "cx", "cy", "alpha", "beta"),
}

#: The COLMAP models that map onto a torchcam3d camera (given their ``fixed`` params):
#: ``name -> number of parameters``.
COLMAP_MODELS: dict[str, int] = {name: COLMAP_MODEL_IDS[name][1] for name in _SPECS}


def unsupported_reason(model: str, params: tuple[float, ...]) -> str | None:
    """Why a COLMAP camera has no exact torchcam3d camera, or None when it has one."""
    if model not in COLMAP_MODEL_IDS:
        return f"unknown COLMAP camera model {model!r}"
    spec = _SPECS.get(model)
    if spec is None:
        return f"COLMAP camera model {model} has no torchcam3d camera module"
    names = _PARAM_NAMES.get(model, ())
    bad = [f"{names[i] if names else i}={params[i]!r}" for i, value in spec.fixed
           if params[i] != value]
    if bad:
        return (f"COLMAP camera model {model} with {', '.join(bad)} has no torchcam3d camera "
                f"module (only with {', '.join(f'{names[i]}={v:g}' for i, v in spec.fixed)})")
    return None


@dataclass(frozen=True)
class ColmapCamera:
    """One COLMAP camera: ``CAMERA_ID MODEL WIDTH HEIGHT PARAMS[]``."""

    camera_id: int
    model: str
    width: int
    height: int
    params: tuple[float, ...]


@dataclass
class ColmapImage:
    """One registered COLMAP image.

    Attributes:
        image_id: COLMAP image id.
        q_wxyz: unit quaternion ``(qw, qx, qy, qz)`` of the ``cam_from_world`` rotation.
        t: translation of ``cam_from_world``, world units.
        camera_id: id of its camera.
        name: image file name, relative to the image folder.
        points2d: ``(P, 2)`` float64 keypoints, pixels (corner convention).
        point3d_ids: ``(P,)`` int64 ids of the observed 3D points, -1 if none.
    """

    image_id: int
    q_wxyz: tuple[float, float, float, float]
    t: tuple[float, float, float]
    camera_id: int
    name: str
    points2d: torch.Tensor = field(default_factory=lambda: torch.zeros(0, 2, dtype=torch.float64))
    point3d_ids: torch.Tensor = field(default_factory=lambda: torch.zeros(0, dtype=torch.int64))

    def cam_from_world(self, dtype: torch.dtype = torch.float64) -> torch.Tensor:
        """``(4, 4)`` ``cam_from_world`` of this image."""
        R = quaternion_to_matrix(torch.tensor(self.q_wxyz, dtype=dtype))
        return se3_from_rt(R, torch.tensor(self.t, dtype=dtype))


@dataclass
class ColmapPoints:
    """COLMAP's 3D points: ``POINT3D_ID X Y Z R G B ERROR TRACK[] as (IMAGE_ID, POINT2D_IDX)``.

    Attributes:
        point3d_ids: ``(P,)`` int64.
        points_world: ``(P, 3)`` float64 world coordinates.
        colors: ``(P, 3)`` uint8 RGB.
        errors: ``(P,)`` float64 mean reprojection error, pixels (-1 when not computed).
        tracks: P tensors ``(T_i, 2)`` int64 of ``(image_id, point2d_index)``.
    """

    point3d_ids: torch.Tensor
    points_world: torch.Tensor
    colors: torch.Tensor
    errors: torch.Tensor
    tracks: list[torch.Tensor]

    @classmethod
    def empty(cls) -> ColmapPoints:
        """No points."""
        return cls(torch.zeros(0, dtype=torch.int64), torch.zeros(0, 3, dtype=torch.float64),
                   torch.zeros(0, 3, dtype=torch.uint8), torch.zeros(0, dtype=torch.float64), [])

    def __len__(self) -> int:
        return len(self.point3d_ids)


# --------------------------------------------------------------------------------------------
# text files


def _data_lines(path: Path) -> Iterable[tuple[int, str]]:
    with open(path, "rb") as f:
        for lineno, raw in enumerate(f, start=1):
            try:
                line = raw.decode("utf-8")
            except UnicodeDecodeError as err:
                raise ValueError(f"{path}:{lineno}: not UTF-8 text ({err.reason} at column "
                                 f"{err.start + 1})") from None
            yield lineno, line.rstrip("\r\n")


def _parse_int(token: str, what: str, where: str) -> int:
    try:
        return int(token)
    except ValueError:
        raise ValueError(f"{where}: {what} must be an integer, got {token!r}") from None


def _parse_float(token: str, what: str, where: str) -> float:
    try:
        value = float(token)
    except ValueError:
        raise ValueError(f"{where}: {what} must be a number, got {token!r}") from None
    if not math.isfinite(value):
        raise ValueError(f"{where}: {what} must be finite, got {token!r}")
    return value


def _check_camera(camera_id: int, model: str, width: int, height: int, params: tuple,
                  where: str) -> ColmapCamera:
    if model not in COLMAP_MODEL_IDS:
        raise ValueError(f"{where}: unknown COLMAP camera model {model!r}; known: "
                         f"{', '.join(COLMAP_MODEL_IDS)}")
    if width <= 0 or height <= 0:
        raise ValueError(f"{where}: image size must be positive, got {width} x {height}")
    n = COLMAP_MODEL_IDS[model][1]
    if len(params) != n:
        raise ValueError(f"{where}: model {model} has {n} parameters, got {len(params)}")
    for i, value in enumerate(params):
        if not math.isfinite(value):
            raise ValueError(f"{where}: parameter {i} must be finite, got {value!r}")
    return ColmapCamera(camera_id, model, width, height, tuple(params))


def read_cameras_txt(path: str | Path) -> dict[int, ColmapCamera]:
    """Parse a COLMAP ``cameras.txt``.

    Returns:
        ``{camera_id: ColmapCamera}`` in file order.

    Examples:
        >>> import tempfile, pathlib
        >>> path = pathlib.Path(tempfile.mkdtemp()) / "cameras.txt"
        >>> _ = path.write_text("# comment\\n1 SIMPLE_RADIAL 640 480 500.5 320 240 -0.01\\n")
        >>> cam = read_cameras_txt(path)[1]
        >>> cam.model, cam.params
        ('SIMPLE_RADIAL', (500.5, 320.0, 240.0, -0.01))
        >>> colmap_to_camera(cam).distortion
        tensor([[-0.0100,  0.0000,  0.0000,  0.0000,  0.0000]], dtype=torch.float64)

    Raises:
        ValueError: ``"<path>:<line>: ..."`` for an unknown model, a wrong number of
            parameters, a non-numeric value, a non-positive size or a duplicate id.
    """
    path = Path(path)
    cameras: dict[int, ColmapCamera] = {}
    for lineno, line in _data_lines(path):
        tokens = line.split()
        if not tokens or tokens[0].startswith("#"):
            continue
        where = f"{path}:{lineno}"
        if len(tokens) < 4:
            raise ValueError(f"{where}: expected CAMERA_ID MODEL WIDTH HEIGHT PARAMS[], got "
                             f"{len(tokens)} fields")
        camera_id = _parse_int(tokens[0], "CAMERA_ID", where)
        width = _parse_int(tokens[2], "WIDTH", where)
        height = _parse_int(tokens[3], "HEIGHT", where)
        params = tuple(_parse_float(tok, f"parameter {i}", where)
                       for i, tok in enumerate(tokens[4:]))
        camera = _check_camera(camera_id, tokens[1], width, height, params, where)
        if camera_id in cameras:
            raise ValueError(f"{where}: duplicate CAMERA_ID {camera_id}")
        cameras[camera_id] = camera
    return cameras


def _parse_points2d(tokens: list[str], where: str) -> tuple[torch.Tensor, torch.Tensor]:
    if len(tokens) % 3:
        raise ValueError(f"{where}: POINTS2D must be triples (X, Y, POINT3D_ID), got "
                         f"{len(tokens)} values")
    try:  # fast path: numpy converts the tokens; the slow path below names the bad one
        xy = np.array(tokens).reshape(-1, 3)
        coords = xy[:, :2].astype(np.float64)
        ids = xy[:, 2].astype(np.int64)
        if np.isfinite(coords).all():
            return torch.from_numpy(coords), torch.from_numpy(ids)
    except (ValueError, OverflowError):
        pass
    for i, tok in enumerate(tokens):
        if i % 3 == 2:
            _parse_int(tok, "POINT3D_ID", where)
        else:
            _parse_float(tok, "POINTS2D coordinate", where)
    raise AssertionError("unreachable")  # pragma: no cover


def read_images_txt(path: str | Path) -> dict[int, ColmapImage]:
    """Parse a COLMAP ``images.txt`` (two lines per image; the second may be empty).

    Returns:
        ``{image_id: ColmapImage}`` in file order.

    Raises:
        ValueError: ``"<path>:<line>: ..."`` for a wrong field count, a non-numeric value, a
            zero quaternion, a duplicate id or a missing POINTS2D line.
    """
    path = Path(path)
    images: dict[int, ColmapImage] = {}
    lines = iter(_data_lines(path))
    for lineno, line in lines:
        stripped = line.strip()
        if not stripped or stripped.startswith("#"):
            continue
        where = f"{path}:{lineno}"
        tokens = stripped.split(maxsplit=9)
        if len(tokens) < 10:
            raise ValueError(f"{where}: expected IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME, "
                             f"got {len(tokens)} fields")
        image_id = _parse_int(tokens[0], "IMAGE_ID", where)
        names = ("QW", "QX", "QY", "QZ", "TX", "TY", "TZ")
        values = [_parse_float(tok, name, where)
                  for tok, name in zip(tokens[1:8], names, strict=True)]
        if not any(values[:4]):
            raise ValueError(f"{where}: quaternion (QW, QX, QY, QZ) is zero")
        camera_id = _parse_int(tokens[8], "CAMERA_ID", where)
        if image_id in images:
            raise ValueError(f"{where}: duplicate IMAGE_ID {image_id}")
        try:
            lineno2, line2 = next(lines)
        except StopIteration:
            raise ValueError(f"{where}: image {image_id} has no POINTS2D line") from None
        xy, ids = _parse_points2d(line2.split(), f"{path}:{lineno2}")
        images[image_id] = ColmapImage(image_id, tuple(values[:4]), tuple(values[4:]), camera_id,
                                       tokens[9], xy, ids)
    return images


def read_points3d_txt(path: str | Path) -> ColmapPoints:
    """Parse a COLMAP ``points3D.txt``.

    Raises:
        ValueError: ``"<path>:<line>: ..."`` for a wrong field count, a non-numeric value, a
            colour outside 0..255, an odd track or a duplicate id.
    """
    path = Path(path)
    ids, xyz, rgb, err, tracks = [], [], [], [], []
    seen: set[int] = set()
    for lineno, line in _data_lines(path):
        tokens = line.split()
        if not tokens or tokens[0].startswith("#"):
            continue
        where = f"{path}:{lineno}"
        if len(tokens) < 8 or (len(tokens) - 8) % 2:
            raise ValueError(f"{where}: expected POINT3D_ID X Y Z R G B ERROR and (IMAGE_ID, "
                             f"POINT2D_IDX) pairs, got {len(tokens)} fields")
        pid = _parse_int(tokens[0], "POINT3D_ID", where)
        if pid in seen:
            raise ValueError(f"{where}: duplicate POINT3D_ID {pid}")
        seen.add(pid)
        ids.append(pid)
        xyz.append([_parse_float(t, n, where) for t, n in zip(tokens[1:4], "XYZ", strict=True)])
        color = [_parse_int(t, n, where) for t, n in zip(tokens[4:7], "RGB", strict=True)]
        if not all(0 <= c <= 255 for c in color):
            raise ValueError(f"{where}: colour {color} outside 0..255")
        rgb.append(color)
        err.append(_parse_float(tokens[7], "ERROR", where))
        try:
            track = np.array(tokens[8:], dtype=np.int64)
        except (ValueError, OverflowError):
            for t in tokens[8:]:
                _parse_int(t, "TRACK entry", where)
            raise
        tracks.append(torch.from_numpy(track.reshape(-1, 2)))
    return ColmapPoints(torch.tensor(ids, dtype=torch.int64),
                        torch.tensor(xyz, dtype=torch.float64).reshape(-1, 3),
                        torch.tensor(rgb, dtype=torch.uint8).reshape(-1, 3),
                        torch.tensor(err, dtype=torch.float64), tracks)


def _check_unique_ids(points: ColmapPoints, path: Path) -> None:
    ids = points.point3d_ids.numpy()
    unique, counts = np.unique(ids, return_counts=True)
    if len(unique) != len(ids):
        dup = int(unique[counts > 1][0])
        raise ValueError(f"{path}: duplicate POINT3D_ID {dup}")


def _fmt(x: float) -> str:
    return repr(float(x))


def _as_list(items: Mapping | Iterable) -> list:
    return list(items.values()) if isinstance(items, Mapping) else list(items)


def _check_writable_camera(c: ColmapCamera) -> None:
    if c.model not in COLMAP_MODEL_IDS or len(c.params) != COLMAP_MODEL_IDS[c.model][1]:
        raise ValueError(f"camera {c.camera_id}: model {c.model!r} with {len(c.params)} "
                         "parameters is not a valid COLMAP camera")


def _check_writable_name(im: ColmapImage) -> None:
    if not im.name or im.name != im.name.strip() or "\n" in im.name or "\0" in im.name:
        raise ValueError(f"image {im.image_id}: name {im.name!r} cannot be written")


def write_cameras_txt(
    path: str | Path, cameras: Mapping[int, ColmapCamera] | Iterable[ColmapCamera]
) -> None:
    """Write ``cameras.txt``; numbers round-trip exactly through :func:`read_cameras_txt`."""
    cams = _as_list(cameras)
    out = ["# Camera list with one line of data per camera:",
           "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]",
           f"# Number of cameras: {len(cams)}"]
    for c in cams:
        _check_writable_camera(c)
        out.append(" ".join([str(c.camera_id), c.model, str(c.width), str(c.height),
                             *map(_fmt, c.params)]))
    Path(path).write_text("\n".join(out) + "\n", encoding="utf-8")


def write_images_txt(
    path: str | Path, images: Mapping[int, ColmapImage] | Iterable[ColmapImage]
) -> None:
    """Write ``images.txt`` (two lines per image); numbers round-trip exactly."""
    imgs = _as_list(images)
    out = ["# Image list with two lines of data per image:",
           "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME",
           "#   POINTS2D[] as (X, Y, POINT3D_ID)",
           f"# Number of images: {len(imgs)}"]
    for im in imgs:
        _check_writable_name(im)
        out.append(" ".join([str(im.image_id), *map(_fmt, im.q_wxyz), *map(_fmt, im.t),
                             str(im.camera_id), im.name]))
        xy, ids = im.points2d.tolist(), im.point3d_ids.tolist()
        out.append(" ".join(f"{_fmt(x)} {_fmt(y)} {int(i)}"
                            for (x, y), i in zip(xy, ids, strict=True)))
    Path(path).write_text("\n".join(out) + "\n", encoding="utf-8")


def write_points3d_txt(path: str | Path, points: ColmapPoints) -> None:
    """Write ``points3D.txt``; numbers round-trip exactly through :func:`read_points3d_txt`."""
    out = ["# 3D point list with one line of data per point:",
           "#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)",
           f"# Number of points: {len(points.point3d_ids)}"]
    rows = zip(points.point3d_ids.tolist(), points.points_world.tolist(), points.colors.tolist(),
               points.errors.tolist(), points.tracks, strict=True)
    for pid, xyz, rgb, e, track in rows:
        out.append(" ".join([str(pid), *map(_fmt, xyz), *map(str, rgb), _fmt(e),
                             *map(str, track.flatten().tolist())]))
    Path(path).write_text("\n".join(out) + "\n", encoding="utf-8")


# --------------------------------------------------------------------------------------------
# binary files (little-endian, as COLMAP writes them)

_CAMERA_HEAD = struct.Struct("<IiQQ")  # camera_id, model_id, width, height
_IMAGE_HEAD = struct.Struct("<I7dI")  # image_id, qw qx qy qz, tx ty tz, camera_id
_POINT_HEAD = struct.Struct("<Q3d3BdQ")  # point3d_id, xyz, rgb, error, track length
_COUNT = struct.Struct("<Q")
_POINT2D = np.dtype([("x", "<f8"), ("y", "<f8"), ("id", "<i8")])
_TRACK = np.dtype([("image_id", "<u4"), ("point2d_idx", "<u4")])


class _Reader:
    """Bounds-checked cursor over the bytes of one binary file."""

    def __init__(self, path: Path):
        self.path = path
        self.data = path.read_bytes()
        self.offset = 0

    def fail(self, message: str, offset: int | None = None) -> ValueError:
        return ValueError(f"{self.path}: byte {self.offset if offset is None else offset}: "
                          f"{message}")

    def need(self, n: int, what: str) -> None:
        if self.offset + n > len(self.data):
            raise self.fail(f"file ends inside {what} ({len(self.data) - self.offset} of {n} "
                            "bytes left); truncated or not a COLMAP binary file")

    def unpack(self, fmt: struct.Struct, what: str) -> tuple:
        self.need(fmt.size, what)
        values = fmt.unpack_from(self.data, self.offset)
        self.offset += fmt.size
        return values

    def array(self, dtype: np.dtype, count: int, what: str) -> np.ndarray:
        self.need(dtype.itemsize * count, what)
        out = np.frombuffer(self.data, dtype=dtype, count=count, offset=self.offset)
        self.offset += dtype.itemsize * count
        return out

    def count(self, min_record: int, what: str) -> int:
        (n,) = self.unpack(_COUNT, f"the number of {what}")
        room = (len(self.data) - self.offset) // min_record
        if n > room:
            raise self.fail(f"header declares {n} {what} but the file holds at most {room}; "
                            "truncated or not a COLMAP binary file", 0)
        return n

    def string(self, what: str) -> str:
        end = self.data.find(b"\0", self.offset)
        if end < 0:
            raise self.fail(f"{what} has no terminating NUL byte")
        raw = self.data[self.offset:end]
        try:
            text = raw.decode("utf-8")
        except UnicodeDecodeError as err:
            raise self.fail(f"{what} is not UTF-8 ({err.reason})") from None
        self.offset = end + 1
        return text

    def done(self, what: str) -> None:
        if self.offset != len(self.data):
            raise self.fail(f"{len(self.data) - self.offset} bytes after the last {what}")


def read_cameras_bin(path: str | Path) -> dict[int, ColmapCamera]:
    """Parse a COLMAP ``cameras.bin``.

    Raises:
        ValueError: ``"<path>: byte <offset>: ..."`` for a truncated file, a count the file
            cannot hold, an unknown model id, a non-positive size, a non-finite parameter or
            a duplicate id.
    """
    r = _Reader(Path(path))
    n = r.count(_CAMERA_HEAD.size, "cameras")
    cameras: dict[int, ColmapCamera] = {}
    for i in range(n):
        start = r.offset
        camera_id, model_id, width, height = r.unpack(_CAMERA_HEAD, f"camera {i}")
        if model_id not in _MODEL_NAMES:
            raise r.fail(f"camera {camera_id}: unknown COLMAP camera model id {model_id}", start)
        model = _MODEL_NAMES[model_id]
        params = r.array(np.dtype("<f8"), COLMAP_MODEL_IDS[model][1], f"camera {camera_id}")
        where = f"{r.path}: byte {start}: camera {camera_id}"
        camera = _check_camera(camera_id, model, width, height, tuple(params.tolist()), where)
        if camera_id in cameras:
            raise r.fail(f"duplicate camera id {camera_id}", start)
        cameras[camera_id] = camera
    r.done("camera")
    return cameras


def read_images_bin(path: str | Path) -> dict[int, ColmapImage]:
    """Parse a COLMAP ``images.bin``.

    Raises:
        ValueError: ``"<path>: byte <offset>: ..."`` for a truncated file, a count the file
            cannot hold, a non-finite pose, a zero quaternion, a name that is not UTF-8 or a
            duplicate id.
    """
    r = _Reader(Path(path))
    n = r.count(_IMAGE_HEAD.size + 1 + _COUNT.size, "images")
    images: dict[int, ColmapImage] = {}
    for i in range(n):
        start = r.offset
        image_id, *pose, camera_id = r.unpack(_IMAGE_HEAD, f"image {i}")
        if not all(math.isfinite(v) for v in pose):
            raise r.fail(f"image {image_id}: pose {pose} is not finite", start)
        if not any(pose[:4]):
            raise r.fail(f"image {image_id}: quaternion (qw, qx, qy, qz) is zero", start)
        name = r.string(f"image {image_id}'s name")
        (m,) = r.unpack(_COUNT, f"image {image_id}'s number of points")
        pts = r.array(_POINT2D, m, f"image {image_id}'s points")
        xy = np.stack((pts["x"], pts["y"]), axis=-1)
        if not np.isfinite(xy).all():
            raise r.fail(f"image {image_id}: a keypoint is not finite", start)
        if image_id in images:
            raise r.fail(f"duplicate image id {image_id}", start)
        images[image_id] = ColmapImage(image_id, tuple(pose[:4]), tuple(pose[4:]), camera_id,
                                       name, torch.from_numpy(xy),
                                       torch.from_numpy(pts["id"].copy()))
    r.done("image")
    return images


def _gather(data: bytes, starts: np.ndarray, size: int) -> np.ndarray:
    """``(len(starts), size)`` bytes of ``data`` from each start offset."""
    raw = np.frombuffer(data, dtype=np.uint8)
    return raw[starts[:, None] + np.arange(size)]


def read_points3d_bin(path: str | Path) -> ColmapPoints:
    """Parse a COLMAP ``points3D.bin``.

    Raises:
        ValueError: ``"<path>: byte <offset>: ..."`` for a truncated file, a count the file
            cannot hold, a non-finite coordinate or a duplicate id.
    """
    r = _Reader(Path(path))
    n = r.count(_POINT_HEAD.size, "points")
    # One pass over the variable-length records finds where each starts; the fields are then
    # decoded for all points at once.
    starts = np.empty(n, dtype=np.int64)
    lengths = np.empty(n, dtype=np.int64)
    unpack_length = struct.Struct("<Q").unpack_from
    head, size, offset, end = _POINT_HEAD.size, _TRACK.itemsize, r.offset, len(r.data)
    for i in range(n):
        if offset + head > end:
            r.offset = offset
            r.need(head, f"point {i}")
        (length,) = unpack_length(r.data, offset + head - 8)
        starts[i], lengths[i] = offset, length
        offset += head + size * length
        if offset > end:
            r.offset = starts[i] + head
            r.need(size * length, f"point {i}'s track")
    r.offset = offset
    r.done("point")
    fields = np.dtype([("id", "<u8"), ("xyz", "<f8", 3), ("rgb", "u1", 3), ("error", "<f8"),
                       ("length", "<u8")])
    heads = _gather(r.data, starts, head).view(fields)[:, 0]
    offsets = np.concatenate(([0], np.cumsum(lengths)))
    total = int(offsets[-1])
    # entry j of point i starts at starts[i] + head + size * j, j = flat index - offsets[i]
    track_starts = np.repeat(starts + head - size * offsets[:-1], lengths) + size * np.arange(total)
    track = _gather(r.data, track_starts, size).view(_TRACK)[:, 0]
    flat = np.stack((track["image_id"], track["point2d_idx"]), axis=-1).astype(np.int64)
    xyz, err = heads["xyz"].astype(np.float64), heads["error"].astype(np.float64)
    finite = np.isfinite(xyz).all(-1) & np.isfinite(err)
    if not finite.all():
        bad = int(heads["id"][~finite][0])
        raise ValueError(f"{r.path}: point {bad} has a non-finite coordinate or error")
    points = ColmapPoints(torch.from_numpy(heads["id"].astype(np.int64)), torch.from_numpy(xyz),
                          torch.from_numpy(heads["rgb"].copy()), torch.from_numpy(err),
                          [torch.from_numpy(flat[a:b]) for a, b in
                           zip(offsets[:-1].tolist(), offsets[1:].tolist(), strict=True)])
    _check_unique_ids(points, r.path)
    return points


def write_cameras_bin(
    path: str | Path, cameras: Mapping[int, ColmapCamera] | Iterable[ColmapCamera]
) -> None:
    """Write ``cameras.bin`` as COLMAP does; :func:`read_cameras_bin` gives it back exactly."""
    cams = _as_list(cameras)
    chunks = [_COUNT.pack(len(cams))]
    for c in cams:
        _check_writable_camera(c)
        chunks.append(_CAMERA_HEAD.pack(c.camera_id, COLMAP_MODEL_IDS[c.model][0], c.width,
                                        c.height))
        chunks.append(np.asarray(c.params, dtype="<f8").tobytes())
    Path(path).write_bytes(b"".join(chunks))


def write_images_bin(
    path: str | Path, images: Mapping[int, ColmapImage] | Iterable[ColmapImage]
) -> None:
    """Write ``images.bin`` as COLMAP does; :func:`read_images_bin` gives it back exactly."""
    imgs = _as_list(images)
    chunks = [_COUNT.pack(len(imgs))]
    for im in imgs:
        _check_writable_name(im)
        chunks.append(_IMAGE_HEAD.pack(im.image_id, *im.q_wxyz, *im.t, im.camera_id))
        chunks.append(im.name.encode("utf-8") + b"\0")
        pts = np.empty(len(im.point3d_ids), dtype=_POINT2D)
        xy = im.points2d.detach().to(torch.float64).numpy().reshape(-1, 2)
        pts["x"], pts["y"], pts["id"] = xy[:, 0], xy[:, 1], im.point3d_ids.numpy()
        chunks.append(_COUNT.pack(len(pts)) + pts.tobytes())
    Path(path).write_bytes(b"".join(chunks))


def write_points3d_bin(path: str | Path, points: ColmapPoints) -> None:
    """Write ``points3D.bin`` as COLMAP does; :func:`read_points3d_bin` gives it back exactly."""
    chunks = [_COUNT.pack(len(points.point3d_ids))]
    rows = zip(points.point3d_ids.tolist(), points.points_world.tolist(), points.colors.tolist(),
               points.errors.tolist(), points.tracks, strict=True)
    for pid, xyz, rgb, e, track in rows:
        t = track.numpy().reshape(-1, 2)
        if (t < 0).any() or (t > 0xFFFFFFFF).any():
            raise ValueError(f"point {pid}: track entries must fit COLMAP's uint32")
        chunks.append(_POINT_HEAD.pack(pid, *xyz, *rgb, e, len(t)))
        chunks.append(t.astype("<u4").tobytes())
    Path(path).write_bytes(b"".join(chunks))


# --------------------------------------------------------------------------------------------
# COLMAP cameras <-> torchcam3d cameras


def colmap_to_camera(
    colmap_camera: ColmapCamera,
    cam_from_world: torch.Tensor | None = None,
    *,
    dtype: torch.dtype = torch.float64,
    **camera_kwargs: Any,
):
    """torchcam3d camera batch of one COLMAP camera (shared intrinsics) and N poses.

    Args:
        colmap_camera: the intrinsics.
        cam_from_world: ``(N, 4, 4)`` poses of the images taken with it; identity if None.
        dtype: floating dtype of the camera when ``cam_from_world`` is None.
        **camera_kwargs: forwarded to the camera constructor.

    Returns:
        :class:`FisheyeCamera` for the fisheye models, else :class:`PinholeCamera` (see the
        table in the module docstring).

    Raises:
        ValueError: naming the model, for a camera without an exact torchcam3d module.
    """
    c = colmap_camera
    reason = unsupported_reason(c.model, c.params)
    if reason is not None:
        raise ValueError(f"camera {c.camera_id}: {reason}")
    spec = _SPECS[c.model]
    if cam_from_world is None:
        cam_from_world = torch.eye(4, dtype=dtype)[None]
    cam_from_world = cam_from_world.reshape(-1, 4, 4)
    dtype, device = cam_from_world.dtype, cam_from_world.device
    n = len(cam_from_world)
    p = torch.tensor(c.params, dtype=dtype, device=device)
    ifx, ify, icx, icy = spec.intrinsics
    K = torch.zeros(3, 3, dtype=dtype, device=device)
    K[0, 0], K[1, 1], K[0, 2], K[1, 2], K[2, 2] = p[ifx], p[ify], p[icx], p[icy], 1.0
    distortion = None
    if spec.distortion:
        zero = p.new_zeros(())
        distortion = torch.stack([zero if i is None else p[i] for i in spec.distortion])
        distortion = distortion.expand(n, -1).contiguous()
    cls = FisheyeCamera if spec.fisheye else PinholeCamera
    return cls(K=K.expand(n, 3, 3).contiguous(), cam_from_world=cam_from_world,
               height=c.height, width=c.width, distortion=distortion, **camera_kwargs)


def _smallest_model(fisheye: bool, same_f: bool, dist: list[float]) -> str:
    d = dist + [0.0] * (8 - len(dist))
    if fisheye:
        if not any(d):
            return "SIMPLE_FISHEYE" if same_f else "FISHEYE"
        if same_f and not any(d[2:]):
            return "SIMPLE_RADIAL_FISHEYE" if d[1] == 0 else "RADIAL_FISHEYE"
        return "OPENCV_FISHEYE"
    if not any(d):
        return "SIMPLE_PINHOLE" if same_f else "PINHOLE"
    if same_f and not any(d[2:]):
        return "SIMPLE_RADIAL" if d[1] == 0 else "RADIAL"
    return "OPENCV" if not any(d[4:]) else "FULL_OPENCV"


def camera_to_colmap(cam, *, model: str | None = None, camera_id: int = 1) -> ColmapCamera:
    """The COLMAP camera of a torchcam3d camera batch whose cameras share their intrinsics.

    Args:
        cam: :class:`PinholeCamera` or :class:`FisheyeCamera`.
        model: COLMAP model to write; None picks the smallest model that represents the camera
            exactly (``OPENCV_FISHEYE`` and its special cases for fisheye cameras).
        camera_id: COLMAP camera id.

    Raises:
        ValueError: if the cameras of the batch have different intrinsics, if the camera has
            skew, or if ``model`` cannot represent it exactly (e.g. SIMPLE_PINHOLE with
            ``fx != fy``, or a model without the camera's non-zero distortion terms).
    """
    fisheye = isinstance(cam, FisheyeCamera)
    if not isinstance(cam, (PinholeCamera, FisheyeCamera)):
        raise TypeError(f"COLMAP needs a PinholeCamera or FisheyeCamera, got {type(cam).__name__}")
    K = cam.K.detach().to(torch.float64)
    dist_t = cam.distortion
    dist_t = None if dist_t is None else dist_t.detach().to(torch.float64)
    same = bool((K == K[0]).all()) and (dist_t is None or bool((dist_t == dist_t[0]).all()))
    if not same:
        raise ValueError("the cameras of the batch have different intrinsics; a COLMAP camera id "
                         "holds one set (write one camera id per camera, cam[i])")
    if K[0, 0, 1] != 0:
        raise ValueError("camera has skew K[0, 1] != 0; COLMAP models have none")
    fx, fy, cx, cy = (float(K[0, 0, 0]), float(K[0, 1, 1]), float(K[0, 0, 2]), float(K[0, 1, 2]))
    dist = [] if dist_t is None else dist_t[0].tolist()
    if model is None:
        model = _smallest_model(fisheye, fx == fy, dist)
    if model not in _SPECS:
        raise ValueError(f"COLMAP camera model {model!r} cannot be written from a torchcam3d "
                         f"camera; choose one of {', '.join(_SPECS)}")
    spec = _SPECS[model]
    if spec.fisheye != fisheye:
        raise ValueError(f"model {model} does not match a {type(cam).__name__}")
    ifx, ify, icx, icy = spec.intrinsics
    if ifx == ify and fx != fy:
        raise ValueError(f"model {model} has one focal length but fx={fx!r} != fy={fy!r}")
    params = [0.0] * COLMAP_MODEL_IDS[model][1]
    params[ifx], params[ify], params[icx], params[icy] = fx, fy, cx, cy
    for i, value in spec.fixed + spec.free:
        params[i] = value
    padded = dist + [0.0] * max(0, len(spec.distortion) - len(dist))
    for j, value in enumerate(padded):
        i = spec.distortion[j] if j < len(spec.distortion) else None
        if i is None:
            if value != 0:
                raise ValueError(f"model {model} cannot represent distortion coefficient {j} "
                                 f"= {value!r}")
        else:
            params[i] = value
    return ColmapCamera(camera_id, model, cam.width, cam.height, tuple(params))


# --------------------------------------------------------------------------------------------
# whole models

_FILES = ("cameras", "images", "points3D")
_READERS = {
    "txt": (read_cameras_txt, read_images_txt, read_points3d_txt),
    "bin": (read_cameras_bin, read_images_bin, read_points3d_bin),
}
_WRITERS = {
    "txt": (write_cameras_txt, write_images_txt, write_points3d_txt),
    "bin": (write_cameras_bin, write_images_bin, write_points3d_bin),
}


@dataclass
class ColmapModel:
    """A COLMAP model read by :func:`read_colmap_model`.

    Attributes:
        cameras: ``{camera_id: camera}``: one torchcam3d camera batch per COLMAP camera, holding
            the poses of its images in ascending image-id order (cameras without images, and
            cameras listed in ``unsupported``, are left out here but kept in
            ``colmap_cameras``).
        image_ids: ``{camera_id: [image_id, ...]}`` matching the batch order.
        image_names: ``{camera_id: [name, ...]}`` matching the batch order.
        colmap_cameras: every parsed camera.
        images: every parsed image (keypoints included).
        points: the parsed 3D points, or None when the folder has none.
        unsupported: ``{camera_id: reason}`` for cameras without a torchcam3d module.
        format: ``"bin"`` or ``"txt"``, the files read.
    """

    cameras: dict[int, Any]
    image_ids: dict[int, list[int]]
    image_names: dict[int, list[str]]
    colmap_cameras: dict[int, ColmapCamera]
    images: dict[int, ColmapImage]
    points: ColmapPoints | None = None
    unsupported: dict[int, str] = field(default_factory=dict)
    format: str = "txt"

    def write(self, folder: str | Path, *, format: Literal["bin", "txt"] = "bin") -> None:
        """Write the parsed model (cameras, images with keypoints, points) back out as it was.

        Camera modules are not consulted: use :func:`write_colmap_model` to write cameras
        that changed (refined poses, say).
        """
        _write_files(Path(folder), format, self.colmap_cameras, self.images,
                     self.points if self.points is not None else ColmapPoints.empty())


def _write_files(folder: Path, format: str, cameras, images, points) -> None:
    if format not in _WRITERS:
        raise ValueError(f"format must be 'bin' or 'txt', got {format!r}")
    folder.mkdir(parents=True, exist_ok=True)
    write_cameras, write_images, write_points = _WRITERS[format]
    write_cameras(folder / f"cameras.{format}", cameras)
    write_images(folder / f"images.{format}", images)
    write_points(folder / f"points3D.{format}", points)


def _model_format(folder: Path, format: str) -> str:
    if format not in ("auto", "bin", "txt"):
        raise ValueError(f"format must be 'auto', 'bin' or 'txt', got {format!r}")
    if not folder.is_dir():
        raise FileNotFoundError(f"{folder} is not a folder")
    found = [f for f in ("bin", "txt") if all((folder / f"{name}.{f}").is_file()
                                            for name in ("cameras", "images"))]
    if format != "auto":
        if format not in found:
            raise FileNotFoundError(f"{folder} has no cameras.{format} and images.{format}")
        return format
    if not found:
        present = sorted(p.name for p in folder.iterdir() if p.suffix in (".bin", ".txt"))
        raise FileNotFoundError(f"{folder} holds no COLMAP model (cameras and images, .bin or "
                                f".txt); found {present or 'no .bin/.txt files'}")
    return found[0]  # binary first, as COLMAP itself reads


def read_colmap_model(
    folder: str | Path,
    *,
    format: Literal["auto", "bin", "txt"] = "auto",
    dtype: torch.dtype = torch.float64,
    **camera_kwargs: Any,
) -> ColmapModel:
    """Read a COLMAP model folder (binary or text) into camera batches.

    Args:
        folder: holds ``cameras``, ``images`` and optionally ``points3D`` (``.bin`` or
            ``.txt``), as COLMAP's mapper writes into ``sparse/0``.
        format: ``"auto"`` reads the binary files when both kinds are present.
        dtype: floating dtype of the camera modules.
        **camera_kwargs: forwarded to the camera constructors.

    Raises:
        FileNotFoundError: if the folder holds no model.
        ValueError: for malformed files, an image referring to an unknown camera, or a track
            entry that the images do not link back.

    Warns:
        UserWarning: once, naming the cameras that have no torchcam3d module (they are listed
        in ``unsupported``; the rest of the model loads).
    """
    folder = Path(folder)
    fmt = _model_format(folder, format)
    read_cameras, read_images, read_points = _READERS[fmt]
    colmap_cameras = read_cameras(folder / f"cameras.{fmt}")
    images = read_images(folder / f"images.{fmt}")
    by_camera: dict[int, list[ColmapImage]] = {}
    for image_id in sorted(images):
        im = images[image_id]
        if im.camera_id not in colmap_cameras:
            raise ValueError(f"{folder / f'images.{fmt}'}: image {image_id} refers to camera "
                             f"{im.camera_id}, which is not in cameras.{fmt}")
        by_camera.setdefault(im.camera_id, []).append(im)
    points_file = folder / f"points3D.{fmt}"
    points = read_points(points_file) if points_file.is_file() else None
    if points is not None:
        _check_tracks(points, images, points_file)
    unsupported = {cid: reason for cid, c in colmap_cameras.items()
                   if (reason := unsupported_reason(c.model, c.params)) is not None}
    if unsupported:
        listed = "; ".join(f"camera {cid}: {r}" for cid, r in unsupported.items())
        warnings.warn(f"{folder}: {len(unsupported)} camera(s) left out of .cameras ({listed})",
                      UserWarning, stacklevel=2)
    cameras = {}
    for camera_id, ims in by_camera.items():
        if camera_id in unsupported:
            continue
        poses = torch.stack([im.cam_from_world(dtype) for im in ims])
        cameras[camera_id] = colmap_to_camera(colmap_cameras[camera_id], poses, **camera_kwargs)
    kept = {k: v for k, v in by_camera.items() if k not in unsupported}
    return ColmapModel(cameras, {k: [im.image_id for im in v] for k, v in kept.items()},
                       {k: [im.name for im in v] for k, v in kept.items()},
                       colmap_cameras, images, points, unsupported, fmt)


def _check_tracks(points: ColmapPoints, images: dict[int, ColmapImage], path: Path) -> None:
    """Every track entry must name an image keypoint that refers back to the point."""
    if not points.tracks:
        return
    lengths = np.array([t.shape[0] for t in points.tracks])
    entries = torch.cat(points.tracks).numpy().reshape(-1, 2)
    owner = np.repeat(points.point3d_ids.numpy(), lengths)
    order = np.argsort(entries[:, 0], kind="stable")
    entries, owner = entries[order], owner[order]
    image_ids, starts = np.unique(entries[:, 0], return_index=True)
    bounds = np.append(starts, len(entries))
    for image_id, lo, hi in zip(image_ids.tolist(), bounds[:-1], bounds[1:], strict=True):
        idx, pids = entries[lo:hi, 1], owner[lo:hi]
        im = images.get(image_id)
        links = im.point3d_ids.numpy() if im is not None else np.zeros(0, dtype=np.int64)
        ok = (idx >= 0) & (idx < len(links))
        ok[ok] = links[idx[ok]] == pids[ok]
        if not ok.all():
            j = int(np.flatnonzero(~ok)[0])
            raise ValueError(f"{path}: point {int(pids[j])} lists (image {image_id}, keypoint "
                             f"{int(idx[j])}), which the images do not link to it")


def _pose_to_colmap(cam_from_world: torch.Tensor) -> tuple[tuple[float, ...], tuple[float, ...]]:
    T = cam_from_world.detach().to(torch.float64)
    q = matrix_to_quaternion(T[:3, :3])
    if q[0] < 0:  # COLMAP writes qw >= 0; q and -q are the same rotation
        q = -q
    return tuple(q.tolist()), tuple(T[:3, 3].tolist())


def write_colmap_model(
    folder: str | Path,
    cameras: Mapping[int, Any],
    image_names: Mapping[int, list[str]],
    *,
    models: Mapping[int, str] | None = None,
    image_ids: Mapping[int, list[int]] | None = None,
    points: ColmapPoints | None = None,
    format: Literal["bin", "txt"] = "txt",
) -> None:
    """Write camera batches as a COLMAP model (``cameras``, ``images``, ``points3D``).

    The images carry no keypoints; ``points3D`` holds ``points`` without tracks, or nothing.
    COLMAP, pycolmap and the loaders built on them (nerfstudio, gsplat) read the result.

    Args:
        folder: output folder (created).
        cameras: ``{camera_id: camera batch}``, each batch sharing its intrinsics.
        image_names: ``{camera_id: [name per camera of the batch]}``.
        models: COLMAP model per camera id (default: smallest exact model).
        image_ids: image ids per camera id (default: 1, 2, ... in order).
        points: 3D points to write (their tracks must be empty: the images have no keypoints).
        format: ``"txt"`` or ``"bin"``.
    """
    colmap_cameras, images = [], []
    next_id = 1
    seen_ids: set[int] = set()
    for camera_id, cam in cameras.items():
        model = None if models is None else models.get(camera_id)
        colmap_cameras.append(camera_to_colmap(cam, model=model, camera_id=camera_id))
        names = list(image_names[camera_id])
        ids = list(image_ids[camera_id]) if image_ids is not None else list(
            range(next_id, next_id + len(cam)))
        if len(names) != len(cam) or len(ids) != len(cam):
            raise ValueError(f"camera {camera_id}: {len(cam)} cameras but {len(names)} names and "
                             f"{len(ids)} image ids")
        if seen_ids & set(ids):
            raise ValueError(f"camera {camera_id}: image ids {sorted(seen_ids & set(ids))} are "
                             "used twice")
        seen_ids |= set(ids)
        next_id = max([next_id - 1, *ids]) + 1
        for i, (name, image_id) in enumerate(zip(names, ids, strict=True)):
            q, t = _pose_to_colmap(cam.cam_from_world[i])
            images.append(ColmapImage(image_id, q, t, camera_id, name))
    if points is None:
        points = ColmapPoints.empty()
    elif any(len(t) for t in points.tracks):
        raise ValueError("points with tracks need the images' keypoints; write a ColmapModel "
                         "with ColmapModel.write instead")
    _write_files(Path(folder), format, colmap_cameras,
                 sorted(images, key=lambda im: im.image_id), points)
