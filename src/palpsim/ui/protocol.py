"""The trainer's WebSocket protocol: strict parsing and validation of client messages.

Every client message is one JSON object with a ``"type"``. :func:`parse_message`
turns the raw text into ``(type, fields)`` or raises :class:`ProtocolError`
with a one-line reason that the server sends back as
``{"type": "error", "message": ...}``. Nothing here touches the session, so
the validator is unit-tested on its own. SI units in every field
(``position_m``, ``press_force_n``). See docs/trainer.md.
"""

from __future__ import annotations

import json
import math
import re
import time
from collections.abc import Callable
from typing import Any

__all__ = ["MAX_MESSAGE_CHARS", "MESSAGE_TYPES", "ProtocolError", "RateLimiter",
           "parse_message", "CASE_NAME_RE"]

MAX_MESSAGE_CHARS = 64 * 1024
"""Largest accepted message (characters); a TOML case upload must fit."""

MAX_POSITION_M = 0.1
"""|x|, |y| of a finger request (m); the session clamps further to the soft limit."""

MAX_PRESS_FORCE_N = 5.0
"""Largest pressing force of the virtual finger (N)."""

MAX_LUMPS = 16
MAX_SOFT_REGIONS = 8
MAX_NESTING = 8
CASE_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")


class ProtocolError(ValueError):
    """A client message that is malformed, out of range or unknown."""


def _reject_constant(name: str) -> float:
    raise ProtocolError(f"{name} is not allowed (numbers must be finite)")


def _number(where: str, v: Any, lo: float, hi: float) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ProtocolError(f"{where}: expected a number, got {type(v).__name__}")
    f = float(v)
    if not math.isfinite(f):
        raise ProtocolError(f"{where}: must be finite")
    if not lo <= f <= hi:
        raise ProtocolError(f"{where}: {f:g} is out of range [{lo:g}, {hi:g}]")
    return f


def _vec2(where: str, v: Any, limit: float) -> tuple[float, float]:
    if not isinstance(v, list) or len(v) != 2:
        raise ProtocolError(f"{where}: expected [x, y] (two numbers)")
    return (_number(f"{where}[0]", v[0], -limit, limit),
            _number(f"{where}[1]", v[1], -limit, limit))


def _bool(where: str, v: Any) -> bool:
    if not isinstance(v, bool):
        raise ProtocolError(f"{where}: expected true or false, got {type(v).__name__}")
    return v


def _string(where: str, v: Any, max_len: int) -> str:
    if not isinstance(v, str):
        raise ProtocolError(f"{where}: expected a string, got {type(v).__name__}")
    if len(v) > max_len:
        raise ProtocolError(f"{where}: longer than {max_len} characters")
    return v


def _case_name(where: str, v: Any) -> str:
    s = _string(where, v, 64)
    if not CASE_NAME_RE.match(s) or ".." in s:
        raise ProtocolError(f"{where}: {s!r} is not a valid case name (letters, digits, "
                            "'_', '-', '.', at most 64, no path)")
    return s


def _depth(v: Any, d: int = 0) -> int:
    if isinstance(v, dict):
        return max((_depth(x, d + 1) for x in v.values()), default=d + 1)
    if isinstance(v, list):
        return max((_depth(x, d + 1) for x in v), default=d + 1)
    return d


def _finite_tree(where: str, v: Any) -> None:
    """Every number in a nested value must be finite and of sane magnitude."""
    if isinstance(v, dict):
        for k, x in v.items():
            _finite_tree(f"{where}.{k}", x)
    elif isinstance(v, list):
        for i, x in enumerate(v):
            _finite_tree(f"{where}[{i}]", x)
    elif isinstance(v, (int, float)) and not isinstance(v, bool):
        _number(where, v, -1e9, 1e9)
    elif isinstance(v, str) and len(v) > 1000:
        raise ProtocolError(f"{where}: string longer than 1000 characters")


def _case(where: str, v: Any) -> dict:
    """Shape checks before ``Tissue.from_dict`` (which checks the keys strictly)."""
    if not isinstance(v, dict):
        raise ProtocolError(f"{where}: expected an object (a tissue case)")
    if _depth(v) > MAX_NESTING:
        raise ProtocolError(f"{where}: nested too deeply")
    lumps = v.get("lumps", [])
    if not isinstance(lumps, list):
        raise ProtocolError(f"{where}.lumps: expected an array")
    if len(lumps) > MAX_LUMPS:
        raise ProtocolError(f"{where}.lumps: at most {MAX_LUMPS} lumps")
    for i, lump in enumerate(lumps):
        if isinstance(lump, dict):
            regions = lump.get("soft_regions", [])
            if isinstance(regions, list) and len(regions) > MAX_SOFT_REGIONS:
                raise ProtocolError(f"{where}.lumps[{i}].soft_regions: at most "
                                    f"{MAX_SOFT_REGIONS}")
    _finite_tree(where, v)
    return v


# type -> {field: (required, checker(where, value) -> value)}
_Check = Callable[[str, Any], Any]
MESSAGE_TYPES: dict[str, dict[str, tuple[bool, _Check]]] = {
    "ping": {},
    "finger": {
        "position_m": (True, lambda w, v: _vec2(w, v, MAX_POSITION_M)),
        "press_force_n": (False, lambda w, v: _number(w, v, 0.0, MAX_PRESS_FORCE_N)),
    },
    "set_case": {"case": (True, _case)},
    "load_case_toml": {"toml": (True, lambda w, v: _string(w, v, MAX_MESSAGE_CHARS))},
    "get_case_toml": {},
    "save_case": {"name": (True, _case_name)},
    "load_case": {"name": (True, _case_name)},
    "list_cases": {},
    "record": {"on": (True, _bool)},
    "reset": {},
    "client_stats": {"fps": (True, lambda w, v: _number(w, v, 0.0, 1000.0))},
}


def parse_message(text: Any) -> tuple[str, dict[str, Any]]:
    """Parse and validate one client message.

    Parameters
    ----------
    text : str
        The raw WebSocket text frame.

    Returns
    -------
    type : str
    fields : dict
        The validated fields (numbers as floats, vectors as tuples).

    Raises
    ------
    ProtocolError
        Not text, too long, not JSON, NaN/Infinity, not an object, unknown
        type, unknown/missing field, wrong type or out of range.
    """
    if not isinstance(text, str):
        raise ProtocolError("expected a text frame with a JSON object")
    if len(text) > MAX_MESSAGE_CHARS:
        raise ProtocolError(f"message too long ({len(text)} > {MAX_MESSAGE_CHARS} characters)")
    try:
        obj = json.loads(text, parse_constant=_reject_constant)
    except ProtocolError:
        raise
    except (ValueError, RecursionError) as exc:  # JSONDecodeError, int digit limit
        raise ProtocolError(f"not valid JSON ({str(exc)[:120]})") from None
    if not isinstance(obj, dict):
        raise ProtocolError("expected a JSON object with a \"type\"")
    mtype = obj.get("type")
    if not isinstance(mtype, str):
        raise ProtocolError("missing or non-string \"type\"")
    spec = MESSAGE_TYPES.get(mtype)
    if spec is None:
        shown = mtype if len(mtype) <= 40 else mtype[:40] + "..."
        raise ProtocolError(f"unknown message type {shown!r}")
    extra = sorted(k for k in obj if k != "type" and k not in spec)
    if extra:
        raise ProtocolError(f"{mtype}: unknown field(s) {', '.join(map(repr, extra[:5]))}")
    fields: dict[str, Any] = {}
    for name, (required, check) in spec.items():
        if name not in obj:
            if required:
                raise ProtocolError(f"{mtype}: missing field {name!r}")
            continue
        fields[name] = check(f"{mtype}.{name}", obj[name])
    return mtype, fields


class RateLimiter:
    """Token bucket: ``rate_per_s`` messages per second, bursts up to ``burst``.

    Parameters
    ----------
    rate_per_s : float
        Sustained messages per second.
    burst : float
        Bucket size (messages).
    clock : callable, optional
        Seconds; ``time.monotonic`` by default (tests pass their own).
    """

    def __init__(self, rate_per_s: float = 200.0, burst: float = 400.0,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.rate_per_s = float(rate_per_s)
        self.burst = float(burst)
        self._clock = clock
        self._tokens = float(burst)
        self._t = clock()
        self.dropped = 0

    def allow(self) -> bool:
        now = self._clock()
        self._tokens = min(self.burst, self._tokens + (now - self._t) * self.rate_per_s)
        self._t = now
        if self._tokens >= 1.0:
            self._tokens -= 1.0
            return True
        self.dropped += 1
        return False
