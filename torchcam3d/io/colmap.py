"""COLMAP text models: ``cameras.txt``, ``images.txt`` and their torchcam3d cameras.

COLMAP's conventions are torchcam3d's: OpenCV camera frame, ``cam_from_world`` stored as a
unit quaternion ``(qw, qx, qy, qz)`` and a translation, and pixel coordinates whose origin is
the top-left *corner* of the image (the centre of the top-left pixel is ``(0.5, 0.5)``). So no
axis flips and no principal point shift happen here; the camera models map to torchcam3d
distortion vectors in OpenCV order:

=================  ==============================================  ============================
COLMAP model       params                                          torchcam3d
=================  ==============================================  ============================
SIMPLE_PINHOLE     f, cx, cy                                       pinhole, no distortion
PINHOLE            fx, fy, cx, cy                                  pinhole, no distortion
SIMPLE_RADIAL      f, cx, cy, k                                    Brown-Conrady (k, 0, 0, 0, 0)
RADIAL             f, cx, cy, k1, k2                               (k1, k2, 0, 0, 0)
OPENCV             fx, fy, cx, cy, k1, k2, p1, p2                  (k1, k2, p1, p2, 0)
FULL_OPENCV        fx, fy, cx, cy, k1, k2, p1, p2, k3, k4, k5, k6  (k1, k2, p1, p2, k3..k6)
OPENCV_FISHEYE     fx, fy, cx, cy, k1, k2, k3, k4                  fisheye (k1, k2, k3, k4)
=================  ==============================================  ============================

Files are parsed as plain text (nothing is evaluated); a malformed line raises
``ValueError("<file>:<line>: ...")``. Numbers are written with Python's shortest round-trip
``repr``, so text -> cameras -> text reproduces every camera parameter bit for bit.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from ..lie import matrix_to_quaternion, quaternion_to_matrix, se3_from_rt

__all__ = [
    "COLMAP_MODELS",
    "ColmapCamera",
    "ColmapImage",
    "ColmapModel",
    "read_cameras_txt",
    "read_images_txt",
    "write_cameras_txt",
    "write_images_txt",
    "colmap_to_camera",
    "camera_to_colmap",
    "read_colmap_model",
    "write_colmap_model",
    "ColmapPoints",
    "read_points3d_txt",
    "write_points3d_txt",
]

#: Number of parameters of each supported COLMAP camera model.
COLMAP_MODELS: dict[str, int] = {
    "SIMPLE_PINHOLE": 3,
    "PINHOLE": 4,
    "SIMPLE_RADIAL": 4,
    "RADIAL": 5,
    "OPENCV": 8,
    "OPENCV_FISHEYE": 8,
    "FULL_OPENCV": 12,
}

# Positions of (fx, fy, cx, cy) in the params, and how the rest maps onto the torchcam3d
# distortion vector (index into params, or None for a zero).
_INTRINSICS = {
    "SIMPLE_PINHOLE": (0, 0, 1, 2),
    "PINHOLE": (0, 1, 2, 3),
    "SIMPLE_RADIAL": (0, 0, 1, 2),
    "RADIAL": (0, 0, 1, 2),
    "OPENCV": (0, 1, 2, 3),
    "OPENCV_FISHEYE": (0, 1, 2, 3),
    "FULL_OPENCV": (0, 1, 2, 3),
}
_DISTORTION: dict[str, tuple[int | None, ...]] = {
    "SIMPLE_PINHOLE": (),
    "PINHOLE": (),
    "SIMPLE_RADIAL": (3, None, None, None, None),
    "RADIAL": (3, 4, None, None, None),
    "OPENCV": (4, 5, 6, 7, None),
    "OPENCV_FISHEYE": (4, 5, 6, 7),
    "FULL_OPENCV": (4, 5, 6, 7, 8, 9, 10, 11),
}


@dataclass(frozen=True)
class ColmapCamera:
    """One line of ``cameras.txt``: ``CAMERA_ID MODEL WIDTH HEIGHT PARAMS[]``."""

    camera_id: int
    model: str
    width: int
    height: int
    params: tuple[float, ...]


@dataclass
class ColmapImage:
    """One image of ``images.txt`` (two lines).

    Attributes:
        image_id: COLMAP image id.
        q_wxyz: unit quaternion ``(qw, qx, qy, qz)`` of the ``cam_from_world`` rotation.
        t: translation of ``cam_from_world``, world units.
        camera_id: id of its camera in ``cameras.txt``.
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


def _data_lines(path: Path) -> Iterable[tuple[int, str]]:
    with open(path, encoding="utf-8") as f:
        for lineno, line in enumerate(f, start=1):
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


def read_cameras_txt(path: str | Path) -> dict[int, ColmapCamera]:
    """Parse a COLMAP ``cameras.txt``.

    Returns:
        ``{camera_id: ColmapCamera}`` in file order.

    Example:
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
        model = tokens[1]
        if model not in COLMAP_MODELS:
            raise ValueError(f"{where}: unknown or unsupported camera model {model!r}; supported: "
                             f"{', '.join(COLMAP_MODELS)}")
        width = _parse_int(tokens[2], "WIDTH", where)
        height = _parse_int(tokens[3], "HEIGHT", where)
        if width <= 0 or height <= 0:
            raise ValueError(f"{where}: image size must be positive, got {width} x {height}")
        params = tuple(_parse_float(tok, f"parameter {i}", where)
                       for i, tok in enumerate(tokens[4:]))
        if len(params) != COLMAP_MODELS[model]:
            raise ValueError(f"{where}: model {model} has {COLMAP_MODELS[model]} parameters, "
                             f"got {len(params)}")
        if camera_id in cameras:
            raise ValueError(f"{where}: duplicate CAMERA_ID {camera_id}")
        cameras[camera_id] = ColmapCamera(camera_id, model, width, height, params)
    return cameras


def _parse_points2d(tokens: list[str], where: str) -> tuple[torch.Tensor, torch.Tensor]:
    if len(tokens) % 3:
        raise ValueError(f"{where}: POINTS2D must be triples (X, Y, POINT3D_ID), got "
                         f"{len(tokens)} values")
    xy = [_parse_float(tok, "POINTS2D coordinate", where)
          for i, tok in enumerate(tokens) if i % 3 != 2]
    ids = [_parse_int(tok, "POINT3D_ID", where) for tok in tokens[2::3]]
    return (torch.tensor(xy, dtype=torch.float64).reshape(-1, 2),
            torch.tensor(ids, dtype=torch.int64))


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


def _fmt(x: float) -> str:
    return repr(float(x))


def write_cameras_txt(
    path: str | Path, cameras: Mapping[int, ColmapCamera] | Iterable[ColmapCamera]
) -> None:
    """Write ``cameras.txt``; numbers round-trip exactly through :func:`read_cameras_txt`."""
    cams = list(cameras.values()) if isinstance(cameras, Mapping) else list(cameras)
    out = ["# Camera list with one line of data per camera:",
           "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]",
           f"# Number of cameras: {len(cams)}"]
    for c in cams:
        if c.model not in COLMAP_MODELS or len(c.params) != COLMAP_MODELS[c.model]:
            raise ValueError(f"camera {c.camera_id}: model {c.model!r} with {len(c.params)} "
                             "parameters is not a valid COLMAP camera")
        out.append(" ".join([str(c.camera_id), c.model, str(c.width), str(c.height),
                             *map(_fmt, c.params)]))
    Path(path).write_text("\n".join(out) + "\n", encoding="utf-8")


def write_images_txt(
    path: str | Path, images: Mapping[int, ColmapImage] | Iterable[ColmapImage]
) -> None:
    """Write ``images.txt`` (two lines per image); numbers round-trip exactly."""
    imgs = list(images.values()) if isinstance(images, Mapping) else list(images)
    out = ["# Image list with two lines of data per image:",
           "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME",
           "#   POINTS2D[] as (X, Y, POINT3D_ID)",
           f"# Number of images: {len(imgs)}"]
    for im in imgs:
        if not im.name or im.name != im.name.strip() or "\n" in im.name:
            raise ValueError(f"image {im.image_id}: name {im.name!r} cannot be written")
        out.append(" ".join([str(im.image_id), *map(_fmt, im.q_wxyz), *map(_fmt, im.t),
                             str(im.camera_id), im.name]))
        xy, ids = im.points2d.tolist(), im.point3d_ids.tolist()
        out.append(" ".join(f"{_fmt(x)} {_fmt(y)} {int(i)}"
                            for (x, y), i in zip(xy, ids, strict=True)))
    Path(path).write_text("\n".join(out) + "\n", encoding="utf-8")


@dataclass
class ColmapPoints:
    """``points3D.txt``: ``POINT3D_ID X Y Z R G B ERROR TRACK[] as (IMAGE_ID, POINT2D_IDX)``.

    Attributes:
        point3d_ids: ``(P,)`` int64.
        points_world: ``(P, 3)`` float64 world coordinates.
        colors: ``(P, 3)`` uint8 RGB.
        errors: ``(P,)`` float64 mean reprojection error, pixels.
        tracks: P tensors ``(T_i, 2)`` int64 of ``(image_id, point2d_index)``.
    """

    point3d_ids: torch.Tensor
    points_world: torch.Tensor
    colors: torch.Tensor
    errors: torch.Tensor
    tracks: list[torch.Tensor]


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
        track = [_parse_int(t, "TRACK entry", where) for t in tokens[8:]]
        tracks.append(torch.tensor(track, dtype=torch.int64).reshape(-1, 2))
    return ColmapPoints(torch.tensor(ids, dtype=torch.int64),
                        torch.tensor(xyz, dtype=torch.float64).reshape(-1, 3),
                        torch.tensor(rgb, dtype=torch.uint8).reshape(-1, 3),
                        torch.tensor(err, dtype=torch.float64), tracks)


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


def _camera_classes():
    from ..cameras import FisheyeCamera, PinholeCamera

    return PinholeCamera, FisheyeCamera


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
        :class:`FisheyeCamera` for OPENCV_FISHEYE, else :class:`PinholeCamera`.
    """
    c = colmap_camera
    if c.model not in COLMAP_MODELS:
        raise ValueError(f"unknown COLMAP camera model {c.model!r}")
    if cam_from_world is None:
        cam_from_world = torch.eye(4, dtype=dtype)[None]
    cam_from_world = cam_from_world.reshape(-1, 4, 4)
    dtype, device = cam_from_world.dtype, cam_from_world.device
    p = torch.tensor(c.params, dtype=dtype, device=device)
    ifx, ify, icx, icy = _INTRINSICS[c.model]
    K = torch.zeros(3, 3, dtype=dtype, device=device)
    K[0, 0], K[1, 1], K[0, 2], K[1, 2], K[2, 2] = p[ifx], p[ify], p[icx], p[icy], 1.0
    mapping = _DISTORTION[c.model]
    distortion = None
    if mapping:
        zero = p.new_zeros(())
        distortion = torch.stack([zero if i is None else p[i] for i in mapping])
        distortion = distortion.expand(len(cam_from_world), -1).contiguous()
    PinholeCamera, FisheyeCamera = _camera_classes()
    cls = FisheyeCamera if c.model == "OPENCV_FISHEYE" else PinholeCamera
    return cls(K=K.expand(len(cam_from_world), 3, 3).contiguous(), cam_from_world=cam_from_world,
               height=c.height, width=c.width, distortion=distortion, **camera_kwargs)


def _smallest_model(fisheye: bool, same_f: bool, dist: list[float]) -> str:
    if fisheye:
        return "OPENCV_FISHEYE"
    d = dist + [0.0] * (8 - len(dist))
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
            exactly.
        camera_id: id for ``cameras.txt``.

    Raises:
        ValueError: if the cameras of the batch have different intrinsics, if the camera has
            skew, or if ``model`` cannot represent it exactly (e.g. SIMPLE_PINHOLE with
            ``fx != fy``, or a model without the camera's non-zero distortion terms).
    """
    PinholeCamera, FisheyeCamera = _camera_classes()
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
    if model not in COLMAP_MODELS:
        raise ValueError(f"unknown COLMAP camera model {model!r}")
    if (model == "OPENCV_FISHEYE") != fisheye:
        raise ValueError(f"model {model} does not match a {type(cam).__name__}")
    ifx, ify, icx, icy = _INTRINSICS[model]
    if ifx == ify and fx != fy:
        raise ValueError(f"model {model} has one focal length but fx={fx!r} != fy={fy!r}")
    mapping = _DISTORTION[model]
    params = [0.0] * COLMAP_MODELS[model]
    params[ifx], params[ify], params[icx], params[icy] = fx, fy, cx, cy
    padded = dist + [0.0] * max(0, len(mapping) - len(dist))
    for j, value in enumerate(padded):
        i = mapping[j] if j < len(mapping) else None
        if i is None:
            if value != 0:
                raise ValueError(f"model {model} cannot represent distortion coefficient {j} "
                                 f"= {value!r}")
        else:
            params[i] = value
    return ColmapCamera(camera_id, model, cam.width, cam.height, tuple(params))


@dataclass
class ColmapModel:
    """A COLMAP text model read by :func:`read_colmap_model`.

    Attributes:
        cameras: ``{camera_id: camera}``: one torchcam3d camera batch per COLMAP camera, holding
            the poses of its images in ascending image-id order (cameras without images are
            left out here but kept in ``colmap_cameras``).
        image_ids: ``{camera_id: [image_id, ...]}`` matching the batch order.
        image_names: ``{camera_id: [name, ...]}`` matching the batch order.
        colmap_cameras: the parsed ``cameras.txt``.
        images: the parsed ``images.txt`` (keypoints included).
        points: the parsed ``points3D.txt``, or None when the folder has none.
    """

    cameras: dict[int, Any]
    image_ids: dict[int, list[int]]
    image_names: dict[int, list[str]]
    colmap_cameras: dict[int, ColmapCamera]
    images: dict[int, ColmapImage]
    points: ColmapPoints | None = None


def read_colmap_model(folder: str | Path, *, dtype: torch.dtype = torch.float64,
                      **camera_kwargs: Any) -> ColmapModel:
    """Read ``cameras.txt``, ``images.txt`` (and ``points3D.txt`` if present) into camera batches.

    Raises:
        FileNotFoundError: if a file is missing (binary models: convert them first with
            ``colmap model_converter --output_type TXT``).
        ValueError: for malformed files, or an image referring to an unknown camera.
    """
    folder = Path(folder)
    for name in ("cameras.txt", "images.txt"):
        if not (folder / name).is_file():
            binary = (folder / name.replace(".txt", ".bin")).exists()
            hint = (" (found a binary model; convert it with `colmap model_converter "
                    "--output_type TXT`)") if binary else ""
            raise FileNotFoundError(f"{folder / name} does not exist{hint}")
    colmap_cameras = read_cameras_txt(folder / "cameras.txt")
    images = read_images_txt(folder / "images.txt")
    by_camera: dict[int, list[ColmapImage]] = {}
    for image_id in sorted(images):
        im = images[image_id]
        if im.camera_id not in colmap_cameras:
            raise ValueError(f"{folder / 'images.txt'}: image {image_id} refers to CAMERA_ID "
                             f"{im.camera_id}, which is not in cameras.txt")
        by_camera.setdefault(im.camera_id, []).append(im)
    points_file = folder / "points3D.txt"
    points = read_points3d_txt(points_file) if points_file.is_file() else None
    if points is not None:
        _check_tracks(points, images, points_file)
    cameras = {}
    for camera_id, ims in by_camera.items():
        poses = torch.stack([im.cam_from_world(dtype) for im in ims])
        cameras[camera_id] = colmap_to_camera(colmap_cameras[camera_id], poses, **camera_kwargs)
    return ColmapModel(cameras, {k: [im.image_id for im in v] for k, v in by_camera.items()},
                       {k: [im.name for im in v] for k, v in by_camera.items()},
                       colmap_cameras, images, points)


def _check_tracks(points: ColmapPoints, images: dict[int, ColmapImage], path: Path) -> None:
    """Every track entry must name an image keypoint that refers back to the point."""
    for pid, track in zip(points.point3d_ids.tolist(), points.tracks, strict=True):
        for image_id, idx in track.tolist():
            im = images.get(image_id)
            ok = im is not None and 0 <= idx < len(im.point3d_ids)
            if not ok or int(im.point3d_ids[idx]) != pid:
                raise ValueError(f"{path}: point {pid} lists (image {image_id}, keypoint {idx}), "
                                 "which images.txt does not link to it")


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
) -> None:
    """Write ``cameras.txt`` and ``images.txt`` (without keypoints) for camera batches.

    Args:
        folder: output folder (created).
        cameras: ``{camera_id: camera batch}``, each batch sharing its intrinsics.
        image_names: ``{camera_id: [name per camera of the batch]}``.
        models: COLMAP model per camera id (default: smallest exact model).
        image_ids: image ids per camera id (default: 1, 2, ... in order).
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    colmap_cameras, images = [], []
    next_id = 1
    for camera_id, cam in cameras.items():
        model = None if models is None else models.get(camera_id)
        colmap_cameras.append(camera_to_colmap(cam, model=model, camera_id=camera_id))
        names = list(image_names[camera_id])
        ids = list(image_ids[camera_id]) if image_ids is not None else list(
            range(next_id, next_id + len(cam)))
        if len(names) != len(cam) or len(ids) != len(cam):
            raise ValueError(f"camera {camera_id}: {len(cam)} cameras but {len(names)} names and "
                             f"{len(ids)} image ids")
        next_id = max([next_id - 1, *ids]) + 1
        for i, (name, image_id) in enumerate(zip(names, ids, strict=True)):
            q, t = _pose_to_colmap(cam.cam_from_world[i])
            images.append(ColmapImage(image_id, q, t, camera_id, name))
    write_cameras_txt(folder / "cameras.txt", colmap_cameras)
    write_images_txt(folder / "images.txt", sorted(images, key=lambda im: im.image_id))
