"""OpenCV ``FileStorage`` files (YAML, XML, JSON calibration results) without evaluating anything.

:func:`read_opencv_storage` reads the three formats OpenCV's ``cv::FileStorage`` writes (told
apart by content: ``<`` starts XML, ``{`` JSON, anything else YAML) into the same Python
structure; :func:`read_opencv_yaml` reads YAML only. :func:`write_opencv_storage` writes the
format of the file's suffix (``.xml``, ``.json``, else YAML); ``cv2.FileStorage`` reads every
file written, and the readers return exactly the values written.

* **YAML** is parsed by a subclass of :class:`yaml.SafeLoader` (never an unsafe loader): the
  ``%YAML:1.0`` / ``%YAML 1.2`` directive line is blanked, the ``!!opencv-matrix`` and
  ``!!opencv-nd-matrix`` tags get a safe constructor that only reads numbers, aliases are
  refused, and plain scalars are resolved as OpenCV does (integers: decimal, ``0x`` hex,
  ``0``-octal, ``true``/``false`` as 1/0; floats including ``1e+20``, ``.Nan``, ``.Inf``;
  ``null`` as None; anything else, e.g. ``yes`` or ``2024-01-01``, stays a string).
* **XML** is parsed by the standard library's expat parser (the one under
  :mod:`xml.etree.ElementTree`) with the guards ``defusedxml`` installs: any ``<!DOCTYPE``,
  entity or notation declaration is refused, so neither entity expansion ("billion laughs")
  nor external entities can happen, and nesting is bounded. ``<opencv_storage>`` is the root;
  an element with named children is a mapping, one token (number, bare word or ``"quoted
  string"``) a scalar, several tokens and/or ``<_>`` children a sequence, and
  ``type_id="opencv-matrix"`` / ``"opencv-nd-matrix"`` a matrix. As in ``cv2.FileStorage``,
  XML cannot tell an empty mapping or sequence (read as None) nor a one-item sequence (read
  as its item) apart; everything else reads as from the same content in YAML.
* **JSON** via :mod:`json` (OpenCV's bare ``.Nan``/``.Inf`` tokens accepted); a mapping with
  ``"type_id": "opencv-matrix"`` is a matrix.

Files above :data:`MAX_FILE_BYTES` or nested deeper than :data:`MAX_DEPTH` are refused.
Matrices (also untagged mappings with exactly the keys ``rows, cols, dt, data``, as some tools
write, or ``rows, cols, data``, ROS ``camera_info`` files, read as float64) become torch tensors
whose dtype follows ``dt`` (``d`` float64, ``f`` float32, ``h`` float16, ``i`` int32, ``s``
int16, ``w`` uint16, ``c`` int8, ``u`` uint8; a channel count such as ``3d`` adds a last
dimension).

Malformed or inconsistent files raise ``ValueError("<file>:<line>: <key>: ...")`` (JSON
files, whose parser gives no line for a value, name the file and the key).

Calibration files: :func:`read_opencv_calibration` (one camera, or one per calibration view)
and :func:`read_opencv_stereo_calibration` (OpenCV's ``stereo_calib`` ``intrinsics.yml`` /
``extrinsics.yml``) accept the key spellings in :data:`CALIBRATION_KEYS` and
:data:`STEREO_KEYS`. Remember that OpenCV's camera matrices put integer pixel coordinates at
pixel *centres*; the readers shift the principal point by +0.5 px
(:func:`torchcam3d.cameras.interop.from_opencv`).
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from xml.parsers import expat

import numpy as np
import torch
import yaml

__all__ = [
    "read_opencv_storage",
    "write_opencv_storage",
    "read_opencv_yaml",
    "write_opencv_yaml",
    "read_opencv_calibration",
    "write_opencv_calibration",
    "read_opencv_stereo_calibration",
    "OpenCVStereoCalibration",
    "CALIBRATION_KEYS",
    "STEREO_KEYS",
    "MAX_FILE_BYTES",
    "MAX_DEPTH",
]

#: Files larger than this many bytes are refused before they are parsed.
MAX_FILE_BYTES = 64 * 2**20
#: Deepest nesting of mappings / sequences accepted (OpenCV calibration files use 2 or 3).
MAX_DEPTH = 64

_DTYPES = {
    "u": torch.uint8, "c": torch.int8, "w": torch.uint16, "s": torch.int16, "i": torch.int32,
    "h": torch.float16, "f": torch.float32, "d": torch.float64,
}
_CODES = {v: k for k, v in _DTYPES.items()}
_MATRIX_KEYS = {"rows", "cols", "dt", "data"}
_ROS_MATRIX_KEYS = {"rows", "cols", "data"}
_MATRIX_TYPES = ("opencv-matrix", "opencv-nd-matrix")

# Plain scalars as OpenCV's parsers read them (checked against cv2.FileStorage): integers in
# strtol's base-0 syntax, floats in strtod's (no "inf"/"nan" words, no "1_000"), and the
# special floats .Inf / .NaN in any case.
_INT_RE = re.compile(r"[-+]?(?:0[xX][0-9a-fA-F]+|0[0-7]*|[1-9][0-9]*)")
_FLOAT_RE = re.compile(r"[-+]?(?:(?:[0-9]+\.[0-9]*|\.[0-9]+)(?:[eE][-+]?[0-9]+)?"
                       r"|[0-9]+[eE][-+]?[0-9]+)")
_SPECIAL_RE = re.compile(r"([-+]?)\.(inf|nan)", re.IGNORECASE)


def _parse_int(text: str) -> int | None:
    if not _INT_RE.fullmatch(text):
        return None
    sign, digits = (-1, text[1:]) if text[0] == "-" else (1, text.lstrip("+"))
    if digits[:2] in ("0x", "0X"):
        return sign * int(digits[2:], 16)
    return sign * int(digits, 8 if len(digits) > 1 and digits[0] == "0" else 10)


def _parse_float(text: str) -> float | None:
    if _FLOAT_RE.fullmatch(text):
        return float(text)
    m = _SPECIAL_RE.fullmatch(text)
    if m is None:
        return None
    if m.group(2).lower() == "nan":
        return math.nan
    return -math.inf if m.group(1) == "-" else math.inf


def _parse_token(text: str) -> int | float | str:
    """A bare (unquoted) XML token: an integer, a float, else the string itself."""
    value = _parse_int(text)
    if value is None:
        value = _parse_float(text)
    return text if value is None else value


@dataclass
class _RawMatrix:
    """A matrix node before validation: its fields and the line it starts on (None: unknown)."""

    fields: dict
    line: int | None
    nd: bool = False


def _mapping_value(mapping: dict, line: int | None) -> Any:
    """A mapping, or a matrix when its keys are exactly those of an untagged matrix."""
    keys = set(mapping)
    if keys == _MATRIX_KEYS:
        return _RawMatrix(mapping, line)
    if keys == _ROS_MATRIX_KEYS:
        return _RawMatrix({**mapping, "dt": "d"}, line)
    return mapping


# ----------------------------------------------------------------------------- YAML


class _OpenCVLoader(yaml.SafeLoader):
    """SafeLoader with OpenCV's matrix tags and scalars, duplicate-key detection, no aliases."""

    path: Path = Path("?")
    # OpenCV writes an apostrophe in a double-quoted string as \' (not a YAML 1.1 escape).
    ESCAPE_REPLACEMENTS = {**yaml.SafeLoader.ESCAPE_REPLACEMENTS, "'": "'"}

    def compose_node(self, parent, index):
        if self.check_event(yaml.AliasEvent):
            event = self.peek_event()
            raise ValueError(f"{self.path}:{event.start_mark.line + 1}: YAML aliases "
                             f"(*{event.anchor}) are refused (OpenCV never writes them)")
        return super().compose_node(parent, index)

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
    return _mapping_value(loader.construct_mapping(node, deep=True), node.start_mark.line + 1)


def _construct_matrix(loader: _OpenCVLoader, node):
    if not isinstance(node, yaml.MappingNode):
        raise ValueError(f"{loader.path}:{node.start_mark.line + 1}: {node.tag} must be a mapping")
    return _RawMatrix(loader.construct_mapping(node, deep=True), node.start_mark.line + 1,
                      nd=node.tag.endswith("opencv-nd-matrix"))


def _construct_int(loader: _OpenCVLoader, node):
    text = loader.construct_scalar(node)
    value = {"true": 1, "false": 0}.get(text, None)
    if value is None:
        value = _parse_int(text)
    if value is None:
        raise ValueError(f"{loader.path}:{node.start_mark.line + 1}: {text!r} is not an integer")
    return value


def _construct_float(loader: _OpenCVLoader, node):
    text = loader.construct_scalar(node)
    value = _parse_float(text)
    if value is None:
        as_int = _parse_int(text)
        value = None if as_int is None else float(as_int)
    if value is None:
        raise ValueError(f"{loader.path}:{node.start_mark.line + 1}: {text!r} is not a number")
    return value


_OpenCVLoader.add_constructor("tag:yaml.org,2002:map", _construct_map)
_OpenCVLoader.add_constructor("tag:yaml.org,2002:opencv-matrix", _construct_matrix)
_OpenCVLoader.add_constructor("tag:yaml.org,2002:opencv-nd-matrix", _construct_matrix)
_OpenCVLoader.add_constructor("tag:yaml.org,2002:int", _construct_int)
_OpenCVLoader.add_constructor("tag:yaml.org,2002:float", _construct_float)
# OpenCV's scalar syntax replaces YAML 1.1's (which reads yes/no/on/off as booleans, 1_000 as
# 1000, 1:20 as 80, dates as datetimes and "1e+20" as a string).
_OpenCVLoader.yaml_implicit_resolvers = {}
_OpenCVLoader.add_implicit_resolver(
    "tag:yaml.org,2002:int", re.compile(rf"^(?:{_INT_RE.pattern}|true|false)$"),
    list("-+0123456789tf"))
_OpenCVLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(rf"^(?:{_FLOAT_RE.pattern}|[-+]?\.(?:[iI][nN][fF]|[nN][aA][nN]))$"),
    list("-+0123456789."))
_OpenCVLoader.add_implicit_resolver("tag:yaml.org,2002:null", re.compile(r"^(?:null|)$"),
                                    ["n", ""])


def _parse_yaml(path: Path, text: str) -> Any:
    lines = text.split("\n")
    if lines and lines[0].startswith("%YAML"):
        lines[0] = ""  # OpenCV's "%YAML:1.0" is not a valid directive; keep line numbers
    loader = _OpenCVLoader("\n".join(lines))
    loader.path = path
    try:
        return loader.get_single_data()
    except yaml.MarkedYAMLError as err:
        mark = err.problem_mark or err.context_mark
        line = f"{mark.line + 1}" if mark is not None else "?"
        raise ValueError(f"{path}:{line}: {err.problem or err}") from None
    except yaml.YAMLError as err:
        raise ValueError(f"{path}: {err}") from None
    except RecursionError:
        raise ValueError(f"{path}: nested too deeply") from None
    finally:
        loader.dispose()


# ----------------------------------------------------------------------------- XML


class _XMLNode:
    __slots__ = ("name", "key", "line", "attrs", "items", "chunks", "value")

    def __init__(self, name: str, key: str, line: int, attrs: dict):
        self.name, self.key, self.line, self.attrs = name, key, line, attrs
        self.items: list = []  # tokens (int | float | str) and child _XMLNodes, in order
        self.chunks: list[tuple[str, bool, int]] = []  # text not yet split: (text, literal, line)
        self.value: Any = None


_XML_PIECES = re.compile(r'\s+|"|[^\s"]+')


def _xml_tokens(node: _XMLNode, path: Path) -> None:
    """Split the pending text of ``node`` into tokens (OpenCV's rules) and append them.

    Whitespace separates tokens; a raw ``"`` opens or closes a string; characters that came
    from an entity or character reference (``&quot;``, ``&#x0a;``) or a CDATA section are
    literal, as in OpenCV's own XML parser.
    """
    cur: list[str] | None = None
    quoted = False
    start = node.line
    for text, literal, line in node.chunks:
        if literal:
            if cur is None:
                cur, start = [], line
            cur.append(text)
            continue
        for m in _XML_PIECES.finditer(text):
            piece = m.group()
            if piece == '"':
                if quoted:
                    node.items.append("".join(cur or ()))
                    cur, quoted = None, False
                else:
                    if cur is not None:
                        node.items.append(_parse_token("".join(cur)))
                    cur, quoted, start = [], True, line
            elif quoted:
                cur.append(piece)
            elif piece[0].isspace():
                if cur is not None:
                    node.items.append(_parse_token("".join(cur)))
                    cur = None
            else:
                if cur is None:
                    cur, start = [], line
                cur.append(piece)
    if quoted:
        raise ValueError(f"{path}:{start}: {node.key}: unterminated string")
    if cur is not None:
        node.items.append(_parse_token("".join(cur)))
    node.chunks = []


def _xml_value(node: _XMLNode, path: Path) -> Any:
    where = f"{path}:{node.line}: {node.key}"
    attrs = dict(node.attrs)
    type_id = attrs.pop("type_id", None)
    if attrs:
        raise ValueError(f"{where}: unexpected attribute {', '.join(sorted(attrs))}")
    children = [i for i in node.items if isinstance(i, _XMLNode)]
    has_tokens = len(children) < len(node.items)
    named = [c for c in children if c.name != "_"]
    if type_id is not None and type_id not in _MATRIX_TYPES:
        raise ValueError(f"{where}: unknown type_id {type_id!r}; expected one of "
                         f"{', '.join(_MATRIX_TYPES)}")
    if named and (has_tokens or len(named) < len(children)):
        what = "text" if has_tokens else "<_> items"
        raise ValueError(f"{path}:{named[0].line}: {named[0].key}: a named element beside "
                         f"{what}; the items of a sequence are <_> elements")
    if named or type_id is not None:
        if type_id is not None and (has_tokens or len(named) < len(children)):
            raise ValueError(f"{where}: a {type_id} must hold named elements")
        mapping: dict[str, Any] = {}
        lines: dict[str, int] = {}
        for c in named:
            if c.name in mapping:
                raise ValueError(f"{path}:{c.line}: duplicate key {c.name!r} (first on line "
                                 f"{lines[c.name]})")
            mapping[c.name], lines[c.name] = c.value, c.line
        if type_id is not None:
            return _RawMatrix(mapping, node.line, nd=type_id == "opencv-nd-matrix")
        return _mapping_value(mapping, node.line)
    if not node.items:
        return None  # as cv2: an empty element is "none", not an empty sequence or mapping
    if len(node.items) == 1 and has_tokens:
        return node.items[0]
    return [i.value if isinstance(i, _XMLNode) else i for i in node.items]


def _refuse(path: Path, parser, what: str):
    def handler(*_args):
        raise ValueError(f"{path}:{parser.CurrentLineNumber}: {what} are refused (no entity "
                         "expansion, no external entities)")
    return handler


def _parse_xml(path: Path, raw: bytes) -> dict:
    parser = expat.ParserCreate()
    parser.buffer_text = False  # entity references arrive as separate chunks
    parser.SetParamEntityParsing(expat.XML_PARAM_ENTITY_PARSING_NEVER)
    parser.StartDoctypeDeclHandler = _refuse(path, parser, "DOCTYPE declarations")
    parser.EntityDeclHandler = _refuse(path, parser, "ENTITY declarations")
    parser.UnparsedEntityDeclHandler = _refuse(path, parser, "ENTITY declarations")
    parser.NotationDeclHandler = _refuse(path, parser, "NOTATION declarations")
    parser.ExternalEntityRefHandler = _refuse(path, parser, "external entities")
    stack: list[_XMLNode] = []
    cdata = [False]
    result: dict = {}

    def start(name, attrs):
        line = parser.CurrentLineNumber
        if not stack:
            if name != "opencv_storage":
                raise ValueError(f"{path}:{line}: the root element must be <opencv_storage>, "
                                 f"got <{name}>")
            stack.append(_XMLNode(name, "", line, attrs))
            return
        parent = stack[-1]
        if len(stack) > MAX_DEPTH:
            raise ValueError(f"{path}:{line}: nested deeper than {MAX_DEPTH}")
        _xml_tokens(parent, path)
        if name == "_":
            key = f"{parent.key}[{len(parent.items)}]"
        else:
            key = f"{parent.key}.{name}" if parent.key else name
        node = _XMLNode(name, key, line, attrs)
        parent.items.append(node)
        stack.append(node)

    def end(_name):
        node = stack.pop()
        _xml_tokens(node, path)
        if not stack:
            value = _xml_value(node, path)
            if not (value is None or isinstance(value, dict)) or \
                    any(isinstance(i, _XMLNode) and i.name == "_" for i in node.items):
                raise ValueError(f"{path}:{node.line}: <opencv_storage> must hold named "
                                 "elements")
            result["data"] = value or {}
        else:
            node.value = _xml_value(node, path)

    def chars(text):
        if not stack:
            return
        literal = cdata[0] or raw[parser.CurrentByteIndex:parser.CurrentByteIndex + 1] == b"&"
        stack[-1].chunks.append((text, literal, parser.CurrentLineNumber))

    def cdata_start():
        cdata[0] = True

    def cdata_end():
        cdata[0] = False

    parser.StartElementHandler = start
    parser.EndElementHandler = end
    parser.CharacterDataHandler = chars
    parser.StartCdataSectionHandler = cdata_start
    parser.EndCdataSectionHandler = cdata_end
    try:
        parser.Parse(raw, True)
    except expat.ExpatError as err:
        raise ValueError(f"{path}:{err.lineno}: XML syntax error: "
                         f"{expat.ErrorString(err.code)}") from None
    return result.get("data", {})


# ----------------------------------------------------------------------------- JSON

_JSON_SPECIAL = re.compile(r'"(?:[^"\\]|\\.)*"|[-+]?\.(?:inf|nan)', re.IGNORECASE | re.DOTALL)


def _parse_json(path: Path, text: str) -> Any:
    def special(m: re.Match) -> str:
        token = m.group()
        if token[0] == '"':
            return token
        value = _parse_float(token)
        return "NaN" if math.isnan(value) else ("-Infinity" if value < 0 else "Infinity")

    def pairs(items: list) -> Any:
        mapping: dict[str, Any] = {}
        for k, v in items:
            if k in mapping:
                raise ValueError(f"{path}: duplicate key {k!r}")
            mapping[k] = v
        if "type_id" in mapping:
            type_id = mapping.pop("type_id")
            if type_id not in _MATRIX_TYPES:
                raise ValueError(f"{path}: unknown type_id {type_id!r}; expected one of "
                                 f"{', '.join(_MATRIX_TYPES)}")
            return _RawMatrix(mapping, None, nd=type_id == "opencv-nd-matrix")
        return _mapping_value(mapping, None)

    try:
        return json.loads(_JSON_SPECIAL.sub(special, text), object_pairs_hook=pairs)
    except json.JSONDecodeError as err:
        raise ValueError(f"{path}:{err.lineno}: JSON syntax error: {err.msg}") from None
    except RecursionError:
        raise ValueError(f"{path}: nested too deeply") from None


# ----------------------------------------------------------------------------- values


def _parse_dt(dt: Any, where: str) -> tuple[torch.dtype, int]:
    m = re.fullmatch(r"([0-9]*)([ucwsihfd])", str(dt))
    if m is None:
        raise ValueError(f"{where}: unknown dt {dt!r}; expected one of {''.join(_DTYPES)} "
                         "with an optional channel count")
    return _DTYPES[m.group(2)], int(m.group(1) or 1)


def _as_list(value: Any) -> list:
    if value is None:  # an empty XML element
        return []
    return value if isinstance(value, list) else [value]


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
    sizes = _as_list(f["sizes"]) if raw.nd else [f["rows"], f["cols"]]
    if not all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in sizes):
        raise ValueError(f"{where}: matrix sizes must be non-negative integers, got {sizes}")
    shape = sizes + ([channels] if channels > 1 else [])
    data = _as_list(f["data"])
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


def _finish(value: Any, path: Path, key: str, depth: int = 0) -> Any:
    if depth > MAX_DEPTH:
        raise ValueError(f"{path}: {key}: nested deeper than {MAX_DEPTH}")
    if isinstance(value, _RawMatrix):
        line = "" if value.line is None else f":{value.line}"
        return _to_tensor(value, f"{path}{line}: {key}")
    if isinstance(value, dict):
        return {k: _finish(v, path, f"{key}.{k}" if key else str(k), depth + 1)
                for k, v in value.items()}
    if isinstance(value, list):
        return [_finish(v, path, f"{key}[{i}]", depth + 1) for i, v in enumerate(value)]
    return value


_FORMATS = ("yaml", "xml", "json")


def _read_bytes(path: Path) -> bytes:
    size = path.stat().st_size
    if size > MAX_FILE_BYTES:
        raise ValueError(f"{path}: {size} bytes is more than the {MAX_FILE_BYTES}-byte limit "
                         "(torchcam3d.io.opencv_yaml.MAX_FILE_BYTES)")
    return path.read_bytes()


def _sniff(raw: bytes) -> str:
    head = raw[:256].lstrip(b"\xef\xbb\xbf \t\r\n")
    if head.startswith(b"<"):
        return "xml"
    if head.startswith(b"{"):
        return "json"
    return "yaml"


def read_opencv_storage(path: str | Path, *, format: str | None = None) -> dict[str, Any]:
    """Read an OpenCV ``FileStorage`` file (YAML, XML or JSON) into a dict.

    The format is told from the content (``<`` XML, ``{`` JSON, else YAML) unless ``format``
    (``"yaml"``, ``"xml"`` or ``"json"``) is given. Matrices become torch tensors ``(rows,
    cols)`` (``(rows, cols, channels)`` for a channel count > 1, ``(*sizes)`` for
    ``opencv-nd-matrix``) with ``dt``'s dtype; scalars, strings, lists and nested mappings stay
    Python objects, the same for the same content in every format (see the module docstring for
    the two things XML cannot tell apart).

    Raises:
        ValueError: ``"<file>:<line>: <key>: ..."`` for syntax errors, DOCTYPE / entity
            declarations, aliases, unknown tags or ``type_id``, duplicate keys, a rows*cols
            mismatch with the data length, non-numeric data, an unknown ``dt``, or a file over
            :data:`MAX_FILE_BYTES`.

    Examples:
        >>> import tempfile, pathlib
        >>> path = pathlib.Path(tempfile.mkdtemp()) / "calib.xml"
        >>> write_opencv_storage(path, {"image_width": 640, "K": torch.eye(3, dtype=torch.float64)})
        >>> data = read_opencv_storage(path)
        >>> data["image_width"], data["K"].dtype, data["K"].shape
        (640, torch.float64, torch.Size([3, 3]))
    """
    path = Path(path)
    if format is not None and format not in _FORMATS:
        raise ValueError(f"format must be one of {', '.join(_FORMATS)}, got {format!r}")
    raw = _read_bytes(path)
    fmt = format or _sniff(raw)
    if fmt == "xml":
        data = _parse_xml(path, raw)
    else:
        try:
            text = raw.decode("utf-8-sig")
        except UnicodeDecodeError as err:
            line = raw[:err.start].count(b"\n") + 1
            raise ValueError(f"{path}:{line}: not UTF-8 text") from None
        data = _parse_json(path, text) if fmt == "json" else _parse_yaml(path, text)
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ValueError(f"{path}: top level must be a mapping, got {type(data).__name__}")
    return _finish(data, path, "")


def read_opencv_yaml(path: str | Path) -> dict[str, Any]:
    """Read an OpenCV ``FileStorage`` YAML file into a dict (:func:`read_opencv_storage`).

    Raises:
        ValueError: as :func:`read_opencv_storage`, and for an XML or JSON file (read those
            with :func:`read_opencv_storage`).

    Examples:
        >>> import tempfile, pathlib
        >>> path = pathlib.Path(tempfile.mkdtemp()) / "calib.yml"
        >>> write_opencv_yaml(path, {"image_width": 640, "K": torch.eye(3, dtype=torch.float64)})
        >>> data = read_opencv_yaml(path)
        >>> data["image_width"], data["K"].dtype, data["K"].shape
        (640, torch.float64, torch.Size([3, 3]))
    """
    path = Path(path)
    fmt = _sniff(_read_bytes(path))
    if fmt != "yaml":
        raise ValueError(f"{path}: this is an OpenCV {fmt.upper()} file, not YAML; read it "
                         "with read_opencv_storage")
    return read_opencv_storage(path, format="yaml")


# ----------------------------------------------------------------------------- writers

_NAME_RE = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


def _format_number(x: float | int, floating: bool) -> str:
    if not floating:
        return str(int(x))
    if math.isnan(x):
        return ".Nan"
    if math.isinf(x):
        return ".Inf" if x > 0 else "-.Inf"
    return repr(float(x))


def _matrix_parts(name: str, value: Any) -> tuple[torch.Tensor, list[str]]:
    t = torch.as_tensor(value).detach().cpu()
    if t.dtype not in _CODES:
        raise ValueError(f"{name}: dtype {t.dtype} has no OpenCV dt code; convert it explicitly "
                         f"to one of {', '.join(str(d) for d in _CODES)}")
    if t.ndim == 1:
        t = t[:, None]  # OpenCV writes vectors as columns
    if t.ndim != 2:
        raise ValueError(f"{name}: only 1-D and 2-D matrices can be written, got {tuple(t.shape)}")
    floating = t.is_floating_point()
    return t, [_format_number(v, floating) for v in t.flatten().tolist()]


def _check_name(name: str, fmt: str) -> None:
    if not _NAME_RE.fullmatch(name) or (fmt == "xml" and name == "_"):
        raise ValueError(f"key {name!r} is not a valid OpenCV FileStorage name")


def _scalar_kind(name: str, value: Any) -> str:
    if isinstance(value, (torch.Tensor, np.ndarray)):
        return "matrix"
    if isinstance(value, (bool, int, float)):
        return "number"
    if isinstance(value, str):
        return "string"
    if isinstance(value, Mapping):
        return "map"
    raise ValueError(f"{name}: cannot write a value of type {type(value).__name__}")


def _number(value: bool | int | float) -> str:
    if isinstance(value, bool):
        return str(int(value))
    return _format_number(value, isinstance(value, float))


def _yaml_entry(name: str, value: Any, indent: str) -> list[str]:
    _check_name(name, "yaml")
    kind = _scalar_kind(name, value)
    if kind == "matrix":
        t, values = _matrix_parts(name, value)
        return [f"{indent}{name}: !!opencv-matrix", f"{indent}   rows: {t.shape[0]}",
                f"{indent}   cols: {t.shape[1]}", f"{indent}   dt: {_CODES[t.dtype]}",
                f"{indent}   data: [ {', '.join(values)} ]"]
    if kind == "number":
        return [f"{indent}{name}: {_number(value)}"]
    if kind == "string":
        return [f"{indent}{name}: {json.dumps(value)}"]
    if not value:
        return [f"{indent}{name}: {{}}"]
    out = [f"{indent}{name}:"]
    for k, v in value.items():
        out += _yaml_entry(str(k), v, indent + "   ")
    return out


_XML_ESCAPES = {"&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&apos;"}


def _xml_string(value: str) -> str:
    def escape(ch: str) -> str:
        if ch in _XML_ESCAPES:
            return _XML_ESCAPES[ch]
        if ord(ch) < 0x20:
            if ch not in "\t\n\r":
                raise ValueError(f"string {value!r}: control character {ch!r} cannot be "
                                 "written to XML")
            return f"&#x{ord(ch):02x};"
        return ch

    return '"' + "".join(escape(ch) for ch in value) + '"'


def _xml_entry(name: str, value: Any, indent: str) -> list[str]:
    _check_name(name, "xml")
    kind = _scalar_kind(name, value)
    if kind == "matrix":
        t, values = _matrix_parts(name, value)
        inner = indent + "  "
        return [f'{indent}<{name} type_id="opencv-matrix">', f"{inner}<rows>{t.shape[0]}</rows>",
                f"{inner}<cols>{t.shape[1]}</cols>", f"{inner}<dt>{_CODES[t.dtype]}</dt>",
                f"{inner}<data>", f"{inner}  {' '.join(values)}</data></{name}>"]
    if kind == "number":
        return [f"{indent}<{name}>{_number(value)}</{name}>"]
    if kind == "string":
        return [f"{indent}<{name}>{_xml_string(value)}</{name}>"]
    out = [f"{indent}<{name}>"]
    for k, v in value.items():
        out += _xml_entry(str(k), v, indent + "  ")
    out[-1] += f"</{name}>"
    return out


def _json_value(name: str, value: Any, indent: str) -> str:
    kind = _scalar_kind(name, value)
    inner = indent + "    "
    if kind == "matrix":
        t, values = _matrix_parts(name, value)
        return (f'{{\n{inner}"type_id": "opencv-matrix",\n{inner}"rows": {t.shape[0]},\n'
                f'{inner}"cols": {t.shape[1]},\n{inner}"dt": "{_CODES[t.dtype]}",\n'
                f'{inner}"data": [ {", ".join(values)} ]\n{indent}}}')
    if kind == "number":
        return _number(value)
    if kind == "string":
        return json.dumps(value, ensure_ascii=False)
    return _json_map(value, indent)


def _json_map(value: Mapping, indent: str) -> str:
    inner = indent + "    "
    entries = []
    for k, v in value.items():
        _check_name(str(k), "json")
        entries.append(f'{inner}"{k}": {_json_value(str(k), v, inner)}')
    if not entries:
        return "{\n" + indent + "}"
    return "{\n" + ",\n".join(entries) + "\n" + indent + "}"


def _suffix_format(path: Path) -> str:
    suffix = path.suffix.lower()
    return {".xml": "xml", ".json": "json"}.get(suffix, "yaml")


def write_opencv_storage(path: str | Path, data: Mapping[str, Any], *,
                         format: str | None = None) -> None:
    """Write ``data`` as an OpenCV ``FileStorage`` file that ``cv2.FileStorage`` reads.

    The format is ``format`` (``"yaml"``, ``"xml"``, ``"json"``) or else the suffix's: ``.xml``
    XML, ``.json`` JSON, anything else (``.yml``, ``.yaml``) YAML. Tensors / arrays (1-D as an
    ``(n, 1)`` column, or 2-D) become ``opencv-matrix`` entries; ints, floats (shortest
    round-trip repr, ``.Nan``/``.Inf``), strings and nested mappings are written as such.
    :func:`read_opencv_storage` returns exactly the values written (an empty mapping reads back
    as None from XML).
    """
    path = Path(path)
    if format is not None and format not in _FORMATS:
        raise ValueError(f"format must be one of {', '.join(_FORMATS)}, got {format!r}")
    fmt = format or _suffix_format(path)
    if fmt == "xml":
        lines = ['<?xml version="1.0"?>', "<opencv_storage>"]
        for name, value in data.items():
            lines += _xml_entry(str(name), value, "")
        lines.append("</opencv_storage>")
    elif fmt == "json":
        lines = [_json_map(data, "")]
    else:
        lines = ["%YAML:1.0", "---"]
        for name, value in data.items():
            lines += _yaml_entry(str(name), value, "")
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


def write_opencv_yaml(path: str | Path, data: Mapping[str, Any]) -> None:
    """Write ``data`` as an OpenCV ``FileStorage`` YAML file whatever the suffix.

    See :func:`write_opencv_storage`; :func:`read_opencv_yaml` returns exactly the values
    written.
    """
    write_opencv_storage(path, data, format="yaml")


# ----------------------------------------------------------------------------- calibration

#: Key spellings :func:`read_opencv_calibration` looks for, first match wins; a file holding
#: two spellings of the same entry is refused. ``camera_matrix`` ... ``extrinsic_parameters``
#: are written by OpenCV's ``calibration.cpp`` sample, its calibration tutorial
#: (``out_camera_data.xml``: ``image_Width``, ``image_Height``, ``fisheye_model``) and ArUco /
#: ChArUco samples; ``cameraMatrix``, ``dist_coeffs`` and ``cameraResolution`` (``[width,
#: height]``) by ``opencv_interactive-calibration``; ``K``/``D`` and ``M`` by many scripts;
#: ``distortion_model`` (``equidistant`` means fisheye) by ROS ``camera_info`` YAML files.
CALIBRATION_KEYS: dict[str, tuple[str, ...]] = {
    "camera_matrix": ("camera_matrix", "cameraMatrix", "K", "M"),
    "distortion": ("distortion_coefficients", "dist_coeffs", "distCoeffs", "D"),
    "width": ("image_width", "image_Width", "imageWidth"),
    "height": ("image_height", "image_Height", "imageHeight"),
    "size": ("image_size", "imageSize", "cameraResolution"),
    "extrinsics": ("extrinsic_parameters",),
    "fisheye": ("fisheye_model", "distortion_model"),
}

#: Key spellings :func:`read_opencv_stereo_calibration` looks for. OpenCV's ``stereo_calib``
#: sample writes ``M1 D1 M2 D2`` (``intrinsics.yml``) and ``R T R1 R2 P1 P2 Q``
#: (``extrinsics.yml``); ``cv2.stereoCalibrate``'s own names are ``cameraMatrix1``,
#: ``distCoeffs1``, ...; ``K1``/``D1`` are the ``cv2.fisheye`` spelling.
STEREO_KEYS: dict[str, tuple[str, ...]] = {
    "M1": ("M1", "K1", "cameraMatrix1"),
    "D1": ("D1", "distCoeffs1", "dist_coeffs1"),
    "M2": ("M2", "K2", "cameraMatrix2"),
    "D2": ("D2", "distCoeffs2", "dist_coeffs2"),
    "R": ("R",), "T": ("T",), "E": ("E",), "F": ("F",),
    "R1": ("R1",), "R2": ("R2",), "P1": ("P1",), "P2": ("P2",), "Q": ("Q",),
}

# OpenCV's distortion vector: (k1, k2, p1, p2[, k3[, k4, k5, k6[, s1, s2, s3, s4[, tauX,
# tauY]]]]). torchcam3d's Brown-Conrady model has the first 4, 5 or 8.
_OPENCV_DIST_NAMES = ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6", "s1", "s2", "s3", "s4",
                      "tauX", "tauY")
_OPENCV_DIST_SIZES = (4, 5, 8, 12, 14)


def _lookup(data: dict, spellings: tuple[str, ...], path: Path, *, required: bool,
            hint: str = "") -> tuple[str | None, Any]:
    found = [k for k in spellings if k in data]
    if len(found) > 1:
        raise ValueError(f"{path}: both {found[0]!r} and {found[1]!r} are present; pass the "
                         "key to use explicitly")
    if found:
        return found[0], data[found[0]]
    if required:
        others = f" (nor {', '.join(map(repr, spellings[1:]))})" if len(spellings) > 1 else ""
        raise ValueError(f"{path}: missing key {spellings[0]!r}{others}{hint}")
    return None, None


def _camera_matrix(value: Any, path: Path, key: str) -> torch.Tensor:
    if not isinstance(value, torch.Tensor) or value.shape != (3, 3) or \
            not value.is_floating_point():
        raise ValueError(f"{path}: {key} must be a 3 x 3 floating-point matrix")
    return value


def _distortion(value: Any, path: Path, key: str, K: torch.Tensor,
                fisheye: bool) -> torch.Tensor | None:
    """OpenCV's coefficients as a vector torchcam3d's model takes (zero extras trimmed)."""
    if value is None:
        return None
    if not isinstance(value, torch.Tensor) or value.ndim != 2 or 1 not in value.shape:
        raise ValueError(f"{path}: {key} must be a 1 x D or D x 1 matrix")
    dist = value.reshape(-1).to(K.dtype)
    n = len(dist)
    if n == 0:
        return None
    if fisheye:
        if n != 4:
            raise ValueError(f"{path}: {key}: a fisheye camera has 4 coefficients (k1, k2, "
                             f"k3, k4), got {n}")
        return dist
    if n not in _OPENCV_DIST_SIZES:
        raise ValueError(f"{path}: {key}: OpenCV distortion vectors have "
                         f"{', '.join(map(str, _OPENCV_DIST_SIZES))} coefficients, got {n}")
    if n > 8:
        extra = {name: v for name, v in zip(_OPENCV_DIST_NAMES[8:n], dist[8:].tolist(),
                                                    strict=True)
                 if v != 0}
        if extra:
            terms = ", ".join(f"{k} = {v!r}" for k, v in extra.items())
            raise ValueError(f"{path}: {key}: nonzero {terms}; torchcam3d's Brown-Conrady "
                             "model has k1..k6, p1, p2 only (no thin-prism s1..s4 nor tilt "
                             "tauX, tauY terms)")
        dist = dist[:8]
    return dist


def _positive_int(value: Any, path: Path, key: str) -> int:
    if not isinstance(value, int) or isinstance(value, bool) or value <= 0:
        raise ValueError(f"{path}: {key} must be a positive integer, got {value!r}")
    return value


def _image_size(data: dict, path: Path, height: int | None,
                width: int | None) -> tuple[int, int]:
    """``(height, width)`` from the file's keys, checked against / completed by the arguments."""
    file_hw: list[int | None] = [None, None]
    size_key, size = _lookup(data, CALIBRATION_KEYS["size"], path, required=False)
    if size_key is not None:
        if isinstance(size, torch.Tensor):
            size = size.reshape(-1).tolist()
        if not isinstance(size, list) or len(size) != 2:
            raise ValueError(f"{path}: {size_key} must be [width, height], got {size!r}")
        file_hw = [_positive_int(size[1], path, f"{size_key}[1]"),
                   _positive_int(size[0], path, f"{size_key}[0]")]
    for i, what in enumerate(("height", "width")):
        key, v = _lookup(data, CALIBRATION_KEYS[what], path, required=False)
        if key is None:
            continue
        v = _positive_int(v, path, key)
        if file_hw[i] is not None and file_hw[i] != v:
            raise ValueError(f"{path}: {key} = {v} disagrees with {size_key}")
        file_hw[i] = v
    out = []
    for i, (what, arg) in enumerate((("height", height), ("width", width))):
        if arg is not None:
            arg = _positive_int(arg, path, f"the {what} argument")
            if file_hw[i] is not None and file_hw[i] != arg:
                raise ValueError(f"{path}: the file's image {what} is {file_hw[i]}, the "
                                 f"{what} argument {arg}")
            out.append(arg)
        elif file_hw[i] is not None:
            out.append(file_hw[i])
        else:
            others = CALIBRATION_KEYS[what][1:] + CALIBRATION_KEYS["size"]
            raise ValueError(f"{path}: missing key {CALIBRATION_KEYS[what][0]!r} (nor "
                             f"{', '.join(map(repr, others))}); pass {what}=")
    return out[0], out[1]


def _is_fisheye(data: dict, path: Path) -> bool:
    key, v = _lookup(data, CALIBRATION_KEYS["fisheye"], path, required=False)
    if key == "distortion_model":
        return isinstance(v, str) and v.lower() in ("equidistant", "fisheye")
    return key is not None and bool(v) and not isinstance(v, str)


def read_opencv_calibration(
    path: str | Path,
    *,
    K_key: str | None = None,
    dist_key: str | None = None,
    extrinsics_key: str | None = None,
    height: int | None = None,
    width: int | None = None,
    fisheye: bool | None = None,
    **camera_kwargs: Any,
):
    """A camera batch from an OpenCV calibration file (YAML, XML or JSON).

    Reads the camera matrix (OpenCV pixel-centre convention), the distortion coefficients, the
    image size and, when present, ``extrinsic_parameters`` (one row ``(rvec, tvec)`` per
    calibration view, giving one camera per view); otherwise one camera at the identity pose.
    Each entry is looked for under the spellings of :data:`CALIBRATION_KEYS` (``K_key``,
    ``dist_key``, ``extrinsics_key`` name one key instead). The dtype is the camera matrix's.

    Args:
        path: the file; the format is told from its content (:func:`read_opencv_storage`).
        height, width: the image size, for files without one (the size in the file, if any,
            must agree).
        fisheye: a :class:`FisheyeCamera`; ``None`` (default) decides from the file's
            ``fisheye_model`` (OpenCV tutorial) or ``distortion_model: equidistant`` (ROS).
        **camera_kwargs: forwarded to the camera.

    Distortion vectors of 4, 5, 8, 12 or 14 coefficients are accepted (OpenCV's order ``k1,
    k2, p1, p2, k3, k4, k5, k6, s1, s2, s3, s4, tauX, tauY``); the thin-prism and tilt terms
    past the eighth must be exactly zero and are dropped.

    Raises:
        ValueError: naming the file and key when a key is missing, spelled twice, has the wrong
            shape, or a distortion term torchcam3d cannot model is nonzero.
    """
    from ..cameras.interop import from_opencv

    path = Path(path)
    data = read_opencv_storage(path)
    if K_key is None:
        hint = ("; this looks like a stereo calibration: use read_opencv_stereo_calibration"
                if "M1" in data or "K1" in data else "")
        K_key, K = _lookup(data, CALIBRATION_KEYS["camera_matrix"], path, required=True,
                           hint=hint)
    else:
        K = _lookup(data, (K_key,), path, required=True)[1]
    K = _camera_matrix(K, path, K_key)
    if fisheye is None:
        fisheye = _is_fisheye(data, path)
    spellings = CALIBRATION_KEYS["distortion"] if dist_key is None else (dist_key,)
    dist_key, dist = _lookup(data, spellings, path, required=False)
    dist = _distortion(dist, path, dist_key, K, fisheye)
    h, w = _image_size(data, path, height, width)
    spellings = CALIBRATION_KEYS["extrinsics"] if extrinsics_key is None else (extrinsics_key,)
    extrinsics_key, ext = _lookup(data, spellings, path, required=False)
    if ext is None:
        rvec, tvec = K.new_zeros(1, 3), K.new_zeros(1, 3)
    else:
        if not isinstance(ext, torch.Tensor) or ext.ndim != 2 or ext.shape[1] != 6:
            raise ValueError(f"{path}: {extrinsics_key} must be an N x 6 matrix (rvec, tvec)")
        ext = ext.to(K.dtype)
        rvec, tvec = ext[:, :3], ext[:, 3:]
    return from_opencv(K, dist, rvec[..., None], tvec, height=h, width=w,
                       fisheye=fisheye, **camera_kwargs)


def write_opencv_calibration(path: str | Path, cam, **extra: Any) -> None:
    """Write a pinhole/fisheye camera batch in the layout :func:`read_opencv_calibration` reads.

    The format follows the suffix (``.xml``, ``.json``, else YAML; :func:`write_opencv_storage`).
    The intrinsics must be shared by the batch; the poses go to ``extrinsic_parameters``, a
    fisheye camera gets ``fisheye_model: 1``. ``extra`` entries (e.g.
    ``avg_reprojection_error=0.4``) are written too.
    """
    from ..cameras import FisheyeCamera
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
    if isinstance(cam, FisheyeCamera):
        data["fisheye_model"] = 1
    data["extrinsic_parameters"] = torch.cat((rvec, tvec), dim=-1)
    data.update(extra)
    write_opencv_storage(path, data)


@dataclass
class OpenCVStereoCalibration:
    """A stereo rig read by :func:`read_opencv_stereo_calibration`.

    ``cam1`` is at the identity pose (the world frame is camera 1's); ``cam2`` has
    ``cam_from_world = [R | T]``: OpenCV's ``R, T`` map a point from camera-1 to camera-2
    coordinates, so ``cam2.project(X)`` is ``cv2.projectPoints(X, Rodrigues(R), T, M2, D2)``
    plus 0.5 px. The rectification results ``R1, R2, P1, P2, Q`` (and ``E``, ``F``) are
    OpenCV's matrices as written, in OpenCV's pixel-centre convention (None when absent).
    ``data`` holds every entry of the file(s).
    """

    cam1: Any
    cam2: Any
    R: torch.Tensor
    T: torch.Tensor
    E: torch.Tensor | None = None
    F: torch.Tensor | None = None
    R1: torch.Tensor | None = None
    R2: torch.Tensor | None = None
    P1: torch.Tensor | None = None
    P2: torch.Tensor | None = None
    Q: torch.Tensor | None = None
    data: dict = field(default_factory=dict, repr=False)

    @property
    def baseline(self) -> torch.Tensor:
        """Distance between the two camera centres, in the units of ``T``."""
        return torch.linalg.vector_norm(self.T)


def read_opencv_stereo_calibration(
    intrinsics: str | Path,
    extrinsics: str | Path | None = None,
    *,
    height: int | None = None,
    width: int | None = None,
    fisheye: bool | None = None,
    **camera_kwargs: Any,
) -> OpenCVStereoCalibration:
    """Both cameras of an OpenCV stereo calibration (``stereo_calib`` sample layout).

    Args:
        intrinsics: file with ``M1, D1, M2, D2`` (spellings: :data:`STEREO_KEYS`); it may hold
            ``R, T, ...`` too.
        extrinsics: file with ``R, T`` and optionally ``E, F, R1, R2, P1, P2, Q`` (None: they
            are in ``intrinsics``). A key in both files is refused.
        height, width: the image size, needed when the files have none (``stereo_calib``
            writes none); both cameras share it.
        fisheye: :class:`FisheyeCamera` s (``cv2.fisheye.stereoCalibrate``); None decides as
            :func:`read_opencv_calibration`.
        **camera_kwargs: forwarded to both cameras.

    Any YAML, XML or JSON ``FileStorage`` file works (:func:`read_opencv_storage`); distortion
    vectors are handled as in :func:`read_opencv_calibration`.

    Examples:
        >>> import tempfile, pathlib
        >>> folder = pathlib.Path(tempfile.mkdtemp())
        >>> M = torch.tensor([[500.0, 0, 319.5], [0, 500, 239.5], [0, 0, 1]], dtype=torch.float64)
        >>> write_opencv_storage(folder / "intrinsics.yml", {"M1": M, "D1": torch.zeros(5,
        ...     dtype=torch.float64), "M2": M, "D2": torch.zeros(5, dtype=torch.float64)})
        >>> write_opencv_storage(folder / "extrinsics.yml", {"R": torch.eye(3,
        ...     dtype=torch.float64), "T": torch.tensor([-0.1, 0, 0], dtype=torch.float64)})
        >>> rig = read_opencv_stereo_calibration(folder / "intrinsics.yml",
        ...                                      folder / "extrinsics.yml", height=480, width=640)
        >>> rig.cam2.cam_from_world[0, :3, 3].tolist(), rig.baseline.item()
        ([-0.1, 0.0, 0.0], 0.1)
    """
    from ..cameras.interop import from_opencv

    intrinsics = Path(intrinsics)
    data = read_opencv_storage(intrinsics)
    where = intrinsics
    if extrinsics is not None:
        extrinsics = Path(extrinsics)
        more = read_opencv_storage(extrinsics)
        for k in more:
            if k in data:
                raise ValueError(f"{extrinsics}: key {k!r} is also in {intrinsics}")
        data = {**data, **more}
        where = Path(f"{intrinsics} + {extrinsics.name}")
    found: dict[str, tuple[str | None, Any]] = {}
    for name, spellings in STEREO_KEYS.items():
        required = name in ("M1", "M2", "R", "T")
        hint = ("; pass the extrinsics file as the second argument"
                if name in ("R", "T") and extrinsics is None else "")
        found[name] = _lookup(data, spellings, where, required=required, hint=hint)
    K1 = _camera_matrix(found["M1"][1], where, found["M1"][0])
    K2 = _camera_matrix(found["M2"][1], where, found["M2"][0])
    if fisheye is None:
        fisheye = _is_fisheye(data, where)
    d1 = _distortion(found["D1"][1], where, found["D1"][0], K1, fisheye)
    d2 = _distortion(found["D2"][1], where, found["D2"][0], K2, fisheye)
    R, T = found["R"][1], found["T"][1]
    if not isinstance(R, torch.Tensor) or R.shape not in ((3, 3), (3, 1), (1, 3)):
        raise ValueError(f"{where}: R must be a 3 x 3 rotation matrix or a Rodrigues vector")
    if not isinstance(T, torch.Tensor) or T.numel() != 3 or T.ndim != 2:
        raise ValueError(f"{where}: T must be a 3 x 1 matrix")
    R = R.to(K1.dtype)
    T = T.reshape(3).to(K1.dtype)
    h, w = _image_size(data, where, height, width)
    cam1 = from_opencv(K1, d1, K1.new_zeros(3), K1.new_zeros(3), height=h, width=w,
                       fisheye=fisheye, **camera_kwargs)
    cam2 = from_opencv(K2, d2, R if R.shape == (3, 3) else R.reshape(3), T, height=h, width=w,
                       fisheye=fisheye, **camera_kwargs)
    extras = {}
    for name in ("E", "F", "R1", "R2", "P1", "P2", "Q"):
        key, value = found[name]
        if key is not None and not isinstance(value, torch.Tensor):
            raise ValueError(f"{where}: {key} must be a matrix")
        extras[name] = value
    return OpenCVStereoCalibration(cam1, cam2, R, T, data=data, **extras)
