"""Binary protocol between the host and the rig's microcontroller (version 1).

Specified in docs/protocol.md; summary::

    offset  size  field
    0       2     sync 0xA5 0x5A
    2       1     protocol version (1)
    3       1     message type
    4       2     sequence number, uint16 LE (wraps)
    6       2     payload length n, uint16 LE (<= MAX_PAYLOAD)
    8       n     payload (little endian)
    8+n     2     CRC-16/CCITT-FALSE over bytes 2 .. 8+n-1, uint16 LE

Everything on the wire is an integer in a fixed unit (Pa, nm, um/s^2, uN,
us, D/A counts), so an encode/decode round trip is exact and the firmware
needs no floating point. ``FrameDecoder`` resynchronises on the sync bytes
after garbage and never returns a frame whose CRC does not match.
"""

from __future__ import annotations

import binascii
import math
import struct
from dataclasses import dataclass

import numpy as np

from ..layout import N_CHANNELS

PROTOCOL_VERSION = 1
SYNC = b"\xa5\x5a"
HEADER = struct.Struct("<2sBBHH")
HEADER_SIZE = HEADER.size  # 8
CRC_SIZE = 2
MAX_PAYLOAD = 512
MAX_DAC_BITS = 16  # COMMAND carries uint16 counts

# message types
HELLO = 0x01          # host -> fw: protocol version the host speaks
VERSION = 0x02        # fw -> host: protocol version, axes, D/A bits, firmware id
SAMPLE_REQUEST = 0x10  # host -> fw: sample all sensors now
MEASUREMENT = 0x11    # fw -> host: one sample, answers SAMPLE_REQUEST
COMMAND = 0x20        # host -> fw: valve D/A counts per axis
SAFE = 0x21           # host -> fw: valves to neutral and stay there until next COMMAND
FAULT = 0x7F          # fw -> host: the firmware entered its safe state
MESSAGE_NAMES = {HELLO: "HELLO", VERSION: "VERSION", SAMPLE_REQUEST: "SAMPLE_REQUEST",
                 MEASUREMENT: "MEASUREMENT", COMMAND: "COMMAND", SAFE: "SAFE", FAULT: "FAULT"}

# wire units of the measurement channels (rows of Measurement.data), SI per count
WIRE_SCALE = np.array([1.0, 1.0, 1e-9, 1e-6, 1e-6])  # Pa, Pa, nm, um/s^2, uN
ABSENT = -(2**31)  # int32 sentinel: sensor not fitted (decodes to NaN)
_I32_MAX = 2**31 - 1

_MEAS_HEAD = struct.Struct("<HBBQ")   # request_seq, n_axes, flags, firmware_time_us
_VERSION = struct.Struct("<BBBBI")    # proto, n_axes, dac_bits, reserved, control_period_us

# fault codes sent by the firmware
FAULT_CODES = {1: "host watchdog (no command in time)", 2: "bad command",
               3: "sensor failure", 4: "emergency stop", 5: "internal error"}


class ProtocolError(ValueError):
    """A frame or payload that does not follow the protocol."""


def crc16_ccitt(data: bytes | bytearray | memoryview, init: int = 0xFFFF) -> int:
    """CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, no final xor).

    ``crc16_ccitt(b"123456789") == 0x29B1``.
    """
    return binascii.crc_hqx(data, init)


@dataclass(frozen=True, slots=True)
class Frame:
    """A decoded frame whose CRC matched: message type, sequence number, payload."""

    type: int
    seq: int
    payload: bytes

    @property
    def name(self) -> str:
        return MESSAGE_NAMES.get(self.type, f"0x{self.type:02x}")


def seq_newer(seq: int, last: int) -> bool:
    """Whether uint16 sequence number ``seq`` comes after ``last`` (serial-number
    arithmetic, RFC 1982: newer by 1 .. 32767, so the wrap from 65535 to 0 is newer)."""
    return 0 < ((seq - last) & 0xFFFF) < 0x8000


def encode_frame(msg_type: int, seq: int, payload: bytes = b"",
                 version: int = PROTOCOL_VERSION) -> bytes:
    """Frame ``payload`` (sync, header, CRC)."""
    if len(payload) > MAX_PAYLOAD:
        raise ProtocolError(f"payload of {len(payload)} bytes exceeds {MAX_PAYLOAD}")
    head = HEADER.pack(SYNC, version & 0xFF, msg_type & 0xFF, seq & 0xFFFF, len(payload))
    body = head[2:] + payload
    return head[:2] + body + struct.pack("<H", crc16_ccitt(body))


class FrameDecoder:
    """Incremental decoder: ``feed`` bytes, iterate ``frames()``.

    Garbage before a sync pattern is dropped (``garbage_bytes``); a header
    with an impossible length (``length_errors``), a CRC mismatch
    (``crc_errors``) or an unknown protocol version (``version_errors``)
    makes the decoder skip one byte and hunt for the next sync, so one bad
    frame never swallows the good frame after it. ``pending`` is the number
    of buffered bytes of an incomplete frame (a "short" frame if the stream
    stops there).

    One case needs more than skipping a byte: a frame cut short by its last
    byte, when that byte was 0xA5, is completed by the first sync byte of the
    next frame and passes its CRC (its content is intact: only the CRC's high
    byte was lost, and 0xA5 stands in for it). The next frame would then start
    at 0x5A and be lost. So a frame that ends in 0xA5 followed by 0x5A gives
    its last byte back as the sync of the next frame.
    """

    def __init__(self) -> None:
        self._buf = bytearray()
        self._shared_sync = False  # buf[0] is a byte given back by the frame before
        self.crc_errors = 0
        self.length_errors = 0
        self.version_errors = 0
        self.garbage_bytes = 0
        self.frames_ok = 0

    @property
    def errors(self) -> int:
        return self.crc_errors + self.length_errors + self.version_errors

    @property
    def pending(self) -> int:
        return len(self._buf) - (1 if self._shared_sync else 0)

    def clear(self) -> None:
        self._buf.clear()
        self._shared_sync = False

    def feed(self, data: bytes | bytearray) -> None:
        self._buf += data

    def frames(self):
        """Yield every complete, valid frame in the buffer."""
        buf = self._buf
        while True:
            if self._shared_sync and len(buf) >= 2:
                self._shared_sync = False
                if buf[1] != SYNC[1]:  # it was only the CRC byte: not garbage
                    del buf[:1]
            i = buf.find(SYNC)
            if i < 0:
                keep = 1 if buf[-1:] == SYNC[:1] else 0
                self.garbage_bytes += len(buf) - keep
                del buf[:len(buf) - keep]
                return
            if i:
                self.garbage_bytes += i
                del buf[:i]
            if len(buf) < HEADER_SIZE:
                return
            _, version, msg_type, seq, length = HEADER.unpack_from(buf)
            if length > MAX_PAYLOAD:
                self.length_errors += 1
                del buf[:1]
                continue
            total = HEADER_SIZE + length + CRC_SIZE
            if len(buf) < total:
                return
            (crc,) = struct.unpack_from("<H", buf, total - CRC_SIZE)
            if crc16_ccitt(memoryview(buf)[2:total - CRC_SIZE]) != crc:
                self.crc_errors += 1
                del buf[:1]
                continue
            if version != PROTOCOL_VERSION:
                self.version_errors += 1
                del buf[:total]
                continue
            payload = bytes(buf[HEADER_SIZE:total - CRC_SIZE])
            if buf[total - 1] == SYNC[0] and (len(buf) == total
                                             or buf[total] == SYNC[1]):
                # the last byte may also be the sync of the next frame (see above)
                del buf[:total - 1]
                self._shared_sync = True
            else:
                del buf[:total]
            self.frames_ok += 1
            yield Frame(msg_type, seq, payload)


# -- payloads -------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class VersionInfo:
    protocol_version: int
    n_axes: int
    dac_bits: int
    control_period_us: int
    firmware: str


def encode_hello(protocol_version: int = PROTOCOL_VERSION) -> bytes:
    return struct.pack("<B", protocol_version)


def decode_hello(payload: bytes) -> int:
    if len(payload) != 1:
        raise ProtocolError(f"HELLO payload must be 1 byte, got {len(payload)}")
    return payload[0]


def encode_version(info: VersionInfo) -> bytes:
    fw = info.firmware.encode()[:255]
    return _VERSION.pack(info.protocol_version, info.n_axes, info.dac_bits, 0,
                         info.control_period_us) + bytes([len(fw)]) + fw


def decode_version(payload: bytes) -> VersionInfo:
    if len(payload) < _VERSION.size + 1:
        raise ProtocolError(f"VERSION payload too short ({len(payload)} bytes)")
    proto, n, bits, _, period = _VERSION.unpack_from(payload)
    k = payload[_VERSION.size]
    fw = payload[_VERSION.size + 1:]
    if len(fw) != k:
        raise ProtocolError(f"VERSION firmware id: length {k}, got {len(fw)} bytes")
    return VersionInfo(proto, n, bits, period, fw.decode(errors="replace"))


def measurement_to_wire(data: np.ndarray) -> np.ndarray:
    """SI rows (5, n) -> int32 wire units; NaN -> ABSENT; saturating."""
    out = np.full(data.shape, ABSENT, dtype=np.int64)
    scaled = data / WIRE_SCALE[:, None]
    ok = np.isfinite(scaled)
    out[ok] = np.clip(np.rint(scaled[ok]), -_I32_MAX, _I32_MAX).astype(np.int64)
    return out.astype(np.int32)


def encode_measurement(request_seq: int, firmware_time_us: int, wire: np.ndarray,
                       flags: int = 0) -> bytes:
    """MEASUREMENT payload from int32 wire values of shape (5, n_axes)."""
    wire = np.asarray(wire)
    if wire.shape[0] != N_CHANNELS:
        raise ProtocolError(f"measurement needs {N_CHANNELS} rows, got {wire.shape}")
    n = wire.shape[1]
    # per axis: head, rod, position, acceleration, force (axis-major on the wire)
    body = np.ascontiguousarray(wire.T, dtype="<i4").tobytes()
    return _MEAS_HEAD.pack(request_seq & 0xFFFF, n, flags & 0xFF,
                           firmware_time_us & 0xFFFFFFFFFFFFFFFF) + body


def decode_measurement(payload: bytes, n_axes: int | None = None):
    """MEASUREMENT payload -> ``(request_seq, firmware_time_us, flags, wire (5, n) int32)``."""
    if len(payload) < _MEAS_HEAD.size:
        raise ProtocolError(f"MEASUREMENT payload too short ({len(payload)} bytes)")
    req, n, flags, t_us = _MEAS_HEAD.unpack_from(payload)
    if n_axes is not None and n != n_axes:
        raise ProtocolError(f"MEASUREMENT for {n} axes, expected {n_axes}")
    if len(payload) != _MEAS_HEAD.size + 4 * N_CHANNELS * n:
        raise ProtocolError(f"MEASUREMENT payload of {len(payload)} bytes for {n} axes")
    wire = np.frombuffer(payload, dtype="<i4", offset=_MEAS_HEAD.size).reshape(n, N_CHANNELS).T
    return req, t_us, flags, wire


def wire_to_si(wire: np.ndarray, out: np.ndarray) -> np.ndarray:
    """int32 wire rows -> SI floats in ``out`` (ABSENT -> NaN)."""
    np.multiply(wire, WIRE_SCALE[:, None], out=out)
    out[wire == ABSENT] = np.nan
    return out


def volts_to_counts(voltage_v: np.ndarray, bits: int, min_v: float, max_v: float) -> np.ndarray:
    """Valve voltages (V) -> D/A counts. Non-finite voltages raise (never sent)."""
    v = np.asarray(voltage_v, dtype=float)
    if not np.all(np.isfinite(v)):
        raise ProtocolError(f"command contains non-finite voltages {v!r}")
    full = 2**bits - 1
    c = np.rint((v - min_v) / (max_v - min_v) * full)
    return np.clip(c, 0, full).astype(np.int64)


def counts_to_volts(counts: np.ndarray, bits: int, min_v: float, max_v: float) -> np.ndarray:
    return min_v + np.asarray(counts, dtype=float) * (max_v - min_v) / (2**bits - 1)


def encode_command(counts) -> bytes:
    c = [int(x) for x in counts]
    if any(not 0 <= x <= 0xFFFF for x in c):
        raise ProtocolError(f"D/A counts out of uint16 range: {c!r}")
    return struct.pack(f"<BB{len(c)}H", len(c), 0, *c)


def decode_command(payload: bytes, n_axes: int | None = None, bits: int = 16) -> tuple[int, ...]:
    if len(payload) < 2:
        raise ProtocolError("COMMAND payload too short")
    n = payload[0]
    if n_axes is not None and n != n_axes:
        raise ProtocolError(f"COMMAND for {n} axes, expected {n_axes}")
    if len(payload) != 2 + 2 * n:
        raise ProtocolError(f"COMMAND payload of {len(payload)} bytes for {n} axes")
    counts = struct.unpack_from(f"<{n}H", payload, 2)
    full = 2**bits - 1
    if any(c > full for c in counts):
        raise ProtocolError(f"COMMAND counts {counts!r} exceed the {bits}-bit D/A")
    return counts


def encode_fault(code: int, message: str) -> bytes:
    m = message.encode()[:255]
    return bytes([code & 0xFF, len(m)]) + m


def decode_fault(payload: bytes) -> tuple[int, str]:
    if len(payload) < 2 or len(payload) != 2 + payload[1]:
        raise ProtocolError("FAULT payload malformed")
    return payload[0], payload[2:].decode(errors="replace")


def describe_fault(code: int, message: str) -> str:
    return f"firmware fault {code} ({FAULT_CODES.get(code, 'unknown')}): {message}"


def period_us(period_s: float) -> int:
    return int(round(period_s * 1e6)) if math.isfinite(period_s) else 0
