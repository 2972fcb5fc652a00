"""Property-based fuzzing of the bench decoder.

An independent oracle (own bit extraction, own CRC, own counter model; the DBC is read through
cantools for the layout only) says whether each frame is a valid encoding and, if not, why. The
decoder must never raise, must agree with the oracle frame by frame, and must count every
rejection.
"""
from __future__ import annotations

from dataclasses import dataclass

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ieds_bench_bridge.can.codec import BenchCodec, DecodedFrame, Rejection
from ieds_bench_bridge.can.dbc import load_dbc

DB = load_dbc()
MESSAGES = {m.frame_id: m for m in DB.messages}
IDS = sorted(MESSAGES)
SETTINGS = settings(
    max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow]
)


def _reference_helpers():
    """The bitwise reference helpers of test_can_codec.py (one copy of the oracle's CRC)."""
    import importlib.util
    from pathlib import Path

    spec = importlib.util.spec_from_file_location(
        "_ieds_can_codec_reference", Path(__file__).with_name("test_can_codec.py"))
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


crc8_ref = _reference_helpers().crc8_ref


def bit_positions(start: int, length: int, big_endian: bool) -> list[int]:
    """Absolute bit positions (byte*8 + bit) from the LSB of the field upwards."""
    if not big_endian:
        return [start + i for i in range(length)]
    msb_first = []
    pos = start
    for _ in range(length):
        msb_first.append(pos)
        pos = pos + 15 if pos % 8 == 0 else pos - 1
    return list(reversed(msb_first))


def get_raw(data: bytes, sig) -> int:
    raw = 0
    for i, pos in enumerate(bit_positions(sig.start, sig.length, sig.byte_order == "big_endian")):
        raw |= ((data[pos // 8] >> (pos % 8)) & 1) << i
    if sig.is_signed and raw >> (sig.length - 1):
        raw -= 1 << sig.length
    return raw


def used_bits(msg) -> set[int]:
    bits: set[int] = set()
    for sig in msg.signals:
        bits.update(bit_positions(sig.start, sig.length, sig.byte_order == "big_endian"))
    return bits


USED = {fid: used_bits(m) for fid, m in MESSAGES.items()}
CODEC = BenchCodec(db=DB)


@dataclass
class Oracle:
    """What a correct decoder must answer, with its own per-id counter memory."""

    last: dict[int, int]

    def judge(self, fid: int, data: bytes, is_fd: bool) -> str:
        msg = MESSAGES.get(fid)
        if msg is None:
            return "unknown_id"
        if msg.is_fd and not is_fd:
            return "wrong_format"
        if len(data) != msg.length:
            return "wrong_length"
        if data[-1] != crc8_ref(fid.to_bytes(2, "little") + data[:-1]):
            return "bad_crc"
        for pos in range(8 * len(data)):
            if (data[pos // 8] >> (pos % 8)) & 1 and pos not in USED[fid]:
                return "reserved_bits"
        for sig in msg.signals:
            if sig.name in ("counter", "crc"):
                continue
            phys = get_raw(data, sig) * sig.scale + sig.offset
            tol = 1e-6 * sig.scale
            if not sig.minimum - tol <= phys <= sig.maximum + tol:
                return "out_of_range"
        counter = get_raw(data, msg.get_signal_by_name("counter"))
        if fid in self.last:
            delta = (counter - self.last[fid]) % 16
            if delta == 0:
                return "repeated_counter"
            if delta > 7:
                return "stale_counter"
        self.last[fid] = counter
        return "ok"


def fix_frame(fid: int, data: bytearray, zero_reserved: bool) -> bytes:
    """Make the frame pass the structural checks so deeper rules get exercised."""
    if fid in MESSAGES and len(data) == MESSAGES[fid].length:
        if zero_reserved:
            for pos in range(8 * len(data)):
                if pos not in USED[fid]:
                    data[pos // 8] &= ~(1 << (pos % 8)) & 0xFF
        data[-1] = crc8_ref(fid.to_bytes(2, "little") + bytes(data[:-1]))
    return bytes(data)


@st.composite
def frames(draw) -> tuple[int, bytes, bool]:
    fid = draw(st.one_of(st.sampled_from(IDS), st.integers(0, 0x7FF)))
    if fid in MESSAGES and draw(st.booleans()):
        length = MESSAGES[fid].length  # right length half of the time for known ids
    else:
        length = draw(st.integers(0, 64))
    data = bytearray(draw(st.binary(min_size=length, max_size=length)))
    mode = draw(st.sampled_from(["raw", "crc", "crc+reserved"]))
    if mode != "raw":
        data = bytearray(fix_frame(fid, data, zero_reserved=mode == "crc+reserved"))
    is_fd = draw(st.booleans()) or length > 8
    return fid, bytes(data), is_fd


def check_sequence(codec: BenchCodec, oracle: Oracle, seq) -> None:
    for fid, data, is_fd in seq:
        result = codec.decode(fid, data, is_fd=is_fd)  # must not raise
        want = oracle.judge(fid, data, is_fd)
        if want == "ok":
            assert isinstance(result, DecodedFrame), (hex(fid), data.hex(), result)
        else:
            assert isinstance(result, Rejection), (hex(fid), data.hex(), want, result)
            assert result.reason.value == want, (hex(fid), data.hex(), want, result)
    accepted = len(seq) - codec.stats.total_rejected
    assert codec.stats.total_accepted == accepted
    per_id = sum(sum(v.values()) for v in codec.stats.rejected_by_id.values())
    assert per_id == codec.stats.total_rejected


@SETTINGS
@given(st.lists(frames(), min_size=1, max_size=40))
def test_decoder_agrees_with_oracle_and_counts(seq) -> None:
    check_sequence(BenchCodec(db=DB), Oracle(last={}), seq)


@st.composite
def valid_values(draw, msg_name: str | None = None):
    name = msg_name or draw(st.sampled_from(sorted(CODEC.specs)))
    spec = CODEC.specs[name]
    raws = {s.name: draw(st.integers(s.raw_min, s.raw_max)) for s in spec.signals}
    values = {s.name: raws[s.name] * s.scale + s.offset for s in spec.signals}
    return name, raws, values


@SETTINGS
@given(valid_values(), st.integers(0, 15))
def test_valid_frames_round_trip(case, counter: int) -> None:
    name, raws, values = case
    codec = BenchCodec(db=DB)
    frame = codec.encode_frame(name, values, counter=counter)
    msg = DB.get_message_by_name(name)
    assert Oracle(last={}).judge(frame.arbitration_id, frame.data, frame.is_fd) == "ok"
    for sig in msg.signals:
        if sig.name in raws:
            assert get_raw(frame.data, sig) == raws[sig.name], sig.name
    decoded = codec.decode(frame.arbitration_id, frame.data, is_fd=frame.is_fd)
    assert isinstance(decoded, DecodedFrame)
    assert decoded.counter == counter
    for sig in codec.specs[name].signals:
        assert abs(decoded.signals[sig.name] - values[sig.name]) <= sig.scale / 2
    # the decoded values re-encode to the very same bytes (canonical encoding)
    again = BenchCodec(db=DB).encode_frame(name, dict(decoded.signals), counter=counter)
    assert again.data == frame.data


@SETTINGS
@given(
    st.lists(
        st.tuples(
            valid_values(),
            st.integers(0, 15),
            st.sampled_from(["keep", "flip_bit", "truncate", "classic"]),
            st.integers(0, 511),
        ),
        min_size=1,
        max_size=30,
    )
)
def test_mixed_valid_and_corrupted_sequences(items) -> None:
    """Real encodings with random counters, some corrupted: verdicts match the oracle."""
    encoder = BenchCodec(db=DB)
    seq = []
    for (name, _raws, values), counter, mutation, bit in items:
        frame = encoder.encode_frame(name, values, counter=counter)
        data = bytearray(frame.data)
        is_fd = frame.is_fd
        if mutation == "flip_bit":
            pos = bit % (8 * len(data))
            data[pos // 8] ^= 1 << (pos % 8)
        elif mutation == "truncate":
            data = data[: bit % len(data)]
        elif mutation == "classic":
            is_fd = False
        seq.append((frame.arbitration_id, bytes(data), is_fd))
    check_sequence(BenchCodec(db=DB), Oracle(last={}), seq)
