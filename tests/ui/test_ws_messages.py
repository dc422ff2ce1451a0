"""The WebSocket message validator and the rate limiter, without a server."""

import json

import pytest

from palpsim.ui.protocol import MAX_MESSAGE_CHARS, ProtocolError, RateLimiter, parse_message


def test_valid_finger():
    t, f = parse_message('{"type": "finger", "position_m": [0.01, -0.02], "press_force_n": 2}')
    assert t == "finger" and f == {"position_m": (0.01, -0.02), "press_force_n": 2.0}


@pytest.mark.parametrize("text, needle", [
    ('{"type": "finger", "position_m": [NaN, 0]}', "NaN"),
    ('{"type": "finger", "position_m": [Infinity, 0]}', "Infinity"),
    ('{"type": "finger", "position_m": [1e400, 0]}', "finite"),
    ('{"type": "finger", "position_m": [5.0, 0]}', "out of range"),
    ('{"type": "finger", "position_m": ["0", 0]}', "expected a number"),
    ('{"type": "finger", "position_m": [true, 0]}', "expected a number"),
    ('{"type": "finger", "position_m": [0, 0, 0]}', "[x, y]"),
    ('{"type": "finger", "position_m": [0, 0], "press_force_n": 1e9}', "out of range"),
    ('{"type": "finger", "position_m": [0, 0], "extra": 1}', "unknown field"),
    ('{"type": "finger"}', "missing field"),
    ('{"type": "launch_missiles"}', "unknown message type"),
    ('{"type": 3}', "type"),
    ('[1, 2]', "JSON object"),
    ('{"type": "finger", ', "not valid JSON"),
    ('{"type": "record", "on": 1}', "true or false"),
    ('{"type": "save_case", "name": "../../etc/passwd"}', "not a valid case name"),
    ('{"type": "set_case", "case": []}', "expected an object"),
    ('{"type": "set_case", "case": {"lumps": [{"radius_m": NaN}]}}', "NaN"),
    ('{"type": "set_case", "case": {"lumps": [{"radius_m": 1e300}]}}', "out of range"),
])
def test_rejects(text, needle):
    with pytest.raises(ProtocolError, match=None) as exc:
        parse_message(text)
    assert needle in str(exc.value)


def test_rejects_oversize_and_huge_ints_and_deep_nesting():
    with pytest.raises(ProtocolError, match="too long"):
        parse_message('{"type": "ping", "x": "' + "a" * MAX_MESSAGE_CHARS + '"}')
    with pytest.raises(ProtocolError):
        parse_message('{"type": "finger", "position_m": [' + "9" * 5000 + ', 0]}')
    deep = {"lumps": []}
    d = deep
    for _ in range(20):
        d["x"] = {}
        d = d["x"]
    with pytest.raises(ProtocolError, match="nested"):
        parse_message(json.dumps({"type": "set_case", "case": deep}))
    with pytest.raises(ProtocolError, match="at most"):
        parse_message(json.dumps({"type": "set_case", "case": {"lumps": [{}] * 17}}))
    with pytest.raises(ProtocolError, match="text frame"):
        parse_message(b'{"type": "ping"}')


def test_rate_limiter_deterministic():
    t = [0.0]
    rl = RateLimiter(rate_per_s=10, burst=5, clock=lambda: t[0])
    assert [rl.allow() for _ in range(7)] == [True] * 5 + [False] * 2
    t[0] += 0.1  # one token back
    assert rl.allow() and not rl.allow()
    assert rl.dropped == 3
