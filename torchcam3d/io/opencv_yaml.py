"""OpenCV ``FileStorage`` YAML files (calibration results) without evaluating anything.

The file is parsed by a subclass of :class:`yaml.SafeLoader` (never an unsafe loader): the
``%YAML:1.0`` directive OpenCV writes (not valid YAML) is blanked, and the ``!!opencv-matrix``
and ``!!opencv-nd-matrix`` tags get a safe constructor that only reads numbers. Mappings with
exactly the keys ``rows, cols, dt, data`` but no tag (written by some tools, for instance the
OpenCV sample calibration file) are read as matrices too. Matrices become torch tensors whose
dtype follows ``dt`` (``d`` float64, ``f`` float32, ``h`` float16, ``i`` int32, ``s`` int16,
``w`` uint16, ``c`` int8, ``u`` uint8; a channel count such as ``3d`` adds a last dimension).

Malformed or inconsistent files raise ``ValueError("<file>:<line>: <key>: ...")``.

Remember that OpenCV's camera matrices put integer pixel coordinates at pixel *centres*;
:func:`read_opencv_calibration` shifts the principal point by +0.5 px
(:func:`torchcam3d.cameras.interop.from_opencv`).
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import yaml

__all__ = [
    "read_opencv_yaml",
    "write_opencv_yaml",
    "read_opencv_calibration",
    "write_opencv_calibration",
]

_DTYPES = {
    "u": torch.uint8, "c": torch.int8, "w": torch.uint16, "s": torch.int16, "i": torch.int32,
    "h": torch.float16, "f": torch.float32, "d": torch.float64,
}
_CODES = {v: k for k, v in _DTYPES.items()}
_MATRIX_KEYS = {"rows", "cols", "dt", "data"}


@dataclass
class _RawMatrix:
    """A matrix node before validation: its fields and the line it starts on."""

    fields: dict
    line: int
    nd: bool = False


class _OpenCVLoader(yaml.SafeLoader):
    """SafeLoader plus OpenCV's matrix tags, duplicate-key detection and ``1e+20`` floats."""

    def construct_mapping(self, node, deep=False):
        seen: dict[Any, int] = {}
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=True)
            line = key_node.start_mark.line + 1
            if isinstance(key, str) and key in seen and key != "<<":
                raise ValueError(f"{self.path}:{line}: duplicate key {key!r} (first on line "
                                 f"{seen[key]})")
            seen.setdefault(key, line)
        return super().construct_mapping(node, deep=deep)


def _construct_map(loader: _OpenCVLoader, node):
    mapping = loader.construct_mapping(node, deep=True)
    if set(mapping) == _MATRIX_KEYS:
        return _RawMatrix(mapping, node.start_mark.line + 1)
    return mapping


def _construct_matrix(loader: _OpenCVLoader, node):
    if not isinstance(node, yaml.MappingNode):
        raise ValueError(f"{loader.path}:{node.start_mark.line + 1}: {node.tag} must be a mapping")
    return _RawMatrix(loader.construct_mapping(node, deep=True), node.start_mark.line + 1,
                      nd=node.tag.endswith("opencv-nd-matrix"))


_OpenCVLoader.add_constructor("tag:yaml.org,2002:map", _construct_map)
_OpenCVLoader.add_constructor("tag:yaml.org,2002:opencv-matrix", _construct_matrix)
_OpenCVLoader.add_constructor("tag:yaml.org,2002:opencv-nd-matrix", _construct_matrix)
# OpenCV writes doubles with "%.17g", which gives "1e+20" (no dot) for some values; YAML 1.1
# would read that as a string.
_OpenCVLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float", re.compile(r"^[-+]?[0-9]+[eE][-+]?[0-9]+$"), list("-+0123456789")
)
# ... and NaN as ".Nan", which YAML 1.1 spells .nan / .NaN / .NAN.
_OpenCVLoader.add_implicit_resolver("tag:yaml.org,2002:float", re.compile(r"^\.Nan$"), ["."])


def _parse_dt(dt: Any, where: str) -> tuple[torch.dtype, int]:
    m = re.fullmatch(r"([0-9]*)([ucwsihfd])", str(dt))
    if m is None:
        raise ValueError(f"{where}: unknown dt {dt!r}; expected one of {''.join(_DTYPES)} "
                         "with an optional channel count")
    return _DTYPES[m.group(2)], int(m.group(1) or 1)


def _to_tensor(raw: _RawMatrix, where: str) -> torch.Tensor:
    f = raw.fields
    need = {"sizes", "dt", "data"} if raw.nd else _MATRIX_KEYS
    missing = need - set(f)
    if missing:
        raise ValueError(f"{where}: matrix is missing {', '.join(sorted(missing))}")
    extra = set(f) - need
    if extra:
        raise ValueError(f"{where}: matrix has unexpected keys {', '.join(sorted(extra))}")
    dtype, channels = _parse_dt(f["dt"], where)
    if raw.nd:
        sizes = f["sizes"] if isinstance(f["sizes"], list) else [f["sizes"]]
    else:
        sizes = [f["rows"], f["cols"]]
    if not all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in sizes):
        raise ValueError(f"{where}: matrix sizes must be non-negative integers, got {sizes}")
    shape = sizes + ([channels] if channels > 1 else [])
    data = f["data"] if isinstance(f["data"], list) else [f["data"]]
    if len(data) != math.prod(shape):
        raise ValueError(f"{where}: {' x '.join(map(str, shape))} matrix needs "
                         f"{math.prod(shape)} values, data has {len(data)}")
    floating = dtype.is_floating_point
    for i, v in enumerate(data):
        ok = isinstance(v, (int, float)) and not isinstance(v, bool)
        if not ok or (not floating and not isinstance(v, int)):
            kind = "a number" if floating else "an integer"
            raise ValueError(f"{where}: data[{i}] must be {kind}, got {v!r}")
    if not floating:
        info = torch.iinfo(dtype)
        bad = [v for v in data if not info.min <= v <= info.max]
        if bad:
            raise ValueError(f"{where}: value {bad[0]} does not fit dt {f['dt']!r}")
    # Through numpy so float32 data is rounded once, as OpenCV does.
    return torch.from_numpy(np.asarray(data, dtype=np.float64 if floating else np.int64)
                            .reshape(shape)).to(dtype)


def _finish(value: Any, path: Path, key: str) -> Any:
    if isinstance(value, _RawMatrix):
        return _to_tensor(value, f"{path}:{value.line}: {key}")
    if isinstance(value, dict):
        return {k: _finish(v, path, f"{key}.{k}" if key else str(k)) for k, v in value.items()}
    if isinstance(value, list):
        return [_finish(v, path, f"{key}[{i}]") for i, v in enumerate(value)]
    return value


def read_opencv_yaml(path: str | Path) -> dict[str, Any]:
    """Read an OpenCV ``FileStorage`` YAML file into a dict.

    Matrices become torch tensors ``(rows, cols)`` (``(rows, cols, channels)`` for a channel
    count > 1, ``(*sizes)`` for ``!!opencv-nd-matrix``); scalars, strings, lists and nested
    mappings stay Python objects.

    Raises:
        ValueError: ``"<file>:<line>: <key>: ..."`` for YAML syntax errors, unknown tags,
            duplicate keys, a rows*cols mismatch with the data length, non-numeric data or
            an unknown ``dt``.

    Example:
        >>> import tempfile, pathlib
        >>> path = pathlib.Path(tempfile.mkdtemp()) / "calib.yml"
        >>> write_opencv_yaml(path, {"image_width": 640, "K": torch.eye(3, dtype=torch.float64)})
        >>> data = read_opencv_yaml(path)
        >>> data["image_width"], data["K"].dtype, data["K"].shape
        (640, torch.float64, torch.Size([3, 3]))
    """
    path = Path(path)
    text = path.read_text(encoding="utf-8")
    lines = text.split("\n")
    if lines and lines[0].startswith("%YAML"):
        lines[0] = ""  # OpenCV's "%YAML:1.0" is not a valid directive; keep line numbers
    loader = _OpenCVLoader("\n".join(lines))
    loader.path = path
    try:
        data = loader.get_single_data()
    except yaml.MarkedYAMLError as err:
        mark = err.problem_mark or err.context_mark
        line = f"{mark.line + 1}" if mark is not None else "?"
        raise ValueError(f"{path}:{line}: {err.problem or err}") from None
    except yaml.YAMLError as err:
        raise ValueError(f"{path}: {err}") from None
    finally:
        loader.dispose()
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ValueError(f"{path}: top level must be a mapping, got {type(data).__name__}")
    return _finish(data, path, "")


def _format_number(x: float | int, floating: bool) -> str:
    if not floating:
        return str(int(x))
    if math.isnan(x):
        return ".Nan"
    if math.isinf(x):
        return ".Inf" if x > 0 else "-.Inf"
    return repr(float(x))


def _format_matrix(name: str, value: Any, indent: str) -> list[str]:
    t = torch.as_tensor(value).detach().cpu()
    if t.dtype not in _CODES:
        raise ValueError(f"{name}: dtype {t.dtype} has no OpenCV dt code; convert it explicitly "
                         f"to one of {', '.join(str(d) for d in _CODES)}")
    if t.ndim == 1:
        t = t[:, None]  # OpenCV writes vectors as columns
    if t.ndim != 2:
        raise ValueError(f"{name}: only 1-D and 2-D matrices can be written, got {tuple(t.shape)}")
    floating = t.is_floating_point()
    values = [_format_number(v, floating) for v in t.flatten().tolist()]
    return [f"{indent}{name}: !!opencv-matrix", f"{indent}   rows: {t.shape[0]}",
            f"{indent}   cols: {t.shape[1]}", f"{indent}   dt: {_CODES[t.dtype]}",
            f"{indent}   data: [ {', '.join(values)} ]"]


def _format_entry(name: str, value: Any, indent: str) -> list[str]:
    if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", name):
        raise ValueError(f"key {name!r} is not a valid OpenCV FileStorage name")
    if isinstance(value, (torch.Tensor, np.ndarray)):
        return _format_matrix(name, value, indent)
    if isinstance(value, bool):
        return [f"{indent}{name}: {int(value)}"]
    if isinstance(value, (int, float)):
        return [f"{indent}{name}: {_format_number(value, isinstance(value, float))}"]
    if isinstance(value, str):
        return [f"{indent}{name}: {json.dumps(value)}"]
    if isinstance(value, Mapping):
        out = [f"{indent}{name}:"]
        for k, v in value.items():
            out += _format_entry(str(k), v, indent + "   ")
        return out
    raise ValueError(f"{name}: cannot write a value of type {type(value).__name__}")


def write_opencv_yaml(path: str | Path, data: Mapping[str, Any]) -> None:
    """Write ``data`` as an OpenCV ``FileStorage`` YAML file (``cv2.FileStorage`` reads it).

    Tensors / arrays (1-D as an ``(n, 1)`` column, or 2-D) become ``!!opencv-matrix``; ints,
    floats (shortest round-trip repr, ``.Nan``/``.Inf``), strings and nested mappings are
    written as such. :func:`read_opencv_yaml` returns exactly the values written.
    """
    lines = ["%YAML:1.0", "---"]
    for name, value in data.items():
        lines += _format_entry(str(name), value, "")
    Path(path).write_text("\n".join(lines) + "\n", encoding="utf-8")


def _get(data: dict, key: str, path: Path) -> Any:
    if key not in data:
        raise ValueError(f"{path}: missing key {key!r}")
    return data[key]


def read_opencv_calibration(
    path: str | Path,
    *,
    K_key: str = "camera_matrix",
    dist_key: str = "distortion_coefficients",
    extrinsics_key: str = "extrinsic_parameters",
    fisheye: bool = False,
    **camera_kwargs: Any,
):
    """A camera batch from an OpenCV calibration YAML (``calibration.cpp`` sample layout).

    Reads ``camera_matrix`` (OpenCV pixel-centre convention), ``distortion_coefficients``,
    ``image_width``, ``image_height`` and, when present, ``extrinsic_parameters`` (one row
    ``(rvec, tvec)`` per calibration view, giving one camera per view); otherwise one camera
    at the identity pose. The dtype is the camera matrix's.

    Raises:
        ValueError: naming the file and key when a key is missing or has the wrong shape.
    """
    from ..cameras.interop import from_opencv

    path = Path(path)
    data = read_opencv_yaml(path)
    K = _get(data, K_key, path)
    if not isinstance(K, torch.Tensor) or K.shape != (3, 3) or not K.is_floating_point():
        raise ValueError(f"{path}: {K_key} must be a 3 x 3 floating-point matrix")
    dist = data.get(dist_key)
    if dist is not None:
        if not isinstance(dist, torch.Tensor) or 1 not in tuple(dist.shape)[:2]:
            raise ValueError(f"{path}: {dist_key} must be a 1 x D or D x 1 matrix")
        dist = dist.reshape(-1).to(K.dtype)
    sizes = []
    for key in ("image_height", "image_width"):
        v = _get(data, key, path)
        if not isinstance(v, int) or isinstance(v, bool) or v <= 0:
            raise ValueError(f"{path}: {key} must be a positive integer, got {v!r}")
        sizes.append(v)
    ext = data.get(extrinsics_key)
    if ext is None:
        rvec, tvec = K.new_zeros(1, 3), K.new_zeros(1, 3)
    else:
        if not isinstance(ext, torch.Tensor) or ext.ndim != 2 or ext.shape[1] != 6:
            raise ValueError(f"{path}: {extrinsics_key} must be an N x 6 matrix (rvec, tvec)")
        ext = ext.to(K.dtype)
        rvec, tvec = ext[:, :3], ext[:, 3:]
    return from_opencv(K, dist, rvec[..., None], tvec, height=sizes[0], width=sizes[1],
                       fisheye=fisheye, **camera_kwargs)


def write_opencv_calibration(path: str | Path, cam, **extra: Any) -> None:
    """Write a pinhole/fisheye camera batch in the layout :func:`read_opencv_calibration` reads.

    The intrinsics must be shared by the batch; the poses go to ``extrinsic_parameters``.
    ``extra`` entries (e.g. ``avg_reprojection_error=0.4``) are written too.
    """
    from ..cameras.interop import to_opencv

    K, dist, rvec, tvec = to_opencv(cam, rodrigues=True)
    K, dist, rvec, tvec = (x.detach() for x in (K, dist, rvec, tvec))
    if not bool((K == K[0]).all()) or not bool((dist == dist[0]).all()):
        raise ValueError("the cameras of the batch have different intrinsics; an OpenCV "
                         "calibration file holds one camera matrix")
    data: dict[str, Any] = {"nframes": len(K), "image_width": cam.width,
                            "image_height": cam.height, "camera_matrix": K[0]}
    if dist.shape[-1]:
        data["distortion_coefficients"] = dist[0]
    data["extrinsic_parameters"] = torch.cat((rvec, tvec), dim=-1)
    data.update(extra)
    write_opencv_yaml(path, data)
