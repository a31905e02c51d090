"""Parameters declared once: default, unit, bounds and help beside each dataclass field.

Every configurable value of admitsim is a field of a dataclass, declared with :func:`param`::

    @dataclass
    class AdmittanceConf:
        k: float = param(300.0, unit="N/m", gt=0, le=1e5, help="virtual stiffness")
        size: list[float] = param([0.05, 0.05, 0.05], unit="m", length=3, ge=0.005)

The declaration is the single source of the value's default, its unit, its bounds and its
one-line description. :func:`check_params` checks a whole tree of such dataclasses against
their declarations (types, finiteness, bounds, lengths, choices) and raises
:class:`ParamError` naming the first bad key; :func:`describe_params` lists every key for the
command line's ``--help`` and the README's table. Rules that involve several fields belong to
the dataclass itself, in a ``check(self, ...)`` method, which the owner calls after
:func:`check_params`.

This module is pure Python: the core's parameter dataclasses use it, and Hydra/OmegaConf take
the same dataclasses as structured configs (field metadata is invisible to them).
"""

from __future__ import annotations

import copy
import functools
import math
import typing
from dataclasses import MISSING, dataclass, field, fields, is_dataclass
from typing import Any, Iterator, Sequence

__all__ = ["ParamError", "ParamInfo", "check_key", "check_params", "describe_params", "flag",
           "param"]

_META = "admitsim"


class ParamError(ValueError):
    """A value outside its declaration. ``str(err)`` is the one line shown to the user."""

    def __init__(self, key: str, value: Any, allowed: str) -> None:
        self.key, self.value, self.allowed = key, value, allowed
        super().__init__(f"invalid config: {key}={show(value)} ({allowed})")


def show(value: Any) -> str:
    """A value as the user would have typed it, at most 80 characters."""
    try:
        from omegaconf import OmegaConf

        if OmegaConf.is_config(value):
            value = OmegaConf.to_container(value, resolve=False)
    except ImportError:  # pragma: no cover - omegaconf is a dependency
        pass
    text = repr(value) if isinstance(value, str) else str(value)
    return text if len(text) <= 80 else text[:77] + "..."


@dataclass(frozen=True)
class ParamInfo:
    """What :func:`param` declared about one field."""

    unit: str = ""
    help: str = ""
    ge: float | None = None  # value >= ge
    gt: float | None = None  # value > gt
    le: float | None = None  # value <= le
    lt: float | None = None  # value < lt
    length: int | None = None  # a list of exactly this many elements
    min_length: int | None = None
    choices: tuple | None = None  # the value is one of these
    kind: type | None = None  # the type checked where the annotation is Any (see flag)

    def bounds_text(self) -> str:
        """The bounds in words, as ``--help`` and the README show them."""
        parts = []
        if self.choices is not None:
            return "one of " + ", ".join(str(c) for c in self.choices)
        lo = (f">= {_num(self.ge)}" if self.ge is not None else
              f"> {_num(self.gt)}" if self.gt is not None else "")
        hi = (f"<= {_num(self.le)}" if self.le is not None else
              f"< {_num(self.lt)}" if self.lt is not None else "")
        if lo and hi:
            parts.append(f"{lo}, {hi}")
        elif lo or hi:
            parts.append(lo or hi)
        if self.length is not None:
            parts.insert(0, f"{self.length} values")
        elif self.min_length is not None:
            parts.insert(0, f"at least {self.min_length} value"
                         + ("s" if self.min_length > 1 else ""))
        return "; ".join(parts)


def _num(v: float) -> str:
    """A bound as a person writes it: 4294967296, 0.0035, 1e-06."""
    return str(int(v)) if float(v).is_integer() and abs(v) < 1e15 else f"{v:g}"


def param(default: Any = MISSING, *, unit: str = "", help: str = "",  # noqa: A002 - the word
          ge: float | None = None, gt: float | None = None, le: float | None = None,
          lt: float | None = None, length: int | None = None, min_length: int | None = None,
          choices: Sequence | None = None, kind: type | None = None) -> Any:
    """A dataclass field with its unit, bounds and help declared beside its default.

    Parameters
    ----------
    default : any
        The default. A list, dict or dataclass instance is copied for each instance
        (``default_factory``).
    unit : str
        SI unit, as shown to the user ("N/m", "kg", "s"); empty for pure numbers.
    help : str
        One line: what the value means.
    ge, gt, le, lt : float, optional
        Inclusive (``ge``, ``le``) and exclusive (``gt``, ``lt``) bounds. For a list they hold
        for every element.
    length, min_length : int, optional
        A list's exact or least number of elements.
    choices : sequence, optional
        The allowed values.
    kind : type, optional
        The type to check for a field annotated ``Any`` (see :func:`flag`).
    """
    info = ParamInfo(unit=unit, help=help, ge=ge, gt=gt, le=le, lt=lt, length=length,
                     min_length=min_length, choices=tuple(choices) if choices else None,
                     kind=kind)
    meta = {_META: info}
    if isinstance(default, (list, dict)) or (is_dataclass(default)
                                             and not isinstance(default, type)):
        return field(default_factory=lambda d=default: copy.deepcopy(d), metadata=meta)
    if default is MISSING:
        return field(metadata=meta)
    return field(default=default, metadata=meta)


def flag(default: Any, *, help: str = "") -> Any:  # noqa: A002
    """A true/false field. Annotate it ``Any``: OmegaConf converts ``2``, ``"yes"`` or ``1.5``
    to ``True`` on a ``bool`` field before anything can see what was given, so the type is
    checked here instead (``compensation=2`` is refused, not taken as true)."""
    return param(default, help=help, kind=bool)


def info_of(f) -> ParamInfo:
    """The declaration of a dataclass field (an empty one for a field not made by param)."""
    return f.metadata.get(_META) or ParamInfo()


# ---------------------------------------------------------------------------------------------
# Checking
# ---------------------------------------------------------------------------------------------


@functools.lru_cache(maxsize=None)
def _hints(cls) -> dict[str, Any]:
    """The resolved type hints of a dataclass (cached: resolving them costs more than the
    checks, and a sweep's check asks for every job)."""
    try:
        return typing.get_type_hints(cls)
    except Exception:  # noqa: BLE001 - an unresolvable hint: check values only
        return {}


@functools.lru_cache(maxsize=None)
def _plan(cls) -> tuple[tuple[str, Any, ParamInfo], ...]:
    """(name, hint, declaration) of every field of a dataclass, cached."""
    hints = _hints(cls)
    return tuple((f.name, hints.get(f.name, Any), info_of(f)) for f in fields(cls))


def _base_type(hint: Any) -> tuple[Any, bool]:
    """(type without Optional, optional?)"""
    origin = typing.get_origin(hint)
    if origin in (typing.Union, getattr(__import__("types"), "UnionType", None)):
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        return (args[0] if len(args) == 1 else Any), len(args) < len(typing.get_args(hint))
    return hint, False


def _check_scalar(key: str, value: Any, kind: Any, info: ParamInfo) -> None:
    if kind is bool:
        if not isinstance(value, bool):
            raise ParamError(key, value, "expected true or false")
        return
    if kind is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ParamError(key, value, "expected an integer")
    elif kind is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ParamError(key, value, "expected a number")
        if not math.isfinite(value):
            raise ParamError(key, value, "expected a finite number")
    elif kind is str:
        if not isinstance(value, str):
            raise ParamError(key, value, "expected a string")
    if info.choices is not None and value not in info.choices:
        raise ParamError(key, value, "expected one of " + ", ".join(map(str, info.choices)))
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        name = key.rsplit(".", 1)[-1]
        if info.ge is not None and not value >= info.ge:
            raise ParamError(key, value, _bound_words(name, info, ">=", info.ge))
        if info.gt is not None and not value > info.gt:
            raise ParamError(key, value, _bound_words(name, info, ">", info.gt))
        if info.le is not None and not value <= info.le:
            raise ParamError(key, value, _bound_words(name, info, "<=", info.le))
        if info.lt is not None and not value < info.lt:
            raise ParamError(key, value, _bound_words(name, info, "<", info.lt))


def _bound_words(name: str, info: ParamInfo, op: str, bound: float) -> str:
    lo = (info.ge, ">=") if info.ge is not None else (info.gt, ">") if info.gt is not None \
        else None
    hi = (info.le, "<=") if info.le is not None else (info.lt, "<") if info.lt is not None \
        else None
    unit = f" {info.unit}" if info.unit else ""
    if lo and hi:
        lo_op = "<=" if lo[1] == ">=" else "<"
        return f"expected {_num(lo[0])} {lo_op} {name} {hi[1]} {_num(hi[0])}{unit}"
    return f"expected a number {op} {_num(bound)}{unit}"


def check_value(key: str, value: Any, hint: Any, info: ParamInfo) -> None:
    """Check one value against its type hint and declaration."""
    kind, optional = _base_type(hint)
    if kind is Any and info.kind is not None:
        kind = info.kind
    if value is None:
        if optional or (kind is Any and info.kind is None):
            return
        raise ParamError(key, value, "a value is required")
    origin = typing.get_origin(kind)
    if origin in (list, tuple) or kind in (list, tuple):
        if not isinstance(value, (list, tuple)):
            what = f"a list of {info.length} values" if info.length else "a list"
            raise ParamError(key, value, f"expected {what}")
        if info.length is not None and len(value) != info.length:
            raise ParamError(key, value, f"expected a list of {info.length} values")
        if info.min_length is not None and len(value) < info.min_length:
            raise ParamError(key, value, f"expected at least {info.min_length} values")
        args = typing.get_args(kind)
        inner = args[0] if args else Any
        elem = ParamInfo(unit=info.unit, ge=info.ge, gt=info.gt, le=info.le, lt=info.lt,
                         choices=info.choices)
        for i, v in enumerate(value):
            check_value(f"{key}[{i}]", v, inner, elem)
        return
    if kind in (bool, int, float, str):
        _check_scalar(key, value, kind, info)
    elif isinstance(value, float) and not math.isfinite(value):
        raise ParamError(key, value, "expected a finite number")
    elif isinstance(value, (list, tuple)):
        for i, v in enumerate(value):
            check_value(f"{key}[{i}]", v, Any, ParamInfo())
    elif info.choices is not None and value not in info.choices:
        raise ParamError(key, value, "expected one of " + ", ".join(map(str, info.choices)))


def check_params(obj: Any, prefix: str = "") -> None:
    """Check every field of a dataclass tree against its declaration.

    Nested dataclasses are checked recursively, with their keys prefixed (``payload.mass``).
    Cross-field rules are not checked here: see each dataclass's ``check`` method.

    Raises
    ------
    ParamError
        On the first bad value, with a one-line message naming the key.
    """
    for name, hint, info in _plan(type(obj)):
        value = getattr(obj, name)
        key = f"{prefix}{name}"
        if is_dataclass(value):
            check_params(value, key + ".")
        elif isinstance(value, dict):
            for k, v in value.items():
                if is_dataclass(v):
                    check_params(v, f"{key}.{k}.")
        else:
            check_value(key, value, hint, info)


def check_key(obj: Any, key: str) -> None:
    """Check one field of a dataclass tree, named by its dotted key (``payload.mass``),
    against its declaration: what :func:`check_params` checks of that field and nothing else.

    For a tree that passed :func:`check_params` and then had this one field set (a sweep's
    value override): checking the field alone is the same check, at a fraction of the cost.

    Raises
    ------
    ParamError
        On a bad value; KeyError if ``key`` names no field.
    """
    *path, name = key.split(".")
    prefix = ""
    for part in path:
        obj = getattr(obj, part)
        prefix += part + "."
    for fname, hint, info in _plan(type(obj)):
        if fname == name:
            value = getattr(obj, name)
            if is_dataclass(value):
                check_params(value, key + ".")
            else:
                check_value(key, value, hint, info)
            return
    raise KeyError(key)


# ---------------------------------------------------------------------------------------------
# Describing
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class KeyDoc:
    """One key as ``--help`` and the README show it."""

    key: str
    type: str
    default: Any
    unit: str
    bounds: str
    help: str


def _type_name(hint: Any) -> str:
    kind, optional = _base_type(hint)
    origin = typing.get_origin(kind)
    if origin in (list, tuple) or kind in (list, tuple):
        args = typing.get_args(kind)
        name = f"list[{_type_name(args[0]) if args else 'any'}]"
    else:
        name = getattr(kind, "__name__", str(kind)).replace("typing.", "")
        name = "any" if name == "Any" else name
    return f"{name} or null" if optional else name


def describe_params(cls_or_obj: Any, prefix: str = "") -> Iterator[KeyDoc]:
    """Every key of a dataclass tree with its type, default, unit, bounds and help."""
    cls = cls_or_obj if isinstance(cls_or_obj, type) else type(cls_or_obj)
    obj = cls_or_obj if not isinstance(cls_or_obj, type) else None
    hints = _hints(cls)
    for f in fields(cls):
        if f.name.startswith("_"):
            continue
        if obj is not None:
            default = getattr(obj, f.name)
        elif f.default is not MISSING:
            default = f.default
        elif f.default_factory is not MISSING:  # type: ignore[misc]
            default = f.default_factory()  # type: ignore[misc]
        else:
            default = MISSING
        key = f"{prefix}{f.name}"
        if is_dataclass(default):
            yield from describe_params(default, key + ".")
            continue
        info = info_of(f)
        hint = hints.get(f.name, Any)
        yield KeyDoc(key=key, type=info.kind.__name__ if hint is Any and info.kind else
                     _type_name(hint),
                     default="(required)" if default is MISSING else default,
                     unit=info.unit, bounds=info.bounds_text(), help=info.help)
