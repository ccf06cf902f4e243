"""Typed, frozen experiment configs: YAML files and ``--set key=value`` only override fields.

Every experiment config is a frozen :func:`dataclasses.dataclass` whose fields carry their
defaults and a docstring; a field may itself be such a dataclass, a *section* (the 3D
refinement's config is nested by concern: ``data``, ``protocol``, ``scene``, ``train``,
``evaluation``, ``run``). :func:`load_config` starts from those defaults, applies a YAML file
and then ``key=value`` overrides; unknown keys and values of the wrong type raise
:class:`ConfigError` naming the key.

A key is written with its section (``scene.grid_resolutions``; in YAML also as a nested
mapping ``scene: {grid_resolutions: [16, 32]}``) or, where its name is unique across the
sections, without it (``grid_resolutions``): the flat files of earlier versions load as they
are. Validation that involves several fields lives in each section's ``__post_init__`` and
raises :class:`ConfigError` at load time.

The sections are plain dataclasses checked by the coercion below rather than pydantic,
OmegaConf or tyro models: those would add a runtime dependency to a library whose users only
need YAML, and the checks here (types, nested sections, unique short keys, resume
comparison) fit in this module.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import re
import types
import typing
from collections.abc import Sequence
from pathlib import Path
from typing import Any, TypeVar

import yaml

__all__ = ["ConfigError", "load_config", "config_to_dict", "check_resume_config",
           "replace_config", "config_keys"]

T = TypeVar("T")


class ConfigError(ValueError):
    """A config file or override names an unknown key or gives a value of the wrong type, or a
    checkpoint to resume was written with another config."""


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", None) or str(tp).replace("typing.", "")


def _coerce(value: Any, tp: Any, key: str) -> Any:
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _coerce(value, arg, key)
            except ConfigError as err:
                errors.append(str(err))
        raise ConfigError(f"config key {key!r}: expected {_type_name(tp)}, got {value!r}")
    if origin in (tuple, list):
        if not isinstance(value, list | tuple):
            raise ConfigError(f"config key {key!r}: expected a list for {_type_name(tp)}, "
                              f"got {value!r}")
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(value) != len(args):
                raise ConfigError(f"config key {key!r}: expected {len(args)} values, "
                                  f"got {len(value)}")
            return tuple(_coerce(v, a, key) for v, a in zip(value, args, strict=True))
        inner = args[0] if args else Any
        items = [_coerce(v, inner, key) for v in value]
        return tuple(items) if origin is tuple else items
    if tp is Any:
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"config key {key!r}: expected bool, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"config key {key!r}: expected int, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"config key {key!r}: expected float, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"config key {key!r}: expected str, got {value!r}")
        return value
    if typing.get_origin(tp) is typing.Literal:
        if value not in args:
            raise ConfigError(f"config key {key!r}: expected one of {list(args)}, got {value!r}")
        return value
    raise ConfigError(f"config key {key!r}: unsupported field type {_type_name(tp)}")


class _Loader(yaml.SafeLoader):
    """Safe YAML loader that also reads ``5e-5`` and ``1E3`` as floats (YAML 1.2, JSON), which
    PyYAML's YAML 1.1 rules read as strings, and JSON's ``Infinity``, ``-Infinity`` and
    ``NaN`` (how Python's ``json`` writes them) as the floats they are: so ``--set
    lr=[1e-3,1e-5]`` and a run's own ``config.json`` (whose floats ``json`` writes as ``5e-05``,
    and ``far: .inf`` as ``Infinity``) load as written."""


_Loader.add_implicit_resolver("tag:yaml.org,2002:float",
                              re.compile(r"^[-+]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)[eE][-+]?[0-9]+$"),
                              list("-+0123456789."))
_Loader.add_implicit_resolver("tag:yaml.org,2002:float", re.compile(r"^(?:[-+]?Infinity|NaN)$"),
                              list("-+IN"))


def _parse(text: str, where: str = "") -> Any:
    """YAML text -> value (safe loader); a syntax error is a :class:`ConfigError` naming
    ``where`` and the line."""
    try:
        return yaml.load(text, Loader=_Loader)  # noqa: S506 (a SafeLoader subclass)
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        line = f":{mark.line + 1}" if mark is not None and where else ""
        problem = getattr(err, "problem", None) or str(err).splitlines()[0]
        raise ConfigError(f"{where}{line}: invalid YAML: {problem}") from None


def _read_config_file(path: str | Path) -> Any:
    path = Path(path)
    if path.is_dir():
        raise ConfigError(f"config file {path} is a folder, not a YAML file")
    if not path.is_file():
        raise ConfigError(f"config file {path} does not exist")
    try:
        text = path.read_bytes().decode("utf-8")
    except UnicodeDecodeError as err:
        raise ConfigError(f"config file {path} is not UTF-8 text ({err.reason} at byte "
                          f"{err.start})") from None
    return _parse(text, str(path))


def _is_section(tp: Any) -> bool:
    return isinstance(tp, type) and dataclasses.is_dataclass(tp)


@functools.cache
def config_keys(cls: type) -> dict[str, tuple[type, str, Any]]:
    """Every leaf key of a (nested) config class: ``dotted.path -> (owner class, name, type)``.

    Computed once per class (cached): do not modify the returned dict.

    Examples:
        >>> from torchcam3d.refine.schema import RefineConfig
        >>> keys = config_keys(RefineConfig)
        >>> keys["train.iterations"][1:], "scene.near" in keys
        (('iterations', <class 'int'>), True)
    """
    out: dict[str, tuple[type, str, Any]] = {}
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        tp = hints[f.name]
        if _is_section(tp):
            for path, leaf in config_keys(tp).items():
                out[f"{f.name}.{path}"] = leaf
        else:
            out[f.name] = (cls, f.name, tp)
    return out


def _resolve(cls: type, key: str) -> str:
    """The dotted path of ``key`` (dotted, or a leaf name unique across the sections)."""
    keys = config_keys(cls)
    if key in keys:
        return key
    matches = [path for path in keys if path.rsplit(".", 1)[-1] == key]
    if len(matches) == 1:
        return matches[0]
    if len(matches) > 1:
        raise ConfigError(f"config key {key!r} is ambiguous: write one of {', '.join(matches)}")
    raise ConfigError(f"unknown config key {key!r} for {cls.__name__} "
                      f"(known keys: {', '.join(sorted(keys))})")


def _coerce_path(cls: type, path: str, value: Any) -> Any:
    return _coerce(value, config_keys(cls)[path][2], path)


def _build(cls: type, values: dict[str, Any], prefix: str = "", base: Any = None) -> Any:
    """``base`` (default ``cls()``) with the values at ``prefix + name`` replaced, sections
    built from their own defaults in ``base``."""
    base = cls() if base is None else base
    hints = typing.get_type_hints(cls)
    kwargs = {}
    for f in dataclasses.fields(cls):
        path = prefix + f.name
        if _is_section(hints[f.name]):
            kwargs[f.name] = _build(hints[f.name], values, path + ".", getattr(base, f.name))
        elif path in values:
            kwargs[f.name] = values[path]
    try:
        return dataclasses.replace(base, **kwargs)
    except ValueError as err:  # a section's checks (ConfigError is a ValueError)
        where = f"config section {prefix.rstrip('.')}: " if prefix else ""
        raise ConfigError(f"{where}{err}") from None


def load_config(cls: type[T], path: str | Path | None = None,
                overrides: Sequence[str] = ()) -> T:
    """Build a frozen config of type ``cls``: defaults, then a YAML file, then overrides.

    Args:
        cls: a dataclass type (fields may be dataclasses: sections).
        path: YAML (or JSON, e.g. a run's ``config.json``) file holding a mapping of keys to
            values (flat keys, ``section.key`` keys or nested section mappings), or ``None``.
        overrides: ``"key=value"`` strings; the value is parsed as YAML (``seed=3``,
            ``coarse_to_fine=null``, ``scene.grid_resolutions=[16,32]``).

    Returns:
        An instance of ``cls``.

    Raises:
        ConfigError: for unknown or ambiguous keys, wrong types, a malformed override, a
            YAML file that is not a mapping, or values a section's checks reject.
    """
    values: dict[str, Any] = {}
    if path is not None:
        data = _read_config_file(path) or {}
        if not isinstance(data, dict):
            raise ConfigError(f"config file {path} must hold a mapping of keys to values")
        hints = typing.get_type_hints(cls)
        sections = {f.name for f in dataclasses.fields(cls) if _is_section(hints[f.name])}
        for key, value in data.items():
            key = str(key)
            if key in sections and (isinstance(value, dict) or value is None):
                for sub, v in (value or {}).items():
                    p = _resolve(cls, f"{key}.{sub}")
                    values[p] = _coerce_path(cls, p, v)
            else:
                p = _resolve(cls, key)
                values[p] = _coerce_path(cls, p, value)
    for item in overrides:
        key, sep, text = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"override {item!r} must look like key=value")
        p = _resolve(cls, key.strip())
        values[p] = _coerce_path(cls, p, _parse(text, f"override {item!r}"))
    return _build(cls, values)


def replace_config(config: T, **changes: Any) -> T:
    """A copy of ``config`` with keys (flat or dotted, as ``--set`` takes them; dots written
    as ``__`` in keyword names) replaced; values are checked like a file's.

    Examples:
        >>> from torchcam3d.refine.planar import PlanarConfig
        >>> replace_config(PlanarConfig(), seed=3).seed
        3
    """
    cls = type(config)
    values = {path: _get(config, path) for path in config_keys(cls)}
    for key, value in changes.items():
        p = _resolve(cls, key.replace("__", "."))
        values[p] = _coerce_path(cls, p, value)
    return _build(cls, values)


def _get(config: Any, path: str) -> Any:
    for part in path.split("."):
        config = getattr(config, part)
    return config


def config_to_dict(config: Any) -> dict[str, Any]:
    """Plain nested dict (lists instead of tuples) of a config dataclass, for JSON/YAML output."""
    out = {}
    for f in dataclasses.fields(config):
        v = getattr(config, f.name)
        if dataclasses.is_dataclass(v):
            out[f.name] = config_to_dict(v)
        else:
            out[f.name] = list(v) if isinstance(v, tuple) else v
    return out


RESUME_FREE_KEYS = frozenset({"threads", "log_every", "checkpoint_every", "eval_chunk"})
"""Config keys that may change between a run and its resumption (they do not change the
result's numbers)."""


def _flat(cls: type, data: dict, prefix: str = "") -> dict[str, Any]:
    """``dotted path -> value`` of a saved config (nested, or flat as older versions wrote)."""
    out = {}
    for key, value in data.items():
        path = prefix + str(key)
        if isinstance(value, dict):
            out.update(_flat(cls, value, path + "."))
            continue
        try:
            out[_resolve(cls, path)] = value
        except ConfigError:
            out[path] = value  # a key this version does not know: not compared
    return out


def check_resume_config(saved: str | dict, config: Any, path: str | Path = "checkpoint") -> None:
    """Raise :class:`ConfigError` naming every key (outside :data:`RESUME_FREE_KEYS`) whose
    value differs between a checkpoint's config and the config of the run resuming it.

    Keys that only one side knows (a checkpoint of an older version) are not compared; a
    checkpoint written with flat keys is compared key by key with the nested config.

    Args:
        saved: the checkpoint's config, as JSON text or a dict.
        config: the config dataclass of the resuming run.
        path: the checkpoint, for the message.

    Examples:
        >>> from torchcam3d.refine.planar import PlanarConfig
        >>> old = json.dumps(config_to_dict(PlanarConfig(seed=1)))
        >>> check_resume_config(old, PlanarConfig(seed=1, threads=1))
        >>> try:
        ...     check_resume_config(old, PlanarConfig(seed=2))
        ... except ConfigError as err:
        ...     print(err)
        cannot resume checkpoint: its config differs in seed (1 there, 2 now)
    """
    cls = type(config)
    old = json.loads(saved) if isinstance(saved, str) else dict(saved)
    old = _flat(cls, old)
    new = _flat(cls, json.loads(json.dumps(config_to_dict(config))))  # tuples -> lists
    diff = [f"{k} ({old[k]!r} there, {new[k]!r} now)" for k in sorted(old.keys() & new.keys())
            if k.rsplit(".", 1)[-1] not in RESUME_FREE_KEYS and old[k] != new[k]]
    if diff:
        raise ConfigError(f"cannot resume {path}: its config differs in " + ", ".join(diff))
