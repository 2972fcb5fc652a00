"""Safety behaviour of the bridge core (arming, watchdog, e-stop, bus-off, staleness, clamping),
pure-logic first, then over two python-can virtual buses in this process with a CAN log."""
from __future__ import annotations

import functools
import json
import math
import sys
import threading
import time
import uuid
from collections.abc import Callable

import can
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from conftest import bench_feedback
from ieds_bench_bridge.can.bridge_core import (
    JOINT_NAMES,
    BridgeCore,
    BridgeState,
    BusErrorKind,
    CoreConfig,
)
from ieds_bench_bridge.can.bus import (
    CAN_ERR_BUSOFF,
    CAN_ERR_RESTARTED,
    BenchBus,
    FrameListener,
    HostLoop,
    PeriodicSender,
    ReceivedFrame,
    open_bus,
)
from ieds_bench_bridge.can.codec import BenchCodec, DecodedFrame
from ieds_bench_bridge.can.profile import load_profile
from ieds_bench_bridge.can.schedule import BACKSTOP_MARGIN_FRAMES, DEFAULT_BURST_FRAMES
from ieds_bench_bridge.errors import IedsBridgeError
from ieds_common.lockstep import wait_until

# the pure-logic tests pin the hardware staleness ages (20 ms at 1 kHz), whatever the YAML says
PROFILE = load_profile("bench_virtual.yaml").with_changes(
    staleness_s={"MC_Feedback1": 0.020, "MC_Status": 0.050, "DYN_Feedback": 0.020}
)
CODEC = BenchCodec(PROFILE.dbc_path)
WATCHDOG = PROFILE.watchdog_age_s  # 50 ms

FEEDBACK = {
    **bench_feedback(),
    "DYN_VehicleSim": {"vehicle_speed_radps": 36.8, "vehicle_angle_rad": 1.5},
    "DYN_Status": {"dyn_state": 2, "dyn_fault_overspeed": 0, "dyn_fault_overtorque": 0,
                   "dyn_fault_cmd_timeout": 0, "dyn_fault_drive": 0, "dyn_road_load_nm": 12.5},
    "MC_CurrentDQ": {"i_d_a": -20.0, "i_q_a": 80.0, "theta_e_rad": 0.5},
    "MC_HarmonicCurrent": {"i_d5_a": 1.0, "i_q5_a": -2.0, "i_d7_a": 0.5, "i_q7_a": 0.25},
    "MC_PhaseCurrentFD": {
        **{f"i_{p}_{k}_a": 10.0 * k for p in "abc" for k in range(10)}, "sample_period_us": 100
    },
}
WATCHED = tuple(PROFILE.staleness_s)  # every received message of the profile


@functools.lru_cache(maxsize=4096)
def _decoded(name: str, changes: tuple[tuple[str, float], ...]) -> DecodedFrame:
    frame = CODEC.encode_frame(name, {**FEEDBACK[name], **dict(changes)})
    CODEC.reset()
    result = CODEC.decode(frame.arbitration_id, frame.data, is_fd=frame.is_fd)
    assert isinstance(result, DecodedFrame)
    return result


def decoded(name: str, **changes) -> DecodedFrame:
    """A real frame through the codec (encode -> decode), as the bus listener would give it."""
    return _decoded(name, tuple(sorted(changes.items())))


def feed_all(core: BridgeCore, now_s: float, *, skip: tuple[str, ...] = (), **status) -> None:
    """Every watched feedback message at ``now_s`` (MC_Status with ``status`` changes)."""
    for name in WATCHED:
        if name not in skip:
            core.on_feedback(decoded(name, **(status if name == "MC_Status" else {})), now_s)


def torque_frames(core: BridgeCore, now_s: float) -> list[dict]:
    return [s for n, s in core.frames_due(now_s) if n == "MC_Command"]


def armed_core(now_s: float = 1.0) -> BridgeCore:
    core = BridgeCore(PROFILE)
    feed_all(core, now_s)
    assert core.arm(now_s), core.arm(now_s).reason
    return core


def test_config_limits_come_from_the_dbc() -> None:
    cfg = CoreConfig.from_profile(PROFILE)
    assert (cfg.torque_limit_nm, cfg.harmonic_limit_v) == (180.0, 100.0)
    assert (cfg.dyn_torque_limit_nm, cfg.dyn_speed_limit_radps) == (3000.0, 250.0)
    assert set(cfg.host_cycle_times_s) == {
        "MC_Command", "MC_HarmonicVoltage", "DYN_Command", "HOST_Heartbeat"
    }


def test_disarmed_command_never_produces_torque() -> None:
    core = BridgeCore(PROFILE)
    t = 1.0
    for k in range(200):
        feed_all(core, t)
        res = core.on_command(50.0, [1.0, 2.0, 3.0, 4.0], t)
        assert res.accepted and not res.reaches_bus
        for name, sig in core.frames_due(t):
            if name == "MC_Command":
                assert sig == {"torque_ref_nm": 0.0, "enable": 0, "estop": 0}
            if name == "MC_HarmonicVoltage":
                assert set(sig.values()) == {0.0}
        t = 1.0 + (k + 1) * 1e-3
    assert core.counters["commands_while_disarmed"] == 200
    assert core.counters["torque_frames_nonzero"] == 0


def test_command_from_before_arming_is_not_sent() -> None:
    core = BridgeCore(PROFILE)
    feed_all(core, 1.0)
    core.on_command(0.8, None, 1.0)  # inside the arming window, but arrived disarmed
    assert core.arm(1.0)
    assert torque_frames(core, 1.0) == [{"torque_ref_nm": 0.0, "enable": 1, "estop": 0}]
    feed_all(core, 1.001)
    assert core.on_command(20.0, None, 1.001).reaches_bus
    assert torque_frames(core, 1.001) == [{"torque_ref_nm": 20.0, "enable": 1, "estop": 0}]


def test_arm_refused_outside_the_torque_window() -> None:
    core = BridgeCore(PROFILE)
    feed_all(core, 1.0)
    core.on_command(50.0, None, 1.0)
    result = core.arm(1.0)
    assert not result
    assert result.reason == "commanded torque 50 N·m is outside the arming window ±1 N·m"
    # an old command (beyond the watchdog age) does not block arming
    feed_all(core, 1.2)
    assert core.arm(1.2)


def test_watchdog_zero_torque_within_the_watchdog_age() -> None:
    core = armed_core(1.0)
    core.on_command(20.0, [1.0, 0.0, 0.0, 0.0], 1.0)
    sent = []
    t = 1.0
    while t < 1.2:
        feed_all(core, t)  # feedback stays fresh: only the command stops
        for name, sig in core.frames_due(t):
            if name == "MC_Command":
                sent.append((round(t - 1.0, 6), sig["torque_ref_nm"], sig["enable"]))
        t = round(t + 1e-3, 9)
    nonzero = [age for age, torque, _ in sent if torque != 0.0]
    assert nonzero and max(nonzero) < WATCHDOG  # last torque frame before the age
    zero_after = [(age, torque, en) for age, torque, en in sent if age >= WATCHDOG]
    assert zero_after and all(torque == 0.0 and en == 0 for _, torque, en in zero_after)
    assert zero_after[0][0] == pytest.approx(WATCHDOG)  # first frame at the age is zero
    assert core.state is BridgeState.DISARMED
    diag = core.diagnostics(t)
    assert diag["level"] == "ERROR" and diag["level_code"] == 2
    assert diag["message"].startswith("watchdog: last command 0.050 s old >= 0.050 s")
    assert core.counters["watchdog_trips"] == 1
    # a new command does not re-arm: the operator must
    core.on_command(0.5, None, t)
    feed_all(core, t + 0.01)
    assert torque_frames(core, t + 0.01)[0]["torque_ref_nm"] == 0.0
    assert core.arm(t + 0.01) and core.diagnostics(t + 0.01)["level"] == "OK"


def test_watchdog_when_no_command_follows_arming() -> None:
    core = armed_core(1.0)
    for k in range(1, 50):
        feed_all(core, 1.0 + k * 1e-3)
    core.frames_due(1.049)
    assert core.armed
    feed_all(core, 1.05)
    assert torque_frames(core, 1.05)[0]["enable"] == 0
    assert "no command since arming" in core.diagnostics(1.05)["message"]


def test_an_expiry_of_the_previous_arming_does_not_disarm_the_next() -> None:
    """The compiled path's expiry is read a supervision period after it happened: the
    engine's window of arming 1 shut, the core re-armed (arming 2) before it read the event.
    The event belongs to arming 1; an expiry of arming 2 still disarms."""
    core = armed_core(1.0)
    assert core.tx_window(1.0).epoch == 1
    feed_all(core, 1.06)
    core.frames_due(1.06)                    # the core's own watchdog: no command since arming
    assert core.state is BridgeState.DISARMED
    feed_all(core, 1.07)
    assert core.arm(1.07) and core.tx_window(1.07).epoch == 2
    core.on_command(0.5, None, 1.071)
    core.on_tx_expired(1.051, "watchdog: no command for 1000 us past its deadline", 1)
    assert core.armed and core.counters["watchdog_trips"] == 1
    core.on_tx_expired(1.072, "watchdog: no command for 1000 us past its deadline", 2)
    assert core.state is BridgeState.DISARMED and core.counters["watchdog_trips"] == 2
    assert "(compiled path)" in core.diagnostics(1.072)["message"]


def test_nan_refused_and_does_not_feed_the_watchdog() -> None:
    core = armed_core(1.0)
    assert core.on_command(10.0, None, 1.0).accepted
    res = core.on_command(math.nan, None, 1.001)
    assert not res.accepted and "non-finite command: torque_nm=nan" in res.reason
    res = core.on_command(1.0, [0.0, math.inf, 0.0, 0.0], 1.002)
    assert not res.accepted
    assert not core.on_command(1.0, [0.0, 0.0], 1.002).accepted  # wrong length
    assert core.counters["commands_refused_nonfinite"] == 2
    assert core.counters["commands_refused_malformed"] == 1
    feed_all(core, 1.003)
    assert torque_frames(core, 1.003)[0]["torque_ref_nm"] == 10.0  # last good command holds
    t = 1.003
    while t < 1.06:  # a NaN stream does not keep the watchdog alive
        core.on_command(math.nan, None, t)
        feed_all(core, t)
        t += 1e-3
    assert not core.armed and core.counters["watchdog_trips"] == 1
    assert "refused" in core.diagnostics(t)["values"]["warnings"]


def test_out_of_range_clamped_and_reported() -> None:
    core = armed_core(1.0)
    res = core.on_command(250.0, [110.0, -120.0, 1.0, 2.0], 1.0)
    assert res.accepted and res.reaches_bus
    assert res.clamped == ("torque_nm: 250 -> 180", "u_d5_v: 110 -> 100", "u_q5_v: -120 -> -100")
    frames = dict(core.frames_due(1.0))
    assert frames["MC_Command"]["torque_ref_nm"] == 180.0
    assert frames["MC_HarmonicVoltage"] == {
        "u_d5_v": 100.0, "u_q5_v": -100.0, "u_d7_v": 1.0, "u_q7_v": 2.0
    }
    for name, sig in frames.items():
        CODEC.encode(name, sig)  # in range for the strict codec
    diag = core.diagnostics(1.0)
    assert diag["level"] == "WARN" and "1 command(s) clamped (torque_nm: 250 -> 180" in diag[
        "message"
    ]
    assert diag["values"]["commands_clamped"] == 1
    feed_all(core, 1.001)
    core.on_command(1.0, None, 1.001)
    assert core.diagnostics(1.001)["level"] == "OK"  # reported once, not forever


def test_arm_refused_with_stale_feedback() -> None:
    core = BridgeCore(PROFILE)
    r = core.arm(1.0)
    assert not r and r.reason == (
        "stale feedback: MC_Feedback1 (never received), MC_Status (never received), "
        "DYN_Feedback (never received)"
    )
    core.on_feedback(decoded("MC_Feedback1"), 1.0)
    core.on_feedback(decoded("MC_Status"), 1.0)
    r = core.arm(1.0)
    assert not r and r.reason == "stale feedback: DYN_Feedback (never received)"
    core.on_feedback(decoded("DYN_Feedback"), 1.0)
    core.on_feedback(decoded("MC_Feedback1"), 1.03)
    core.on_feedback(decoded("MC_Status"), 1.03)
    r = core.arm(1.03)
    assert not r and r.reason == "stale feedback: DYN_Feedback (age 0.030 s > 0.020 s)"
    assert core.counters["arm_refused"] == 3 and core.state is BridgeState.DISARMED
    feed_all(core, 1.031)
    assert core.arm(1.031)


def test_feedback_lost_while_armed_disarms() -> None:
    core = armed_core(1.0)
    core.on_command(5.0, None, 1.0)
    core.on_command(5.0, None, 1.015)
    core.on_feedback(decoded("MC_Feedback1"), 1.015)
    core.on_feedback(decoded("MC_Status"), 1.015)
    assert torque_frames(core, 1.015)[0]["torque_ref_nm"] == 5.0
    core.on_command(5.0, None, 1.021)  # DYN_Feedback last seen at 1.000: 21 ms > 20 ms
    assert torque_frames(core, 1.021)[0]["torque_ref_nm"] == 0.0
    assert not core.armed
    msg = core.diagnostics(1.021)["message"]
    assert msg.startswith("feedback lost while armed: DYN_Feedback age 0.021 s > 0.020 s")


def test_estop_latched_until_reset() -> None:
    core = armed_core(1.0)
    core.on_command(30.0, None, 1.0)
    core.estop(1.0)
    assert core.state is BridgeState.ESTOP
    t = 1.0
    for _ in range(300):
        feed_all(core, t)
        core.on_command(0.0, None, t)
        for sig in torque_frames(core, t):
            assert sig == {"torque_ref_nm": 0.0, "enable": 0, "estop": 1}
        assert not core.arm(t)
        t += 1e-3
    assert core.arm(t).reason.startswith("e-stop latched (operator): reset() first")
    assert core.diagnostics(t)["level"] == "ERROR"
    hb = dict(core.frames_due(t + 1.0))["HOST_Heartbeat"]
    assert hb == {"host_state": 2, "host_estop": 1}
    assert core.reset(t)
    assert core.state is BridgeState.DISARMED
    feed_all(core, t)
    assert core.arm(t) and core.diagnostics(t)["level"] == "OK"


def test_estop_from_the_motor_controller_latched() -> None:
    core = armed_core(1.0)
    core.on_feedback(decoded("MC_Status", mc_state=5, mc_armed=0), 1.001)
    assert core.state is BridgeState.ESTOP
    r = core.reset(1.002)
    assert not r and r.reason == "the motor controller still reports ESTOP"
    core.on_feedback(decoded("MC_Status", mc_state=2), 1.003)
    assert core.state is BridgeState.ESTOP  # still latched after the MC released it
    assert core.reset(1.004) and core.state is BridgeState.DISARMED


def test_mc_fault_disarms_and_blocks_arming() -> None:
    core = armed_core(1.0)
    core.on_command(10.0, None, 1.0)
    core.on_feedback(decoded("MC_Status", mc_state=4, fault_overcurrent=1), 1.001)
    assert not core.armed
    assert torque_frames(core, 1.001)[0]["torque_ref_nm"] == 0.0
    assert "motor controller overcurrent" in core.diagnostics(1.001)["message"]
    feed_all(core, 1.002, mc_state=4, fault_overcurrent=1)
    core.on_command(0.0, None, 1.002)
    r = core.arm(1.002)
    assert not r and r.reason == "faults reported: motor controller overcurrent"
    feed_all(core, 1.003)
    assert core.arm(1.003)


def test_bus_off_fault_disarm_error_then_recovery() -> None:
    core = armed_core(1.0)
    core.on_command(10.0, None, 1.0)
    core.on_bus_error(BusErrorKind.BUS_OFF, 1.001, "error frame")
    assert core.state is BridgeState.FAULT and not core.armed
    diag = core.diagnostics(1.001)
    assert diag["level"] == "ERROR" and diag["message"] == "bus-off: error frame: disarmed"
    assert torque_frames(core, 1.001)[0] == {"torque_ref_nm": 0.0, "enable": 0, "estop": 0}
    feed_all(core, 1.002)
    assert core.arm(1.002).reason.startswith("bus fault (bus-off: error frame")
    assert not core.reset(1.002)
    core.on_bus_recovered(1.1)
    assert core.state is BridgeState.DISARMED
    diag = core.diagnostics(1.1)
    assert diag["level"] == "WARN" and "recovered from bus-off: re-arm required" in diag["message"]
    feed_all(core, 1.1)
    assert core.arm(1.1)
    core.on_command(3.0, None, 1.1)
    assert torque_frames(core, 1.101)[0]["torque_ref_nm"] == 3.0
    assert core.diagnostics(1.101)["level"] == "OK"
    assert core.counters["bus_off"] == 1 and core.counters["bus_recovered"] == 1


def test_other_bus_errors_warn_only() -> None:
    core = armed_core(1.0)
    core.on_bus_error("error_passive", 1.0)
    assert core.armed
    d = core.diagnostics(1.0)
    assert d["level"] == "WARN" and d["values"]["bus_errors.error_passive"] == 1


def test_estop_survives_bus_off_and_recovery() -> None:
    core = armed_core(1.0)
    core.estop(1.0)
    core.on_bus_error(BusErrorKind.BUS_OFF, 1.01)
    assert core.state is BridgeState.ESTOP
    assert core.reset(1.02) and core.state is BridgeState.FAULT
    core.on_bus_recovered(1.03)
    assert core.state is BridgeState.DISARMED


def test_staleness_reported_once_per_transition() -> None:
    core = BridgeCore(PROFILE)
    t = 1.0
    events = []
    for _ in range(100):  # 100 ms of all feedback at 1 kHz, polled every ms
        feed_all(core, t)
        events += core.staleness_events(t)
        t += 1e-3
    assert sorted(e.name for e in events) == sorted(WATCHED)  # one "fresh" each
    assert all(not e.stale for e in events)
    events = []
    for _ in range(100):  # MC_Feedback1 stops
        feed_all(core, t, skip=("MC_Feedback1",))
        events += core.staleness_events(t)
        t += 1e-3
    assert [(e.name, e.stale) for e in events] == [("MC_Feedback1", True)]
    assert events[0].age_s == pytest.approx(0.021, abs=1.5e-3)
    assert events[0].describe().startswith("MC_Feedback1 (0x120) stale: age 0.02")
    assert core.stale_messages(t) == ["MC_Feedback1"]
    feed_all(core, t)
    again = core.staleness_events(t) + core.staleness_events(t + 1e-4)
    assert [(e.name, e.stale) for e in again] == [("MC_Feedback1", False)]


def test_never_received_reported_once_after_its_age() -> None:
    core = BridgeCore(PROFILE)
    assert core.staleness_events(1.0) == []  # start-up grace
    assert core.staleness_events(1.019) == []
    events = core.staleness_events(1.021)
    names = {e.name for e in events}
    assert "MC_Feedback1" in names and "MC_Status" not in names  # MC_Status has 50 ms
    assert names == {n for n, age in PROFILE.staleness_s.items() if age < 0.021}
    assert all(e.age_s is None and "never received" in e.describe() for e in events)
    later = core.staleness_events(1.06)
    assert {e.name for e in later} == {"MC_Status", "DYN_Status"}
    assert core.staleness_events(2.0) == []


def test_frames_due_schedule_rates() -> None:
    core = BridgeCore(PROFILE)
    counts: dict[str, int] = {}
    for k in range(2000):  # 1 s polled every 0.5 ms
        for name, _ in core.frames_due(k * 0.5e-3):
            counts[name] = counts.get(name, 0) + 1
    assert counts == {
        "MC_Command": 1000, "MC_HarmonicVoltage": 1000, "DYN_Command": 100, "HOST_Heartbeat": 10
    }
    # a late poll returns each message once, no burst
    late = core.frames_due(5.0)
    assert sorted(n for n, _ in late) == sorted(counts)
    assert core.frames_due(5.0) == []


def test_dynamometer_commands_follow_arming() -> None:
    core = BridgeCore(PROFILE)
    core.on_load_torque(40.0, 1.0)  # motor side
    dyn = dict(core.frames_due(1.0))["DYN_Command"]
    assert dyn == {"dyn_load_torque_nm": 0.0, "dyn_speed_setpoint_radps": 0.0, "dyn_mode": 0,
                   "dyn_enable": 0}
    feed_all(core, 1.0)
    assert core.arm(1.0)
    dyn = dict(core.frames_due(1.01))["DYN_Command"]
    assert dyn == {"dyn_load_torque_nm": pytest.approx(340.0), "dyn_speed_setpoint_radps": 0.0,
                   "dyn_mode": 1, "dyn_enable": 1}
    res = core.on_load_torque(400.0, 1.01)  # 3400 N·m at the wheel: clamped
    assert res.clamped == ("dyn_load_torque_nm: 3400 -> 3000",)
    core.on_dyn_speed(30.0, 1.01)
    feed_all(core, 1.01)
    core.on_command(0.0, None, 1.015)
    dyn = dict(core.frames_due(1.02))["DYN_Command"]
    assert (dyn["dyn_mode"], dyn["dyn_speed_setpoint_radps"]) == (2, 30.0)
    assert not core.on_load_torque(math.nan, 1.02).accepted
    CODEC.encode("DYN_Command", dyn)


def test_dyn_command_goes_out_at_once_when_its_content_changes() -> None:
    # cyclic and on change: a load step must not wait for the 10 ms DYN_Command cycle
    core = armed_core(1.0)
    assert "DYN_Command" in dict(core.frames_due(1.0))       # first call: everything
    assert "DYN_Command" not in dict(core.frames_due(1.001))  # 10 ms cycle: not yet
    core.on_load_torque(40.0, 1.0015)
    due = dict(core.frames_due(1.002))
    assert due["DYN_Command"]["dyn_load_torque_nm"] == pytest.approx(340.0)
    assert core.counters["event_frames"] == 1
    # the cycle restarts at the event; the same value again is no change
    core.on_load_torque(40.0, 1.0025)
    assert "DYN_Command" not in dict(core.frames_due(1.003))
    assert "DYN_Command" not in dict(core.frames_due(1.0115))
    assert "DYN_Command" in dict(core.frames_due(1.012))
    sent = []
    core.on_change = sent.append
    core.on_dyn_speed(30.0, 1.013)
    assert sent == ["DYN_Command"] and core.counters["event_frames"] == 2


def test_a_load_ramp_goes_out_every_period_not_in_steps_of_the_cycle() -> None:
    # on change is not rate-limited: a ramp changing the load each 1 ms reaches the dyno each
    # 1 ms (deferring to the 10 ms cycle applied it in steps and moved the load-reversal
    # settling time by 30 %)
    core = armed_core(1.0)
    core.frames_due(1.0)
    loads = []
    for k in range(1, 31):
        t = round(1.0 + k * 1e-3, 9)
        feed_all(core, t - 5e-4)                      # armed all along: fresh feedback
        core.on_command(1.0, [0.0] * 4, t - 5e-4)     # and commands
        core.on_load_torque(float(k), t - 5e-4)
        due = dict(core.frames_due(t))
        loads.append(due["DYN_Command"]["dyn_load_torque_nm"] if "DYN_Command" in due else None)
    gear = loads[0] / 1.0
    np.testing.assert_allclose(loads, gear * np.arange(1, 31), rtol=1e-6)


def test_vehicle_speed_from_the_dynamometer_vehicle_emulation() -> None:
    core = BridgeCore(PROFILE)
    for k in range(50):
        t = 1.0 + k * 1e-3
        core.on_feedback(decoded("DYN_Feedback"), t)
        core.on_feedback(decoded("DYN_VehicleSim", vehicle_angle_rad=math.fmod(
            1.5 + 36.8 * k * 1e-3, 2 * math.pi)), t)
    js = core.joint_states()
    assert js.velocity[5] == pytest.approx(36.9)                 # wheel: DYN_Feedback
    assert js.velocity[6] == pytest.approx(36.8, abs=1e-7)        # vehicle: DYN_VehicleSim
    assert js.position[6] == pytest.approx(1.5 + 36.8 * 49e-3, abs=2e-3)


def test_joint_states_from_bench_sensors_with_nan() -> None:
    core = BridgeCore(PROFILE)
    js = core.joint_states()
    assert js.name == JOINT_NAMES and all(math.isnan(v) for v in js.velocity)
    speed = 1500.0  # rad/s: 1.5 rad per 1 ms frame, several wraps per 10 ms
    for k in range(200):
        t = 1.0 + k * 1e-3
        true_angle = 0.3 + speed * (t - 1.0)
        core.on_feedback(
            decoded("MC_Feedback1", motor_speed_radps=speed,
                    motor_angle_rad=math.fmod(true_angle, 2 * math.pi)),
            t,
        )
    core.on_feedback(decoded("DYN_Feedback"), t)
    core.on_feedback(decoded("DYN_Status"), t)
    js = core.joint_states()
    assert js.position[0] == pytest.approx(true_angle, abs=2e-4)
    assert js.velocity[0] == pytest.approx(speed)
    assert js.effort[0] == pytest.approx(40.0)
    assert all(math.isnan(js.position[i]) for i in (1, 2, 3, 4))
    assert all(math.isnan(js.effort[i]) for i in (1, 2, 3, 4))
    assert js.velocity[5] == js.velocity[6] == pytest.approx(36.9)
    assert js.effort[5] == pytest.approx(340.0) and js.effort[6] == pytest.approx(12.5)
    assert core.omega_e_radps() == pytest.approx(4 * speed)


def test_diagnostics_is_plain_json() -> None:
    core = armed_core(1.0)
    d = core.diagnostics(1.001)
    json.dumps(d)
    assert d["level"] == "OK" and d["message"] == "armed" and d["values"]["state"] == "ARMED"
    assert d["values"]["age_s.MC_Feedback1"] == pytest.approx(0.001)


def test_foreign_command_frames_counted_not_used() -> None:
    core = BridgeCore(PROFILE)
    codec = BenchCodec(db=CODEC.db)
    f = codec.encode_frame("MC_Command", {"torque_ref_nm": 5.0, "enable": 1, "estop": 0})
    core.on_feedback(codec.decode(f.arbitration_id, f.data), 1.0)
    assert core.counters["foreign_frames"] == 1


# ---- random operation sequences: torque only when armed, from a post-arm fresh command ------

OPS = st.lists(
    st.tuples(
        st.sampled_from(
            ["feed+cmd"] * 8 + ["arm"] * 4 + ["reset", "recover"] * 2
            + ["cmd", "nan", "disarm", "estop", "feed", "bus_off", "mc_fault"]
        ),
        st.one_of(st.floats(-1.0, 1.0), st.floats(-300, 300)),
        st.sampled_from([0.0, 0.0005, 0.001, 0.001, 0.002, 0.005, 0.01, 0.03, 0.06]),
    ),
    max_size=80,
)


@settings(max_examples=150, deadline=None)
@given(OPS)
def test_random_sequences_never_leak_torque(ops) -> None:
    core = BridgeCore(PROFILE)
    t = 1.0
    last_arm_t = None  # model: time of the last successful arm while not armed
    last_cmd = None  # model: (time, torque) of the last command accepted while armed
    # start armed half of the time, so the random operations act on a live bridge
    prefix = [("feed+cmd", 0.0, 0.0), ("arm", 0.0, 0.0)] if len(ops) % 2 else []
    for op, value, dt in prefix + list(ops):
        t += dt
        was_armed = core.armed
        if op == "feed+cmd":
            feed_all(core, t)
        if op in ("cmd", "feed+cmd"):
            if core.on_command(value, None, t).reaches_bus:
                last_cmd = (t, max(-180.0, min(180.0, value)))
        elif op == "nan":
            core.on_command(math.nan, None, t)
        elif op == "arm":
            if core.arm(t) and not was_armed:
                last_arm_t, last_cmd = t, None
        elif op == "disarm":
            core.disarm(t)
        elif op == "estop":
            core.estop(t)
        elif op == "reset":
            core.reset(t)
        elif op == "feed":
            feed_all(core, t)
        elif op == "bus_off":
            core.on_bus_error(BusErrorKind.BUS_OFF, t)
        elif op == "recover":
            core.on_bus_recovered(t)
        elif op == "mc_fault":
            core.on_feedback(decoded("MC_Status", mc_state=4, fault_overtemp=1), t)
        for name, sig in core.frames_due(t):
            if name != "MC_Command" or sig["torque_ref_nm"] == 0.0:
                continue
            assert core.state is BridgeState.ARMED and sig["enable"] == 1
            assert last_arm_t is not None and last_cmd is not None
            cmd_t, torque = last_cmd
            assert cmd_t >= last_arm_t and t - cmd_t < WATCHDOG
            assert sig["torque_ref_nm"] == pytest.approx(torque)
        if not core.armed:
            last_cmd = None


# ---- over a python-can virtual bus (two buses in this process, unique channel per test) -----
# These tests are about the wire, the watchdog and the CAN log. Their timing-free rules (content
# at send time, counters, the frames' order, the log read back) are tests of their own; the
# wall-clock bounds (frames at their rate) are the `realtime` tests beside them, on the same run.
#
# Feedback cycle of the test's emulator [s]. At the profile's cycles (six messages at 1 kHz:
# 6.2 k frames/s, encoded by the emulator and decoded by the host in this one Python process)
# the process outran its share of the GIL on a loaded 2-core machine. Measured (load average
# 6-9): the host loop took 2.8 k of the 5.6 k frames/s the emulator sent, its receive queue held
# 1500 frames after 0.5 s and 2700 after 1 s, a bus-off error frame reached the core 0.6-1.3 s
# after it was sent (behind that queue), and the 1 ms send thread of a BenchBus got 53 of 200
# MC_Command frames out in 0.2 s (18 in a fresh-clone run): the causes of "DYN_Command not seen
# within 0.5 s" and "18 live torque frames in 0.2 s". Every message at 5 ms is a sixth of it.
FEEDBACK_CYCLE_S = 0.005
#: What the host schedule guarantees (can/schedule.py): at most this many cycles between two
#: frames of a message, and in a window W at most W / cycle + BUDGET_FRAMES frames.
MAX_GAP_CYCLES = DEFAULT_BURST_FRAMES + BACKSTOP_MARGIN_FRAMES
BUDGET_FRAMES = MAX_GAP_CYCLES + 1.0
#: Longest wait for what happens within milliseconds here: a hang detector, not a bound (the
#: timing tests bound how fast, where the machine can hold it).
HANG_S = 10.0


def _virtual_profile(channel_suffix: str = "", **changes):
    # generous feedback ages: these tests are about the wire, the watchdog and the log, and must
    # not fail because a loaded CI machine delays a thread (feedback loss is tested above)
    stale = {n: 0.5 for n in WATCHED}
    return PROFILE.with_changes(
        channel=f"ieds-test-{uuid.uuid4().hex}{channel_suffix}", staleness_s=stale, **changes
    )


class _GilSwitch:
    """Shorter GIL switch interval while bus threads run (as the sim-can process sets it)."""

    def __enter__(self) -> None:
        self.old = sys.getswitchinterval()
        sys.setswitchinterval(0.0005)

    def __exit__(self, *exc: object) -> None:
        sys.setswitchinterval(self.old)


@pytest.fixture(autouse=False)
def short_gil_switch():
    with _GilSwitch():
        yield


class Emulator:
    """Minimal motor controller + dynamometer: periodic feedback (every received message of the
    profile, at :data:`FEEDBACK_CYCLE_S` or slower), records received commands in wire order."""

    def __init__(self, profile) -> None:
        self.bus = open_bus(profile)
        self.codec = BenchCodec(db=CODEC.db)
        self.received: list[tuple[float, ReceivedFrame]] = []
        self.listener = FrameListener(
            self.codec, on_frame=lambda f: self.received.append((time.monotonic(), f))
        )
        self.notifier = can.Notifier(self.bus, [self.listener], timeout=0.02)
        self.sender = PeriodicSender(
            self.bus, self.codec,
            {n: max(profile.cycle_times_s[n], FEEDBACK_CYCLE_S) for n in WATCHED},
            lambda name, now: FEEDBACK[name], fd=profile.fd, mode="thread",
        )
        self.sender.start()

    def frames(self, name: str) -> list[ReceivedFrame]:
        return [f for _, f in list(self.received) if f.frame.name == name]

    def torque_frames(self) -> list[tuple[float, float, int]]:
        """``(send stamp [epoch s], torque_ref_nm, enable)`` of every MC_Command, wire order."""
        return [(f.hw_stamp_s, f.frame.signals["torque_ref_nm"], f.frame.signals["enable"])
                for f in self.frames("MC_Command")]

    def stop(self) -> None:
        self.sender.stop()
        self.notifier.stop()
        self.bus.shutdown()


def _wait(cond, timeout_s: float = HANG_S) -> bool:
    return wait_until(cond, timeout_s, poll_s=0.002)


def _wait_for_a_frame_after_the_trip(sent: Callable[[], int]) -> bool:
    """Wait until an MC_Command has been counted as sent after the core was seen disarmed.

    The watchdog trips inside the content of the frame being sent (``frame_signals`` at send
    time), so the core reads disarmed while that frame is still on its way to the counter and
    the bus: without this wait a test that then waits for "every frame sent has arrived" can
    stop the buses before the trip's frame exists. Bounded by the sender's 1 ms cycle."""
    n = sent()
    return _wait(lambda: sent() > n)


def _zero_after_the_last_live_frame(torque: list[tuple[float, float, int]],
                                    live_nm: float) -> None:
    """The watchdog's rule in wire order: command frames, then only 0 N·m / enable 0 (the trip
    acts on the very next frame and nothing leaks after it)."""
    i_last = max(i for i, (_, tq, _) in enumerate(torque) if tq == live_nm)
    after = torque[i_last + 1:]
    assert after, "no frame after the last command frame"
    assert all((tq, en) == (0.0, 0) for _, tq, en in after), after[:5]
    assert all(en == 1 for _, tq, en in torque[:i_last + 1] if tq == live_nm)


def _emulator_took_every_frame(emu: Emulator) -> None:
    """The emulator side accepted every frame: CRC, counters (no gap, none repeated)."""
    stats = emu.codec.stats
    assert stats.total_rejected == 0, stats.as_dict()["rejected"]
    assert sum(stats.lost_frames.values()) == 0, dict(stats.lost_frames)


@pytest.mark.parametrize("periodic", ["bus", "thread"])
def test_changed_dyn_command_sent_at_once_on_the_bus(short_gil_switch, periodic) -> None:
    # DYN_Command at a 10 s cycle (the longest a profile allows): a frame before the first one
    # + 10 s is the change's own, not the cyclic one -- however the machine schedules threads
    cycle_s = 10.0
    profile = _virtual_profile(cycle_times_s=dict(PROFILE.cycle_times_s, DYN_Command=cycle_s),
                               periodic=periodic)
    emu = Emulator(profile)
    host = BenchBus(profile).start()
    try:
        core = host.core
        assert _wait(lambda: len(emu.frames("DYN_Command")) == 1)   # the first cyclic frame
        first = emu.frames("DYN_Command")[0]
        core.on_load_torque(40.0, time.monotonic())
        assert _wait(lambda: len(emu.frames("DYN_Command")) == 2)
        changed = emu.frames("DYN_Command")[1]    # (disarmed: its load is 0 until arming)
        assert changed.hw_stamp_s < first.hw_stamp_s + cycle_s       # at once, not cyclic
        n_sent = host.sender.sent["DYN_Command"]
        core.on_load_torque(40.0, time.monotonic())          # no change: no frame
        time.sleep(0.1)               # a frame for it would go out at once: watch for one
        assert len(emu.frames("DYN_Command")) == 2 and host.sender.sent["DYN_Command"] == n_sent
        assert host.sender.mode == periodic
        # one sender per message: the alive counter never goes backwards
        counters = [f.frame.counter for f in emu.frames("DYN_Command")]
        assert counters == sorted(counters) and len(set(counters)) == len(counters)
    finally:
        host.stop()
        emu.stop()


# ---- BenchBus (python-can's send_periodic) with a CAN log ------------------------------------

@pytest.fixture(scope="module")
def bench_bus_run(tmp_path_factory):
    """A BenchBus in ``bus`` mode with a BLF log: armed, a controller at ~1 kHz for 0.2 s, then
    none (the watchdog trips); what the wire, the core and the log saw."""
    profile = _virtual_profile("-1234567")  # trailing digits once broke the log writers
    log = tmp_path_factory.mktemp("benchbus") / "can.blf"
    with _GilSwitch():
        emu = Emulator(profile)
        host = BenchBus(profile, log_path=log).start()
        try:
            core = host.core
            mode = host.sender.mode
            assert _wait(lambda: core.arm(time.monotonic()).ok), core.last_refusal
            stop_cmd = threading.Event()
            last_cmd_wall = [0.0]
            n_cmd = [0]

            def controller() -> None:
                while not stop_cmd.is_set():
                    last_cmd_wall[0] = time.time()  # taken before the command's steady stamp
                    core.on_command(12.5, [1.0, -1.0, 0.5, -0.5], time.monotonic())
                    n_cmd[0] += 1
                    time.sleep(0.001)

            worker = threading.Thread(target=controller)
            t0 = time.monotonic()
            worker.start()
            time.sleep(0.2)
            stop_cmd.set()
            worker.join()
            wall_s = time.monotonic() - t0
            assert _wait(lambda: not core.armed)
            assert _wait_for_a_frame_after_the_trip(lambda: host.sender.sent["MC_Command"])
            message = core.diagnostics(time.monotonic())["message"]
            # every frame the host sent has reached the emulator before the buses close
            assert _wait(lambda: emu.codec.stats.accepted.get(0x0A0, 0)
                         == host.sender.sent["MC_Command"])
        finally:
            host.stop()
            emu.stop()
    return {"profile": profile, "emu": emu, "host": host, "core": core, "log": log,
            "mode": mode, "last_cmd_wall": last_cmd_wall[0], "commands": n_cmd[0],
            "wall_s": wall_s, "message": message}


def test_virtual_bus_watchdog_counters_and_can_log(bench_bus_run) -> None:
    run = bench_bus_run
    emu, host = run["emu"], run["host"]
    assert run["mode"] == "bus"  # python-can's send_periodic machinery
    torque = emu.torque_frames()
    assert any(tq == 12.5 for _, tq, _ in torque), "no command frame on the wire"
    _zero_after_the_last_live_frame(torque, 12.5)
    assert "watchdog" in run["message"]
    # every frame the emulator received passed counter and CRC checks
    _emulator_took_every_frame(emu)
    assert emu.codec.stats.accepted[0x0A0] == len(torque) == host.sender.sent["MC_Command"]
    # the host decoded the emulator's feedback
    assert host.codec.stats.accepted[0x120] > 0 and host.codec.stats.total_rejected == 0
    # the CAN log beside the bag reads back with python-can's reader: Tx commands and Rx feedback
    logged = list(can.LogReader(str(run["log"])))
    assert host.log.errors == 0
    assert len(logged) == host.log.frames > 0
    ids = {m.arbitration_id for m in logged}
    assert {0x0A0, 0x0A1, 0x120, 0x130, 0x124} <= ids
    assert any(not m.is_rx for m in logged) and any(m.is_rx for m in logged)
    reader_codec = BenchCodec(db=CODEC.db)
    cmd = [m for m in logged if m.arbitration_id == 0x0A0]
    assert len(cmd) == len(torque)                         # the log holds every one sent
    decoded_cmds = [reader_codec.decode(m.arbitration_id, m.data, is_fd=m.is_fd) for m in cmd]
    assert all(isinstance(d, DecodedFrame) for d in decoded_cmds)
    assert [d["torque_ref_nm"] for d in decoded_cmds] == [tq for _, tq, _ in torque]
    assert any(m.is_fd and len(m.data) == 64 for m in logged)


@pytest.mark.realtime
def test_virtual_bus_command_frames_timing(bench_bus_run, timing) -> None:
    run = bench_bus_run
    torque = run["emu"].torque_frames()
    live = [t for t, tq, _ in torque if tq == 12.5]
    # the send thread wakes when a frame is due, every 1 ms cycle: ~250 command frames from the
    # first command to the watchdog trip 50 ms after the last one; the schedule leaves at most
    # MAX_GAP_CYCLES between two of them
    nominal = (run["wall_s"] + WATCHDOG) / run["profile"].cycle_times_s["MC_Command"]
    timing.check(len(live) > nominal / MAX_GAP_CYCLES - 1,
                 f"command frames at >= 1/{MAX_GAP_CYCLES:g} of their 1 ms cycle",
                 f"{len(live)} frames carrying the command of {nominal:.0f} nominal, "
                 f"{run['commands']} commands in {run['wall_s'] * 1e3:.0f} ms")
    # send stamp of the last torque frame (wall clock): within the watchdog age of the last
    # command, plus the stamp's lag behind the frame's content (taken just after encoding)
    late_ms = (max(live) - run["last_cmd_wall"] - WATCHDOG) * 1e3
    timing.check(late_ms < 5.0, "the last command frame within the watchdog age + 5 ms",
                 f"{late_ms:+.1f} ms past the watchdog age of the last command")


def test_virtual_bus_thread_mode_asc_log_and_bus_off_error_frames(
    tmp_path, short_gil_switch
) -> None:
    profile = _virtual_profile(periodic="thread")
    log = tmp_path / "can.asc"
    emu = Emulator(profile)
    host = BenchBus(profile, log_path=log).start()
    try:
        core = host.core
        assert host.sender.mode == "thread"
        assert _wait(lambda: core.arm(time.monotonic()).ok), core.last_refusal
        emu.bus.send(can.Message(arbitration_id=CAN_ERR_BUSOFF, is_error_frame=True, dlc=8))
        assert _wait(lambda: core.state is BridgeState.FAULT)
        assert core.diagnostics(time.monotonic())["level"] == "ERROR"
        host.poll()
        emu.bus.send(can.Message(arbitration_id=CAN_ERR_RESTARTED, is_error_frame=True, dlc=8))
        assert _wait(lambda: core.state is BridgeState.DISARMED)
        host.poll()
        host.poll()
        assert _wait(lambda: core.arm(time.monotonic()).ok), core.last_refusal
    finally:
        host.stop()
        emu.stop()
    assert core.counters["bus_off"] == 1 and core.counters["bus_recovered"] == 1
    assert host.listener.error_frames == 2
    logged = list(can.LogReader(str(log)))
    assert len(logged) == host.log.frames > 0
    assert any(not m.is_rx for m in logged) and any(m.is_rx for m in logged)


# ---- HostLoop (the default host side: one loop thread) ---------------------------------------

@pytest.fixture(scope="module")
def host_loop_run(tmp_path_factory):
    """The default host side (one loop thread) with a BLF log: armed, a controller at ~1 kHz
    for 0.5 s on the caller's thread, a changed load, no commands (the watchdog), a bus-off
    error frame; what the wire, the core and the log saw."""
    profile = _virtual_profile(periodic="loop")
    log = tmp_path_factory.mktemp("hostloop") / "can.blf"
    sent_by_host: list[tuple[float, can.Message]] = []
    with _GilSwitch():
        emu = Emulator(profile)
        core = BridgeCore(profile)
        host = HostLoop(profile, core, open_bus(profile), log_path=log)
        host.on_sent = lambda m: sent_by_host.append((time.time(), can.Message(
            arbitration_id=m.arbitration_id, data=bytes(m.data), timestamp=m.timestamp,
            is_fd=m.is_fd)))
        host.start()
        out: dict = {"profile": profile, "emu": emu, "host": host, "core": core, "log": log}
        try:
            out["mode"] = host.stats()["periodic_mode"]
            assert _wait(lambda: core.arm(time.monotonic()).ok), core.last_refusal
            t0 = last = time.monotonic()
            n0 = dict(host.sent)
            events = commands = 0
            gap_max = 0.0
            while time.monotonic() - t0 < 0.5:             # a controller at ~1 kHz
                now = time.monotonic()
                gap_max, last = max(gap_max, now - last), now
                core.on_command(7.5, [1.0, -1.0, 0.5, -0.5], now)
                commands += 1
                events += host.send_command_frames()
                time.sleep(0.001)
            out["wall_s"] = time.monotonic() - t0
            out["gap_max_s"] = gap_max
            # armed still, unless this loop stalled for the watchdog age on a loaded machine:
            # then the changed load goes out at 0 N·m (the dynamometer follows the arming)
            out["armed_at_change"] = core.armed
            out["disarm_reason"] = core.diagnostics(time.monotonic())["message"]
            out["sent"] = {name: host.sent[name] - n0[name] for name in host.sent}
            out["events"], out["commands"] = events, commands
            n_dyn = host.sent["DYN_Command"]
            t_before = time.time()
            core.on_load_torque(30.0, time.monotonic())      # DYN_Command: on change, at once
            out["dyn_sent_in_the_call"] = host.sent["DYN_Command"] - n_dyn
            out["dyn_call_s"] = (t_before, time.time())
            assert _wait(lambda: len(emu.frames("DYN_Command")) == host.sent["DYN_Command"])
            assert _wait(lambda: not core.armed)                # no command: the watchdog
            assert _wait_for_a_frame_after_the_trip(lambda: host.sent["MC_Command"])
            emu.bus.send(can.Message(arbitration_id=CAN_ERR_BUSOFF, is_error_frame=True,
                                     dlc=8))
            assert _wait(lambda: core.state is BridgeState.FAULT)
            # every frame the host sent has reached the emulator before the buses close
            assert _wait(lambda: emu.codec.stats.accepted.get(0x0A0, 0)
                         == host.sent["MC_Command"])
        finally:
            host.stop()
            emu.stop()
    out["sent_by_host"] = sent_by_host
    return out


def test_host_loop_one_thread_events_counters_watchdog_bus_off(host_loop_run) -> None:
    """The default host side (one loop thread): command frames from the caller's thread in the
    same counter sequence, a changed load on the wire before the call returns, the watchdog on
    the next frame, a bus-off error frame taken by the loop, every host message within its rate
    budget, and a CAN log."""
    run = host_loop_run
    emu, host, core = run["emu"], run["host"], run["core"]
    assert run["mode"].startswith("loop")
    cycles = core.config.host_cycle_times_s
    for name, n in run["sent"].items():  # never above the nominal rate (+ the burst budget)
        assert n <= run["wall_s"] / cycles[name] + BUDGET_FRAMES, (name, n)
    # command frames went out on the caller's thread: at most both of each command's frames
    assert 0 < run["events"] <= 2 * run["commands"]
    # the changed load went out in the call, from the caller's thread (the loop thread may
    # have sent a cyclic frame, with the old load, in the same moment)
    assert run["dyn_sent_in_the_call"] >= 1
    t0, t1 = run["dyn_call_s"]
    loads = []
    for t, m in run["sent_by_host"]:
        if m.arbitration_id == 0x0B0 and t0 <= t <= t1:
            d = BenchCodec(db=CODEC.db).decode(0x0B0, m.data, is_fd=m.is_fd)  # counters unseen
            assert isinstance(d, DecodedFrame), d
            loads.append(d["dyn_load_torque_nm"])
    load_nm = 30.0 * core.config.gear_ratio if run["armed_at_change"] else 0.0
    assert loads.count(pytest.approx(load_nm)) >= 1, loads
    assert any(f.frame["dyn_load_torque_nm"] == pytest.approx(load_nm)
               for f in emu.frames("DYN_Command"))            # and the emulator has it
    if not run["armed_at_change"]:       # disarmed by the watchdog: on a gap of its age
        assert run["gap_max_s"] > WATCHDOG, (run["gap_max_s"], run["disarm_reason"])
    # the emulator side accepted every frame: CRC, counters (no gap, none repeated)
    _emulator_took_every_frame(emu)
    torque = emu.torque_frames()
    assert {tq for _, tq, _ in torque} >= {0.0, 7.5}
    _zero_after_the_last_live_frame(torque, 7.5)
    assert core.counters["watchdog_trips"] == 1 and core.counters["bus_off"] == 1
    assert host.codec.stats.accepted[0x120] > 0 and host.listener.error_frames == 1
    logged = list(can.LogReader(str(run["log"])))
    assert any(not m.is_rx for m in logged) and any(m.is_rx for m in logged)
    assert sum(1 for m in logged if m.arbitration_id == 0x0A0) == host.sent["MC_Command"]


@pytest.mark.realtime
def test_host_loop_rates_timing(host_loop_run, timing) -> None:
    # the schedule leaves at most MAX_GAP_CYCLES between two frames of a message, and the loop
    # wakes when a frame is due: each host message at least at 1/MAX_GAP_CYCLES of its rate
    run = host_loop_run
    cycles = run["core"].config.host_cycle_times_s
    slow = {name: round(n / run["wall_s"]) for name, n in run["sent"].items()
            if n < run["wall_s"] / cycles[name] / MAX_GAP_CYCLES - 1}
    timing.check(not slow, f"every host message at >= 1/{MAX_GAP_CYCLES:g} of its rate",
                 f"frames/s {slow} against nominal "
                 f"{ {n: round(1 / cycles[n]) for n in slow} } with "
                 f"{run['commands'] / run['wall_s']:.0f} commands/s")


def test_open_bus_refuses_udp_multicast() -> None:
    with pytest.raises(IedsBridgeError, match="'udp_multicast' is refused"):
        open_bus(PROFILE, interface="udp_multicast")


def test_periodic_sender_counter_sequence_on_the_wire() -> None:
    profile = _virtual_profile()
    rx = open_bus(profile)
    tx = open_bus(profile)
    codec = BenchCodec(db=CODEC.db)
    sender = PeriodicSender(
        tx, codec, {"MC_Command": 0.002}, lambda n, now: {"torque_ref_nm": 0.0, "enable": 0,
                                                          "estop": 0},
    )
    sender.start()
    try:
        msgs = [rx.recv(timeout=1.0) for _ in range(20)]
    finally:
        sender.stop()
        rx.shutdown()
        tx.shutdown()
    counters = [m.data[6] & 0x0F for m in msgs]
    first = counters[0]
    assert counters == [(first + k) % 16 for k in range(20)]


def test_health_watchdog_component_errors_when_the_core_trips() -> None:
    from ieds_bench_bridge.can.health import BridgeHealth
    from ieds_common.diagnostics import ERROR, OK

    core = armed_core(1.0)
    core.on_command(20.0, [0.0, 0.0, 0.0, 0.0], 1.0)
    hb = BridgeHealth()
    assert hb.evaluate(core.diagnostics(1.0), {})["watchdog"].level == OK
    t = 1.0
    while t < 1.0 + core.config.watchdog_age_s + 0.01:   # feedback fresh, commands stop
        feed_all(core, t)
        core.frames_due(t)
        t = round(t + 1e-3, 9)
    h = hb.evaluate(core.diagnostics(t), {})
    assert h["watchdog"].level == ERROR, h["watchdog"]
    assert "watchdog" in h["watchdog"].message and h["watchdog"].values["watchdog_trips"] == 1
    assert h["mc_link"].level == OK                      # the link itself is fine


@settings(max_examples=150, deadline=None)
@given(st.lists(st.tuples(st.sampled_from((None, None, *WATCHED)), st.floats(0.0, 2.0),
                          st.floats(0.0, 2.5)), min_size=1, max_size=30))
def test_staleness_matches_the_ages_whatever_the_order_of_times(steps) -> None:
    # the core skips its staleness pass while every message is surely fresh; judged against
    # the rule applied at every check (age > limit; never received: stale once its limit
    # has passed since the first check, a flag kept until a check changes it), with
    # frames received (one message, or all: None) and queries made in any order of time
    core = BridgeCore(PROFILE)
    core.stale_messages(0.0)                          # the start of the grace period
    last: dict[str, float] = {}
    flag: dict[str, bool | None] = dict.fromkeys(WATCHED)

    def check(now: float) -> None:
        for n in WATCHED:
            lim = PROFILE.staleness_s[n]
            stale = n not in last or now - last[n] > lim
            if flag[n] is None and stale and now < lim:
                continue                              # start-up grace
            flag[n] = stale

    for name, t_rx, t_q in steps:
        for n in (WATCHED if name is None else (name,)):
            core.on_feedback(decoded(n), t_rx)
            last[n] = t_rx
            check(t_rx)
        got = set(core.stale_messages(t_q))
        check(t_q)
        assert got == {n for n, f in flag.items() if f}, (t_rx, t_q)
