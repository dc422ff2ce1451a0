"""The virtual rig: a simulated device served behind the rig protocol.

``RigServer`` plays the microcontroller firmware: it answers HELLO with
VERSION, SAMPLE_REQUEST with a MEASUREMENT of the wrapped device, applies
COMMAND frames (D/A counts -> volts -> ``device.write``, which advances the
simulated plant by one control period) and SAFE. A firmware watchdog puts
the valves to neutral and sends FAULT when commands stop coming. Served on a
pseudo-terminal or a local TCP socket, it lets the serial backend and the
whole real-time path run at real time without hardware; the tests use it
(with fault injection through ``outgoing``) as the fake firmware.
"""

from __future__ import annotations

import os
import select
import socket
import threading
import time
import tty
from collections.abc import Callable

import numpy as np

from . import protocol as p
from .contract import Command, Device

__all__ = ["RigServer", "open_pty", "serve_pty", "serve_tcp"]


class RigServer:
    """Firmware emulation in front of a Device.

    Parameters
    ----------
    device : Device
        The wrapped device (``SimDevice`` or any Device); opened by the server.
    config : DeviceConfig
        D/A range and bits, control period.
    watchdog_s : float, optional
        Valves to neutral and FAULT(1) when no COMMAND came for this long
        after the first one (s); ``None`` = off.
    firmware : str
        Firmware identification sent in VERSION.

    Attributes
    ----------
    outgoing : callable, optional
        Test hook: ``outgoing(frame_bytes, msg_type) -> bytes | None`` may
        alter, delay or drop (None) every frame the firmware sends.
    """

    def __init__(self, device: Device, config, *, watchdog_s: float | None = 0.5,
                 firmware: str = "palpsim-virtual-rig") -> None:
        self.device = device
        self.n_axes = int(device.n_axes)
        self.bits = config.dac.bits
        self.min_v, self.max_v = config.dac.min_voltage_v, config.dac.max_voltage_v
        self.period_s = config.controller.control_period_s
        self.watchdog_s = watchdog_s
        self.firmware = firmware
        self.outgoing: Callable[[bytes, int], bytes | None] | None = None
        self._decoder = p.FrameDecoder()
        self._seq = 0
        self._cmd = Command(np.full(self.n_axes, device.neutral_voltage_v))
        self._safe = Command.safe(self.n_axes, device.neutral_voltage_v)
        self._last_cmd_s: float | None = None
        self._t_us = -1
        self.commands = 0
        self.samples = 0
        self.bad_frames = 0
        self.faults_sent = 0
        self.replayed_frames = 0
        self._host_seq: int | None = None
        self.last_counts: tuple[int, ...] | None = None
        self._opened = False

    # -- protocol ---------------------------------------------------------------
    def _frame(self, msg_type: int, payload: bytes) -> bytes | None:
        self._seq = (self._seq + 1) & 0xFFFF
        raw = p.encode_frame(msg_type, self._seq, payload)
        return self.outgoing(raw, msg_type) if self.outgoing is not None else raw

    def _fault(self, code: int, message: str) -> bytes | None:
        self.faults_sent += 1
        return self._frame(p.FAULT, p.encode_fault(code, message))

    def receive(self, data: bytes, now_s: float | None = None) -> list[bytes]:
        """Feed bytes from the host; return the frames to send back."""
        if not self._opened:
            self.device.open()
            self._opened = True
        now_s = time.monotonic() if now_s is None else now_s
        out: list[bytes | None] = []
        errors_before = self._decoder.errors
        self._decoder.feed(data)
        for f in self._decoder.frames():
            try:
                out.extend(self._handle(f, now_s))
            except p.ProtocolError as exc:
                self.bad_frames += 1
                self.device.write(self._safe)
                out.append(self._fault(2, str(exc)))
        self.bad_frames += self._decoder.errors - errors_before
        return [b for b in out if b]

    def _handle(self, f: p.Frame, now_s: float) -> list[bytes | None]:
        if f.type == p.HELLO:
            version = p.decode_hello(f.payload)
            if version != p.PROTOCOL_VERSION:  # answered with a FAULT (bad command)
                raise p.ProtocolError(f"host speaks protocol version {version}, this firmware "
                                      f"speaks {p.PROTOCOL_VERSION}")
            self._host_seq = f.seq  # a new session: its numbers count from here
        elif self._host_seq is not None and not p.seq_newer(f.seq, self._host_seq):
            # a replayed or duplicated frame (an old COMMAND applied late would move the
            # valves to a stale value): never applied, counted
            self.replayed_frames += 1
            return []
        else:
            self._host_seq = f.seq
        if f.type == p.HELLO:
            info = p.VersionInfo(p.PROTOCOL_VERSION, self.n_axes, self.bits,
                                 p.period_us(self.period_s), self.firmware)
            return [self._frame(p.VERSION, p.encode_version(info))]
        if f.type == p.SAMPLE_REQUEST:
            m = self.device.read()
            self._t_us = max(self._t_us + 1, int(round(m.time_s * 1e6)))
            wire = p.measurement_to_wire(m.data)
            self.samples += 1
            return [self._frame(p.MEASUREMENT, p.encode_measurement(f.seq, self._t_us, wire))]
        if f.type == p.COMMAND:
            counts = p.decode_command(f.payload, self.n_axes, self.bits)
            self._cmd.valve_voltage_v[:] = p.counts_to_volts(counts, self.bits, self.min_v,
                                                             self.max_v)
            self.last_counts = counts
            self.device.write(self._cmd)
            self.commands += 1
            self._last_cmd_s = now_s
            return []
        if f.type == p.SAFE:
            self.device.write(self._safe)
            self._last_cmd_s = None  # disarmed until the next command
            return []
        raise p.ProtocolError(f"unexpected message {f.name} from host")

    def poll(self, now_s: float | None = None) -> list[bytes]:
        """Firmware watchdog; call when no bytes arrived for a while."""
        now_s = time.monotonic() if now_s is None else now_s
        if (self.watchdog_s is not None and self._last_cmd_s is not None
                and now_s - self._last_cmd_s > self.watchdog_s):
            self._last_cmd_s = None
            self.device.write(self._safe)
            f = self._fault(1, f"no command for {self.watchdog_s * 1e3:.0f} ms")
            return [f] if f else []
        return []

    def boot(self) -> None:
        """Open the device and run one neutral cycle, as firmware does before it answers
        (the simulated plant compiles its kernels on the first call)."""
        if not self._opened:
            self.device.open()
            self._opened = True
        self.device.read()
        self.device.write(self._safe)

    # -- transports -------------------------------------------------------------
    def serve_fd(self, fd: int, stop: threading.Event) -> None:
        """Serve on a file descriptor (a pty master) until ``stop`` is set."""
        while not stop.is_set():
            r, _, _ = select.select([fd], [], [], 0.02)
            try:
                data = os.read(fd, 4096) if r else b""
            except OSError:
                return  # the other side is gone
            replies = self.receive(data) if data else []
            replies += self.poll()
            for b in replies:
                os.write(fd, b)

    def serve_socket(self, conn: socket.socket, stop: threading.Event) -> None:
        conn.settimeout(0.02)
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        while not stop.is_set():
            try:
                data = conn.recv(4096)
                if not data:
                    return
            except TimeoutError:
                data = b""
            except OSError:
                return
            replies = self.receive(data) if data else []
            replies += self.poll()
            try:
                for b in replies:
                    conn.sendall(b)
            except OSError:
                return


def open_pty() -> tuple[int, int, str]:
    """A raw pseudo-terminal: ``(master_fd, slave_fd, slave_path)``."""
    master, slave = os.openpty()
    tty.setraw(slave)  # no echo, no CR/LF translation: a binary line
    return master, slave, os.ttyname(slave)


def serve_pty(server: RigServer, stop: threading.Event,
              on_ready: Callable[[str], None] | None = None) -> None:
    """Serve on a new pty (path given to ``on_ready``) until ``stop``."""
    server.boot()
    master, slave, path = open_pty()
    try:
        if on_ready:
            on_ready(path)
        server.serve_fd(master, stop)
    finally:
        os.close(master)
        os.close(slave)


def serve_tcp(server: RigServer, stop: threading.Event, port: int = 0,
              on_ready: Callable[[int], None] | None = None, host: str = "127.0.0.1") -> None:
    """Serve one client at a time on a local TCP port until ``stop``."""
    server.boot()
    with socket.create_server((host, port)) as srv:
        srv.settimeout(0.1)
        if on_ready:
            on_ready(srv.getsockname()[1])
        while not stop.is_set():
            try:
                conn, _ = srv.accept()
            except TimeoutError:
                continue
            with conn:
                server.serve_socket(conn, stop)
