"""Typed configs: frozen dataclasses filled from YAML, with dotted ``key=value`` overrides.

No registries: a config holds plain values, and the code that builds a model reads them explicitly.

Per-class settings may be keyed by class name: a ``tuple[X, ...]`` field given as a mapping
``{class name: value}`` is read in the order of the nearest enclosing ``class_names`` (every class exactly
once), and a ``tuple[int, ...]`` of class indices may list class names instead. Reordering ``class_names``
then cannot silently change what a setting means.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from pathlib import Path
from typing import Any, TypeVar

import yaml

T = TypeVar("T")


class ConfigError(ValueError):
    """A config file or override names an unknown key or holds a value of the wrong type."""


ClassNames = tuple[str, ...] | None


def _per_class(value: dict[Any, Any], class_names: ClassNames, where: str) -> list[Any]:
    """``{class name: value}`` -> values in ``class_names`` order; unknown or missing names are errors."""
    if class_names is None:
        raise ConfigError(f"{where}: a mapping by class name needs class_names in the same section or above")
    unknown = [k for k in value if k not in class_names]
    if unknown:
        raise ConfigError(f"{where}: unknown class name(s) {unknown}; class_names are {list(class_names)}")
    missing = [c for c in class_names if c not in value]
    if missing:
        raise ConfigError(f"{where}: no value for class(es) {missing} (one per class of {list(class_names)})")
    return [value[c] for c in class_names]


def _class_index(value: Any, class_names: ClassNames, where: str) -> Any:
    """A class name in a list of class indices -> its index in ``class_names``."""
    if not isinstance(value, str):
        return value
    if class_names is None or value not in class_names:
        known = list(class_names) if class_names is not None else "none in scope"
        raise ConfigError(f"{where}: {value!r} is not a class name (class_names: {known})")
    return class_names.index(value)


def _convert(tp: Any, value: Any, where: str, class_names: ClassNames = None) -> Any:
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if tp is Any:
        return value
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _convert(arg, value, where, class_names)
            except ConfigError as e:
                errors.append(str(e))
        if len(errors) == 1:  # an optional field: the one type's own message says more
            raise ConfigError(errors[0])
        raise ConfigError(f"{where}: {value!r} matches none of {tp}")
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        if isinstance(value, tp):
            return value
        if not isinstance(value, dict):
            raise ConfigError(f"{where}: expected a mapping for {tp.__name__}, got {value!r}")
        return _from_dict(tp, value, where, class_names)
    if origin is tuple:
        variadic = len(args) == 2 and args[1] is Ellipsis
        if variadic and isinstance(value, dict):
            value = _per_class(value, class_names, where)
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{where}: expected a list, got {value!r}")
        if variadic:
            if args[0] is int:
                value = [_class_index(v, class_names, f"{where}[{i}]") for i, v in enumerate(value)]
            return tuple(_convert(args[0], v, f"{where}[{i}]", class_names) for i, v in enumerate(value))
        if len(args) != len(value):
            raise ConfigError(f"{where}: expected {len(args)} items, got {len(value)}")
        return tuple(_convert(a, v, f"{where}[{i}]") for i, (a, v) in enumerate(zip(args, value)))
    if origin is dict:
        if not isinstance(value, dict):
            raise ConfigError(f"{where}: expected a mapping, got {value!r}")
        return {_convert(args[0], k, where): _convert(args[1], v, f"{where}.{k}") for k, v in value.items()}
    if tp is float:
        if isinstance(value, str):
            # YAML 1.1 reads exponents without a dot ("2e-2", "1e5") as strings
            try:
                return float(value)
            except ValueError:
                raise ConfigError(f"{where}: expected a number, got {value!r}") from None
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{where}: expected a number, got {value!r}")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true/false, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {value!r}")
        return value
    if typing.get_origin(tp) is typing.Literal:
        if value not in args:
            raise ConfigError(f"{where}: {value!r} is not one of {args}")
        return value
    return value


def from_dict(cls: type[T], data: dict[str, Any], where: str = "") -> T:
    """Build dataclass ``cls`` from a nested mapping; unknown keys are an error naming the key.

    A key the mapping leaves out keeps the default of the field that holds the section, not of the section's
    class: ``gc.sir`` defaults to six SIR2 blocks although ``SIRConfig()`` has three, and ``--set
    model.gc.sir.hidden=32`` changes the width only."""
    return _from_dict(cls, data, where, None)


def _field_default(f: dataclasses.Field[Any]) -> Any:
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return None


def _from_dict(
    cls: type[T], data: dict[str, Any], where: str, class_names: ClassNames, base: Any = None
) -> T:
    """``base``: the instance whose values the keys ``data`` leaves out keep (None: the class defaults)."""
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = set(data) - names
    if unknown:
        raise ConfigError(
            f"{where or cls.__name__}: unknown key(s) {sorted(unknown)}; known: {sorted(names)}"
        )
    kwargs: dict[str, Any] = {}
    if "class_names" in names:
        # This section's classes name the per-class settings in it and below it.
        field = next(f for f in dataclasses.fields(cls) if f.name == "class_names")  # type: ignore[arg-type]
        if "class_names" in data:
            at = f"{where}.class_names" if where else "class_names"
            kwargs["class_names"] = _convert(hints["class_names"], data["class_names"], at)
            class_names = tuple(kwargs["class_names"])
        elif field.default is not dataclasses.MISSING:
            class_names = tuple(field.default)
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    for k, v in data.items():
        if k in kwargs:
            continue
        at = f"{where}.{k}" if where else k
        tp = hints[k]
        if isinstance(v, dict) and isinstance(tp, type) and dataclasses.is_dataclass(tp):
            sub_base = getattr(base, k) if base is not None else _field_default(fields[k])
            kwargs[k] = _from_dict(tp, v, at, class_names, sub_base if isinstance(sub_base, tp) else None)
        else:
            kwargs[k] = _convert(tp, v, at, class_names)
    if base is not None:
        for k in names - set(kwargs):
            kwargs[k] = getattr(base, k)
    return cls(**kwargs)


def to_dict(config: Any) -> dict[str, Any]:
    """Plain nested dict (tuples as lists) of a dataclass config, e.g. for YAML or checkpoints."""

    def plain(v: Any) -> Any:
        if dataclasses.is_dataclass(v) and not isinstance(v, type):
            return {f.name: plain(getattr(v, f.name)) for f in dataclasses.fields(v)}
        if isinstance(v, tuple | list):
            return [plain(x) for x in v]
        if isinstance(v, dict):
            return {k: plain(x) for k, x in v.items()}
        return v

    return typing.cast(dict[str, Any], plain(config))


def apply_overrides(data: dict[str, Any], overrides: list[str]) -> dict[str, Any]:
    """Apply ``a.b.c=value`` overrides (value parsed as YAML) to a nested dict, returning a new dict."""
    import copy

    out = copy.deepcopy(data)
    for item in overrides:
        if "=" not in item:
            raise ConfigError(f"override {item!r} must look like key.sub=value")
        key, raw = item.split("=", 1)
        node = out
        parts = key.strip().split(".")
        for p in parts[:-1]:
            node = node.setdefault(p, {})
            if not isinstance(node, dict):
                raise ConfigError(f"override {item!r}: {p} is not a section")
        node[parts[-1]] = _parse_yaml(raw, f"override {item!r}")
    return out


def _parse_yaml(text: str, where: str) -> Any:
    """``yaml.safe_load(text)``; a syntax error is a :class:`ConfigError` naming ``where``, line, column."""
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        at = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        problem = getattr(e, "problem", None) or type(e).__name__
        raise ConfigError(f"{where}: not valid YAML{at}: {problem}") from None


def load_config(cls: type[T], path: str | Path | None = None, overrides: list[str] | None = None) -> T:
    """Load ``cls`` from a YAML file (or defaults when ``path`` is None) and apply dotted overrides.

    ``path`` may name a packaged config (``small``, ``waymo``, ``av2``) or a file path.
    """
    data: dict[str, Any] = {}
    if path is not None:
        p = Path(path)
        if not p.exists():
            packaged = Path(__file__).parent / "configs" / f"{path}.yaml"
            if packaged.exists():
                p = packaged
            else:
                raise FileNotFoundError(f"config {path}: no such file (nor a packaged config of that name)")
        if p.is_dir():
            raise ConfigError(f"config {p}: is a folder, expected a YAML file")
        try:
            text = p.read_text(encoding="utf-8")
        except UnicodeDecodeError as e:
            raise ConfigError(f"config {p}: not a text file ({e.reason} at byte {e.start})") from None
        loaded = _parse_yaml(text, f"config {p}") or {}
        if not isinstance(loaded, dict):
            raise ConfigError(f"{p}: top level must be a mapping")
        data = loaded
    data = apply_overrides(data, overrides or [])
    return from_dict(cls, data)
