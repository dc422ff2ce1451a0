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
import time
from collections.abc import Callable
from typing import Annotated, Any, Literal

from pydantic import Field, TypeAdapter

from ..params import RENDERING_METHODS, ParameterError
from ..params.schema import StrictModel, validate
from ..tissue.schema import CaseSchema

__all__ = ["CASE_NAME_PATTERN", "MAX_MESSAGE_CHARS", "MESSAGE_TYPES", "Message",
           "ProtocolError", "RateLimiter", "parse_message"]

MAX_MESSAGE_CHARS = 64 * 1024
"""Largest accepted message (characters); a TOML case upload must fit."""

MAX_POSITION_M = 0.1
"""|x|, |y| of a finger request (m); the session clamps further to the soft limit."""

MAX_PRESS_FORCE_N = 5.0
"""Largest pressing force of the virtual finger (N)."""

MAX_NESTING = 8
"""Deepest nesting of arrays and objects in a message (a case needs 5)."""

CASE_NAME_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$"
"""A saved case's name: letters, digits, '_', '-', '.', at most 64, no path."""

Coordinate = Annotated[float, Field(ge=-MAX_POSITION_M, le=MAX_POSITION_M)]
CaseName = Annotated[str, Field(pattern=CASE_NAME_PATTERN)]


MAX_PRESS_DEPTH_M = 0.02
"""Deepest intended press (m): within the z cylinder's lower half stroke."""


class ProtocolError(ValueError):
    """A client message that is malformed, out of range or unknown."""


class Ping(StrictModel):
    type: Literal["ping"]


class Finger(StrictModel):
    type: Literal["finger"]
    position_m: Annotated[list[Coordinate], Field(min_length=2, max_length=2)]
    press_force_n: Annotated[float, Field(ge=0.0, le=MAX_PRESS_FORCE_N)] | None = None
    # 3 axes: how deep the finger means to press below the skin (m)
    press_depth_m: Annotated[float, Field(ge=0.0, le=MAX_PRESS_DEPTH_M)] | None = None


class SetCase(StrictModel):
    type: Literal["set_case"]
    case: CaseSchema


class LoadCaseToml(StrictModel):
    type: Literal["load_case_toml"]
    toml: Annotated[str, Field(max_length=MAX_MESSAGE_CHARS)]


class GetCaseToml(StrictModel):
    type: Literal["get_case_toml"]


class SaveCase(StrictModel):
    """Save ``case`` (the instructor's private draft; without it, the case in use) under
    ``name``; saving never applies it to the device."""
    type: Literal["save_case"]
    name: CaseName
    overwrite: bool = False  # a saved case of that name is replaced only when asked
    case: CaseSchema | None = None


class DeleteCase(StrictModel):
    type: Literal["delete_case"]
    name: CaseName


class RenameCase(StrictModel):
    type: Literal["rename_case"]
    name: CaseName
    new_name: CaseName


class LoadCase(StrictModel):
    type: Literal["load_case"]
    name: CaseName


class ListCases(StrictModel):
    type: Literal["list_cases"]


class Record(StrictModel):
    type: Literal["record"]
    on: bool


class Reset(StrictModel):
    type: Literal["reset"]


class SetRendering(StrictModel):
    type: Literal["set_rendering"]
    method: Literal[RENDERING_METHODS]  # type: ignore[valid-type]


TraineeName = Annotated[str, Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9 _.-]{0,39}$")]
"""A trainee's name: letters, digits, spaces, '_', '-', '.', at most 40."""


Difficulty = Literal["easy", "medium", "hard"]


class StartExam(StrictModel):
    """Start a blind exam. With an instructor key: the exam assigned to this page's key
    (no fields). Without: on the saved case ``case`` or on a generated one of
    ``difficulty`` (its seed is the server's secret), for ``trainee``."""
    type: Literal["start_exam"]
    trainee: TraineeName | None = None
    case: CaseName | None = None
    difficulty: Difficulty | None = None


class AssignExam(StrictModel):
    """The instructor gives ``trainee`` an exam: the saved case ``case``, or a generated
    one of ``difficulty``; the reply carries the key (the link) the trainee opens it with."""
    type: Literal["assign_exam"]
    trainee: TraineeName
    case: CaseName | None = None
    difficulty: Difficulty | None = None


class PlaceMarker(StrictModel):
    """A marker where the trainee aims: ``position_m`` (a click or tap on the plate), or
    without it the finger's intended position."""
    type: Literal["place_marker"]
    position_m: Annotated[list[Coordinate], Field(min_length=2, max_length=2)] | None = None
    radius_m: Annotated[float, Field(gt=0.0, le=0.05)] | None = None
    hardness: Literal["soft", "firm", "hard"] | None = None


class RemoveMarker(StrictModel):
    type: Literal["remove_marker"]
    index: Annotated[int, Field(ge=0, le=99)]


class FinishExam(StrictModel):
    type: Literal["finish_exam"]


class ClientStats(StrictModel):
    type: Literal["client_stats"]
    fps: Annotated[float, Field(ge=0.0, le=1000.0)]


_MESSAGES = (Ping, Finger, SetCase, LoadCaseToml, GetCaseToml, SaveCase, DeleteCase,
             RenameCase, LoadCase, ListCases,
             Record, Reset, SetRendering, ClientStats, StartExam, AssignExam, PlaceMarker,
             RemoveMarker, FinishExam)
Message = Annotated[Ping | Finger | SetCase | LoadCaseToml | GetCaseToml | SaveCase
                    | DeleteCase | RenameCase | LoadCase
                    | ListCases | Record | Reset | SetRendering | ClientStats | StartExam
                    | AssignExam | PlaceMarker | RemoveMarker | FinishExam,
                    Field(discriminator="type")]
_ADAPTER = TypeAdapter(Message)
MESSAGE_TYPES: tuple[str, ...] = tuple(m.model_fields["type"].annotation.__args__[0]
                                       for m in _MESSAGES)
"""Every message type a client may send."""


def _reject_constant(name: str) -> float:
    raise ProtocolError(f"{name} is not allowed (numbers must be finite)")


def _depth(v: Any, d: int = 0) -> int:
    if isinstance(v, dict):
        return max((_depth(x, d + 1) for x in v.values()), default=d + 1)
    if isinstance(v, list):
        return max((_depth(x, d + 1) for x in v), default=d + 1)
    return d


def parse_message(text: Any) -> tuple[str, dict[str, Any]]:
    """Parse and validate one client message against the :data:`Message` schema.

    Parameters
    ----------
    text : str
        The raw WebSocket text frame.

    Returns
    -------
    type : str
    fields : dict
        The validated fields: numbers as floats, ``position_m`` as a tuple,
        ``case`` as a :class:`~palpsim.tissue.schema.CaseSchema`.

    Raises
    ------
    ProtocolError
        Not text, too long, not JSON, NaN/Infinity, nested too deeply, not an
        object, unknown type, unknown/missing field, wrong type or out of range;
        one line naming the field.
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
    if _depth(obj) > MAX_NESTING:
        raise ProtocolError(f"nested too deeply (more than {MAX_NESTING} levels)")
    try:
        where = obj["type"] if obj.get("type") in MESSAGE_TYPES else ""
        msg = validate(_ADAPTER, obj, where)
    except ParameterError as exc:
        raise ProtocolError(str(exc)) from None
    fields = {name: getattr(msg, name) for name in type(msg).model_fields if name != "type"}
    if fields.get("position_m") is not None:
        fields["position_m"] = tuple(fields["position_m"])
    return msg.type, fields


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

    @property
    def tokens(self) -> float:
        """Tokens left (messages that may be sent at once), as of the last ``allow``."""
        return self._tokens

    def allow(self) -> bool:
        now = self._clock()
        self._tokens = min(self.burst, self._tokens + (now - self._t) * self.rate_per_s)
        self._t = now
        if self._tokens >= 1.0:
            self._tokens -= 1.0
            return True
        self.dropped += 1
        return False
