"""Strict schemas for what palpsim reads: one key check and one schema base.

Two tools, one each:

* :func:`check_keys` -- the strict-key check of a table against the fields of a
  frozen parameter dataclass (configurations, calibration targets);
* :class:`StrictModel` -- the base of the pydantic schemas of the files and
  messages palpsim accepts (tissue cases, scenarios, the trainer's WebSocket
  messages): strict types, extra keys forbidden, numbers finite.
  :func:`validate` turns a pydantic ``ValidationError`` into a one-line
  :class:`~palpsim.params.ParameterError` naming the key.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any, TypeVar

from pydantic import BaseModel, ConfigDict, TypeAdapter, ValidationError

from ._base import ParameterError, short_repr

__all__ = ["StrictModel", "check_keys", "error_path", "validate"]

M = TypeVar("M")


def check_keys(table: Any, allowed: Iterable[str], where: str,
               required: Iterable[str] = ()) -> None:
    """Raise ParameterError unless ``table`` is a mapping whose keys are all ``allowed``
    and include every ``required`` one. Messages name ``where.key``."""
    if not isinstance(table, Mapping):
        raise ParameterError(f"{where or 'table'}: expected a table, got {short_repr(table)}")
    allowed = list(allowed)
    prefix = f"{where}." if where else ""
    for key in table:
        if key not in allowed:
            raise ParameterError(f"{prefix}{key}: unknown key (allowed here: "
                                 f"{', '.join(sorted(allowed))})")
    for key in required:
        if key not in table:
            raise ParameterError(f"{prefix}{key}: missing key")


class StrictModel(BaseModel):
    """Base of every accepted schema: strict types, no extra keys, finite numbers."""

    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False, frozen=True)


def error_path(loc: tuple, data: Any) -> str:
    """``lumps[0].radius_m`` for pydantic's ``('lumps', 0, 'sphere', 'radius_m')``: the
    tags of discriminated unions (a ``shape``, ``kind`` or ``type`` value) are left out."""
    out, node = "", data
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
            node = node[part] if isinstance(node, list) and -len(node) <= part < len(node) \
                else None
            continue
        if isinstance(node, Mapping) and part not in node and part in (
                node.get("shape"), node.get("kind"), node.get("type")):
            continue  # a union's tag, not a key of the input
        out += f".{part}" if out else str(part)
        node = node.get(part) if isinstance(node, Mapping) else None
    return out


def _describe(err: dict, data: Any, where: str) -> str:
    path = error_path(tuple(err["loc"]), data)
    full = ".".join(p for p in (where, path) if p)
    kind, msg = err["type"], err["msg"]
    if kind in ("union_tag_invalid", "union_tag_not_found"):
        ctx = err.get("ctx", {})
        tag = str(ctx.get("discriminator", "")).strip("'")
        full = ".".join(p for p in (full, tag) if p)
        return (f"{full}: unknown or missing {tag} {ctx.get('tag', '')!r} (known: "
                f"{str(ctx.get('expected_tags', '')).replace(chr(39), '')})")
    if kind == "extra_forbidden":
        msg = "unknown key"
    elif kind == "missing":
        msg = "missing key"
    elif kind == "list_type":
        msg = f"expected an array, got {short_repr(err.get('input'))}"
    elif kind in ("dict_type", "model_type"):
        msg = f"expected a table, got {short_repr(err.get('input'))}"
    elif "input" in err:
        msg += f", got {short_repr(err['input'])}"
    return f"{full}: {msg}" if full else msg


def validate(schema: type[M] | TypeAdapter, data: Any, where: str = "") -> M:
    """Validate ``data`` (a Python mapping) against a schema; ParameterError on failure.

    The error is one line: the first problem, with the key path and the value.
    """
    adapter = schema if isinstance(schema, TypeAdapter) else TypeAdapter(schema)
    try:
        return adapter.validate_python(data)
    except ValidationError as exc:
        raise ParameterError(_describe(exc.errors()[0], data, where)) from None
