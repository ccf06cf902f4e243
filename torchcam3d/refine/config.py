"""Typed, frozen experiment configs: YAML files and ``--set key=value`` only override fields.

Every experiment config is a frozen :func:`dataclasses.dataclass` whose fields carry their
defaults and a docstring. :func:`load_config` starts from those defaults, applies a YAML file
and then ``key=value`` overrides; unknown keys and values of the wrong type raise
:class:`ConfigError` naming the key.
"""

from __future__ import annotations

import dataclasses
import json
import re
import types
import typing
from collections.abc import Sequence
from pathlib import Path
from typing import Any, TypeVar

import yaml

__all__ = ["ConfigError", "load_config", "config_to_dict", "coerce_field",
           "check_resume_config"]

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


def coerce_field(cls: type, key: str, value: Any) -> Any:
    """Check ``value`` against the type of field ``key`` of dataclass ``cls`` and convert it.

    Raises:
        ConfigError: for an unknown key or a value of the wrong type.

    Example:
        >>> import dataclasses
        >>> @dataclasses.dataclass(frozen=True)
        ... class C:
        ...     lr: float = 1e-3
        >>> coerce_field(C, "lr", 1)
        1.0
    """
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    if key not in names:
        raise ConfigError(f"unknown config key {key!r} for {cls.__name__} "
                          f"(known keys: {', '.join(names)})")
    return _coerce(value, hints[key], key)


class _Loader(yaml.SafeLoader):
    """Safe YAML loader that also reads ``5e-5`` and ``1E3`` as floats (YAML 1.2, JSON), which
    PyYAML's YAML 1.1 rules read as strings: so ``--set lr=[1e-3,1e-5]`` and a run's own
    ``config.json`` (whose floats ``json`` writes as ``5e-05``) load as written."""


_Loader.add_implicit_resolver("tag:yaml.org,2002:float",
                              re.compile(r"^[-+]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)[eE][-+]?[0-9]+$"),
                              list("-+0123456789."))


def _parse(text: str) -> Any:
    return yaml.load(text, Loader=_Loader)  # noqa: S506 (a SafeLoader subclass)


def load_config(cls: type[T], path: str | Path | None = None,
                overrides: Sequence[str] = ()) -> T:
    """Build a frozen config of type ``cls``: defaults, then a YAML file, then overrides.

    Args:
        cls: a dataclass type.
        path: YAML (or JSON, e.g. a run's ``config.json``) file holding a mapping of field
            names to values, or ``None``.
        overrides: ``"key=value"`` strings; the value is parsed as YAML (``seed=3``,
            ``coarse_to_fine=null``, ``resolutions=[16,32]``).

    Returns:
        An instance of ``cls``.

    Raises:
        ConfigError: for unknown keys, wrong types, a malformed override or a YAML file that is
            not a mapping.
    """
    values: dict[str, Any] = {}
    if path is not None:
        data = _parse(Path(path).read_text()) or {}
        if not isinstance(data, dict):
            raise ConfigError(f"config file {path} must hold a mapping of keys to values")
        for key, value in data.items():
            values[key] = coerce_field(cls, str(key), value)
    for item in overrides:
        key, sep, text = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"override {item!r} must look like key=value")
        values[key.strip()] = coerce_field(cls, key.strip(), _parse(text))
    return cls(**values)


def config_to_dict(config: Any) -> dict[str, Any]:
    """Plain dict (lists instead of tuples) of a config dataclass, for JSON/YAML output."""
    out = {}
    for f in dataclasses.fields(config):
        v = getattr(config, f.name)
        out[f.name] = list(v) if isinstance(v, tuple) else v
    return out


RESUME_FREE_KEYS = frozenset({"threads", "log_every", "checkpoint_every", "eval_chunk"})
"""Config keys that may change between a run and its resumption (they do not change the
result's numbers)."""


def check_resume_config(saved: str | dict, config: Any, path: str | Path = "checkpoint") -> None:
    """Raise :class:`ConfigError` naming every key (outside :data:`RESUME_FREE_KEYS`) whose
    value differs between a checkpoint's config and the config of the run resuming it.

    Keys that only one side knows (a checkpoint of an older version) are not compared.

    Args:
        saved: the checkpoint's config, as JSON text or a dict.
        config: the config dataclass of the resuming run.
        path: the checkpoint, for the message.

    Example:
        >>> from torchcam3d.refine.planar import PlanarConfig
        >>> old = json.dumps(config_to_dict(PlanarConfig(seed=1)))
        >>> check_resume_config(old, PlanarConfig(seed=1, threads=1))
        >>> try:
        ...     check_resume_config(old, PlanarConfig(seed=2))
        ... except ConfigError as err:
        ...     print(err)
        cannot resume checkpoint: its config differs in seed (1 there, 2 now)
    """
    old = json.loads(saved) if isinstance(saved, str) else dict(saved)
    new = json.loads(json.dumps(config_to_dict(config)))  # tuples -> lists, as when saved
    diff = [f"{k} ({old[k]!r} there, {new[k]!r} now)" for k in sorted(old.keys() & new.keys())
            if k not in RESUME_FREE_KEYS and old[k] != new[k]]
    if diff:
        raise ConfigError(f"cannot resume {path}: its config differs in " + ", ".join(diff))
