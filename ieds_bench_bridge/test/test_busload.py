"""Bus-load calculator against hand-computed frame lengths and loads."""
from __future__ import annotations

import pytest

from ieds_bench_bridge.can.busload import (
    check_bus_load,
    classic_frame_bits,
    compute_bus_load,
    fd_frame_bits,
)
from ieds_bench_bridge.can.dbc import load_dbc, message_specs
from ieds_bench_bridge.errors import BusLoadError

SPECS = message_specs(load_dbc())

LOOP_1KHZ = {
    "MC_Command": 1e-3, "MC_HarmonicVoltage": 1e-3, "MC_Feedback1": 1e-3, "MC_CurrentDQ": 1e-3,
    "MC_HarmonicCurrent": 1e-3, "DYN_Feedback": 1e-3, "DYN_Command": 10e-3,
    "HOST_Heartbeat": 100e-3, "MC_Status": 10e-3, "DYN_Status": 10e-3,
}


def test_classic_frame_bits_by_hand() -> None:
    # 11-bit id, 8 bytes: 47 overhead + 64 data + floor((34 + 64 - 1) / 4) = 24 stuff bits = 135
    assert classic_frame_bits(8) == 135
    # 0 bytes: 47 + floor(33 / 4) = 55
    assert classic_frame_bits(0) == 55
    # 29-bit id, 8 bytes: 67 + 64 + floor((54 + 64 - 1) / 4) = 29 -> 160
    assert classic_frame_bits(8, extended=True) == 160
    with pytest.raises(BusLoadError, match="9 bytes do not fit a classic CAN frame"):
        classic_frame_bits(9)


def test_fd_frame_bits_by_hand() -> None:
    # nominal: 17 arbitration bits (SOF..BRS) + floor(16/4) = 4 stuff bits + 13 tail bits = 34
    # data, 8 bytes: 5 (ESI, DLC) + 64 + (floor((17+5+64-1)/4) - 4 = 17) + 4 + 17 + 6 = 113
    assert fd_frame_bits(8) == (34, 113)
    # data, 64 bytes: 5 + 512 + (floor((17+5+512-1)/4) - 4 = 129) + 4 + 21 (CRC-21) + 7 = 678
    assert fd_frame_bits(64) == (34, 678)
    # 16 bytes still uses CRC-17, 20 bytes CRC-21
    assert fd_frame_bits(16)[1] == 5 + 128 + ((17 + 5 + 128 - 1) // 4 - 4) + 4 + 17 + 6
    assert fd_frame_bits(20)[1] == 5 + 160 + ((17 + 5 + 160 - 1) // 4 - 4) + 4 + 21 + 7
    with pytest.raises(BusLoadError, match="10 bytes is no CAN FD payload length"):
        fd_frame_bits(10)


def test_one_classic_message_load_by_hand() -> None:
    # 135 bits at 500 kbit/s = 270 us; 1000 frames/s -> 27.0 % of the bus
    r = compute_bus_load(SPECS, {"MC_Command": 1e-3}, bitrate=500_000)
    assert r.frames_per_s == pytest.approx(1000.0)
    assert r.messages[0].frame_time_s == pytest.approx(270e-6)
    assert r.load_pct == pytest.approx(27.0)


def test_one_fd_message_load_by_hand() -> None:
    # 8-byte FD frame at 1 Mbit/s / 4 Mbit/s: 34 us + 113/4 us = 62.25 us -> 6.225 % at 1 kHz
    r = compute_bus_load(
        SPECS, {"MC_Command": 1e-3}, bitrate=1_000_000, fd=True, data_bitrate=4_000_000
    )
    assert r.load_pct == pytest.approx(6.225)
    # 64-byte FD frame: 34 us + 678/4 us = 203.5 us -> 20.35 % at 1 kHz
    r = compute_bus_load(
        SPECS, {"MC_PhaseCurrentFD": 1e-3}, bitrate=1_000_000, fd=True, data_bitrate=4_000_000
    )
    assert r.load_pct == pytest.approx(20.35)
    # without bit-rate switch the whole 147-bit frame goes at 1 Mbit/s
    r = compute_bus_load(
        SPECS, {"MC_Command": 1e-3}, bitrate=1_000_000, fd=True, brs=False
    )
    assert r.load_pct == pytest.approx(14.7)


def test_full_loop_at_1khz_numbers() -> None:
    classic = compute_bus_load(SPECS, dict(LOOP_1KHZ, MC_PhaseCurrent=1e-3), bitrate=500_000)
    # 7 messages at 1 kHz (27 % each) + 3 at 100 Hz (2.7 %) + 1 at 10 Hz (0.27 %)
    assert classic.load_pct == pytest.approx(7 * 27.0 + 3 * 2.7 + 0.27)
    fd = compute_bus_load(
        SPECS, dict(LOOP_1KHZ, MC_PhaseCurrentFD=1e-3), bitrate=1_000_000, fd=True,
        data_bitrate=4_000_000,
    )
    assert fd.load_pct == pytest.approx(6 * 6.225 + 20.35 + 3 * 0.6225 + 0.06225)
    assert fd.messages[0].name == "MC_PhaseCurrentFD"  # largest first


def test_check_refuses_with_the_numbers() -> None:
    with pytest.raises(BusLoadError) as err:
        check_bus_load(SPECS, dict(LOOP_1KHZ, MC_PhaseCurrent=1e-3), bitrate=500_000)
    text = str(err.value)
    assert "bus load 197.4 % exceeds the limit 70 %" in text
    assert "classic CAN 500 kbit/s, 7310 frames/s" in text
    assert "MC_Command 27.0 % (1000 frames/s)" in text
    report = check_bus_load(SPECS, {"MC_Command": 1e-3}, bitrate=500_000, limit_pct=30)
    assert report.load_pct == pytest.approx(27.0)
    with pytest.raises(BusLoadError, match="exceeds the limit 25 %"):
        check_bus_load(SPECS, {"MC_Command": 1e-3}, bitrate=500_000, limit_pct=25)


@pytest.mark.parametrize(
    ("cycles", "kwargs", "pattern"),
    [
        ({"MC_Nope": 1e-3}, {}, "unknown message 'MC_Nope'"),
        ({"MC_Command": 0.0}, {}, "cycle time of MC_Command must be finite and > 0 s, got 0.0"),
        ({"MC_PhaseCurrentFD": 1e-3}, {}, "MC_PhaseCurrentFD is a CAN FD message"),
        ({"MC_Command": 1e-3}, {"bitrate": 2_000_000}, "nominal bitrate must be"),
        ({"MC_Command": 1e-3}, {"fd": True}, "CAN FD data_bitrate must be"),
    ],
)
def test_bad_configurations_named(cycles, kwargs, pattern: str) -> None:
    args = {"bitrate": 500_000} | kwargs
    with pytest.raises(BusLoadError, match=pattern):
        compute_bus_load(SPECS, cycles, **args)


def test_accepts_a_database_and_reports_dicts() -> None:
    r = compute_bus_load(load_dbc(), {"MC_Status": 10e-3}, bitrate=500_000)
    assert r.load_pct == pytest.approx(2.7)
    d = r.as_dict()
    assert d["bus"] == "classic CAN 500 kbit/s"
    assert d["messages"]["MC_Status"]["frame_time_us"] == pytest.approx(270.0)
    assert "MC_Status 2.7 % (100 frames/s)" in r.summary()
