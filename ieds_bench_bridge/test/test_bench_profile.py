"""Bench profiles: the shipped examples load; every bad key is named with file and value."""
from __future__ import annotations

import shutil
from pathlib import Path

import pytest
import yaml

from ieds_bench_bridge.can.dbc import DEFAULT_DBC_PATH
from ieds_bench_bridge.can.profile import (
    CONFIG_DIR,
    BenchProfile,
    ProfileWarning,
    load_profile,
    profile_from_mapping,
)
from ieds_bench_bridge.errors import BusLoadError, ProfileError

VIRTUAL = CONFIG_DIR / "bench_virtual.yaml"
SOCKETCAN = CONFIG_DIR / "bench_socketcan.yaml"


def _write(tmp_path: Path, doc: dict, name: str = "p.yaml") -> Path:
    path = tmp_path / name
    path.write_text(yaml.safe_dump(doc))
    return path


def _base() -> dict:
    return yaml.safe_load(VIRTUAL.read_text())


def test_virtual_example_loads() -> None:
    p = load_profile(VIRTUAL)
    assert (p.interface, p.channel, p.fd, p.bitrate, p.data_bitrate) == (
        "virtual", "ieds_bench", True, 1_000_000, 4_000_000
    )
    assert p.cycle_times_s["MC_Command"] == pytest.approx(1e-3)
    assert p.watchdog_age_s == pytest.approx(0.050)
    # 59.6 % before DYN_VehicleSim; that 8-byte FD frame at 1 kHz adds 34 nominal bits at
    # 1 Mbit/s + 113 data bits at 4 Mbit/s = 62.25 us per ms
    assert p.bus_load is not None and p.bus_load.load_pct == pytest.approx(59.6 + 6.225,
                                                                          abs=0.05)
    assert p.warnings == ()
    assert p.sent_by_host == ("MC_Command", "MC_HarmonicVoltage", "DYN_Command", "HOST_Heartbeat")
    assert "MC_PhaseCurrentFD" in p.received_by_host
    assert p.dbc_path == DEFAULT_DBC_PATH


def test_socketcan_example_loads_by_bare_name() -> None:
    p = load_profile("bench_socketcan.yaml")
    assert p.source == SOCKETCAN.resolve()
    assert (p.interface, p.channel, p.bitrate, p.fd) == ("socketcan", "can0", 500_000, False)
    assert p.bus_load.load_pct == pytest.approx(51.6, abs=0.05)
    assert p.bus_load.load_pct < p.bus_load_limit_pct


def test_default_staleness_is_five_cycles_with_a_floor(tmp_path: Path) -> None:
    doc = _base()
    doc.pop("staleness_ms")
    doc["cycle_times_ms"]["MC_Status"] = 20
    p = load_profile(_write(tmp_path, doc))
    assert p.staleness_s["MC_Feedback1"] == pytest.approx(0.020)  # 5 x 1 ms < 20 ms floor
    assert p.staleness_s["MC_Status"] == pytest.approx(0.100)  # 5 x 20 ms
    assert "MC_Command" not in p.staleness_s  # only received messages are watched


def test_udp_multicast_is_refused(tmp_path: Path) -> None:
    doc = _base() | {"interface": "udp_multicast"}
    path = _write(tmp_path, doc)
    with pytest.raises(ProfileError) as err:
        load_profile(path)
    assert str(path) in str(err.value)
    assert "interface = 'udp_multicast' is refused" in str(err.value)
    assert "leaves the machine" in str(err.value)
    with pytest.raises(ProfileError, match="udp_multicast' is refused"):
        load_profile(VIRTUAL).with_changes(interface="udp_multicast")


def test_unknown_interface_warns_but_loads(tmp_path: Path) -> None:
    doc = _base() | {"interface": "my_vendor_plugin"}
    with pytest.warns(ProfileWarning, match="'my_vendor_plugin' is not in python-can's list"):
        p = load_profile(_write(tmp_path, doc))
    assert len(p.warnings) == 1


@pytest.mark.parametrize(
    ("change", "pattern"),
    [
        ({"bitrate": "fast"}, r"bitrate = 'fast': must be an int 10000\.\.1000000 bit/s"),
        ({"bitrate": 2_000_000}, "bitrate = 2000000: must be an int"),
        ({"fd": "yes"}, "fd = 'yes': must be true or false"),
        ({"data_bitrate": 100_000}, "data_bitrate = 100000: a CAN FD bus needs an int"),
        ({"fd": False, "data_bitrate": 2_000_000},
         "data_bitrate = 2000000: only for CAN FD"),
        ({"bogus": 1}, "bogus: unknown key"),
        ({"channel": ""}, "channel = '': must be a non-empty string or an int"),
        ({"watchdog_age_ms": -5}, "watchdog_age_ms = -5: must be finite, > 0"),
        ({"watchdog_age_ms": 5000}, "watchdog_age_ms = 5000: must be finite, > 0 and <= 1000 ms"),
        ({"cycle_times_ms": {"MC_Nope": 1}}, "cycle_times_ms.MC_Nope: no such message"),
        ({"cycle_times_ms": {"MC_Command": 0}}, "cycle_times_ms.MC_Command = 0: must be finite"),
        ({"cycle_times_ms": []}, r"cycle_times_ms = \[\]: must map message names"),
        ({"staleness_ms": {"MC_Command": 10}},
         "staleness_ms.MC_Command: not a received message in cycle_times_ms"),
        ({"staleness_ms": {"MC_Status": 5}},
         "staleness_ms.MC_Status = 5: shorter than its cycle time 10 ms"),
        ({"arming": {"required_feedback": ["MC_PhaseCurrent"]}},
         "arming.required_feedback: 'MC_PhaseCurrent' is not a received message"),
        ({"arming": {"max_torque_nm": -1}}, "arming.max_torque_nm = -1: must be finite and >= 0"),
        ({"arming": {"armed": True}}, "arming.armed: unknown key"),
        ({"drivetrain": {"pole_pairs": 0}}, "drivetrain.pole_pairs = 0: must be an int >= 1"),
        ({"drivetrain": {"gear_ratio": 0}}, "drivetrain.gear_ratio = 0: must be finite, > 0"),
        ({"can_log": "mf4"}, "can_log = 'mf4': must be one of"),
        ({"periodic": "fast"}, "periodic = 'fast': must be one of"),
        ({"bus_options": {"bitrate": 5}}, "bus_options.bitrate: set it with its own profile key"),
        ({"max_counter_delta": 15}, "max_counter_delta = 15: must be an int 1..14"),
        ({"bus_load_limit_pct": 120}, "bus_load_limit_pct = 120: must be finite, > 0"),
        ({"dbc": "missing.dbc"}, "dbc = 'missing.dbc': no such file"),
    ],
)
def test_errors_name_file_key_and_value(tmp_path: Path, change: dict, pattern: str) -> None:
    doc = _base()
    for key, value in change.items():
        doc[key] = value
    path = _write(tmp_path, doc)
    with pytest.raises(ProfileError, match=pattern) as err:
        load_profile(path)
    assert str(err.value).startswith(f"{path}: ")


def test_missing_required_key(tmp_path: Path) -> None:
    doc = _base()
    doc.pop("channel")
    with pytest.raises(ProfileError, match=r"p\.yaml: channel: missing"):
        load_profile(_write(tmp_path, doc))


def test_fd_message_on_classic_bus_refused(tmp_path: Path) -> None:
    doc = _base() | {"fd": False, "data_bitrate": None}
    with pytest.raises(ProfileError, match="cycle_times_ms.MC_PhaseCurrentFD: .* fd is false"):
        load_profile(_write(tmp_path, doc))


def test_bus_load_over_limit_refused_with_numbers(tmp_path: Path) -> None:
    doc = yaml.safe_load(SOCKETCAN.read_text())
    for name in ("MC_Command", "MC_HarmonicVoltage", "MC_Feedback1", "MC_CurrentDQ",
                 "MC_HarmonicCurrent", "DYN_Feedback"):
        doc["cycle_times_ms"][name] = 1
    path = _write(tmp_path, doc)
    with pytest.raises(BusLoadError) as err:
        load_profile(path)
    text = str(err.value)
    assert text.startswith(f"{path}: cycle_times_ms: bus load ")
    assert "exceeds the limit 70 %" in text and "classic CAN 500 kbit/s" in text
    assert "MC_Command 27.0 % (1000 frames/s)" in text


def test_bad_yaml_and_missing_file(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("interface: [virtual\n")
    with pytest.raises(ProfileError, match=r"bad\.yaml: invalid YAML"):
        load_profile(bad)
    with pytest.raises(ProfileError, match=r"nope\.yaml: cannot read the profile"):
        load_profile(tmp_path / "nope.yaml")
    listy = tmp_path / "list.yaml"
    listy.write_text("- 1\n- 2\n")
    with pytest.raises(ProfileError, match="top level must be a mapping, got list"):
        load_profile(listy)


def test_relative_dbc_beside_the_profile(tmp_path: Path) -> None:
    shutil.copy(DEFAULT_DBC_PATH, tmp_path / "my_bench.dbc")
    p = load_profile(_write(tmp_path, _base() | {"dbc": "my_bench.dbc"}))
    assert p.dbc_path == tmp_path / "my_bench.dbc"


def test_with_changes_revalidates() -> None:
    p = load_profile(VIRTUAL).with_changes(channel="test-unique-1")
    assert p.channel == "test-unique-1" and p.bus_load is not None
    with pytest.raises(ProfileError, match="bitrate = 0"):
        p.with_changes(bitrate=0)


def test_profile_built_in_code() -> None:
    p = profile_from_mapping(
        {"interface": "virtual", "channel": "x", "bitrate": 500_000,
         "cycle_times_ms": {"MC_Command": 10, "MC_Feedback1": 10, "MC_Status": 10,
                            "DYN_Feedback": 10}}
    )
    assert isinstance(p, BenchProfile) and p.name == "profile" and p.source is None
    assert p.arming.required_feedback == ("MC_Feedback1", "MC_Status", "DYN_Feedback")
    assert p.staleness_s["MC_Status"] == pytest.approx(0.050)
