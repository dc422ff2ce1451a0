"""Hostile and shared-session WebSocket traffic against a live trainer server."""

import asyncio
import json
import threading

import websockets


async def _until(ws, mtype, timeout=5.0):
    async def get():
        while True:
            m = json.loads(await ws.recv())
            if m["type"] == mtype:
                return m
    return await asyncio.wait_for(get(), timeout)


def _run(coro):
    # in a fresh thread: Playwright's sync API keeps an event loop in the main thread
    out = {}

    def target():
        try:
            out["v"] = asyncio.run(coro)
        except BaseException as exc:  # noqa: BLE001 - re-raised in the test thread
            out["e"] = exc
    t = threading.Thread(target=target)
    t.start()
    t.join(60)
    if "e" in out:
        raise out["e"]
    return out["v"]


def test_bad_messages_get_error_replies_and_loop_keeps_running(server):
    bad = [
        '{"type": "finger", "position_m": [NaN, 0]}',
        '{"type": "finger", "position_m": [1e308, 1e308]}',
        '{"type": "finger", "position_m": "here"}',
        '{"type": "finger", "position_m": [0, 0], "press_force_n": -1}',
        '{"type": "rm -rf"}',
        'not json',
        '{"type": "set_case", "case": {"lumps": "many"}}',
        '{"type": "set_case", "case": {"lumps": [{"shape": "sphere"}]}}',
        '{"type": "load_case", "name": "../secret"}',
        '{"type": "load_case_toml", "toml": "[[[broken"}',
        '{"type": "ping", "pad": "' + "x" * 70000 + '"}',
    ]

    async def go():
        async with websockets.connect(server.ws_url, max_size=1 << 22) as ws:
            s0 = await _until(ws, "state")
            for text in bad:
                await ws.send(text)
                err = await _until(ws, "error")
                assert err["message"]
            await ws.send(b"\x00\x01binary")
            assert (await _until(ws, "error"))["message"]
            s1 = await _until(ws, "state")
            await asyncio.sleep(0.5)
            s2 = await _until(ws, "state")
            return s0, s1, s2

    s0, s1, s2 = _run(go())
    assert s2["running"] and not s2["faulted"]
    assert s2["tick"] > s1["tick"] >= s0["tick"]


def test_flood_is_rate_limited_and_loop_keeps_running(server):
    async def go():
        async with websockets.connect(server.ws_url) as ws:
            await _until(ws, "state")
            msg = json.dumps({"type": "ping"})
            for _ in range(3000):
                await ws.send(msg)
            err = await _until(ws, "error", timeout=10)
            s0 = await _until(ws, "state")
            await asyncio.sleep(0.5)
            # states sent during the flood may still be queued: read on to one the
            # server sent at least 0.4 s after s0 (its own clock), once it has
            # measured the loop's rate (every second)
            st = await _until(ws, "state")
            while st["server_time_s"] < s0["server_time_s"] + 0.4 or not st["loop_rate_hz"]:
                st = await _until(ws, "state")
            return err, s0["tick"], st

    err, t0, st = _run(go())
    assert "rate limit" in err["message"]
    assert st["tick"] > t0 and st["running"]
    assert st["loop_rate_hz"] > 150  # 200 Hz nominal


def test_second_connection_sees_the_same_session(server):
    async def go():
        async with websockets.connect(server.ws_url) as a, websockets.connect(server.ws_url) as b:
            init_b = await _until(b, "init")
            case = init_b["case"]
            case["lumps"][0]["radius_m"] = 0.008
            await a.send(json.dumps({"type": "set_case", "case": case}))
            got = await _until(b, "case")
            await a.send(json.dumps({"type": "finger", "position_m": [0.02, -0.02]}))
            for _ in range(200):
                st = await _until(b, "state")
                if st["intent_position_m"] == [0.02, -0.02]:
                    break
            case["lumps"][0]["radius_m"] = 0.010
            await a.send(json.dumps({"type": "set_case", "case": case}))
            await _until(b, "case")
            return got, st

    got, st = _run(go())
    assert got["case"]["lumps"][0]["radius_m"] == 0.008
    assert st["intent_position_m"] == [0.02, -0.02]
    assert st["clients"] >= 2


def test_stability_guard_is_enforced_with_explanation(server):
    async def go():
        async with websockets.connect(server.ws_url) as ws:
            init = await _until(ws, "init")
            case = init["case"]
            case["lumps"][0]["normal_stiffness_n_per_m"] = 4000.0
            await ws.send(json.dumps({"type": "set_case", "case": case}))
            err = await _until(ws, "error")
            back = await _until(ws, "case")
            return init, err, back

    init, err, back = _run(go())
    lim = init["config"]["max_stiffness_n_per_m"]
    assert "stability" in err["message"] and f"{lim:g}" in err["message"]
    assert back["case"]["lumps"][0]["normal_stiffness_n_per_m"] <= lim


def test_token_required_off_loopback():
    import pytest

    from palpsim.params import ParameterError
    from palpsim.ui.cli import build_app
    with pytest.raises(ParameterError, match="--token"):
        build_app(host="0.0.0.0")
