"""Config dataclasses as OmegaConf structured configs: ``key=value`` overrides, dicts, YAML.

Every command that takes dotted ``key=value`` items (``tqc-rl train``, ``toy``, ``sweep``)
applies them here to its config dataclass (:class:`~tqc_rl.train.config.TrainConfig`,
:class:`~tqc_rl.toy.cli.ToyOptions`), and saved configs are read back here: the dataclass's
OmegaConf structured config (built once per class) converts and checks each value against
its field's type, and OmegaConf's errors become one-line ``ValueError`` messages that name
the key and what it accepts. On top of OmegaConf's own spellings (``true``/``false``/
``yes``/``off``, ``null``) an optional field takes ``none``, an integer ``3e6`` and a tuple
``512,512``. The values are then set on a copy of the dataclass itself, which is what the
rest of the code uses (a whole OmegaConf config per call is slower; docs/training.md,
"The config and overrides", has the timings and the reasons).
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import difflib
import functools
import types
import typing
from collections.abc import Callable, Mapping, Sequence
from typing import Any, TypeVar

from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

Config = TypeVar("Config")
NULL_WORDS = ("none", "null")
_KINDS = {int: "an integer", float: "a number", bool: "a boolean (true/false)", str: "a string"}
_PLURALS = {int: "integers", float: "numbers", str: "names"}


@functools.cache
def leaf_types(cls: type) -> dict[str, Any]:
    """Dotted key (``loss.kappa``) -> type annotation of every leaf field of ``cls``."""
    hints = typing.get_type_hints(cls)
    leaves: dict[str, Any] = {}
    for item in dataclasses.fields(cls):
        hint = hints[item.name]
        if dataclasses.is_dataclass(hint):
            leaves.update({f"{item.name}.{key}": kind for key, kind in leaf_types(hint).items()})
        else:
            leaves[item.name] = hint
    return leaves


def flatten(config: Any) -> dict[str, Any]:
    """Dotted key -> value of every leaf of a config dataclass or of a nested dict."""
    data = dataclasses.asdict(config) if dataclasses.is_dataclass(config) else config
    leaves: dict[str, Any] = {}
    for name, value in data.items():
        if isinstance(value, Mapping):
            leaves.update({f"{name}.{key}": item for key, item in flatten(value).items()})
        else:
            leaves[name] = value
    return leaves


def differing_keys(configs: Sequence[Any]) -> list[str]:
    """The dotted keys whose values differ between ``configs`` (one dataclass type)."""
    settings = [flatten(config) for config in configs]
    return [key for key in settings[0] if len({repr(s[key]) for s in settings}) > 1]


def split_override(item: str, form: str = "key=value") -> tuple[str, str]:
    """``"key=value"`` -> ``("key", "value")``; ``ValueError`` naming ``form`` otherwise."""
    key, sep, text = item.partition("=")
    if not sep or not key:
        raise ValueError(f"overrides must look like {form}, got {item!r}")
    return key, text


def unknown_key(key: str, known: Sequence[str], hint: str = "") -> ValueError:
    """The error for an unknown ``key``, naming the closest of ``known`` (difflib)."""
    close = difflib.get_close_matches(key, known, n=1, cutoff=0.5)
    suggestion = f"; did you mean {close[0]!r}?" if close else hint
    return ValueError(f"unknown config key {key!r}{suggestion}")


def _unwrap(annotation: Any) -> tuple[Any, bool]:
    """``int | None`` -> ``(int, True)``; ``int`` -> ``(int, False)``."""
    if typing.get_origin(annotation) in (types.UnionType, typing.Union):
        inner = [arg for arg in typing.get_args(annotation) if arg is not type(None)]
        return inner[0], True
    return annotation, False


def _describe(annotation: Any) -> str:
    """What a field of type ``annotation`` accepts, e.g. ``an integer or none``."""
    inner, optional = _unwrap(annotation)
    if typing.get_origin(inner) is tuple:
        text = f"comma-separated {_PLURALS[typing.get_args(inner)[0]]}"
    else:
        text = _KINDS.get(inner, inner.__name__)
    return f"{text} or none" if optional else text


def _scalar(kind: Any, text: str) -> Any:
    """``text`` for OmegaConf to convert to ``kind``; integers also as ``3e6``."""
    if kind is int:
        with contextlib.suppress(ValueError):
            number = float(text)
            if number.is_integer():
                return int(number)
    return text


def _value(annotation: Any, text: str) -> Any:
    """``text`` as OmegaConf takes it for a field of type ``annotation``."""
    inner, optional = _unwrap(annotation)
    if optional and text.lower() in NULL_WORDS:
        return None
    if typing.get_origin(inner) is tuple:
        kind = typing.get_args(inner)[0]
        return [_scalar(kind, part.strip()) for part in text.split(",") if part.strip()]
    return _scalar(inner, text)


@functools.cache
def _schema(cls: type) -> DictConfig:
    """The OmegaConf structured config of ``cls``, the type checker of its values."""
    return OmegaConf.structured(cls)


def _checked(cls: type, key: str, value: Any) -> Any:
    """``value`` converted to the type of ``cls``'s field ``key`` by OmegaConf.

    Raises OmegaConf's error when the field's type does not take ``value``.
    """
    schema = _schema(cls)
    OmegaConf.update(schema, key, value)  # converts and validates, or raises
    checked = OmegaConf.select(schema, key)
    return OmegaConf.to_object(checked) if OmegaConf.is_config(checked) else checked


def _set(config: Any, key: str, value: Any) -> None:
    path, _, name = key.rpartition(".")
    setattr(functools.reduce(getattr, path.split("."), config) if path else config, name, value)


def apply_overrides(
    config: Config,
    items: Sequence[str],
    actions: Mapping[str, Callable[[Config, str], Config]] | None = None,
    hint: str = "",
) -> Config:
    """A copy of the config dataclass ``config`` with dotted ``key=value`` ``items`` applied.

    Each item sets one leaf field, in order; an ``actions`` key instead calls its function
    with the config so far (a copy) and the value (e.g. ``variant=NAME``). Raises
    ``ValueError``, one line, for a malformed item, an unknown key (naming the closest, else
    adding ``hint``), a value the field's type does not take, or what the dataclass's
    ``__post_init__`` rejects.
    """
    actions = actions or {}
    cls, leaves = type(config), leaf_types(type(config))
    config = copy.deepcopy(config)
    for item in items:
        key, text = split_override(item)
        if key in actions:
            config = actions[key](config, text)
        elif key in leaves:
            try:
                _set(config, key, _checked(cls, key, _value(leaves[key], text)))
            except OmegaConfBaseException:
                expected = _describe(leaves[key])
                raise ValueError(f"{key}: expected {expected}, got {text!r}") from None
        else:
            raise unknown_key(key, [*leaves, *actions], hint)
    return dataclasses.replace(config)  # runs __post_init__ on the result


def from_dict(cls: type[Config], data: Mapping[str, Any], source: str) -> Config:
    """The ``cls`` config of a nested dict, e.g. a saved one; missing keys take the defaults.

    Raises ``ValueError`` naming ``source`` for an unknown key or a value of the wrong type.
    """
    config, leaves = cls(), leaf_types(cls)
    for key, value in flatten(data).items():
        if key not in leaves:
            raise ValueError(f"unknown config key {key!r} in {source}")
        try:
            _set(config, key, _checked(cls, key, value))
        except OmegaConfBaseException:
            expected = _describe(leaves[key])
            raise ValueError(f"{key} in {source}: expected {expected}, got {value!r}") from None
    return dataclasses.replace(config)


def to_dict(config: Any) -> dict[str, Any]:
    """The nested plain-dict form of the config dataclass ``config`` (tuples kept)."""
    return dataclasses.asdict(config)


def to_yaml(configs: Any) -> str:
    """YAML of a config dataclass, or of a list of them (one list item each)."""
    if isinstance(configs, list):
        return OmegaConf.to_yaml([to_dict(config) for config in configs])
    return OmegaConf.to_yaml(to_dict(configs))
