"""Bundle Adjustment in the Large (BAL) text files, converted to and from torchcam3d cameras.

The BAL format (Agarwal et al. 2010, https://grail.cs.washington.edu/projects/bal/)::

    <num_cameras> <num_points> <num_observations>
    <camera_index> <point_index> <x> <y>          (num_observations lines)
    <camera parameters>                           (9 numbers per camera)
    <point coordinates>                           (3 numbers per point)

Each camera is ``(rx, ry, rz, tx, ty, tz, f, k1, k2)``: a Rodrigues rotation vector, a
translation, one focal length and two radial coefficients. BAL's model of a world point ``X``::

    P = R(r) X + t                  (BAL camera frame: the camera looks down -z, y up)
    p = -P[:2] / P[2]
    (x, y) = f (1 + k1 |p|^2 + k2 |p|^4) p       (pixels relative to the image centre, y up)

Conversion to torchcam3d (OpenCV camera frame, +y down, +z forward): with ``F = diag(1, -1, -1)``
(flip the y and z axes of the camera frame)::

    cam_from_world = [[F R, F t], [0, 1]]
    K = [[f, 0, 0], [0, f, 0], [0, 0, 1]]          (virtual principal point cx = cy = 0)
    distortion = (k1, k2, 0, 0, 0)                  (Brown-Conrady, OpenCV order)
    pixels (u, v) = (x, -y)

Indeed ``x_cv = (F P)_x / (F P)_z = p_x`` and ``y_cv = -p_y``; the radius is unchanged, so
``u = f r x_cv = x`` and ``v = f r y_cv = -y``. BAL has no image size: the principal point stays
at the image centre, which this module puts at pixel ``(0, 0)`` so that pixels, ``f``, ``k1``,
``k2`` and ``t`` convert *exactly* (sign flips only); ``height`` and ``width`` of the cameras
are metadata (by default the smallest even size with ``|u| <= width / 2``, ``|v| <= height /
2``), and image-bounds checks of the camera modules do not apply to these pixels. Rotations go
through ``so3_exp`` / ``so3_log`` (round trip to about 1e-15 in float64); writing the
:class:`BALProblem` read from a file reproduces it exactly (shortest round-trip ``repr``).

Files ending in ``.bz2`` are (de)compressed transparently.
"""

from __future__ import annotations

import bz2
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from .._checks import check_finite, check_shape
from ..lie import se3_from_rt, so3_exp, so3_log

__all__ = ["BALProblem", "bal_to_opencv", "opencv_to_bal", "read_bal", "write_bal"]

_FLIP = (1.0, -1.0, -1.0)


def _flip(like: torch.Tensor) -> torch.Tensor:
    return torch.tensor(_FLIP, dtype=like.dtype, device=like.device)


def bal_to_opencv(camera_params: torch.Tensor):
    """BAL camera parameters ``(N, 9)`` -> ``(K (N,3,3), cam_from_world (N,4,4), distortion
    (N,5))`` in torchcam3d's conventions (virtual principal point ``(0, 0)``).

    Examples:
        >>> K, T, d = bal_to_opencv(torch.tensor([[0.0, 0, 0, 1, 2, 3, 500, 0.1, 0.01]]))
        >>> T[0, :3, 3].tolist(), K[0, 0, 0].item(), d.shape
        ([1.0, -2.0, -3.0], 500.0, torch.Size([1, 5]))
    """
    check_shape(camera_params, ("N", 9), "camera_params")
    F = _flip(camera_params)
    R = F.unsqueeze(-1) * so3_exp(camera_params[:, :3])  # F @ R (row flips)
    T = se3_from_rt(R, F * camera_params[:, 3:6])
    N = camera_params.shape[0]
    K = camera_params.new_zeros(N, 3, 3)
    K[:, 0, 0] = K[:, 1, 1] = camera_params[:, 6]
    K[:, 2, 2] = 1
    dist = camera_params.new_zeros(N, 5)
    dist[:, :2] = camera_params[:, 7:9]
    return K, T, dist


def opencv_to_bal(K: torch.Tensor, cam_from_world: torch.Tensor, distortion: torch.Tensor | None):
    """Inverse of :func:`bal_to_opencv`: ``(N, 9)`` BAL camera parameters.

    Raises:
        ValueError: the cameras are outside BAL's model (``fx != fy``, a principal point other
            than ``(0, 0)``, skew, or distortion other than ``k1``, ``k2``).

    Examples:
        >>> p = torch.tensor([[0.1, -0.2, 0.3, 1, 2, 3, 500, 0.1, 0.01]], dtype=torch.float64)
        >>> torch.allclose(opencv_to_bal(*bal_to_opencv(p)), p, rtol=1e-15, atol=1e-15)
        True
    """
    check_shape(cam_from_world, ("N", 4, 4), "cam_from_world")
    N = cam_from_world.shape[0]
    check_shape(K, (N, 3, 3), "K")
    if bool((K[:, 0, 0] != K[:, 1, 1]).any()):
        raise ValueError("BAL cameras have one focal length: K[:, 0, 0] must equal K[:, 1, 1]")
    if bool((K[:, 0, 2] != 0).any() | (K[:, 1, 2] != 0).any() | (K[:, 0, 1] != 0).any()):
        raise ValueError("BAL cameras have the principal point at pixel (0, 0) and no skew")
    params = K.new_zeros(N, 9)
    if distortion is not None:
        check_shape(distortion, (N, None), "distortion")
        if distortion.shape[-1] > 2 and bool((distortion[:, 2:] != 0).any()):
            raise ValueError("BAL cameras have radial k1, k2 only: p1, p2, k3, ... must be zero")
        params[:, 7 : 7 + min(2, distortion.shape[-1])] = distortion[:, :2]
    F = _flip(K)
    params[:, :3] = so3_log(F.unsqueeze(-1) * cam_from_world[:, :3, :3])
    params[:, 3:6] = F * cam_from_world[:, :3, 3]
    params[:, 6] = K[:, 0, 0]
    return params


@dataclass
class BALProblem:
    """A BAL problem in BAL's own parameters (see the module docstring for the conversions).

    Attributes:
        camera_params: ``(N, 9)`` ``(rx, ry, rz, tx, ty, tz, f, k1, k2)`` per camera.
        points_world: ``(P, 3)`` world points.
        camera_index, point_index: ``(M,)`` long.
        observations: ``(M, 2)`` BAL pixels (relative to the image centre, y up).
    """

    camera_params: torch.Tensor
    points_world: torch.Tensor
    camera_index: torch.Tensor
    point_index: torch.Tensor
    observations: torch.Tensor

    @property
    def pixels(self) -> torch.Tensor:
        """``(M, 2)`` observations in torchcam3d's pixel convention, ``(x, -y)``."""
        return self.observations * self.observations.new_tensor([1.0, -1.0])

    def image_size(self) -> tuple[int, int]:
        """Virtual ``(height, width)``: the smallest even sizes bounding ``2 |v|``, ``2 |u|``."""
        if self.observations.numel() == 0:
            return 2, 2
        half = self.observations.abs().amax(0)
        w, h = (2 * max(1, math.ceil(float(v))) for v in half)
        return h, w

    def cameras(self, height: int | None = None, width: int | None = None):
        """The cameras as a :class:`~torchcam3d.cameras.PinholeCamera` (``D = 5``)."""
        from ..cameras import PinholeCamera

        h, w = self.image_size()
        K, T, dist = bal_to_opencv(self.camera_params)
        return PinholeCamera(K=K, cam_from_world=T, height=height or h, width=width or w,
                             distortion=dist)

    @classmethod
    def from_cameras(cls, cameras, points_world, camera_index, point_index, pixels) -> BALProblem:
        """Build from torchcam3d cameras (BAL's model, see :func:`opencv_to_bal`) and pixels."""
        dist = getattr(cameras, "distortion", None)
        params = opencv_to_bal(cameras.K.detach(), cameras.cam_from_world.detach(),
                               None if dist is None else dist.detach())
        obs = pixels.detach() * pixels.new_tensor([1.0, -1.0])
        return cls(params, points_world.detach(), camera_index.long(), point_index.long(), obs)


def _open(path: Path, mode: str):
    if path.suffix == ".bz2":
        return bz2.open(path, mode + "t", encoding="ascii")
    return open(path, mode, encoding="ascii")


def _parse_error(path, line_no: int, what: str) -> ValueError:
    return ValueError(f"{path}:{line_no}: {what}")


def _parse_numbers(path, lines, first_line_no: int, count: int, what: str) -> np.ndarray:
    """``count`` floats from ``lines`` (any layout), naming the line of a bad token."""
    tokens = " ".join(lines).split()
    if len(tokens) != count:
        raise ValueError(
            f"{path}: expected {count} numbers for {what} after line {first_line_no - 1}, found "
            f"{len(tokens)}"
        )
    try:
        return np.array(tokens, dtype=np.float64)
    except ValueError:
        for k, line in enumerate(lines):
            for tok in line.split():
                try:
                    float(tok)
                except ValueError:
                    raise _parse_error(path, first_line_no + k, f"{tok!r} is not a number in "
                                       f"{what}") from None
        raise


def read_bal(path: str | Path, *, dtype: torch.dtype = torch.float64) -> BALProblem:
    """Read a BAL problem file (``.txt`` or ``.bz2``).

    Args:
        path: the file.
        dtype: floating dtype of the returned tensors.

    Returns:
        :class:`BALProblem` (call ``.cameras()`` and ``.pixels`` for torchcam3d objects).

    Raises:
        ValueError: malformed content, naming the file and the line; indices out of range;
            non-finite numbers.

    Examples:
        >>> import tempfile, os
        >>> d = tempfile.mkdtemp(); f = os.path.join(d, "tiny.txt")
        >>> text = "1 1 1\\n0 0 -1.5 2.0\\n" + "0\\n" * 6 + "500\\n0\\n0\\n1\\n2\\n-9\\n"
        >>> _ = open(f, "w").write(text)
        >>> prob = read_bal(f)
        >>> prob.pixels.tolist(), prob.points_world.tolist()
        ([[-1.5, -2.0]], [[1.0, 2.0, -9.0]])
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no BAL file {path}")
    # Streamed: the header is checked before anything else is read (or decompressed), and no
    # more is read than it declares, so a small compressed file cannot expand in memory.
    with _open(path, "r") as fh:
        limit = 1 << 16  # BAL lines are short: a longer one is not a BAL file

        def readline() -> str:
            line = fh.readline(limit)
            if len(line) == limit and not line.endswith("\n"):
                raise _parse_error(path, len(lines) + 1, f"line longer than {limit} characters")
            return line

        lines: list[str] = []
        try:
            first = readline()
        except (UnicodeDecodeError, OSError, EOFError) as err:
            raise _parse_error(path, 1, f"not a BAL text file ({err})") from None
        header = first.split()
        try:
            N, P, M = (int(v) for v in header)
        except ValueError:
            got = first.rstrip("\n") if first else "(empty file)"
            raise _parse_error(path, 1, "expected the header 'num_cameras num_points "
                               f"num_observations', got {got!r}") from None
        if min(N, P, M) < 0:
            raise _parse_error(path, 1, "negative counts in the header")
        lines.append(first)
        try:
            for _ in range(M):
                line = readline()
                if not line:
                    break
                lines.append(line)
            need, have = 9 * N + 3 * P, 0
            while have < need:
                line = readline()
                if not line:
                    break
                lines.append(line)
                have += len(line.split())
            trailing = fh.read(4096)
        except (UnicodeDecodeError, OSError, EOFError) as err:
            raise ValueError(f"{path}: not a BAL text file after line {len(lines)} "
                             f"({err})") from None
    if trailing.strip():
        raise ValueError(f"{path}: content after the {9 * N + 3 * P} numbers the header "
                         "declares")
    lines = [line.rstrip("\n") for line in lines]
    if len(lines) < 1 + M:
        raise ValueError(f"{path}: expected {M} observation lines after the header, the file has "
                         f"{len(lines) - 1}")
    obs_rows = [line.split() for line in lines[1 : 1 + M]]
    for k, row in enumerate(obs_rows):
        if len(row) != 4:
            raise _parse_error(path, 2 + k, f"expected 'camera_index point_index x y', got {row}")
    try:
        arr = np.array(obs_rows, dtype=np.float64).reshape(M, 4)
    except ValueError:
        for k, row in enumerate(obs_rows):
            try:
                [float(v) for v in row]
            except ValueError:
                raise _parse_error(path, 2 + k, f"non-numeric observation {row}") from None
        raise
    idx = arr[:, :2]
    bad = np.nonzero((idx != np.round(idx)) | (idx < 0) | (idx >= np.array([N, P])))[0]
    if bad.size:
        k = int(bad[0])
        raise _parse_error(path, 2 + k, f"observation indices {obs_rows[k][:2]} out of range "
                           f"(num_cameras={N}, num_points={P})")
    values = _parse_numbers(path, lines[1 + M :], 2 + M, 9 * N + 3 * P,
                            f"{N} cameras (9 each) and {P} points (3 each)")
    if not (np.isfinite(arr[:, 2:]).all() and np.isfinite(values).all()):
        raise ValueError(f"{path}: non-finite numbers (nan or inf) in the file")
    t = lambda a: torch.from_numpy(np.ascontiguousarray(a)).to(dtype)  # noqa: E731
    return BALProblem(
        camera_params=t(values[: 9 * N].reshape(N, 9)),
        points_world=t(values[9 * N :].reshape(P, 3)),
        camera_index=torch.from_numpy(idx[:, 0].astype(np.int64)),
        point_index=torch.from_numpy(idx[:, 1].astype(np.int64)),
        observations=t(arr[:, 2:]),
    )


def write_bal(path: str | Path, problem: BALProblem) -> None:
    """Write ``problem`` as a BAL file (``.bz2`` compresses); floats use Python's shortest
    round-trip ``repr``, so :func:`read_bal` gives back the same float64 values.

    Raises:
        ShapeError: inconsistent shapes; ValueError: non-finite values or indices out of range.

    Examples:
        >>> import tempfile, os
        >>> f = os.path.join(tempfile.mkdtemp(), "p.txt")
        >>> f64 = dict(dtype=torch.float64)
        >>> p = BALProblem(torch.zeros(1, 9, **f64), torch.ones(1, 3, **f64), torch.tensor([0]),
        ...                torch.tensor([0]), torch.tensor([[0.5, -0.25]], **f64))
        >>> write_bal(f, p); read_bal(f).observations.tolist()
        [[0.5, -0.25]]
    """
    cams = problem.camera_params.detach().cpu().double()
    pts = problem.points_world.detach().cpu().double()
    ci = problem.camera_index.detach().cpu().long()
    pi = problem.point_index.detach().cpu().long()
    obs = problem.observations.detach().cpu().double()
    check_shape(cams, ("N", 9), "camera_params")
    check_shape(pts, ("P", 3), "points_world")
    check_shape(obs, ("M", 2), "observations")
    M = obs.shape[0]
    check_shape(ci, (M,), "camera_index")
    check_shape(pi, (M,), "point_index")
    for name, x in (("camera_params", cams), ("points_world", pts), ("observations", obs)):
        check_finite(x, name)
    N, P = cams.shape[0], pts.shape[0]
    if M and (int(ci.min()) < 0 or int(ci.max()) >= N or int(pi.min()) < 0 or int(pi.max()) >= P):
        raise ValueError(f"observation indices out of range (num_cameras={N}, num_points={P})")
    out = [f"{N} {P} {M}"]
    out += [f"{c} {p} {x!r} {y!r}" for c, p, (x, y) in zip(ci.tolist(), pi.tolist(), obs.tolist(),
                                                          strict=True)]
    out += [repr(v) for v in cams.reshape(-1).tolist()]
    out += [repr(v) for v in pts.reshape(-1).tolist()]
    with _open(Path(path), "w") as fh:
        fh.write("\n".join(out) + "\n")
