"""Hostile and shared-session WebSocket traffic against a live trainer server."""

import asyncio
import json
import threading

import pytest
import websockets
from conftest import ui_lump_case


async def _until(ws, mtype, timeout=5.0):
    async def get():
        while True:
            m = json.loads(await ws.recv())
            if m["type"] == mtype:
                return m
    return await asyncio.wait_for(get(), timeout)


pytestmark = pytest.mark.slow  # starts the trainer (and often Chromium)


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
            # states sent while the bad messages were answered may still be queued:
            # read on to one the server sent at least 0.4 s after s1
            s2 = await _until(ws, "state")
            while s2["server_time_s"] < s1["server_time_s"] + 0.4:
                s2 = await _until(ws, "state")
            return s0, s1, s2

    s0, s1, s2 = _run(go())
    assert s2["running"] and not s2["faulted"]
    assert s2["tick"] > s1["tick"] >= s0["tick"]


@pytest.mark.realtime  # the trainer loop's rate (> 150 Hz)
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
            case = ui_lump_case(init_b)
            await a.send(json.dumps({"type": "set_case", "case": case}))
            await _until(b, "case")
            case["lumps"][0]["radius_m"] = 0.008
            await a.send(json.dumps({"type": "set_case", "case": case}))
            got = await _until(b, "case")
            # a step of the intent, kept 8 mm inside the soft limit: with the preset's
            # 5 N s/m finger a step overshoots by ~20 % (a 20 mm step in x peaks beyond the
            # 23 mm soft limit and the supervisor stops the loop)
            await a.send(json.dumps({"type": "finger", "position_m": [0.012, -0.012]}))
            for _ in range(200):
                st = await _until(b, "state")
                if st["intent_position_m"] == [0.012, -0.012]:
                    break
            case["lumps"][0]["radius_m"] = 0.010
            await a.send(json.dumps({"type": "set_case", "case": case}))
            await _until(b, "case")
            return got, st

    got, st = _run(go())
    assert got["case"]["lumps"][0]["radius_m"] == 0.008
    assert st["intent_position_m"] == [0.012, -0.012]
    assert st["clients"] >= 2


def test_init_reports_the_preset_finger_and_the_computed_guard(server):
    from palpsim.analysis.stability import stiffness_limit
    from palpsim.params import preset

    async def go():
        async with websockets.connect(server.ws_url) as ws:
            return await _until(ws, "init")

    cfg = _run(go())["config"]
    p = preset()
    op = p.operator
    assert cfg["finger_mass_kg"] == op.finger_mass_kg
    assert cfg["finger_stiffness_n_per_m"] == op.finger_stiffness_n_per_m
    assert cfg["finger_damping_n_s_per_m"] == op.finger_damping_n_s_per_m  # no override
    k = min(stiffness_limit(p), p.controller.max_stiffness_n_per_m)
    assert cfg["stiffness_limit_n_per_m"] == pytest.approx(k, rel=1e-9)
    g = cfg["stiffness_guard"]
    assert g["limit_n_per_m"] == cfg["stiffness_limit_n_per_m"]
    assert g["cap_n_per_m"] == p.controller.max_stiffness_n_per_m
    assert f"{k / 1000:.3g} N/mm" in g["source"]


def _lump_toml(kn, name="stiff"):
    return (f'[[lumps]]\nshape = "sphere"\nname = "{name}"\ncenter_m = [0.0, 0.0]\n'
            f"radius_m = 0.01\nnormal_stiffness_n_per_m = {kn!r}\n")


def test_stability_guard_is_enforced_with_explanation(server):
    """Edited, uploaded and server-side cases above the guard: refused, reverted, loop runs."""
    async def go():
        async with websockets.connect(server.ws_url) as ws:
            init = await _until(ws, "init")
            lim = init["config"]["stiffness_limit_n_per_m"]
            good = ui_lump_case(init)
            await ws.send(json.dumps({"type": "set_case", "case": good}))
            in_use = (await _until(ws, "case"))["case"]
            s0 = await _until(ws, "state")
            out = []
            edited = json.loads(json.dumps(good))
            edited["lumps"][0]["normal_stiffness_n_per_m"] = 1.5 * lim
            region = json.loads(json.dumps(good))
            region["lumps"][0]["soft_regions"] = [
                {"axis": [0.0, 1.0], "half_angle_rad": 0.7, "normal_stiffness_n_per_m": 2 * lim}]
            server.cases_dir.mkdir(parents=True, exist_ok=True)
            (server.cases_dir / "too-stiff.toml").write_text(_lump_toml(1.5 * lim))
            for msg in [{"type": "set_case", "case": edited},
                        {"type": "set_case", "case": region},
                        {"type": "load_case_toml", "toml": _lump_toml(1.5 * lim)},
                        {"type": "load_case", "name": "too-stiff"}]:
                await ws.send(json.dumps(msg))
                err = await _until(ws, "error")
                back = await _until(ws, "case")
                out.append((err["message"], back["case"]))
            await asyncio.sleep(0.5)
            st = await _until(ws, "state")
            while st["server_time_s"] < s0["server_time_s"] + 0.4:
                st = await _until(ws, "state")
            return init, in_use, out, s0, st

    init, in_use, out, s0, st = _run(go())
    g = init["config"]["stiffness_guard"]
    lim_txt = f"{g['limit_n_per_m'] / 1000:.3g} N/mm"
    why = ("stability limit of this configuration" if g["binding"] == "stability"
           else "configured cap controller.max_stiffness_n_per_m")
    for message, back in out:
        assert "case refused" in message and lim_txt in message and why in message, message
        assert back == in_use  # reverted to the case in use
    assert "soft region 0 Kn" in out[1][0]
    assert st["running"] and not st["faulted"], st["fault"]
    assert st["tick"] > s0["tick"]


def test_paper_lump_at_2_n_per_mm_is_accepted_when_the_limit_allows(server):
    from palpsim.analysis.stability import stiffness_limit
    from palpsim.params import preset
    k = stiffness_limit(preset())
    # the calibrated preset renders the paper's 2 N/mm lump (issue 11)
    assert k > 2000.0, f"stiffness_limit(preset()) = {k:.1f} N/m: the paper's lump is refused"

    async def go():
        async with websockets.connect(server.ws_url) as ws:
            init = await _until(ws, "init")
            case = ui_lump_case(init)
            case["lumps"][0]["normal_stiffness_n_per_m"] = 2000.0
            await ws.send(json.dumps({"type": "set_case", "case": case}))
            while True:
                m = json.loads(await asyncio.wait_for(ws.recv(), 5.0))
                if m["type"] in ("case", "error"):
                    return m

    m = _run(go())
    assert m["type"] == "case", m
    assert m["case"]["lumps"][0]["normal_stiffness_n_per_m"] == 2000.0


def test_token_required_off_loopback():
    import pytest

    from palpsim.params import ParameterError
    from palpsim.ui.app import build_app
    with pytest.raises(ParameterError, match="--token"):
        build_app(host="0.0.0.0")


def _http(server, path, host=None):
    import http.client

    conn = http.client.HTTPConnection("127.0.0.1", server.port, timeout=10)
    conn.putrequest("GET", path, skip_host=host is not None)
    if host is not None:
        conn.putheader("Host", host)
    conn.endheaders()
    r = conn.getresponse()
    r.read()
    conn.close()
    return r.status


def test_only_loopback_host_names_are_served_without_a_token(server):
    """DNS rebinding: a page of another name that resolves to 127.0.0.1 gets nothing."""
    assert _http(server, "/") == 200
    assert _http(server, "/", host="attacker.test") == 403
    assert _http(server, "/", host=f"localhost:{server.port}") == 200
    assert _http(server, "/recordings/x.h5", host="attacker.test") == 403

    async def go():
        try:
            async with websockets.connect(server.ws_url,
                                          additional_headers={"Host": "attacker.test"}) as ws:
                await ws.recv()
        except (websockets.exceptions.InvalidStatus,
                websockets.exceptions.ConnectionClosed) as exc:
            return type(exc).__name__
        return "accepted"
    assert _run(go()) != "accepted"


@pytest.mark.parametrize("name", ["a%00.h5", "x" * 300 + ".h5", "..%2Fserve.log",
                                  "no-such.h5"])
def test_odd_recording_names_are_404_not_500(server, name):
    assert _http(server, "/recordings/" + name) == 404


def test_reset_only_when_faulted_and_errors_name_no_internals(server):
    async def go():
        async with websockets.connect(server.ws_url) as ws:
            await _until(ws, "init")
            await ws.send('{"type": "reset"}')
            reset = await _until(ws, "error")
            await ws.send('{"type": "finger", "position_m": [' + "9" * 400 + ', 0]}')
            big = await _until(ws, "error")
            await ws.send('{"type": "set_case", "case": {"lumps": [{"shape": "halfspace", '
                          '"point_m": [0, 0], "normal": [1e-200, 0], '
                          '"normal_stiffness_n_per_m": 100}]}}')
            tiny = await _until(ws, "error")
            await ws.send('{"type": "ping"}')
            await _until(ws, "pong")
            return reset["message"], big["message"], tiny["message"]
    reset, big, tiny = _run(go())
    assert "not faulted" in reset
    for msg in (big, tiny):
        assert "Error" not in msg and "/" not in msg.replace("N/m", ""), msg
    assert "too short" in tiny


def test_recording_names_never_collide(server):
    async def go():
        names = []
        async with websockets.connect(server.ws_url) as ws:
            await _until(ws, "init")
            for on in [True, False] * 5:
                await ws.send(json.dumps({"type": "record", "on": on}))
                m = await _until(ws, "recording")
                if m["on"]:
                    names.append(m["name"])
        return names
    names = _run(go())
    assert len(names) == 5 and len(set(names)) == 5
    assert all((server.recordings_dir / n).is_file() for n in names)


def test_connections_are_capped_and_the_server_stays_live(server):
    from palpsim.ui.server import MAX_CLIENTS

    async def go():
        conns = []
        try:
            for _ in range(MAX_CLIENTS):
                ws = await websockets.connect(server.ws_url)
                await _until(ws, "init")
                conns.append(ws)
            try:
                extra = await websockets.connect(server.ws_url)
                await extra.recv()
                refused = False
            except (websockets.exceptions.ConnectionClosed,
                    websockets.exceptions.InvalidStatus):
                refused = True
        finally:
            for ws in conns:
                await ws.close()
        await asyncio.sleep(0.3)
        async with websockets.connect(server.ws_url) as ws:  # a slot is free again
            await _until(ws, "init")
            await ws.send('{"type": "ping"}')
            await _until(ws, "pong")
        return refused
    assert _run(go())


@pytest.mark.realtime  # the trainer loop's rate under load
def test_abuse_across_connections_keeps_the_loop_rate_and_the_server_live(server):
    """A baseline of the loop rate, then 8 connections flooding (hostile, oversize and
    reset messages) while a quiet client pings: the loop keeps its rate (within 30 % of
    the baseline taken in this test; the probe saw it halve) and the quiet client is
    answered within 1 s."""
    async def rate(ws, seconds):
        vals, t_end = [], asyncio.get_running_loop().time() + seconds
        while asyncio.get_running_loop().time() < t_end:
            m = json.loads(await ws.recv())
            if m["type"] == "state" and m.get("loop_rate_hz"):
                vals.append(m["loop_rate_hz"])
        return sorted(vals)[len(vals) // 2] if vals else 0.0

    async def flood(i):
        msgs = ['{"type": "reset"}', '{"type": "finger", "position_m": [NaN, 0]}',
                '{"type": "ping", "pad": "' + "x" * 60000 + '"}', '[' * 50 + ']' * 50,
                '{"type": "finger", "position_m": [0.0, 0.0]}']
        async with websockets.connect(server.ws_url, max_size=1 << 22) as ws:
            for k in range(400):
                await ws.send(msgs[(i + k) % len(msgs)])
            await asyncio.sleep(0.5)

    async def go():
        async with websockets.connect(server.ws_url) as quiet:
            await _until(quiet, "init")
            base = await rate(quiet, 1.5)
            floods = [asyncio.create_task(flood(i)) for i in range(8)]
            await asyncio.sleep(0.3)
            during = await rate(quiet, 1.5)
            t0 = asyncio.get_running_loop().time()
            await quiet.send('{"type": "ping"}')
            await _until(quiet, "pong", timeout=5.0)
            ping_s = asyncio.get_running_loop().time() - t0
            await asyncio.gather(*floods)
            return base, during, ping_s
    base, during, ping_s = _run(go())
    assert base > 0 and during >= 0.7 * base, (base, during)
    assert ping_s < 1.0, ping_s


def test_the_rendering_method_switches_for_every_viewer(server):
    """set_rendering: every viewer gets the new method and its limit; a lump between the
    two limits renders with 'damped' and blocks the way back to 'paper'."""
    async def go():
        async with websockets.connect(server.ws_url) as a, \
                websockets.connect(server.ws_url) as b:
            init = await _until(a, "init")
            await _until(b, "init")
            good = ui_lump_case(init)
            await a.send(json.dumps({"type": "set_case", "case": good}))
            await _until(a, "case")
            await a.send(json.dumps({"type": "set_rendering", "method": "damped"}))
            ra, rb = await _until(a, "rendering", 30), await _until(b, "rendering", 30)
            mid = json.loads(json.dumps(good))
            mid["lumps"][0]["normal_stiffness_n_per_m"] = 4000.0
            await a.send(json.dumps({"type": "set_case", "case": mid}))
            accepted = await _until(a, "case")
            await a.send(json.dumps({"type": "set_rendering", "method": "paper"}))
            refused = await _until(a, "error", 30)
            # leave the shared server as it was
            await a.send(json.dumps({"type": "set_case", "case": good}))
            await _until(a, "case")
            await a.send(json.dumps({"type": "set_rendering", "method": "paper"}))
            back = await _until(a, "rendering", 30)
            st = await _until(a, "state")
            return init, ra, rb, accepted, refused, back, st

    init, ra, rb, accepted, refused, back, st = _run(go())
    r0 = init["rendering"]
    assert r0["method"] == "paper" and r0["switchable"]
    assert r0["methods"] == ["paper", "damped", "passivity", "coupling"]
    assert r0["stiffness_limit_n_per_m"] == init["config"]["stiffness_limit_n_per_m"]
    assert ra == rb and ra["method"] == "damped"
    assert ra["stiffness_limit_n_per_m"] > 1.8 * r0["stiffness_limit_n_per_m"] > 4000.0 / 1.8
    assert "'damped'" in ra["stiffness_guard"]["source"]
    assert accepted["case"]["lumps"][0]["normal_stiffness_n_per_m"] == 4000.0
    lim = f"{r0['stiffness_limit_n_per_m'] / 1000:.3g} N/mm"
    assert "rendering 'paper' refused for the case in use" in refused["message"]
    assert lim in refused["message"]
    assert back["method"] == "paper"
    assert back["stiffness_limit_n_per_m"] == r0["stiffness_limit_n_per_m"]
    assert st["running"] and not st["faulted"], st["fault"]


def test_a_method_that_renders_no_lump_here_is_refused_with_what_to_do(server):
    async def go():
        async with websockets.connect(server.ws_url) as ws:
            init = await _until(ws, "init")
            await ws.send(json.dumps({"type": "set_rendering", "method": "passivity"}))
            return init, await _until(ws, "error")

    init, err = _run(go())
    limits = init["rendering"]["limits_n_per_m"]
    assert set(limits) == set(init["rendering"]["methods"])
    assert limits["passivity"] == 0.0 and limits["paper"] > 0.0  # the preset at 5 ms
    assert "renders no lump steadily" in err["message"] and "keep another" in err["message"]
    assert init["rendering"]["method"] == "paper"
