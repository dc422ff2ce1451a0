"""Validation helpers shared by all parameter sets."""

from __future__ import annotations

import dataclasses
import math
from typing import Any


class ParameterError(ValueError):
    """A parameter value or configuration key is not acceptable.

    The message is one line naming the key, the offending value and the rule.
    """


def short_repr(value: Any, limit: int = 60) -> str:
    """``repr(value)`` cut to ``limit`` characters: an error line never echoes a huge value."""
    r = repr(value) if not isinstance(value, (str, bytes, list, dict, tuple)) or \
        len(value) < limit else repr(value[:limit] if not isinstance(value, dict) else "{...}")
    return r if len(r) <= limit else r[:limit - 3] + "..."


def check(name: str, value: Any, *, gt: float | None = None, ge: float | None = None,
          lt: float | None = None, le: float | None = None, integer: bool = False) -> None:
    """Raise ParameterError unless ``value`` is a finite number within the range."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ParameterError(f"{name}: expected a number, got {type(value).__name__} "
                             f"{short_repr(value)}")
    if integer and not isinstance(value, int):
        raise ParameterError(f"{name}: expected an integer, got {type(value).__name__} "
                             f"{short_repr(value)}")
    if not math.isfinite(value):
        raise ParameterError(f"{name}: must be finite, got {value!r}")
    rules = []
    if gt is not None and not value > gt:
        rules.append(f"> {gt:g}")
    if ge is not None and not value >= ge:
        rules.append(f">= {ge:g}")
    if lt is not None and not value < lt:
        rules.append(f"< {lt:g}")
    if le is not None and not value <= le:
        rules.append(f"<= {le:g}")
    if rules:
        allowed = _describe(gt, ge, lt, le)
        raise ParameterError(f"{name}: {value!r} is out of range, allowed {allowed}")


def _describe(gt, ge, lt, le) -> str:
    lo = f"> {gt:g}" if gt is not None else (f">= {ge:g}" if ge is not None else "")
    hi = f"< {lt:g}" if lt is not None else (f"<= {le:g}" if le is not None else "")
    return " and ".join(p for p in (lo, hi) if p)


def spec(default: Any, *, assumed: bool = False, doc: str = "", **rule: float | bool) -> Any:
    """A dataclass field with its validation rule (``gt``, ``ge``, ``lt``, ``le``,
    ``integer``) and whether the default value is assumed rather than from the paper."""
    return dataclasses.field(default=default,
                             metadata={"rule": rule, "assumed": assumed, "doc": doc})


def choice(default: str, choices: tuple[str, ...], *, doc: str = "") -> Any:
    """A dataclass field holding one of ``choices`` (a string), validated like ``spec``."""
    if default not in choices:
        raise ValueError(f"choice: default {default!r} not in {choices!r}")
    return dataclasses.field(default=default, metadata={"choices": tuple(choices),
                                                        "assumed": False, "doc": doc})


def check_choice(name: str, value: Any, choices: tuple[str, ...]) -> None:
    """Raise ParameterError unless ``value`` is one of the strings ``choices``."""
    if not isinstance(value, str):
        raise ParameterError(f"{name}: expected a string (one of {', '.join(choices)}), got "
                             f"{type(value).__name__} {short_repr(value)}")
    if value not in choices:
        raise ParameterError(f"{name}: {short_repr(value)} is not one of "
                             f"{', '.join(choices)}")


class Params:
    """Base of frozen parameter dataclasses: validation from field rules,
    ``replace`` and dict conversion."""

    __slots__ = ()

    def __post_init__(self) -> None:
        prefix = type(self).__name__
        for f in dataclasses.fields(self):
            rule = f.metadata.get("rule")
            if rule is not None:
                check(f"{prefix}.{f.name}", getattr(self, f.name), **rule)
            choices = f.metadata.get("choices")
            if choices is not None:
                check_choice(f"{prefix}.{f.name}", getattr(self, f.name), choices)
        self.validate()

    def validate(self) -> None:
        """Cross-field checks; override in subclasses."""

    def replace(self, **changes: Any):
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            out[f.name] = v.to_dict() if isinstance(v, Params) else v
        return out
