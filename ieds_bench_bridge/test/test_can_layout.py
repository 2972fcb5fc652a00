"""The compiled bit layouts (:mod:`ieds_bench_bridge.can.layout`) against independent oracles.

cantools is the oracle for every message of the shipped DBC: random raw values over each
signal's whole bit field, packed by the layout, must be the bytes cantools encodes, and the
layout must unpack cantools' bytes to the same raws. The Motorola start-bit formula is checked
against cantools for every start bit and length of an 8-byte frame, and two frames are written
out bit by bit here.
"""
from __future__ import annotations

import cantools
import numpy as np
import pytest
from cantools.database.can import Message, Signal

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


def test_multiplexed_message_refused() -> None:
    text = _MIXED_DBC.replace(" SG_ moto_u : 23|13@0+", " SG_ moto_u M : 23|13@0+")
    msg = cantools.database.load_string(text, database_format="dbc").messages[0]
    with pytest.raises(DbcError, match="multiplexed signals are not used"):
        FrameLayout.from_message(msg)


def test_pack_and_unpack_check_their_sizes() -> None:
    layout = FrameLayout.from_message(DB.get_message_by_name("MC_Command"))
    with pytest.raises(ValueError, match="4 raw values for 5 signals"):
        layout.pack([0, 0, 0, 0])
    with pytest.raises(ValueError, match="7 bytes, expected 8"):
        layout.unpack(bytes(7))
