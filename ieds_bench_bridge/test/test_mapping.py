"""The bench mapping: the shipped DBC's default mapping changes nothing, the example vendor
bench's roles land on its signals in SI units, and every bad mapping is refused at load with a
message naming the role, the message and the signal."""
from __future__ import annotations

import copy
import math
import warnings
from pathlib import Path

import pytest
import yaml

from ieds_bench_bridge.can.dbc import load_dbc, message_specs
from ieds_bench_bridge.can.mapping import ROLES, resolve_mapping
from ieds_bench_bridge.can.profile import CONFIG_DIR, load_profile, profile_from_mapping
from ieds_bench_bridge.errors import BusLoadError, MappingError, ProfileError

VENDOR_MAP = yaml.safe_load((CONFIG_DIR / "vendor_example_map.yaml").read_text())
VENDOR_FD = yaml.safe_load((CONFIG_DIR / "bench_vendor_fd.yaml").read_text())


def _vendor(changes=None, **top) -> object:
    """The FD example profile with an inline (changed) mapping."""
    mapping = copy.deepcopy(VENDOR_MAP)
    if changes is not None:
        changes(mapping)
    raw = {**copy.deepcopy(VENDOR_FD), "mapping": mapping, **top}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return profile_from_mapping(raw, source=CONFIG_DIR / "bench_vendor_fd.yaml")


def test_the_default_mapping_is_the_shipped_dbc_as_it_was() -> None:
    """Same message specs (layout, ranges, units, protection) as the shipped DBC's own rules:
    every byte the codecs make stays the same (the lockstep benches check the bytes)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        prof = load_profile("bench_sim_can.yaml")
    assert dict(prof.specs) == message_specs(load_dbc())
    assert prof.bench_map.notes == () and prof.notes == ()
    assert prof.arming.required_feedback == ("MC_Feedback1", "MC_Status", "DYN_Feedback")
    assert all(b.factor == 1.0 and b.offset == 0.0 for b in prof.bench_map.bindings.values())


def test_vendor_roles_in_si_units() -> None:
    prof = _vendor()
    bm = prof.bench_map
    rpm = 2 * math.pi / 60
    speed = prof.specs["INV_Fast"].signal("Fast_MotSpd")
    assert speed.scale == pytest.approx(0.002 * rpm, rel=1e-12) and speed.unit == "rad/s"
    assert bm.role_range("motor_speed") == pytest.approx((-16500 * rpm, 16500 * rpm))
    i_d = prof.specs["INV_Currents"].signal("Cur_Id")          # deci-amperes
    assert i_d.scale == pytest.approx(0.1) and i_d.unit == "A"
    tq = prof.specs["DYNO_Fast"].signal("Dy_ShaftTq")          # 0.1 N·m, offset, sign -1
    assert tq.scale == pytest.approx(-0.1) and tq.offset == pytest.approx(3276.8)
    assert bm.role_range("shaft_torque") == pytest.approx((-3000.0, 3000.0))
    veh = prof.specs["DYNO_VehSim"].signal("Vs_VehSpd")        # float, km/h at r = 0.315 m
    assert veh.float_bits == 32 and veh.scale == pytest.approx(1 / 3.6 / 0.315)
    theta = prof.specs["INV_Currents"].signal("Cur_ThetaE")    # degrees, Motorola, wraps
    assert theta.wraps and theta.big_endian and theta.unit == "rad"
    assert bm.binding("enable_request").values == {"armed": 2, "disarmed": 1, "estop": 0}
    assert bm.binding("inverter_state").values["running"] == 4        # "RUN"
    assert bm.binding("dc_bus_voltage").mux_value == 1
    assert prof.specs["PC_DynoCmd"].protection.counter_modulo == 15   # E2E profile 1
    assert prof.arming.required_feedback == ("INV_Fast", "INV_Status", "DYNO_Fast")
    assert "no wheel angle on this bench" in prof.notes[0]


def test_an_optional_group_a_bench_lacks_is_said() -> None:
    def drop_hv(m):
        for h in ("d5", "q5", "d7", "q7"):
            del m["roles"][f"harmonic_voltage_{h}"]
    prof = _vendor(drop_hv)
    assert any("no harmonic-voltage command on this bench: HCI unavailable, the controller "
               "runs PD" in n for n in prof.notes)
    # the classic variant: its phase-current batch message is not on the bus
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        classic = load_profile("bench_vendor_classic.yaml")
    assert any(n.startswith("no phase-current batch") and "INV_PhaseFD is not on the bus" in n
               for n in classic.notes)


def test_the_bridge_ignores_harmonic_voltages_a_bench_cannot_carry() -> None:
    """Without a harmonic-voltage command (HCI unavailable) a NaN harmonic voltage from the
    controller refuses nothing: the torque command still goes."""
    from ieds_bench_bridge.can.bridge_core import BridgeCore

    def drop_hv(m):
        for h in ("d5", "q5", "d7", "q7"):
            del m["roles"][f"harmonic_voltage_{h}"]
        del m["protection"]["messages"]["PC_InvHarm"]
    raw_cycles = {k: v for k, v in VENDOR_FD["cycle_times_ms"].items() if k != "PC_InvHarm"}
    core = BridgeCore(_vendor(drop_hv, cycle_times_ms=raw_cycles))
    assert core.on_command(12.0, (math.nan,) * 4, 1.0).accepted
    assert core.event_messages == ("PC_InvCtrl",)


# ---- errors: each refused at load, naming role, message and signal ----------------------------

def _set(path: str, value):
    def change(m):
        *keys, last = path.split("/")
        d = m
        for k in keys:
            d = d[k]
        if value is _DELETE:
            del d[last]
        else:
            d[last] = value
    return change


_DELETE = object()


@pytest.mark.parametrize("change, pattern", [
    # a role mapped to a signal that is not in the DBC
    (_set("roles/motor_speed/signal", "Fast_Speed"),
     r"role motor_speed -> INV_Fast.Fast_Speed: message INV_Fast has no signal 'Fast_Speed' "
     r"\(has: Fast_MotSpd"),
    (_set("roles/wheel_speed/message", "DYNO_Slow"),
     r"roles.wheel_speed: message 'DYNO_Slow' is not in the DBC"),
    # a signal too narrow for the role's range at the bench's limits
    (_set("limits/motor_speed_rpm", 17000),
     r"role motor_speed -> INV_Fast.Fast_MotSpd: Fast_MotSpd covers \[-1727.88, 1727.88\] "
     r"rad/s, too narrow for the bench's ±1780.24 rad/s \(limits.motor_speed_rpm = 17000\)"),
    (_set("limits/motor_torque_nm", 400),
     r"role torque_command -> PC_InvCtrl.InvCtrl_TqReq: InvCtrl_TqReq covers \[-300, 300\] "
     r"N·m, too narrow for the bench's ±400 N·m \(limits.motor_torque_nm = 400\)"),
    # a unit that does not convert
    (_set("roles/motor_speed/unit", "Nm"),
     r"role motor_speed -> INV_Fast.Fast_MotSpd: unit 'Nm' of Fast_MotSpd does not convert "
     r"to rad/s \(accepted: .*rpm"),
    (_set("roles/i_d/unit", "%"),
     r"role i_d -> INV_Currents.Cur_Id: unit '%' needs full_scale"),
    # an unknown checksum algorithm
    (_set("protection/messages/PC_InvCtrl/checksum/algorithm", "crc16_ccitt"),
     r"message PC_InvCtrl: protection.messages.PC_InvCtrl.checksum.algorithm = 'crc16_ccitt': "
     r"unknown checksum algorithm \(documented: none, crc8_sae_j1850, crc8_autosar, crc8, "
     r"xor8, sum_complement8, e2e_p01\)"),
    # a command message without protection where the profile requires it
    (_set("protection/messages/PC_InvCtrl/checksum", _DELETE),
     r"message PC_InvCtrl \(roles torque_command, enable_request, estop_request\): command "
     r"without a checksum; protection.required is counter_and_checksum"),
    (_set("protection/messages/PC_InvCtrl", {}),
     r"message PC_InvCtrl \(roles torque_command, enable_request, estop_request\): command "
     r"without an alive counter"),
    # and the other ways a mapping goes wrong
    (_set("roles/motor_speed", _DELETE), r"role motor_speed: not mapped \(motor speed\); every "
                                         r"bench needs it"),
    (_set("roles/harmonic_voltage_q7", _DELETE),
     r"roles harmonic_voltage_q7: missing; group harmonic_voltage is mapped in part"),
    (_set("roles/motor_speed/message", "PC_InvCtrl"),
     r"role motor_speed -> PC_InvCtrl.Fast_MotSpd: message PC_InvCtrl has no signal"),
    (_set("roles/torque_estimate", {"message": "PC_InvCtrl", "signal": "InvCtrl_TqReq"}),
     r"role torque_estimate -> PC_InvCtrl.InvCtrl_TqReq: torque_estimate is a feedback role, "
     r"but PC_InvCtrl is sent by PC \(host node PC\)"),
    (_set("roles/enable_request/values/armed", "DRIVE"),
     r"role enable_request -> PC_InvCtrl.InvCtrl_Mode.values.armed = 'DRIVE': not a value "
     r"label of InvCtrl_Mode \(OFF, STANDBY, TORQUE\)"),
    (_set("roles/inverter_state/values/running", _DELETE),
     r"role inverter_state -> INV_Status.St_State.values: running missing"),
    (_set("roles/motor_speed/signal", "Fast_Ctr"),
     r"role motor_speed -> INV_Fast.Fast_Ctr: the signal is the message's alive counter or "
     r"checksum"),
    (_set("protection/messages/INV_Fast/counter/width", 8),
     r"protection.messages.INV_Fast.counter: width 8 but INV_Fast.Fast_Ctr has 4 bits"),
    (_set("protection/messages/INV_Fast/checksum/signal", "Fast_MotTq"),
     r"protection.messages.INV_Fast.checksum: signal INV_Fast.Fast_MotTq must be an unsigned "
     r"8-bit signal filling one byte"),
    (_set("roles/theta_e/signal", "Cur_Iq"), r"role theta_e -> INV_Currents.Cur_Iq"),
    (_set("roles/vehicle_speed/unit", "mph"),
     r"role vehicle_speed -> DYNO_VehSim.Vs_VehSpd: unit 'mph' of Vs_VehSpd does not convert"),
    (_set("roles/torque_command/sign", 2), r"role torque_command -> PC_InvCtrl.InvCtrl_TqReq: "
                                           r"sign = 2: must be 1 or -1"),
    (_set("roles/motor_speedd", {"message": "INV_Fast", "signal": "Fast_MotSpd"}),
     r"roles.motor_speedd: unknown role"),
])
def test_bad_mappings_refused_naming_role_message_signal(change, pattern) -> None:
    with pytest.raises(MappingError, match=pattern):
        _vendor(change)


def test_wheel_side_limits_take_the_gear_ratio() -> None:
    drive = {"gear_ratio": 12.0, "pole_pairs": 4, "wheel_radius_m": 0.315}
    with pytest.raises(MappingError, match=r"role dyn_load_torque -> PC_DynoCmd.DynCmd_LoadTq: "
                                           r"DynCmd_LoadTq covers \[-3000, 3000\] N·m, too "
                                           r"narrow for the bench's ±3120 N·m \(limits."
                                           r"motor_torque_nm = 260 x gear ratio 12\)"):
        _vendor(_set("limits/motor_torque_nm", 260), drivetrain=drive)


def test_an_angle_must_span_one_turn() -> None:
    text = (CONFIG_DIR / "vendor_example.dbc").read_text().replace(
        "Fast_MotAngle : 40|12@1+ (0.087890625,0)", "Fast_MotAngle : 40|12@1+ (0.05,0)")
    db = __import__("cantools").database.load_string(text, database_format="dbc")
    with pytest.raises(MappingError, match=r"role motor_angle -> INV_Fast.Fast_MotAngle: "
                                           r"Fast_MotAngle spans 3.57\d+ rad, not one turn"):
        resolve_mapping(VENDOR_MAP, db, wheel_radius_m=0.315)


def test_a_linear_speed_needs_the_wheel_radius() -> None:
    raw = copy.deepcopy(VENDOR_FD)
    raw["drivetrain"] = {"gear_ratio": 8.5, "pole_pairs": 4}
    with pytest.raises(MappingError, match=r"role vehicle_speed -> DYNO_VehSim.Vs_VehSpd: unit "
                                           r"'km/h' is a linear speed: the bench profile needs "
                                           r"drivetrain.wheel_radius_m"):
        profile_from_mapping(raw, source=CONFIG_DIR / "bench_vendor_fd.yaml")


def test_a_cycle_time_the_bus_cannot_carry_is_refused() -> None:
    """The FD variant at our bench's 4 Mbit/s data rate (29-bit ids cost more), and the
    classic variant at 1 ms: refused, naming the load, the limit and the top messages."""
    with pytest.raises(BusLoadError, match=r"bus load 85.1 % exceeds the limit 70 % .* top "
                                           r"contributors: INV_PhaseFD 22.7 %"):
        _vendor(data_bitrate=4_000_000)
    raw = yaml.safe_load((CONFIG_DIR / "bench_vendor_classic.yaml").read_text())
    raw["cycle_times_ms"] = {k: 1 if v == 4 else v for k, v in raw["cycle_times_ms"].items()}
    with pytest.raises(BusLoadError, match=r"bus load 2\d\d.\d % exceeds the limit 70 %.*"
                                           r"PC_InvCtrl"):
        profile_from_mapping(raw, source=CONFIG_DIR / "bench_vendor_classic.yaml")


def test_a_required_role_off_the_bus_is_said_and_a_narrow_counter_refused() -> None:
    from ieds_bench_bridge.can.profile import ProfileWarning

    cycles = {k: v for k, v in VENDOR_FD["cycle_times_ms"].items() if k != "INV_Fast"}
    raw = {**copy.deepcopy(VENDOR_FD), "cycle_times_ms": cycles, "staleness_ms": {},
           "arming": {"required_feedback": ["INV_Status", "DYNO_Fast"], "max_torque_nm": 60.0}}
    with pytest.warns(ProfileWarning, match=r"role motor_speed -> INV_Fast.Fast_MotSpd: "
                                            r"INV_Fast is not on the bus \(no cycle time\): "
                                            r"motor_speed is NaN"):
        prof = profile_from_mapping(raw, source=CONFIG_DIR / "bench_vendor_fd.yaml")
    assert prof.notes[0].startswith("role motor_speed -> INV_Fast.Fast_MotSpd")
    with pytest.raises(ProfileError, match=r"max_counter_delta = 14: message PC_DynoCmd's alive "
                                           r"counter DynCmd_E2ECtr counts modulo 15, so at "
                                           r"most 13"):
        _vendor(max_counter_delta=14)


def test_every_role_has_a_description_and_a_unit_table() -> None:
    from ieds_bench_bridge.can.mapping import QUANTITIES

    for role in ROLES.values():
        assert role.description and role.quantity in QUANTITIES, role.name


def test_mapping_file_next_to_the_profile(tmp_path: Path) -> None:
    import shutil

    shutil.copy(CONFIG_DIR / "vendor_example.dbc", tmp_path / "my.dbc")
    (tmp_path / "my_map.yaml").write_text(yaml.safe_dump(VENDOR_MAP))
    raw = {**copy.deepcopy(VENDOR_FD), "dbc": "my.dbc", "mapping": "my_map.yaml"}
    (tmp_path / "bench.yaml").write_text(yaml.safe_dump(raw))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        prof = load_profile(tmp_path / "bench.yaml")
    assert prof.bench_map.source == str(tmp_path / "my_map.yaml")
    (tmp_path / "my_map.yaml").write_text("roles: [1, 2]\n")
    with pytest.raises(MappingError, match=r"mapping my_map.yaml: roles = \[1, 2\]: must be a "
                                           r"mapping"):
        load_profile(tmp_path / "bench.yaml").with_changes(gear_ratio=8.4)


def test_fixed_values_of_signals_no_role_serves(tmp_path: Path) -> None:
    """A spare field of the torque command: the mapping fixes it, every frame carries it (and
    a fixed value on a role's signal is refused)."""
    import cantools

    from ieds_bench_bridge.can.bridge_core import BridgeCore

    text = (CONFIG_DIR / "vendor_example.dbc").read_text().replace(
        ' SG_ InvCtrl_TqReq : 16|16@1+ (0.1,-3200) [-300|300] "Nm" INV',
        ' SG_ InvCtrl_TqReq : 16|16@1+ (0.1,-3200) [-300|300] "Nm" INV\n'
        ' SG_ InvCtrl_Profile : 32|4@1+ (1,0) [0|15] "" INV')
    (tmp_path / "v.dbc").write_text(text)
    mapping = copy.deepcopy(VENDOR_MAP)
    mapping["fixed"] = {"PC_InvCtrl": {"InvCtrl_Profile": 5}}
    prof = _vendor(None, dbc=str(tmp_path / "v.dbc"), mapping=mapping)
    core = BridgeCore(prof)
    sig = core.frame_signals("PC_InvCtrl", 1.0)
    assert sig["InvCtrl_Profile"] == 5 and sig["InvCtrl_Mode"] == 1       # STANDBY
    data = prof.codec().encode_frame("PC_InvCtrl", sig).data
    db = cantools.database.load_file(str(tmp_path / "v.dbc"))
    assert db.get_message_by_name("PC_InvCtrl").decode(data)["InvCtrl_Profile"] == 5
    mapping["fixed"] = {"PC_InvCtrl": {"InvCtrl_TqReq": 1}}
    with pytest.raises(MappingError, match="fixed.PC_InvCtrl.InvCtrl_TqReq: the signal serves "
                                           "a role"):
        _vendor(None, dbc=str(tmp_path / "v.dbc"), mapping=mapping)
