"""The compiled bit layouts (:mod:`ieds_bench_bridge.can.layout`) against independent oracles.

cantools is the oracle for every message of the shipped DBC: random raw values over each
signal's whole bit field, packed by the layout, must be the bytes cantools encodes, and the
layout must unpack cantools' bytes to the same raws. The Motorola start-bit formula is checked
against cantools for every start bit and length of an 8-byte frame, and two frames are written
out bit by bit here. The codec built on the layouts must give cantools' bytes (plus counter and
CRC) for the same physical values, and cantools' physical values back.
"""
from __future__ import annotations

import dataclasses

import cantools
import numpy as np
import pytest
from cantools.database.can import Message, Signal

from ieds_bench_bridge.can.codec import (
    BenchCodec,
    DecodedFrame,
    EncodedFrame,
    crc8_sae_j1850,
    frame_crc,
)
from ieds_bench_bridge.can.dbc import COUNTER_SIGNAL, CRC_SIGNAL, load_dbc
from ieds_bench_bridge.can.layout import FrameLayout, motorola_lsb_shift
from ieds_bench_bridge.errors import DbcError

DB = load_dbc()
MESSAGES = list(DB.messages)
DRAWS = 300  # random raw vectors per message


def _bit_range(sig: Signal) -> tuple[int, int]:
    """Raw range of a cantools signal's bit field, from cantools' own description."""
    if sig.is_signed:
        return -(2 ** (sig.length - 1)), 2 ** (sig.length - 1) - 1
    return 0, 2**sig.length - 1


def _random_raws(msg: Message, rng: np.random.Generator, n: int) -> list[dict[str, int]]:
    """``n`` raw vectors over every signal's whole bit field, the field's ends included."""
    cols: dict[str, list[int]] = {}
    for sig in msg.signals:
        lo, hi = _bit_range(sig)
        # uint64 draws cover a 32-bit signed field and an unsigned one alike
        draws = rng.integers(0, hi - lo + 1, size=n, dtype=np.uint64)
        col = [lo + int(d) for d in draws]
        col[:4] = [lo, hi, 0, min(max(-1, lo), hi)]
        cols[sig.name] = col
    return [{name: col[k] for name, col in cols.items()} for k in range(n)]


@pytest.mark.parametrize("msg", MESSAGES, ids=[m.name for m in MESSAGES])
def test_layout_packs_and_unpacks_as_cantools(msg: Message) -> None:
    layout = FrameLayout.from_message(msg)
    rng = np.random.default_rng(20240611 + msg.frame_id)
    for raws in _random_raws(msg, rng, DRAWS):
        ordered = [raws[name] for name in layout.names]
        want = msg.encode(raws, scaling=False, padding=False, strict=False)
        got = layout.pack(ordered)
        assert got == want, (raws, got.hex(), want.hex())
        assert layout.unpack(want) == ordered, raws
        back = msg.decode(got, decode_choices=False, scaling=False)
        assert [back[name] for name in layout.names] == ordered


def test_layout_order_and_masks_follow_the_dbc() -> None:
    codec = BenchCodec(db=DB)
    for msg in MESSAGES:
        layout = codec.layout(msg.name)
        spec = codec.message(msg.name)
        assert layout.names == (*(s.name for s in spec.signals), COUNTER_SIGNAL, CRC_SIGNAL)
        assert layout.length_bytes == msg.length
        # the codec's reserved-bit mask (cantools' all-ones encodings) is the layout's
        assert layout.used_mask == int.from_bytes(spec.used_mask, "little")
        for field in layout.signals:
            sig = msg.get_signal_by_name(field.name)
            assert (field.length, field.signed) == (sig.length, sig.is_signed)
            assert field.big_endian == (sig.byte_order == "big_endian")
            assert field.mask == 2**sig.length - 1
            assert (field.raw_min, field.raw_max) == _bit_range(sig)


def test_motorola_shift_formula_against_cantools_for_every_start_and_length() -> None:
    checked = 0
    for start in range(64):
        for length in range(1, 65):
            try:
                msg = Message(1, "T", 8, [Signal("s", start, length, "big_endian")])
            except Exception:  # cantools: the field leaves the frame
                with pytest.raises(DbcError):
                    motorola_lsb_shift(start, length, 8)
                continue
            lsb = msg.encode({"s": 1}, scaling=False, padding=False, strict=False)
            msb = msg.encode({"s": 2 ** (length - 1)}, scaling=False, padding=False,
                             strict=False)
            shift = motorola_lsb_shift(start, length, 8)
            assert 1 << shift == int.from_bytes(lsb, "big"), (start, length)
            assert 1 << (shift + length - 1) == int.from_bytes(msb, "big"), (start, length)
            checked += 1
    assert checked == 64 * 65 // 2  # MSB at big-endian bit p: the lengths 1..p + 1 fit


def test_motorola_frame_written_out_by_hand() -> None:
    # DYN_Command: dyn_load_torque_nm 7|16@0- = raw -3785 = 0xF137 = 1111 0001 0011 0111,
    # MSB at byte 0 bit 7 and down through byte 1 bit 0 -> bytes 0, 1 = F1 37;
    # dyn_mode 39|2@0+ = raw 2 = 10 at byte 4 bits 7, 6; dyn_enable 37|1@0+ = 1 at byte 4 bit 5
    # -> byte 4 = 1 0 1 0 0 0 0 0 = A0; counter 51|4@0+ = 9 = 1001 at byte 6 bits 3..0 -> 09.
    layout = FrameLayout.from_message(DB.get_message_by_name("DYN_Command"))
    raws = {"dyn_load_torque_nm": -3785, "dyn_speed_setpoint_radps": 0, "dyn_mode": 2,
            "dyn_enable": 1, COUNTER_SIGNAL: 9, CRC_SIGNAL: 0}
    data = bytes([0b11110001, 0b00110111, 0, 0, 0b10100000, 0, 0b00001001, 0])
    assert data.hex() == "f13700" "00a00009" "00"
    assert layout.pack([raws[n] for n in layout.names]) == data
    assert layout.unpack(data) == [raws[n] for n in layout.names]


def test_intel_signed_frame_written_out_by_hand() -> None:
    # MC_Feedback1, Intel: motor_speed_radps 0|21@1- = raw -1 = 21 ones in bits 0..20;
    # te_nm 21|16@1- = raw -2 = 1111 1111 1111 1110 (LSB first: 0, then 15 ones) in bits 21..36.
    # byte 0 = bits 0..7 = 1111 1111; byte 1 = bits 8..15 = 1111 1111;
    # byte 2 = bits 16..23: 16..20 ones (speed), 21 zero (te_nm's LSB), 22, 23 ones
    #        = (MSB first) 1 1 0 1 1 1 1 1 = DF;
    # byte 3 = bits 24..31 = 1111 1111; byte 4 = bits 32..36 ones = 0001 1111 = 1F.
    layout = FrameLayout.from_message(DB.get_message_by_name("MC_Feedback1"))
    raws = {"motor_speed_radps": -1, "te_nm": -2, "motor_angle_rad": 0, COUNTER_SIGNAL: 0,
            CRC_SIGNAL: 0}
    data = bytes([0b11111111, 0b11111111, 0b11011111, 0b11111111, 0b00011111, 0, 0, 0])
    assert layout.pack([raws[n] for n in layout.names]) == data
    assert layout.unpack(data) == [raws[n] for n in layout.names]
    # only te_nm: its sign bit (bit 36) set and nothing of the speed field
    raws["motor_speed_radps"] = 0
    assert layout.pack([raws[n] for n in layout.names]) == bytes.fromhex("0000c0ff1f000000")


_MIXED_DBC = """VERSION ""
BS_:
BU_: A
BO_ 291 Mixed: 8 A
 SG_ intel_s : 3|11@1- (1,0) [0|0] "" A
 SG_ moto_u : 23|13@0+ (1,0) [0|0] "" A
 SG_ moto_s : 45|7@0- (1,0) [0|0] "" A
 SG_ counter : 48|4@1+ (1,0) [0|15] "" A
 SG_ crc : 63|8@0+ (1,0) [0|255] "" A
"""


def test_mixed_byte_orders_in_one_message_as_cantools() -> None:
    msg = cantools.database.load_string(_MIXED_DBC, database_format="dbc").messages[0]
    layout = FrameLayout.from_message(msg)
    assert layout.names == ("intel_s", "moto_u", "moto_s", "counter", "crc")
    rng = np.random.default_rng(7)
    for raws in _random_raws(msg, rng, DRAWS):
        ordered = [raws[name] for name in layout.names]
        want = msg.encode(raws, scaling=False, padding=False, strict=False)
        assert layout.pack(ordered) == want
        assert layout.unpack(want) == ordered


_MUX_DBC = """VERSION ""
BS_:
BU_: A
BO_ 2566914305 Paged: 8 A
 SG_ page M : 0|4@1+ (1,0) [0|0] "" A
 SG_ state m0 : 4|4@1+ (1,0) [0|0] "" A
 SG_ flags m0 : 15|11@0+ (1,0) [0|0] "" A
 SG_ volts m1 : 8|16@1+ (0.05,0) [0|0] "V" A
 SG_ temp m1 : 24|8@1- (1,-40) [0|0] "degC" A
 SG_ ratio m2 : 8|32@1- (1,0) [0|0] "" A
 SG_ counter : 48|4@1+ (1,0) [0|15] "" A
 SG_ crc : 63|8@0+ (1,0) [0|255] "" A
SIG_VALTYPE_ 2566914305 ratio : 1;
"""


def test_multiplexed_and_float_fields_land_where_cantools_puts_them() -> None:
    """Pages of a multiplexed message share bits (0, 1 and 2 overlap in bytes 1..4), a float
    page carries IEEE bits, the id is a 29-bit one: each page's raws pack to cantools'
    encoding of that page and unpack back."""
    import struct

    msg = cantools.database.load_string(_MUX_DBC, database_format="dbc").messages[0]
    assert msg.is_extended_frame
    layout = FrameLayout.from_message(msg)
    assert set(layout.names) == {"page", "state", "flags", "volts", "temp", "ratio", "counter",
                                 "crc"} and layout.names[-2:] == ("counter", "crc")
    pages = {0: ("state", "flags"), 1: ("volts", "temp"), 2: ("ratio",)}
    rng = np.random.default_rng(11)
    for _ in range(DRAWS):
        page = int(rng.integers(0, 3))
        raws = dict.fromkeys(layout.names, 0)
        raws["page"] = page
        raws["counter"] = int(rng.integers(0, 16))
        values = {"page": page, "counter": raws["counter"], "crc": 0}
        for name in pages[page]:
            sig = msg.get_signal_by_name(name)
            if sig.is_float:
                x = float(np.float32(rng.normal(0.0, 1e3)))
                raws[name] = int.from_bytes(struct.pack("<f", x), "little")
                values[name] = x
            else:
                lo = -(1 << (sig.length - 1)) if sig.is_signed else 0
                hi = (1 << (sig.length - 1)) - 1 if sig.is_signed else (1 << sig.length) - 1
                raws[name] = values[name] = int(rng.integers(lo, hi + 1))
        want = msg.encode(values, scaling=False, padding=False, strict=False)
        got = layout.pack([raws[n] for n in layout.names])
        assert got == want, (page, values)
        back = dict(zip(layout.names, layout.unpack(got), strict=True))
        for name in ("page", "counter", *(n for n in pages[page] if n != "ratio")):
            assert back[name] == raws[name]


def test_fields_of_one_page_may_not_overlap() -> None:
    text = _MUX_DBC.replace(" SG_ temp m1 : 24|8@1-", " SG_ temp m1 : 20|8@1-")
    msg = cantools.database.load_string(text, database_format="dbc", strict=False).messages[0]
    with pytest.raises(DbcError, match="signal temp overlaps volts"):
        FrameLayout.from_message(msg)


def test_pack_and_unpack_check_their_sizes() -> None:
    layout = FrameLayout.from_message(DB.get_message_by_name("MC_Command"))
    with pytest.raises(ValueError, match="4 raw values for 5 signals"):
        layout.pack([0, 0, 0, 0])
    with pytest.raises(ValueError, match="7 bytes, expected 8"):
        layout.unpack(bytes(7))


# ---- the codec on the layouts against cantools ------------------------------------------------


def _crc_filled(frame_id: int, data: bytes) -> bytes:
    return data[:-1] + bytes([crc8_sae_j1850(frame_id.to_bytes(2, "little") + data[:-1])])


def _random_physical(codec: BenchCodec, name: str, rng: np.random.Generator) -> dict:
    """Physical values inside each signal's range: raw steps, off-step floats and the ends."""
    values: dict = {}
    for sig in codec.message(name).signals:
        kind = rng.integers(0, 4)
        if kind == 0:
            values[sig.name] = sig.minimum
        elif kind == 1:
            values[sig.name] = sig.maximum
        elif kind == 2:
            values[sig.name] = int(rng.integers(sig.raw_min, sig.raw_max + 1)) * sig.scale \
                + sig.offset
        else:
            values[sig.name] = float(rng.uniform(sig.minimum, sig.maximum))
        if sig.choices and kind == 2:       # enum labels as cantools takes them
            label = dict(sig.choices).get(round((values[sig.name] - sig.offset) / sig.scale))
            values[sig.name] = label if label is not None else values[sig.name]
        elif sig.length_bits == 1 and kind == 3:
            values[sig.name] = bool(round(values[sig.name]))
    return values


@pytest.mark.parametrize("msg", MESSAGES, ids=[m.name for m in MESSAGES])
def test_codec_bytes_are_cantools_bytes_for_the_same_physical_values(msg: Message) -> None:
    codec = BenchCodec(db=DB)
    rng = np.random.default_rng(99 + msg.frame_id)
    for k in range(DRAWS):
        values = _random_physical(codec, msg.name, rng)
        counter = k % 16
        frame = codec.encode_frame(msg.name, values, clamp=True, counter=counter)
        assert frame.clamped == ()
        strict = msg.encode({**values, COUNTER_SIGNAL: counter, CRC_SIGNAL: 0},
                            scaling=True, padding=False, strict=True)
        assert frame.data == _crc_filled(msg.frame_id, strict), values
        assert frame.data == codec.encode_frame(msg.name, values, counter=counter).data
        # the physical values the frame reports are cantools' decoded values, types included
        want = msg.decode(frame.data, decode_choices=False, scaling=True)
        got = dict(frame.signals)
        assert got.keys() == {s.name for s in codec.message(msg.name).signals}
        for name, value in got.items():
            assert type(value) is type(want[name]), name
        # the same expression (raw * scale + offset) on both sides: bit-exact
        np.testing.assert_allclose([got[n] for n in got], [want[n] for n in got],
                                   rtol=0.0, atol=0.0)


@pytest.mark.parametrize("msg", MESSAGES, ids=[m.name for m in MESSAGES])
def test_codec_decodes_cantools_frames_to_cantools_values(msg: Message) -> None:
    codec = BenchCodec(db=DB)
    spec = codec.message(msg.name)
    rng = np.random.default_rng(7 + msg.frame_id)
    for k in range(DRAWS):
        raws = {s.name: int(rng.integers(s.raw_min, s.raw_max + 1)) for s in spec.signals}
        raws[COUNTER_SIGNAL] = k % 16
        raws[CRC_SIGNAL] = 0
        data = _crc_filled(msg.frame_id, msg.encode(raws, scaling=False, strict=False))
        codec.reset()
        frame = codec.decode(msg.frame_id, data, is_fd=spec.is_fd)
        assert isinstance(frame, DecodedFrame), frame
        assert frame.counter == k % 16
        want = msg.decode(data, decode_choices=False, scaling=True)
        got = dict(frame.signals)
        assert list(got) == [s.name for s in spec.signals]
        for name, value in got.items():
            assert type(value) is type(want[name]), name
        np.testing.assert_allclose([got[n] for n in got], [want[n] for n in got],
                                   rtol=0.0, atol=0.0)   # bit-exact, as above


def test_codec_raw_bounds_are_encodable_by_cantools_strict() -> None:
    # the former codec let cantools re-check the range (strict): its ends must pass that check
    codec = BenchCodec(db=DB)
    for msg in MESSAGES:
        spec = codec.message(msg.name)
        for end in ("minimum", "maximum"):
            values = {s.name: getattr(s, end) for s in spec.signals}
            strict = msg.encode({**values, COUNTER_SIGNAL: 15, CRC_SIGNAL: 0}, strict=True)
            data = codec.encode_frame(msg.name, values, counter=15).data
            assert data == _crc_filled(msg.frame_id, strict), (msg.name, end)


def test_frame_crc_from_the_id_state_is_the_reference_crc() -> None:
    rng = np.random.default_rng(3)
    for _ in range(300):
        fid = int(rng.integers(0, 0x800))
        payload = bytes(rng.integers(0, 256, size=int(rng.integers(1, 65)), dtype=np.uint8))
        want = crc8_sae_j1850(fid.to_bytes(2, "little") + payload[:-1])
        assert frame_crc(fid, payload) == want
        assert frame_crc(fid, bytearray(payload)) == want


def test_fast_frame_records_equal_the_dataclass_constructors() -> None:
    codec = BenchCodec(db=DB)
    values = {"torque_ref_nm": 1.5, "enable": 1, "estop": 0}
    enc = codec.encode_frame("MC_Command", values, clamp=True)
    dec = codec.decode(enc.arbitration_id, enc.data)
    assert isinstance(dec, DecodedFrame)
    for frame, cls in ((enc, EncodedFrame), (dec, DecodedFrame)):
        names = [f.name for f in dataclasses.fields(cls)]
        assert list(vars(frame)) == names          # every field set, nothing else
        assert frame == cls(**vars(frame))
        assert repr(frame) == repr(cls(**vars(frame)))
        with pytest.raises(dataclasses.FrozenInstanceError):
            frame.name = "x"  # type: ignore[misc]
