"""The WebSocket message validator and the rate limiter, without a server."""

import json

import pytest

from palpsim.ui.protocol import MAX_MESSAGE_CHARS, ProtocolError, RateLimiter, parse_message


def test_valid_finger():
    t, f = parse_message('{"type": "finger", "position_m": [0.01, -0.02], "press_force_n": 2}')
    assert t == "finger" and f == {"position_m": (0.01, -0.02), "press_force_n": 2.0,
                                   "press_depth_m": None}
    t, f = parse_message('{"type": "finger", "position_m": [0, 0], "press_depth_m": 0.012}')
    assert f["press_depth_m"] == 0.012
    with pytest.raises(ProtocolError, match="press_depth_m"):
        parse_message('{"type": "finger", "position_m": [0, 0], "press_depth_m": 0.05}')


@pytest.mark.parametrize("text, needle", [
    ('{"type": "finger", "position_m": [NaN, 0]}', "NaN"),
    ('{"type": "finger", "position_m": [Infinity, 0]}', "Infinity"),
    ('{"type": "finger", "position_m": [1e400, 0]}', "finite"),
    ('{"type": "finger", "position_m": [5.0, 0]}', "finger.position_m[0]: Input should be less"),
    ('{"type": "finger", "position_m": ["0", 0]}', "valid number"),
    ('{"type": "finger", "position_m": [true, 0]}', "valid number"),
    ('{"type": "finger", "position_m": [0, 0, 0]}', "at most 2"),
    ('{"type": "finger", "position_m": [0, 0], "press_force_n": 1e9}', "press_force_n"),
    ('{"type": "finger", "position_m": [0, 0], "extra": 1}', "finger.extra: unknown key"),
    ('{"type": "finger"}', "finger.position_m: missing key"),
    ('{"type": "launch_missiles"}', "unknown or missing type"),
    ('{"type": 3}', "type"),
    ('[1, 2]', "JSON object"),
    ('{"type": "finger", ', "not valid JSON"),
    ('{"type": "record", "on": 1}', "valid boolean"),
    ('{"type": "save_case", "name": "../../etc/passwd"}', "should match pattern"),
    ('{"type": "set_case", "case": []}', "expected a table"),
    ('{"type": "set_case", "case": {"lumps": [{"radius_m": NaN}]}}', "NaN"),
    ('{"type": "set_case", "case": {"lumps": [{"shape": "sphere", "center_m": [0, 0], '
     '"radius_m": 1e300, "normal_stiffness_n_per_m": 1000}]}}',
     "set_case.case.lumps[0].radius_m: Input should be less"),
    ('{"type": "set_case", "case": {"lumps": [{"shape": "cube"}]}}', "unknown or missing shape"),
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
