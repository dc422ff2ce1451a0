"""Serial backend end to end against the fake firmware (RigServer) on a pty."""

import threading
import time

import numpy as np
import pytest
from doubles import FallbackController, FallbackDevice

from palpsim.device import protocol as p
from palpsim.device.contract import Command, Device, DeviceError, DeviceTimeout
from palpsim.device.serial_backend import SerialDevice
from palpsim.device.virtual_rig import RigServer, serve_pty, serve_tcp
from palpsim.params import preset
from palpsim.runtime.control_loop import ControlLoop

pytestmark = pytest.mark.slow  # runs loops over the serial protocol


@pytest.fixture
def cfg():
    return preset()


class Rig:
    """Fake firmware on a pty in a thread; ``server.outgoing`` injects faults."""

    def __init__(self, cfg, tcp=False, device=None, **kw):
        self.device = device if device is not None else FallbackDevice(cfg)
        self.server = RigServer(self.device, cfg, **kw)
        self.stop = threading.Event()
        ready = threading.Event()
        self.port = None

        def on_ready(x):
            self.port = x if not tcp else f"socket://127.0.0.1:{x}"
            ready.set()

        target = serve_tcp if tcp else serve_pty
        self.thread = threading.Thread(target=target, args=(self.server, self.stop),
                                       kwargs={"on_ready": on_ready}, daemon=True)
        self.thread.start()
        assert ready.wait(60.0)  # boot() compiles a simulated plant on a cold cache

    def close(self):
        self.stop.set()
        self.thread.join(5.0)


@pytest.fixture
def rig(cfg):
    r = Rig(cfg)
    yield r
    r.close()


def open_dev(rig, cfg, **kw):
    dev = SerialDevice(rig.port, cfg, timeout_s=kw.pop("timeout_s", 0.2), **kw)
    dev.open()
    return dev


def test_contract_and_round_trip(rig, cfg):
    dev = open_dev(rig, cfg)
    try:
        assert isinstance(dev, Device)
        assert dev.version.n_axes == 2 and dev.version.dac_bits == 12
        m = dev.read()
        np.testing.assert_allclose(m.rod_pressure_pa, cfg.pneumatic.rod_pressure_pa, atol=1)
        dev.write(Command(np.array([6.0, 4.0])))
        m2 = dev.read()  # a round trip: the command before it has been applied
        # the firmware applied exactly the D/A counts of those voltages
        assert rig.server.last_counts == tuple(p.volts_to_counts([6.0, 4.0], 12, 0.0, 10.0))
        assert m2.time_s > 0.0
        assert m2.position_m[0] > 0.0 > m2.position_m[1]  # the plant moved each way
        assert dev.counters["frames_ok"] == 3 and dev.counters["crc_errors"] == 0
    finally:
        dev.close()
    assert rig.server.last_counts is not None


def test_tcp_transport(cfg):
    r = Rig(cfg, tcp=True)
    try:
        dev = open_dev(r, cfg)
        dev.read()
        dev.write(Command.safe(2))
        dev.close()
        assert r.server.commands == 1
    finally:
        r.close()


def corrupt_measurement(after=1):
    state = {"n": 0}

    def out(raw, msg_type):
        if msg_type == p.MEASUREMENT:
            state["n"] += 1
            if state["n"] > after:
                b = bytearray(raw)
                b[12] ^= 0x40  # one bit in the payload
                return bytes(b)
        return raw
    return out


def test_corrupted_frame_is_counted_and_raises(rig, cfg):
    dev = open_dev(rig, cfg)
    rig.server.outgoing = corrupt_measurement(after=1)
    dev.read()
    with pytest.raises(DeviceError, match="corrupted"):
        dev.read()
    assert dev.counters["crc_errors"] == 1
    dev.close()


def test_short_frame_is_counted_and_raises(rig, cfg):
    dev = open_dev(rig, cfg, timeout_s=0.05)
    rig.server.outgoing = lambda raw, t: raw[:-5] if t == p.MEASUREMENT else raw
    with pytest.raises(DeviceError, match="short frame"):
        dev.read()
    assert dev.counters["short_frames"] == 1
    dev.close()


def test_late_frame_is_counted_and_raises(rig, cfg):
    dev = open_dev(rig, cfg)

    def echo_old_request(raw, t):
        if t != p.MEASUREMENT:
            return raw
        f = next(iter(_decode(raw)))
        req, t_us, fl, wire = p.decode_measurement(f.payload)
        return p.encode_frame(t, f.seq, p.encode_measurement(req - 1, t_us, wire, fl))

    rig.server.outgoing = echo_old_request
    with pytest.raises(DeviceError, match="late frame"):
        dev.read()
    assert dev.counters["late_frames"] == 1
    dev.close()


def test_no_answer_times_out(rig, cfg):
    dev = open_dev(rig, cfg, timeout_s=0.05)
    rig.server.outgoing = lambda raw, t: None if t == p.MEASUREMENT else raw
    with pytest.raises(DeviceTimeout, match="no answer"):
        dev.read()
    assert dev.counters["timeouts"] == 1
    dev.close()


def test_control_loop_over_serial_stops_with_device_timeout_when_no_answer(rig, cfg):
    """A silent rig is a timeout (fault:device_timeout, a caller may retry); a corrupted
    frame stays fault:device_error (the test above)."""
    dev = open_dev(rig, cfg, timeout_s=0.05)
    loop = ControlLoop(dev, FallbackController(cfg), period_s=cfg.controller.control_period_s,
                       reference=lambda t, out: out.fill(2.0), handle_signals=False,
                       max_lateness_s=None)
    n = [0]

    def silent_after_20(raw, t):
        if t == p.MEASUREMENT:
            n[0] += 1
            return None if n[0] > 20 else raw
        return raw
    rig.server.outgoing = silent_after_20
    stats = loop.run(duration_s=2.0)
    assert stats.stop_reason == "fault:device_timeout" and stats.ticks == 20
    assert "no answer" in stats.fault
    dev.close()


def test_bad_command_is_never_sent(rig, cfg):
    dev = open_dev(rig, cfg)
    dev.write(Command(np.array([6.0, 6.0])))
    dev.read()  # round trip: the firmware has processed everything before it
    before = rig.server.commands
    with pytest.raises(DeviceError, match="refused"):
        dev.write(Command(np.array([np.nan, 5.0])))
    with pytest.raises(DeviceError, match="refused"):
        dev.write(Command(np.array([5.0, 5.0, 5.0])))
    dev.read()
    assert rig.server.commands == before  # no COMMAND frame reached the firmware
    assert dev.counters["refused_commands"] == 2
    dev.close()


def test_firmware_watchdog_fault_reaches_host(cfg):
    r = Rig(cfg, watchdog_s=0.05)
    try:
        dev = open_dev(r, cfg)
        dev.read()
        dev.write(Command(np.array([7.0, 7.0])))
        deadline = time.monotonic() + 5.0
        while r.server.faults_sent == 0 and time.monotonic() < deadline:
            time.sleep(0.01)
        with pytest.raises(DeviceError, match="firmware fault 1"):
            dev.read()
        assert dev.counters["faults"] == 1
        dev.close()
    finally:
        r.close()


def test_wrong_axis_count_refused_at_open(rig, cfg):
    dev = SerialDevice(rig.port, cfg.replace(n_axes=3), timeout_s=0.2)
    with pytest.raises(DeviceError, match="axes"):
        dev.open()


def test_control_loop_over_serial_faults_to_safe_state_on_corruption(rig, cfg):
    dev = open_dev(rig, cfg)
    ctl = FallbackController(cfg)
    loop = ControlLoop(dev, ctl, period_s=cfg.controller.control_period_s,
                       reference=lambda t, out: out.fill(2.0), handle_signals=False,
                       max_lateness_s=None)
    rig.server.outgoing = corrupt_measurement(after=20)
    stats = loop.run(duration_s=2.0)
    assert stats.stop_reason == "fault:device_error" and stats.ticks == 20
    # the safe command was the last thing written after the fault
    rig.server.outgoing = None
    dev.read()
    assert rig.server.last_counts == tuple(dev._safe_counts)
    assert loop.safe_writes == 1
    dev.close()


def _decode(raw):
    d = p.FrameDecoder()
    d.feed(raw)
    return list(d.frames())


def test_virtual_rig_checks_the_host_protocol_version(cfg):
    """HELLO of another protocol version is refused with a FAULT, never answered with
    VERSION; the right version is answered."""
    server = RigServer(FallbackDevice(cfg), cfg)
    dec = p.FrameDecoder()
    for b in server.receive(p.encode_frame(p.HELLO, 1, p.encode_hello(p.PROTOCOL_VERSION + 1))):
        dec.feed(b)
    (f,) = list(dec.frames())
    assert f.type == p.FAULT and "protocol version" in p.decode_fault(f.payload)[1]
    for b in server.receive(p.encode_frame(p.HELLO, 2, p.encode_hello())):
        dec.feed(b)
    (f,) = list(dec.frames())
    assert f.type == p.VERSION and p.decode_version(f.payload).protocol_version == \
        p.PROTOCOL_VERSION


# -- issue 14: what made serial over TCP fail, and the protocol's gaps ---------------
def test_tcp_reads_are_not_held_back_by_nagle(cfg):
    """With Nagle's algorithm on, each SAMPLE_REQUEST waits for the ACK of the previous
    exchange (about 40 ms a read on Linux); with TCP_NODELAY a round trip to the local
    virtual rig takes well under a millisecond. 50 reads in 0.5 s would be impossible with
    Nagle on (50 x 40 ms = 2 s) and leave room for a slow host."""
    r = Rig(cfg, tcp=True)
    try:
        dev = open_dev(r, cfg)
        import socket
        assert dev._sock.getsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY) == 1
        safe = Command.safe(2)
        t0 = time.perf_counter()
        for _ in range(50):
            dev.read()
            dev.write(safe)
        elapsed = time.perf_counter() - t0
        dev.close()
        assert elapsed < 0.5, f"50 exchanges took {elapsed:.3f} s"
    finally:
        r.close()


def test_reply_timeout_is_a_deadline(rig, cfg):
    """No answer: read() gives up at its deadline, not at the deadline plus one more
    blocking wait (the old read(1) waited a whole timeout again)."""
    dev = open_dev(rig, cfg, timeout_s=0.08)
    rig.server.outgoing = lambda raw, t: None if t == p.MEASUREMENT else raw
    t0 = time.perf_counter()
    with pytest.raises(DeviceError, match="no answer"):
        dev.read()
    took = time.perf_counter() - t0
    assert 0.08 <= took < 0.14
    dev.close()


def test_default_reply_timeout_comes_from_the_rig_file_default(cfg):
    from palpsim.params.rig import DEFAULT_REPLY_TIMEOUT_S
    assert SerialDevice("/dev/null", cfg).timeout_s == DEFAULT_REPLY_TIMEOUT_S
    with pytest.raises(DeviceError, match="reply timeout"):
        SerialDevice("/dev/null", cfg, timeout_s=0.0)


@pytest.mark.parametrize("bits", [17, 24])
def test_dac_wider_than_the_protocol_is_refused_at_start_up(cfg, bits):
    """The protocol carries counts as uint16: a wider D/A is a DeviceError when the device
    is built, not a struct.error traceback at the first write."""
    c = cfg.replace(dac=cfg.dac.replace(bits=bits))
    with pytest.raises(DeviceError, match="uint16"):
        SerialDevice("/dev/null", c)


def test_firmware_ignores_a_replayed_command(cfg):
    """An old COMMAND frame sent again (a duplicating link, a replay) is never applied."""
    dev = FallbackDevice(cfg)
    server = RigServer(dev, cfg)
    server.receive(p.encode_frame(p.HELLO, 1, p.encode_hello()))
    old = p.encode_frame(p.COMMAND, 2, p.encode_command([3000, 1000]))
    server.receive(old)
    server.receive(p.encode_frame(p.COMMAND, 3, p.encode_command([2048, 2048])))
    assert server.last_counts == (2048, 2048) and server.commands == 2
    server.receive(old)  # replayed
    assert server.last_counts == (2048, 2048) and server.commands == 2
    assert server.replayed_frames == 1
    # the numbers wrap: 65535 -> 0 is newer
    server.receive(p.encode_frame(p.HELLO, 65535, p.encode_hello()))
    server.receive(p.encode_frame(p.COMMAND, 0, p.encode_command([2100, 2100])))
    assert server.last_counts == (2100, 2100)


def test_host_refuses_a_replayed_measurement(rig, cfg):
    """A MEASUREMENT frame seen before (same firmware sequence number) is refused even when
    it echoes the right request: the firmware's numbers must advance."""
    dev = open_dev(rig, cfg)
    dev.read()
    last = {}

    def replay_with_old_seq(raw, t):
        if t != p.MEASUREMENT:
            return raw
        f = next(iter(_decode(raw)))
        if "seq" not in last:
            last["seq"] = f.seq
            return raw
        return p.encode_frame(t, last["seq"], f.payload)  # right payload, old number

    rig.server.outgoing = replay_with_old_seq
    dev.read()
    with pytest.raises(DeviceError, match="replayed"):
        dev.read()
    assert dev.counters["late_frames"] == 1
    dev.close()


@pytest.mark.realtime  # twenty real-time runs at the default timeouts
def test_twenty_runs_over_tcp_at_the_default_settings(cfg):
    """The done-when of issue 14 in small: consecutive short loop runs against the virtual
    rig over TCP, each opening, running 0.3 s at the configured rate and closing, all succeed
    at the default reply timeout. (The full 20 x 2 s runs over `palpsim run` are measured
    in the issue's closing note.)"""
    from palpsim.assemble import build_system
    from palpsim.device.sim import SimDevice
    from palpsim.runtime.rtcheck import run_system

    r = Rig(cfg, tcp=True, device=SimDevice(cfg))  # the simulated device behind it
    try:
        for i in range(20):
            s = build_system(cfg, SerialDevice(r.port, cfg))
            out = run_system(cfg, s.device, s.controller, s.supervisor, 0.3, None,
                             realtime=True, handle_signals=False, stall_timeout_s=1.0)
            assert out["fault"] is None, f"run {i}: {out['fault']}"
    finally:
        r.close()
