"""Serial microcontroller backend (pyserial) behind the Device contract.

Each ``read()`` sends SAMPLE_REQUEST and waits (at most ``timeout_s``, a
deadline that no blocking call overruns) for the MEASUREMENT that echoes its
sequence number; each ``write()`` sends a
COMMAND in D/A counts. The backend is strict: a corrupted frame (CRC,
length, version), a short frame still incomplete at the timeout, a late
frame (echoing an older request or a non-increasing firmware time), a FAULT
from the firmware or no answer all raise ``DeviceError`` and are counted in
``counters``; the loop then puts the device in its safe state. A command
that cannot be encoded (wrong size, NaN) is never sent: SAFE is sent
instead and ``DeviceError`` raised. Protocol: docs/protocol.md.

``port`` is anything ``serial.serial_for_url`` opens: a device path
(``/dev/ttyACM0``, a pty from ``palpsim virtual-rig --pty``) or
``socket://127.0.0.1:PORT`` (``virtual-rig --port``). Over TCP, Nagle's
algorithm is switched off (``TCP_NODELAY``): with it each small request waits
for the previous reply's ACK, about 40 ms per read.
"""

from __future__ import annotations

import os
import select
import socket
import time

import numpy as np

from ..layout import POSITION
from ..params.rig import DEFAULT_REPLY_TIMEOUT_S
from . import protocol as p
from .contract import Command, DeviceError, DeviceTimeout, Measurement

__all__ = ["SerialDevice"]


class SerialDevice:
    """Rig microcontroller on a serial line (or TCP), protocol version 1.

    Parameters
    ----------
    port : str
        Serial device path or pyserial URL.
    config : DeviceConfig
        Number of axes, D/A range and bits, neutral voltage, control period.
    baudrate : int
        Line rate (ignored by USB CDC and ptys). A measurement frame of two
        axes is 62 bytes: at 1 kHz use >= 1 Mbit/s or USB.
    timeout_s : float, optional
        Longest wait for a reply (s); default ``DEFAULT_REPLY_TIMEOUT_S`` (50 ms;
        the rig file's ``[serial] reply_timeout_s``).
    hello_timeout_s : float
        Longest wait for VERSION at ``open`` (s).
    max_bad_frames : int
        Corrupted frames tolerated within one ``read`` before it fails
        (0 = strict).
    position_offset_m : sequence of float, optional
        Homing offset per axis (m, the rig file's ``[homing]``): the reported
        position is the firmware's minus this, so that x = 0 is mid-stroke.
    """

    def __init__(self, port: str, config, *, baudrate: int = 1_000_000,
                 timeout_s: float | None = None, hello_timeout_s: float = 1.0,
                 max_bad_frames: int = 0, position_offset_m=()) -> None:
        self.port = port
        self.config = config
        self.n_axes = int(config.n_axes)
        self.neutral_voltage_v = float(config.valve.neutral_voltage_v)
        self.baudrate = baudrate
        self.timeout_s = float(timeout_s) if timeout_s is not None else DEFAULT_REPLY_TIMEOUT_S
        if not 0 < self.timeout_s <= 1.0:
            raise DeviceError(f"{port}: reply timeout must be in (0, 1] s, got {timeout_s!r}")
        self.hello_timeout_s = hello_timeout_s
        self.max_bad_frames = max_bad_frames
        self.bits = config.dac.bits
        if self.bits > p.MAX_DAC_BITS:
            raise DeviceError(f"{port}: dac.bits = {self.bits}, but the protocol carries D/A "
                              f"counts as uint16 (at most {p.MAX_DAC_BITS} bits)")
        self.min_v, self.max_v = config.dac.min_voltage_v, config.dac.max_voltage_v
        off = np.asarray(list(position_offset_m), dtype=float)
        if off.size and (off.shape != (self.n_axes,) or not np.all(np.isfinite(off))):
            raise DeviceError(f"{port}: position_offset_m needs {self.n_axes} finite values "
                              f"(one per axis), got {list(position_offset_m)!r}")
        self.position_offset_m = off if off.size else np.zeros(self.n_axes)
        self._homed = bool(off.size and np.any(off != 0.0))
        self.version: p.VersionInfo | None = None
        self.counters = {"frames_ok": 0, "crc_errors": 0, "length_errors": 0,
                         "version_errors": 0, "malformed": 0, "short_frames": 0,
                         "late_frames": 0, "timeouts": 0, "unexpected": 0, "faults": 0,
                         "refused_commands": 0}
        self._ser = None
        self._fd: int | None = None
        self._sock: socket.socket | None = None
        self._dec = p.FrameDecoder()
        self._seq = 0
        self._fw_seq: int | None = None
        self._meas = Measurement(self.n_axes)
        self._last_t_us = -1
        self._safe_counts = p.volts_to_counts(np.full(self.n_axes, self.neutral_voltage_v),
                                              self.bits, self.min_v, self.max_v)

    # -- contract ---------------------------------------------------------------
    def open(self) -> None:
        import serial  # pyserial

        if self._ser is not None:  # re-opened (a restarted loop): start a fresh session
            self.close()
        try:
            self._ser = serial.serial_for_url(self.port, baudrate=self.baudrate,
                                              timeout=self.timeout_s, write_timeout=1.0)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise DeviceError(f"{self.port}: cannot open ({exc})") from None
        self._attach_transport()
        self._ser.reset_input_buffer()
        self._dec.clear()
        self._fw_seq = None
        seq = self._send(p.HELLO, p.encode_hello())
        f = self._await({p.VERSION}, seq=None, timeout_s=self.hello_timeout_s,
                        what=f"VERSION in answer to HELLO {seq}")
        try:
            info = p.decode_version(f.payload)
        except p.ProtocolError as exc:
            self.counters["malformed"] += 1
            raise DeviceError(f"{self.port}: bad VERSION ({exc})") from None
        if info.protocol_version != p.PROTOCOL_VERSION:
            raise DeviceError(f"{self.port}: firmware speaks protocol {info.protocol_version},"
                              f" host {p.PROTOCOL_VERSION}")
        if info.n_axes != self.n_axes or info.dac_bits != self.bits:
            raise DeviceError(f"{self.port}: firmware has {info.n_axes} axes / "
                              f"{info.dac_bits}-bit D/A, configuration says {self.n_axes} / "
                              f"{self.bits}")
        self.version = info

    def read(self) -> Measurement:
        seq = self._send(p.SAMPLE_REQUEST)
        f = self._await({p.MEASUREMENT}, seq=seq, timeout_s=self.timeout_s,
                        what=f"MEASUREMENT for request {seq}")
        try:
            req, t_us, _flags, wire = p.decode_measurement(f.payload, self.n_axes)
        except p.ProtocolError as exc:
            self.counters["malformed"] += 1
            raise DeviceError(f"{self.port}: {exc}") from None
        if t_us <= self._last_t_us:
            self.counters["late_frames"] += 1
            raise DeviceError(f"{self.port}: stale measurement (firmware time {t_us} us "
                              f"after {self._last_t_us} us)")
        self._last_t_us = t_us
        p.wire_to_si(wire, self._meas.data)
        if self._homed:
            self._meas.data[POSITION] -= self.position_offset_m
        self._meas.time_s = t_us * 1e-6
        return self._meas

    def write(self, command: Command) -> None:
        v = np.asarray(command.valve_voltage_v)
        try:
            if v.shape != (self.n_axes,):
                raise p.ProtocolError(f"command for shape {v.shape}, device has {self.n_axes}")
            counts = p.volts_to_counts(v, self.bits, self.min_v, self.max_v)
        except p.ProtocolError as exc:
            self.counters["refused_commands"] += 1
            self._send(p.SAFE)
            raise DeviceError(f"{self.port}: command refused, valves to neutral ({exc})") \
                from None
        self._send(p.COMMAND, p.encode_command(counts))

    def close(self) -> None:
        if self._ser is None:
            return
        try:
            self._send(p.SAFE)
            self._ser.flush()
        except DeviceError:
            pass
        finally:
            self._ser.close()
            self._ser = None

    # -- helpers ----------------------------------------------------------------
    def _attach_transport(self) -> None:
        """Find what to wait on with a deadline: the TCP socket (Nagle off) or the
        tty's file descriptor; other pyserial ports fall back to ``read`` with a
        timeout cut to the time left."""
        sock = getattr(self._ser, "_socket", None)
        self._sock = self._fd = None
        if isinstance(sock, socket.socket):
            try:
                sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            except OSError as exc:
                raise DeviceError(f"{self.port}: cannot set TCP_NODELAY ({exc})") from None
            self._sock = sock
            return
        fd = getattr(self._ser, "fd", None)
        if isinstance(fd, int) and fd >= 0:
            self._fd = fd

    def _receive(self, remaining_s: float) -> bytes:
        """The bytes that arrive within ``remaining_s`` (at least one wait, never longer)."""
        if self._sock is not None or self._fd is not None:
            src = self._sock if self._sock is not None else self._fd
            ready, _, _ = select.select([src], [], [], max(remaining_s, 0.0))
            if not ready:
                return b""
            if self._sock is not None:
                data = self._sock.recv(4096)
                if not data:
                    raise OSError("connection closed by the rig")
                return data
            try:
                return os.read(self._fd, 4096)
            except BlockingIOError:
                return b""
        ser = self._ser
        ser.timeout = max(min(remaining_s, self.timeout_s), 1e-4)
        n = ser.in_waiting
        return ser.read(n if n else 1)

    def _check_fw_seq(self, f: p.Frame, what: str) -> None:
        """Firmware frames carry a sequence number that advances by one per frame: one
        that does not advance is a replayed or duplicated frame."""
        last = self._fw_seq
        if last is not None and not p.seq_newer(f.seq, last):
            self.counters["late_frames"] += 1
            raise DeviceError(f"{self.port}: replayed frame (firmware sequence {f.seq} after "
                              f"{last}) while waiting for {what}")
        self._fw_seq = f.seq

    def _send(self, msg_type: int, payload: bytes = b"") -> int:
        if self._ser is None:
            raise DeviceError(f"{self.port}: not open")
        self._seq = (self._seq + 1) & 0xFFFF
        try:
            self._ser.write(p.encode_frame(msg_type, self._seq, payload))
        except Exception as exc:  # noqa: BLE001 - pyserial raises several types
            raise DeviceError(f"{self.port}: write failed ({exc})") from None
        return self._seq

    def _sync_decoder_counts(self) -> int:
        d, c = self._dec, self.counters
        new = ((d.crc_errors - c["crc_errors"]) + (d.length_errors - c["length_errors"])
               + (d.version_errors - c["version_errors"]))
        c["crc_errors"], c["length_errors"] = d.crc_errors, d.length_errors
        c["version_errors"] = d.version_errors
        return new

    def _await(self, types: set[int], *, seq: int | None, timeout_s: float, what: str):
        deadline = time.perf_counter() + timeout_s
        bad = 0
        while True:
            for f in self._dec.frames():
                self.counters["frames_ok"] += 1
                self._check_fw_seq(f, what)
                if f.type == p.FAULT:
                    self.counters["faults"] += 1
                    try:
                        msg = p.describe_fault(*p.decode_fault(f.payload))
                    except p.ProtocolError:
                        msg = "firmware fault (malformed FAULT frame)"
                    raise DeviceError(f"{self.port}: {msg}")
                if f.type not in types:
                    self.counters["unexpected"] += 1
                    raise DeviceError(f"{self.port}: unexpected {f.name} while waiting for {what}")
                if seq is not None:
                    req = int.from_bytes(f.payload[:2], "little")
                    if req != seq:
                        self.counters["late_frames"] += 1
                        raise DeviceError(f"{self.port}: late frame (answers request {req}) "
                                          f"while waiting for {what}")
                return f
            bad += self._sync_decoder_counts()
            if bad > self.max_bad_frames:
                raise DeviceError(f"{self.port}: corrupted frame while waiting for {what}")
            remaining = deadline - time.perf_counter()
            if remaining <= 0:
                self.counters["timeouts"] += 1
                if self._dec.pending:
                    self.counters["short_frames"] += 1
                    self._dec.clear()
                    raise DeviceTimeout(f"{self.port}: short frame ({what} incomplete after "
                                      f"{timeout_s * 1e3:.1f} ms)")
                raise DeviceTimeout(f"{self.port}: no answer ({what}) within "
                                  f"{timeout_s * 1e3:.1f} ms")
            try:
                data = self._receive(remaining)
            except Exception as exc:  # noqa: BLE001 - OSError, SerialException
                raise DeviceError(f"{self.port}: read failed ({exc})") from None
            if data:
                self._dec.feed(data)
