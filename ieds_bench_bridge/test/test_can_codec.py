"""Golden frames and protection rules of the bench codec.

The expected bytes are built here by plain bit arithmetic (Intel: LSB-first from the start bit;
Motorola: MSB at the start bit, sawtooth numbering) and a bitwise CRC-8/SAE-J1850, from raw values
written down by hand; the codec is never used to produce an expected value.
"""
from __future__ import annotations

import math
import random
from pathlib import Path

import pytest

from ieds_bench_bridge.can.codec import (
    BenchCodec,
    DecodedFrame,
    Rejection,
    RejectReason,
    crc8_sae_j1850,
    frame_crc,
)
from ieds_bench_bridge.can.dbc import DEFAULT_DBC_PATH, load_dbc
from ieds_bench_bridge.errors import CanCodecError, DbcError, FrameRejected

LE, BE = "le", "be"
TWO_PI = 2.0 * math.pi


# ---- independent reference helpers ------------------------------------------------------------


def crc8_ref(data: bytes) -> int:
    """Bitwise CRC-8/SAE-J1850: poly 0x1D, init 0xFF, xorout 0xFF."""
    crc = 0xFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


def put_bits(buf: bytearray, start: int, length: int, raw: int, order: str) -> None:
    """OR ``raw`` (two's complement, ``length`` bits) into ``buf``."""
    raw &= (1 << length) - 1
    if order == LE:
        for i in range(length):
            pos = start + i
            if raw >> i & 1:
                buf[pos // 8] |= 1 << (pos % 8)
        return
    pos = start
    for i in range(length - 1, -1, -1):
        if raw >> i & 1:
            buf[pos // 8] |= 1 << (pos % 8)
        pos = pos + 15 if pos % 8 == 0 else pos - 1


def golden_bytes(frame_id: int, length: int, fields: list[tuple[int, int, int, str]]) -> bytes:
    buf = bytearray(length)
    for start, nbits, raw, order in fields:
        put_bits(buf, start, nbits, raw, order)
    buf[-1] = crc8_ref(frame_id.to_bytes(2, "little") + bytes(buf[:-1]))
    return bytes(buf)


# ---- golden cases: (message, id, length, physical values, counter, fields with raw values) ----

ANGLE15 = TWO_PI / 32768
ANGLE16 = TWO_PI / 65536

_FD_VALUES: dict[str, float] = {}
_FD_FIELDS: list[tuple[int, int, int, str]] = []
for _k in range(10):
    for _j, (_ph, _raw) in enumerate(
        (("a", 1000 * _k - 4500), ("b", 7 - 500 * _k), ("c", 3 * _k - 30000))
    ):
        _FD_VALUES[f"i_{_ph}_{_k}_a"] = _raw * 0.02
        _FD_FIELDS.append((48 * _k + 16 * _j, 16, _raw, LE))
_FD_VALUES["sample_period_us"] = 100
_FD_FIELDS += [(480, 8, 100, LE), (488, 4, 5, LE)]

GOLDEN = [
    (
        "HOST_Heartbeat", 0x090, 8, {"host_state": 1, "host_estop": 0}, 2,
        [(0, 3, 1, LE), (3, 1, 0, LE), (48, 4, 2, LE)],
    ),
    (
        "MC_Command", 0x0A0, 8, {"torque_ref_nm": -12.34, "enable": 1, "estop": 0}, 0,
        [(0, 16, -1234, LE), (16, 1, 1, LE), (17, 1, 0, LE), (48, 4, 0, LE)],
    ),
    (
        "MC_HarmonicVoltage", 0x0A1, 8,
        {"u_d5_v": 1.5, "u_q5_v": -2.025, "u_d7_v": 99.975, "u_q7_v": -100.0}, 15,
        [(0, 13, 60, LE), (13, 13, -81, LE), (26, 13, 3999, LE), (39, 13, -4000, LE),
         (52, 4, 15, LE)],
    ),
    (
        "DYN_Command", 0x0B0, 8,
        {"dyn_load_torque_nm": -378.5, "dyn_speed_setpoint_radps": 31.42, "dyn_mode": 1,
         "dyn_enable": 1}, 7,
        [(7, 16, -3785, BE), (23, 16, 3142, BE), (39, 2, 1, BE), (37, 1, 1, BE),
         (51, 4, 7, BE), ],
    ),
    (
        "MC_Feedback1", 0x120, 8,
        {"motor_speed_radps": 314.158, "te_nm": -40.25, "motor_angle_rad": 1.0}, 9,
        [(0, 21, 157079, LE), (21, 16, -4025, LE), (37, 15, 5215, LE), (52, 4, 9, LE)],
    ),
    (
        "MC_CurrentDQ", 0x121, 8, {"i_d_a": -123.46, "i_q_a": 250.5, "theta_e_rad": 3.0}, 1,
        [(0, 16, -6173, LE), (16, 16, 12525, LE), (32, 16, 31291, LE), (48, 4, 1, LE)],
    ),
    (
        "MC_HarmonicCurrent", 0x122, 8,
        {"i_d5_a": -0.5, "i_q5_a": 8.3, "i_d7_a": -1.7, "i_q7_a": 0.0125}, 12,
        [(0, 13, -40, LE), (13, 13, 664, LE), (26, 13, -136, LE), (39, 13, 1, LE),
         (52, 4, 12, LE)],
    ),
    (
        "MC_PhaseCurrent", 0x123, 8, {"i_a_a": 399.98, "i_b_a": -200.0, "i_c_a": -199.98}, 3,
        [(0, 16, 19999, LE), (16, 16, -10000, LE), (32, 16, -9999, LE), (48, 4, 3, LE)],
    ),
    ("MC_PhaseCurrentFD", 0x124, 64, _FD_VALUES, 5, _FD_FIELDS),
    (
        "MC_Status", 0x12F, 8,
        {"mc_state": 3, "mc_armed": 1, "fault_overcurrent": 0, "fault_overvoltage": 1,
         "fault_undervoltage": 0, "fault_overtemp": 0, "fault_overspeed": 1,
         "fault_position_sensor": 0, "fault_cmd_timeout": 0, "fault_cmd_crc": 1,
         "dc_bus_voltage_v": 650.3, "inverter_temp_c": 55}, 4,
        [(0, 4, 3, LE), (4, 1, 1, LE), (9, 1, 1, LE), (12, 1, 1, LE), (15, 1, 1, LE),
         (16, 16, 6503, LE), (32, 8, 95, LE), (48, 4, 4, LE)],
    ),
    (
        "DYN_Feedback", 0x130, 8,
        {"dyn_shaft_torque_nm": -379.6, "wheel_speed_radps": 36.954, "wheel_angle_rad": 5.0},
        10,
        [(7, 16, -3796, BE), (23, 24, 1478160, BE), (47, 12, 3259, BE), (51, 4, 10, BE)],
    ),
    (
        "DYN_VehicleSim", 0x131, 8,
        {"vehicle_speed_radps": -12.5, "vehicle_angle_rad": 1.0}, 9,
        [(7, 32, -125000000, BE), (39, 12, 652, BE), (51, 4, 9, BE)],
    ),
    (
        "DYN_Status", 0x13F, 8,
        {"dyn_state": 2, "dyn_fault_overspeed": 0, "dyn_fault_overtorque": 1,
         "dyn_fault_cmd_timeout": 0, "dyn_fault_drive": 0, "dyn_road_load_nm": 40.5}, 6,
        [(7, 4, 2, BE), (2, 1, 1, BE), (15, 16, 405, BE), (51, 4, 6, BE)],
    ),
]


@pytest.fixture()
def codec() -> BenchCodec:
    return BenchCodec()


def _angle_diff(a: float, b: float) -> float:
    d = (a - b) % TWO_PI
    return min(d, TWO_PI - d)


def test_golden_cases_cover_every_dbc_message() -> None:
    db = load_dbc()
    assert sorted(m.name for m in db.messages) == sorted(g[0] for g in GOLDEN)


def test_reference_crc_check_value() -> None:
    assert crc8_ref(b"123456789") == 0x4B
    assert crc8_sae_j1850(b"123456789") == 0x4B
    rng = random.Random(5)
    for _ in range(200):
        data = bytes(rng.randrange(256) for _ in range(rng.randrange(0, 66)))
        assert crc8_sae_j1850(data) == crc8_ref(data)


def test_literal_frames_computed_once_by_hand() -> None:
    # MC_Command, torque 12.34 N.m (raw 1234 = 0x04D2, Intel), enable=1, counter 0.
    payload = bytes.fromhex("d2040100000000")
    crc = crc8_ref(bytes([0xA0, 0x00]) + payload)
    assert crc == 0xA3
    fid, data = BenchCodec().encode(
        "MC_Command", {"torque_ref_nm": 12.34, "enable": 1, "estop": 0}
    )
    assert (fid, data) == (0x0A0, payload + b"\xa3")
    # DYN_Feedback (Motorola): -1 N.m -> raw -10 = 0xFFF6 in bytes 0-1 (MSB first);
    # wheel speed raw 1 (25 urad/s) -> its LSB is byte 4 bit 0 (0x01); wheel angle raw 1
    # (2 pi / 4096) -> its LSB is byte 6 bit 4 (0x10); counter 15 -> byte 6 low nibble.
    fid, data = BenchCodec().encode(
        "DYN_Feedback",
        {"dyn_shaft_torque_nm": -1.0, "wheel_speed_radps": 2.5e-5,
         "wheel_angle_rad": TWO_PI / 4096},
        counter=15,
    )
    assert data[:7] == bytes.fromhex("fff6000001001f")
    assert data[7] == crc8_ref(bytes([0x30, 0x01]) + data[:7])


@pytest.mark.parametrize("case", GOLDEN, ids=[g[0] for g in GOLDEN])
def test_golden_frame(case, codec: BenchCodec) -> None:
    name, frame_id, length, values, counter, fields = case
    expected = golden_bytes(frame_id, length, fields)
    frame = codec.encode_frame(name, values, counter=counter)
    assert frame.arbitration_id == frame_id
    assert frame.data.hex() == expected.hex()
    assert frame.is_fd == (length > 8)
    decoded = codec.decode(frame_id, expected, is_fd=frame.is_fd)
    assert isinstance(decoded, DecodedFrame), decoded
    assert decoded.name == name and decoded.counter == counter
    spec = codec.message(name)
    for sig in spec.signals:
        got, want = decoded.signals[sig.name], values[sig.name]
        err = _angle_diff(got, want) if sig.wraps else abs(got - want)
        assert err <= sig.resolution, (sig.name, got, want)


def test_big_endian_and_signed_signals_are_covered(codec: BenchCodec) -> None:
    sigs = [s for spec in codec.specs.values() for s in spec.signals]
    assert any(s.big_endian and s.is_signed for s in sigs)
    assert any(not s.big_endian and s.is_signed for s in sigs)
    # a Motorola field that crosses bytes without byte alignment (byte 5 + high nibble of 6)
    wheel = codec.message("DYN_Feedback").signal("wheel_angle_rad")
    assert wheel.big_endian and wheel.length_bits == 12


def test_auto_counter_increments_mod_16(codec: BenchCodec) -> None:
    vals = {"torque_ref_nm": 0.0, "enable": 0, "estop": 0}
    counters = [codec.encode_frame("MC_Command", vals).counter for _ in range(20)]
    assert counters == [i % 16 for i in range(20)]
    # each message has its own counter
    assert codec.encode_frame("HOST_Heartbeat", {"host_state": 0, "host_estop": 0}).counter == 0
    # a forced counter does not advance the message's own counter
    assert codec.encode_frame("MC_Command", vals, counter=9).counter == 9
    assert codec.encode_frame("MC_Command", vals).counter == 4


def test_enum_labels_and_bools_encode(codec: BenchCodec) -> None:
    f = codec.encode_frame(
        "DYN_Command",
        {"dyn_load_torque_nm": 0.0, "dyn_speed_setpoint_radps": 0.0, "dyn_mode": "SPEED",
         "dyn_enable": True},
    )
    assert f.signals["dyn_mode"] == 2 and f.signals["dyn_enable"] == 1
    with pytest.raises(CanCodecError, match=r"DYN_Command\.dyn_mode: 'FAST' is not one of"):
        codec.encode(
            "DYN_Command",
            {"dyn_load_torque_nm": 0.0, "dyn_speed_setpoint_radps": 0.0, "dyn_mode": "FAST",
             "dyn_enable": 1},
        )


@pytest.mark.parametrize(
    ("value", "pattern"),
    [
        (float("nan"), r"MC_Command\.torque_ref_nm: value nan is not finite"),
        (float("inf"), r"MC_Command\.torque_ref_nm: value inf is not finite"),
        (180.01, r"MC_Command\.torque_ref_nm: value 180\.01 Nm outside \[-180, 180\]"),
        (-250.0, r"MC_Command\.torque_ref_nm: value -250 Nm outside \[-180, 180\]"),
        ("x", r"MC_Command\.torque_ref_nm: 'x' is not one of no labels"),
        (None, r"MC_Command\.torque_ref_nm: value None is not a number"),
    ],
)
def test_encode_refuses_bad_values(value, pattern: str, codec: BenchCodec) -> None:
    with pytest.raises(CanCodecError, match=pattern):
        codec.encode("MC_Command", {"torque_ref_nm": value, "enable": 1, "estop": 0})
    assert codec.stats.encoded == {}


def test_encode_refuses_unknown_missing_and_counter(codec: BenchCodec) -> None:
    with pytest.raises(CanCodecError, match="unknown message 'MC_Nope'"):
        codec.encode("MC_Nope", {})
    with pytest.raises(CanCodecError, match=r"MC_Command: unknown signal\(s\) counter"):
        codec.encode("MC_Command", {"torque_ref_nm": 0, "enable": 0, "estop": 0, "counter": 1})
    with pytest.raises(CanCodecError, match=r"MC_Command: missing signal\(s\) estop"):
        codec.encode("MC_Command", {"torque_ref_nm": 0, "enable": 0})
    with pytest.raises(CanCodecError, match="counter must be 0..15, got 16"):
        codec.encode("MC_Command", {"torque_ref_nm": 0, "enable": 0, "estop": 0}, counter=16)


def test_clamp_mode_reports_what_it_clamped(codec: BenchCodec) -> None:
    f = codec.encode_frame(
        "MC_HarmonicVoltage",
        {"u_d5_v": 150.0, "u_q5_v": -120.0, "u_d7_v": 1.0, "u_q7_v": 0.0},
        clamp=True,
    )
    assert [(c.signal, c.requested, c.applied) for c in f.clamped] == [
        ("u_d5_v", 150.0, 100.0),
        ("u_q5_v", -120.0, -100.0),
    ]
    assert f.signals["u_d5_v"] == 100.0 and f.signals["u_d7_v"] == 1.0
    assert codec.stats.clamped == {"MC_HarmonicVoltage.u_d5_v": 1, "MC_HarmonicVoltage.u_q5_v": 1}
    decoded = codec.decode(f.arbitration_id, f.data)
    assert isinstance(decoded, DecodedFrame) and decoded["u_d5_v"] == 100.0
    with pytest.raises(CanCodecError, match="not finite"):
        codec.encode(
            "MC_HarmonicVoltage",
            {"u_d5_v": float("nan"), "u_q5_v": 0, "u_d7_v": 0, "u_q7_v": 0},
            clamp=True,
        )


@pytest.mark.parametrize(
    ("angle", "raw"),
    [(TWO_PI + 0.5, round(0.5 / ANGLE15)), (-0.5, round((TWO_PI - 0.5) / ANGLE15)),
     (TWO_PI - ANGLE15 / 4, 0), (0.0, 0), (100 * TWO_PI + 1.0, 5215)],
)
def test_angles_wrap_instead_of_failing(angle: float, raw: int, codec: BenchCodec) -> None:
    vals = {"motor_speed_radps": 0.0, "te_nm": 0.0, "motor_angle_rad": angle}
    data = codec.encode_frame("MC_Feedback1", vals, counter=0).data
    assert data == golden_bytes(0x120, 8, [(37, 15, raw, LE)])


# ---- decode rejections --------------------------------------------------------------------


def _status_frame(state: int, counter: int) -> bytes:
    return golden_bytes(0x12F, 8, [(0, 4, state, LE), (48, 4, counter, LE)])


def _cmd_frame(counter: int, raw_torque: int = 0) -> bytes:
    return golden_bytes(0x0A0, 8, [(0, 16, raw_torque, LE), (48, 4, counter, LE)])


def test_decode_rejects_and_counts_each_reason(codec: BenchCodec) -> None:
    good = _cmd_frame(0, 500)
    bad_crc = good[:-1] + bytes([good[-1] ^ 0x01])
    reserved = bytearray(good)
    reserved[4] |= 0x10
    reserved[-1] = crc8_ref(b"\xa0\x00" + bytes(reserved[:-1]))
    cases = [
        (0x7FF, good, False, RejectReason.UNKNOWN_ID),
        (0x0A0, good[:7], False, RejectReason.WRONG_LENGTH),
        (0x0A0, good + b"\x00", False, RejectReason.WRONG_LENGTH),
        (0x0A0, b"", False, RejectReason.WRONG_LENGTH),
        (0x0A0, bad_crc, False, RejectReason.BAD_CRC),
        (0x0A0, bytes(reserved), False, RejectReason.RESERVED_BITS),
        (0x0A0, _cmd_frame(0, 18001), False, RejectReason.OUT_OF_RANGE),
        (0x12F, _status_frame(7, 0), False, RejectReason.OUT_OF_RANGE),
        (0x124, bytes(64), False, RejectReason.WRONG_FORMAT),
    ]
    for fid, data, is_fd, reason in cases:
        result = codec.decode(fid, data, is_fd=is_fd)
        assert isinstance(result, Rejection) and result.reason is reason, (reason, result)
    assert codec.stats.total_accepted == 0
    assert codec.stats.rejected[RejectReason.WRONG_LENGTH] == 3
    assert codec.stats.rejected[RejectReason.OUT_OF_RANGE] == 2
    assert codec.stats.rejected_by_id[0x0A0][RejectReason.BAD_CRC] == 1
    assert codec.stats.rejected_by_id[0x12F] == {RejectReason.OUT_OF_RANGE: 1}
    assert codec.stats.total_rejected == len(cases)
    # the first good frame is still accepted: rejections did not touch the counter state
    assert isinstance(codec.decode(0x0A0, good), DecodedFrame)


def test_rejection_details_name_message_signal_and_value(codec: BenchCodec) -> None:
    r = codec.decode(0x0A0, _cmd_frame(0, -20000))
    assert isinstance(r, Rejection)
    assert r.detail == "MC_Command.torque_ref_nm: -200 Nm outside [-180, 180]"
    r = codec.decode(0x0A0, _cmd_frame(0)[:5])
    assert r.detail == "MC_Command: 5 bytes, expected 8"
    with pytest.raises(FrameRejected, match="frame 0x12F rejected: out_of_range: MC_Status"):
        codec.decode_strict(0x12F, _status_frame(9, 0))


def test_counter_rules(codec: BenchCodec) -> None:
    def verdict(counter: int) -> str:
        r = codec.decode(0x0A0, _cmd_frame(counter))
        return "ok" if isinstance(r, DecodedFrame) else r.reason.value

    assert verdict(5) == "ok"  # first frame after start: any counter
    assert verdict(5) == "repeated_counter"
    assert verdict(6) == "ok"
    assert verdict(4) == "stale_counter"  # went backwards
    assert verdict(13) == "ok"  # jump of 7: accepted, 6 frames lost
    assert codec.stats.lost_frames[0x0A0] == 6
    assert verdict(5) == "stale_counter"  # jump of 8 = backwards
    assert verdict(14) == "ok"
    assert verdict(0) == "ok"  # wraps 14 -> 0: one lost
    assert codec.stats.lost_frames[0x0A0] == 7
    codec.reset(0x0A0)
    assert verdict(0) == "ok"  # first frame after reset accepted, even a repeat
    codec.reset()
    assert verdict(0) == "ok"


def test_counter_state_is_per_id(codec: BenchCodec) -> None:
    assert isinstance(codec.decode(0x0A0, _cmd_frame(3)), DecodedFrame)
    assert isinstance(codec.decode(0x12F, _status_frame(1, 3)), DecodedFrame)
    assert isinstance(codec.decode(0x0A0, _cmd_frame(4)), DecodedFrame)
    assert codec.decode(0x12F, _status_frame(1, 3)).reason is RejectReason.REPEATED_COUNTER


def test_rejected_frames_do_not_move_the_counter(codec: BenchCodec) -> None:
    assert isinstance(codec.decode(0x0A0, _cmd_frame(3)), DecodedFrame)
    bad = _cmd_frame(4)
    assert codec.decode(0x0A0, bad[:-1] + b"\x00").reason is RejectReason.BAD_CRC
    assert codec.decode(0x0A0, _cmd_frame(4, 30000)).reason is RejectReason.OUT_OF_RANGE
    ok = codec.decode(0x0A0, bad)
    assert isinstance(ok, DecodedFrame) and ok.lost_frames == 0


def test_extended_id_is_unknown_even_if_the_number_matches(codec: BenchCodec) -> None:
    r = codec.decode(0x0A0, _cmd_frame(1), is_extended_id=True)
    assert r.reason is RejectReason.UNKNOWN_ID and r.detail == "29-bit id 0xA0 not in the DBC"


def test_classic_message_accepted_in_fd_frame(codec: BenchCodec) -> None:
    # raw torque -1234 at 0.01 N·m/bit (the DBC's scale, little-endian signed): -12.34 N·m
    fd = codec.decode(0x0A0, _cmd_frame(1, -1234 & 0xFFFF), is_fd=True)
    assert isinstance(fd, DecodedFrame), fd
    assert fd.name == "MC_Command" and fd.counter == 1 and fd.lost_frames == 0
    assert fd["torque_ref_nm"] == pytest.approx(-12.34, abs=1e-9)
    classic = BenchCodec().decode(0x0A0, _cmd_frame(1, -1234 & 0xFFFF))
    assert dict(fd.signals) == dict(classic.signals)        # the FD flag changes nothing


def test_decode_never_raises_on_garbage_types(codec: BenchCodec) -> None:
    assert codec.decode(None, None).reason is RejectReason.UNDECODABLE  # type: ignore[arg-type]
    assert codec.decode(0x0A0, "text").reason is RejectReason.UNDECODABLE  # type: ignore[arg-type]


def test_max_counter_delta_validated() -> None:
    with pytest.raises(CanCodecError, match="max_counter_delta must be in 1..14, got 0"):
        BenchCodec(max_counter_delta=0)
    strict = BenchCodec(max_counter_delta=1)
    assert isinstance(strict.decode(0x0A0, _cmd_frame(1)), DecodedFrame)
    assert strict.decode(0x0A0, _cmd_frame(3)).reason is RejectReason.STALE_COUNTER


def test_frame_crc_covers_the_id(codec: BenchCodec) -> None:
    frame = _cmd_frame(1)
    assert frame_crc(0x0A0, frame) == frame[-1]
    assert frame_crc(0x0A1, frame) != frame[-1]


def test_stats_as_dict_is_plain(codec: BenchCodec) -> None:
    codec.decode(0x0A0, _cmd_frame(1))
    codec.decode(0x0A0, _cmd_frame(1))
    d = codec.stats.as_dict()
    assert d["accepted"] == {"0x0A0": 1}
    assert d["rejected"] == {"repeated_counter": 1}
    assert d["total_rejected"] == 1


# ---- DBC rules ---------------------------------------------------------------------------------


def test_missing_dbc_named() -> None:
    with pytest.raises(DbcError, match="nope.dbc does not exist"):
        load_dbc("/nonexistent/nope.dbc")


def test_dbc_without_crc_in_last_byte_refused(tmp_path: Path) -> None:
    text = DEFAULT_DBC_PATH.read_text()
    bad = text.replace(
        " SG_ crc : 56|8@1+ (1,0) [0|255] \"\" MC\n\nBO_ 161",
        " SG_ crc : 40|8@1+ (1,0) [0|255] \"\" MC\n\nBO_ 161",
        1,
    )
    assert bad != text
    path = tmp_path / "bad.dbc"
    path.write_text(bad)
    with pytest.raises(DbcError, match=r"MC_Command: the 'crc' signal must fill the last byte"):
        load_dbc(path)


def test_dbc_without_counter_refused(tmp_path: Path) -> None:
    text = DEFAULT_DBC_PATH.read_text()
    bad = text.replace(' SG_ counter : 48|4@1+ (1,0) [0|15] "" MC,DYN\n', "", 1)
    assert bad != text
    path = tmp_path / "bad.dbc"
    path.write_text(bad)
    with pytest.raises(DbcError, match="HOST_Heartbeat: needs an unsigned 4-bit 'counter'"):
        load_dbc(path)


def test_overlapping_signals_refused_by_cantools_strict(tmp_path: Path) -> None:
    text = DEFAULT_DBC_PATH.read_text()
    bad = text.replace(" SG_ enable : 16|1@1+", " SG_ enable : 15|1@1+", 1)
    path = tmp_path / "bad.dbc"
    path.write_text(bad)
    with pytest.raises(DbcError, match="cannot be loaded"):
        load_dbc(path)
