"""Protocol v1: exact round trips, CRC, and a decoder that survives any byte stream."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from palpsim.device import protocol as p

frame_st = st.tuples(st.sampled_from(sorted(p.MESSAGE_NAMES)), st.integers(0, 0xFFFF),
                     st.binary(max_size=80))


def test_crc_check_value():
    assert p.crc16_ccitt(b"123456789") == 0x29B1  # CRC-16/CCITT-FALSE check value


def test_frame_layout():
    f = p.encode_frame(p.COMMAND, 0x1234, b"\x01\x02")
    assert f[:2] == p.SYNC and f[2] == p.PROTOCOL_VERSION and f[3] == p.COMMAND
    assert f[4:6] == b"\x34\x12" and f[6:8] == b"\x02\x00" and f[8:10] == b"\x01\x02"
    assert int.from_bytes(f[10:12], "little") == p.crc16_ccitt(f[2:10])


@given(st.lists(frame_st, max_size=8), st.lists(st.binary(max_size=20), max_size=9))
def test_frames_survive_garbage_between_them(frames, garbage):
    stream = b""
    for i, (t, s, pl) in enumerate(frames):
        g = garbage[i] if i < len(garbage) else b""
        stream += g.replace(p.SYNC[:1], b"") + p.encode_frame(t, s, pl)
    dec = p.FrameDecoder()
    out = []
    for i in range(0, len(stream), 7):  # arbitrary fragmentation
        dec.feed(stream[i:i + 7])
        out.extend(dec.frames())
    assert [(f.type, f.seq, f.payload) for f in out] == frames


@settings(max_examples=300)
@given(st.binary(max_size=600))
def test_decoder_fuzz_never_crashes_never_returns_a_bad_crc(data):
    dec = p.FrameDecoder()
    dec.feed(data)
    for f in dec.frames():
        # a frame returned is exactly re-encodable, i.e. its CRC matched
        assert p.encode_frame(f.type, f.seq, f.payload) in data


@settings(max_examples=200)
@given(frame_st, st.data())
def test_any_corruption_of_a_frame_is_rejected(frame, data):
    raw = bytearray(p.encode_frame(*frame))
    # flip 1..16 consecutive bits (CRC-16 detects every burst up to 16 bits)
    start = data.draw(st.integers(0, len(raw) * 8 - 1))
    nbits = data.draw(st.integers(1, 16))
    for b in range(start, min(start + nbits, len(raw) * 8)):
        raw[b // 8] ^= 1 << (b % 8)
    if raw[:2] != p.SYNC:
        return  # sync destroyed: nothing to decode at all
    dec = p.FrameDecoder()
    dec.feed(bytes(raw))
    out = list(dec.frames())
    assert out == [] or (out[0].type, out[0].seq, out[0].payload) != frame


def test_wrong_version_is_counted_and_skipped():
    dec = p.FrameDecoder()
    dec.feed(p.encode_frame(p.HELLO, 1, b"\x02", version=2) + p.encode_frame(p.HELLO, 2, b"\x01"))
    out = list(dec.frames())
    assert [f.seq for f in out] == [2] and dec.version_errors == 1


def test_oversized_length_is_rejected_and_next_frame_found():
    bad = p.SYNC + bytes([1, p.COMMAND, 0, 0]) + (p.MAX_PAYLOAD + 1).to_bytes(2, "little")
    dec = p.FrameDecoder()
    dec.feed(bad + p.encode_frame(p.SAFE, 9))
    assert [f.seq for f in dec.frames()] == [9] and dec.length_errors == 1


def test_short_frame_stays_pending():
    f = p.encode_frame(p.MEASUREMENT, 3, b"x" * 20)
    dec = p.FrameDecoder()
    dec.feed(f[:-3])
    assert list(dec.frames()) == [] and dec.pending == len(f) - 3


wire_st = st.integers(1, 3).flatmap(lambda n: st.lists(
    st.integers(-(2**31), 2**31 - 1), min_size=5 * n, max_size=5 * n).map(
    lambda v: np.array(v, dtype=np.int32).reshape(5, n)))


@given(st.integers(0, 0xFFFF), st.integers(0, 2**64 - 1), wire_st, st.integers(0, 255))
def test_measurement_round_trip_is_exact(req, t_us, wire, flags):
    payload = p.encode_measurement(req, t_us, wire, flags)
    r, t, fl, w = p.decode_measurement(payload, wire.shape[1])
    assert (r, t, fl) == (req, t_us, flags)
    np.testing.assert_array_equal(w, wire)


@given(st.lists(st.floats(-1e5, 1e6), min_size=10, max_size=10))
def test_si_round_trip_within_one_wire_unit(values):
    si = np.array(values).reshape(5, 2)
    si[4, 1] = np.nan  # no force sensor on axis 1
    back = p.wire_to_si(p.measurement_to_wire(si), np.empty((5, 2)))
    assert np.isnan(back[4, 1])
    ok = np.isfinite(si)
    lim = np.broadcast_to(p.WIRE_SCALE[:, None], si.shape)[ok] * 0.5 + 1e-12
    clipped = np.abs(si / p.WIRE_SCALE[:, None])[ok] >= 2**31 - 1
    err = np.abs(back[ok] - si[ok])
    assert np.all((err <= lim) | clipped)


@given(st.lists(st.integers(0, 4095), min_size=1, max_size=3))
def test_command_round_trip(counts):
    assert p.decode_command(p.encode_command(counts), len(counts), bits=12) == tuple(counts)


def test_command_counts_beyond_dac_are_rejected():
    with pytest.raises(p.ProtocolError):
        p.decode_command(p.encode_command([4096]), 1, bits=12)


@given(st.lists(st.floats(0.0, 10.0), min_size=1, max_size=3))
def test_volts_counts_round_trip_within_half_lsb(volts):
    c = p.volts_to_counts(volts, 12, 0.0, 10.0)
    back = p.counts_to_volts(c, 12, 0.0, 10.0)
    assert np.all(np.abs(back - volts) <= 0.5 * 10.0 / 4095 + 1e-12)


def test_non_finite_voltage_is_never_encoded():
    with pytest.raises(p.ProtocolError):
        p.volts_to_counts([5.0, float("nan")], 12, 0.0, 10.0)


def test_version_and_fault_round_trip():
    info = p.VersionInfo(1, 2, 12, 1000, "fake-fw 0.1")
    assert p.decode_version(p.encode_version(info)) == info
    assert p.decode_fault(p.encode_fault(4, "e-stop")) == (4, "e-stop")
    with pytest.raises(p.ProtocolError):
        p.decode_measurement(b"\x00" * 5)


def _frame_ending_in_sync_byte(msg_type=p.MEASUREMENT, payload=b"\x01\x02\x03"):
    for seq in range(1, 1 << 16):
        f = p.encode_frame(msg_type, seq, payload)
        if f[-1] == p.SYNC[0]:
            return f
    raise AssertionError("no such frame")


def test_a_frame_cut_by_its_last_byte_0xa5_does_not_hide_the_next():
    """A frame missing its last byte (the CRC high byte, 0xA5) is completed by the next
    frame's first sync byte and passes its CRC; the next frame must still be decoded."""
    cut = _frame_ending_in_sync_byte()[:-1]
    good = p.encode_frame(p.VERSION, 7, b"xyz")
    d = p.FrameDecoder()
    d.feed(cut + good)
    assert [(f.type, f.seq) for f in d.frames()][-1] == (p.VERSION, 7)
    # byte by byte as a serial line delivers it
    d = p.FrameDecoder()
    got = []
    for b in cut + good:
        d.feed(bytes([b]))
        got += list(d.frames())
    assert (got[-1].type, got[-1].seq) == (p.VERSION, 7)


def test_a_whole_frame_ending_in_0xa5_is_followed_cleanly():
    """The byte given back is not counted as garbage when it was only a CRC byte."""
    whole = _frame_ending_in_sync_byte()
    good = p.encode_frame(p.VERSION, 7, b"xyz")
    for tail in (good, b"\x00" + good):
        d = p.FrameDecoder()
        d.feed(whole)
        assert len(list(d.frames())) == 1 and d.pending == 0
        d.feed(tail)
        assert [f.type for f in d.frames()] == [p.VERSION]
        assert d.garbage_bytes == len(tail) - len(good)


def test_seq_newer_wraps():
    assert p.seq_newer(1, 0) and p.seq_newer(0, 65535) and not p.seq_newer(5, 5)
    assert not p.seq_newer(4, 5) and not p.seq_newer(0x8000, 0)
