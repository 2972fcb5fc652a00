"""Bench emulator (no ROS): it answers the host's commands as the motor controller and the
dynamometer would, over python-can's virtual bus in this process, and its deviations (latency,
jitter, drops, noise, bias, faults) behave as configured.

Most tests drive :meth:`BenchEmulator.tick` with explicit steady-clock times, so they are
deterministic; one runs the emulator's own thread against :class:`BenchBus`.
"""
from __future__ import annotations

import math
import time
import uuid
from collections import Counter

import can
import numpy as np
import pytest

from ieds_bench_bridge.can.bridge_core import BridgeCore, BridgeState
from ieds_bench_bridge.can.bus import (
    CAN_ERR_BUSOFF,
    CAN_ERR_RESTARTED,
    BenchBus,
    FrameListener,
    open_bus,
)
from ieds_bench_bridge.can.codec import BenchCodec, DecodedFrame, Rejection, RejectReason
from ieds_bench_bridge.can.profile import load_profile
from ieds_bench_bridge.emulator import (
    FAULTS,
    BenchEmulator,
    EmulatorConfig,
    emulator_config_from_mapping,
    load_emulator_config,
    perturbed_params,
)
from ieds_bench_bridge.errors import EmulatorError
from ieds_plant.params import load_params

W3000 = 3000 * 2 * math.pi / 60
PARAMS = load_params("paper", warn=False)


def _profile(**changes):
    prof = load_profile("bench_virtual.yaml")
    return prof.with_changes(channel=f"test-emu-{uuid.uuid4().hex[:10]}", **changes)


class Host:
    """The test's side of the bus: encodes commands with the strict codec, decodes feedback."""

    def __init__(self, profile) -> None:
        self.profile = profile
        self.bus = open_bus(profile)
        self.codec = BenchCodec(profile.dbc_path)

    def send(self, name: str, signals: dict, *, corrupt: bool = False,
             counter: int | None = None) -> None:
        frame = self.codec.encode_frame(name, signals, counter=counter)
        data = bytearray(frame.data)
        if corrupt:
            data[-1] ^= 0xFF
        self.bus.send(can.Message(arbitration_id=frame.arbitration_id, data=bytes(data),
                                  is_extended_id=False, is_fd=True, bitrate_switch=True))

    def command(self, torque: float = 0.0, enable: int = 1, estop: int = 0) -> None:
        self.send("MC_Command", {"torque_ref_nm": torque, "enable": enable, "estop": estop})

    def dyn(self, load_wheel: float = 0.0, mode: str = "TORQUE", enable: int = 1,
            speed: float = 0.0) -> None:
        self.send("DYN_Command", {"dyn_load_torque_nm": load_wheel,
                                  "dyn_speed_setpoint_radps": speed, "dyn_mode": mode,
                                  "dyn_enable": enable})

    def harmonic(self, u=(0.0, 0.0, 0.0, 0.0)) -> None:
        self.send("MC_HarmonicVoltage", dict(zip(("u_d5_v", "u_q5_v", "u_d7_v", "u_q7_v"), u,
                                                 strict=True)))

    def receive(self) -> list[tuple[can.Message, DecodedFrame | Rejection]]:
        out = []
        while (msg := self.bus.recv(0.0)) is not None:
            if msg.is_error_frame:
                out.append((msg, None))
                continue
            out.append((msg, self.codec.decode(msg.arbitration_id, msg.data, is_fd=msg.is_fd)))
        return out

    def latest(self, frames, name: str) -> DecodedFrame:
        found = [d for _, d in frames if isinstance(d, DecodedFrame) and d.name == name]
        assert found, f"no {name} among {[getattr(d, 'name', d) for _, d in frames]}"
        return found[-1]

    def close(self) -> None:
        self.bus.shutdown()


@pytest.fixture
def bench():
    """(profile, host, make_emulator); everything on a fresh virtual channel."""
    prof = _profile()
    host = Host(prof)
    made = []

    def make(config: EmulatorConfig | None = None, **kw) -> BenchEmulator:
        kw.setdefault("initial_speed_rad_s", W3000)
        kw.setdefault("initial_load_nm", 40.0)
        kw.setdefault("road_load", False)
        emu = BenchEmulator(prof, PARAMS, config, bus=open_bus(prof), **kw)
        emu._own_bus = True
        made.append(emu)
        return emu

    yield prof, host, make
    for emu in made:
        emu.stop()
    host.close()


def _run(emu: BenchEmulator, host: Host, t0: float, n: int, torque: float = 40.0,
         load_wheel: float = 340.0, enable: int = 1, dt: float = 1e-3) -> tuple[float, list]:
    """n ticks with the host commanding each period (DYN every 10); returns (t, frames)."""
    frames = []
    t = t0
    for k in range(n):
        host.command(torque, enable)
        host.harmonic()
        if k % 10 == 0:
            host.dyn(load_wheel, enable=enable)
        emu.tick(t)
        frames += host.receive()
        t += dt
    return t, frames


# ---- answering ------------------------------------------------------------------------------

def test_answers_commands_with_every_feedback_message(bench) -> None:
    prof, host, make = bench
    emu = make()
    t, frames = _run(emu, host, 10.0, 200)
    names = Counter(d.name for _, d in frames if isinstance(d, DecodedFrame))
    for name, cycle in prof.cycle_times_s.items():
        if name in prof.received_by_host:
            assert names[name] == pytest.approx(200 * 1e-3 / cycle, abs=1), name
    assert host.codec.stats.total_rejected == 0          # counters and CRC accepted
    assert not any(host.codec.stats.lost_frames.values())
    st = host.latest(frames, "MC_Status")
    assert st["mc_state"] == 3 and st["mc_armed"] == 1    # RUNNING, power stage on
    assert host.latest(frames, "DYN_Status")["dyn_state"] == 2   # TORQUE_CONTROL
    assert emu.running and emu.plant_steps > 150
    assert emu.applied_torque_nm == pytest.approx(40.0, abs=0.01)
    assert emu.applied_load_nm == pytest.approx(340.0 / prof.gear_ratio, abs=0.02)
    fb = host.latest(frames, "MC_Feedback1")
    assert fb["motor_speed_radps"] == pytest.approx(W3000, rel=0.01)
    assert fb["te_nm"] == pytest.approx(emu.output.effort[0], abs=0.01)
    dyn = host.latest(frames, "DYN_Feedback")
    assert dyn["dyn_shaft_torque_nm"] == pytest.approx(emu.output.effort[5], abs=0.1)
    assert dyn["wheel_speed_radps"] == pytest.approx(emu.output.velocity[5], abs=0.001)


def test_fd_phase_currents_are_the_plants_samples(bench) -> None:
    _, host, make = bench
    emu = make()
    _, frames = _run(emu, host, 10.0, 30)
    fd = host.latest(frames, "MC_PhaseCurrentFD")
    batch = emu.output.i_abc_batch          # 40 sub-steps of 25 us; samples every 100 us
    assert fd["sample_period_us"] == 100
    for j in range(10):
        row = batch[39 - 4 * (9 - j)]
        for k, p in enumerate("abc"):
            assert fd[f"i_{p}_{j}_a"] == pytest.approx(row[k], abs=0.011)


def test_fast_encoder_makes_the_codecs_frames(bench) -> None:
    prof, _, make = bench
    emu = make()
    codec = BenchCodec(prof.dbc_path)
    for name in prof.received_by_host:
        spec = emu.codec.message(name)
        sig = emu._signals(name)
        for _ in range(3):
            assert emu.encoder.encode(spec, sig) == codec.encode_frame(name, sig, clamp=True).data
    over = dict(emu._signals("MC_Feedback1"), te_nm=1e4)       # clamped like the codec
    spec = emu.codec.message("MC_Feedback1")
    assert emu.encoder.encode(spec, over) == codec.encode_frame("MC_Feedback1", over,
                                                                clamp=True).data


def test_no_torque_unless_enabled_and_hold_until_enabled(bench) -> None:
    _, host, make = bench
    emu = make()
    t, frames = _run(emu, host, 10.0, 50, torque=50.0, enable=0)
    assert emu.applied_torque_nm == 0.0 and not emu.running
    assert emu.plant_time_s == 0.0                       # holding the operating point
    st = host.latest(frames, "MC_Status")
    assert st["mc_state"] == 2 and st["mc_armed"] == 0    # READY
    fb = host.latest(frames, "MC_Feedback1")
    assert fb["motor_speed_radps"] == pytest.approx(W3000, abs=0.002)
    # the operating point's static torque (40 N·m load + friction), not 0
    assert fb["te_nm"] == pytest.approx(40.0 + PARAMS.motor.viscous_b_nms * W3000, abs=0.02)
    # enabled: the MC runs at once; the plant starts when the dyno is enabled too
    host.command(40.0, 1)
    emu.tick(t)
    assert emu.applied_torque_nm == 40.0 and not emu.running
    host.command(40.0, 1)
    host.dyn(340.0)
    emu.tick(t + 0.001)
    assert emu.running and emu.plant_time_s == pytest.approx(0.001)


def test_hold_ends_after_the_dyno_grace_without_a_dyno(bench) -> None:
    _, host, make = bench
    emu = make(EmulatorConfig(dyn_enable_grace_s=0.01))
    t = 10.0
    for _ in range(12):
        host.command(40.0, 1)
        emu.tick(t)
        t += 0.001
    assert emu.running and emu.dyn_state == 0     # no dyno: load 0


def test_host_estop_bit_switches_the_power_stage_off(bench) -> None:
    _, host, make = bench
    emu = make()
    t, _ = _run(emu, host, 10.0, 20)
    host.command(40.0, 1, estop=1)
    emu.tick(t)
    assert emu.applied_torque_nm == 0.0
    assert emu.status()["mc_state"] != "RUNNING"


# ---- protection -----------------------------------------------------------------------------

def test_rejects_bad_crc_and_raises_the_crc_fault(bench) -> None:
    _, host, make = bench
    emu = make()
    t, _ = _run(emu, host, 10.0, 20, torque=40.0)
    host.send("MC_Command", {"torque_ref_nm": 90.0, "enable": 1, "estop": 0}, corrupt=True)
    emu.tick(t)
    assert emu.codec.stats.rejected[RejectReason.BAD_CRC] == 1
    assert emu.applied_torque_nm == 40.0                 # the bad frame was not applied
    for k in range(3):                                   # three in a row: fault_cmd_crc
        host.send("MC_Command", {"torque_ref_nm": 90.0, "enable": 1, "estop": 0},
                  corrupt=True)
        emu.tick(t + 0.001 * (k + 1))
    frames = host.receive()
    st = host.latest(frames, "MC_Status") if any(
        getattr(d, "name", "") == "MC_Status" for _, d in frames) else None
    assert emu.status()["mc_state"] == "FAULT" and "fault_cmd_crc" in emu.status()[
        "mc_fault_flags"]
    assert emu.applied_torque_nm == 0.0
    # a valid disarmed command clears the command fault
    host.command(0.0, 0)
    emu.tick(t + 0.01)
    assert emu.status()["mc_state"] == "READY" and not emu.status()["mc_fault_flags"]
    del st


def test_rejects_repeated_counter_wrong_length_and_unknown_id(bench) -> None:
    _, host, make = bench
    emu = make()
    host.send("MC_Command", {"torque_ref_nm": 1.0, "enable": 0, "estop": 0}, counter=5)
    host.send("MC_Command", {"torque_ref_nm": 1.0, "enable": 0, "estop": 0}, counter=5)
    host.bus.send(can.Message(arbitration_id=0x0A0, data=bytes(7), is_extended_id=False,
                              is_fd=True))
    host.bus.send(can.Message(arbitration_id=0x555, data=bytes(8), is_extended_id=False,
                              is_fd=True))
    emu.tick(10.0)
    rej = emu.codec.stats.rejected
    assert rej[RejectReason.REPEATED_COUNTER] == 1
    assert rej[RejectReason.WRONG_LENGTH] == 1
    assert rej[RejectReason.UNKNOWN_ID] == 1
    assert emu.counters["commands_accepted"] == 1 and emu.counters["commands_rejected"] == 3


def test_mc_command_timeout_zeroes_torque(bench) -> None:
    _, host, make = bench
    emu = make(EmulatorConfig(mc_command_timeout_s=0.02))
    t, _ = _run(emu, host, 10.0, 20)
    assert emu.applied_torque_nm == 40.0
    for _ in range(25):                                  # the host falls silent
        emu.tick(t)
        t += 0.001
    assert emu.applied_torque_nm == 0.0
    assert "fault_cmd_timeout" in emu.status()["mc_fault_flags"]


# ---- deviations -----------------------------------------------------------------------------

def test_latency_and_jitter_delay_feedback_in_order(bench) -> None:
    _, host, make = bench
    emu = make(EmulatorConfig(latency_s=0.002, jitter_s=0.0005, seed=3))
    t = 10.0
    sent_at = []
    arrivals = []
    for _ in range(50):
        host.command(40.0, 1)
        emu.tick(t)
        sent_at.append(t)
        for k in range(1, 11):                           # poll the queue every 0.1 ms
            now = t + k * 1e-4
            emu.flush(now)
            for _, d in host.receive():
                if isinstance(d, DecodedFrame) and d.name == "MC_Feedback1":
                    arrivals.append((now, d.counter))
        t += 0.001
    assert arrivals, "no MC_Feedback1 arrived"
    counters = [c for _, c in arrivals]
    assert counters == [(counters[0] + i) % 16 for i in range(len(counters))]   # in order
    # frame k was sampled at sent_at[k]; it arrives 2.0-2.5 ms later (+ the 0.1 ms polling)
    first_tick = 10.0
    for i, (now, _) in enumerate(arrivals):
        delay = now - (first_tick + 0.001 * i)
        assert 0.002 - 1e-9 <= delay <= 0.0026 + 1e-9, (i, delay)


def test_drops_show_as_counter_gaps(bench) -> None:
    prof, host, make = bench
    emu = make(EmulatorConfig(drop_rate=0.2, drop_messages=("MC_Feedback1",), seed=11))
    _, frames = _run(emu, host, 10.0, 600)
    dropped = emu.counters["feedback_dropped"]
    assert 80 < dropped < 160                            # 20 % of 600
    got = sum(1 for _, d in frames if getattr(d, "name", "") == "MC_Feedback1")
    assert got + dropped == 600
    fid = emu.codec.message("MC_Feedback1").frame_id
    # the receiver sees every gap (a drop before the first or after the last frame is none)
    assert dropped - 2 <= host.codec.stats.lost_frames[fid] <= dropped
    other = emu.codec.message("DYN_Feedback").frame_id
    assert host.codec.stats.lost_frames.get(other, 0) == 0


def test_noise_and_bias_as_configured(bench) -> None:
    _, host, make = bench
    emu = make(EmulatorConfig(noise={"motor_speed_radps": 0.5}, bias={"dyn_shaft_torque_nm": 5.0},
                              seed=5))
    t = 10.0
    speed_err, torque_err = [], []
    for k in range(1500):
        host.command(40.0, 1)
        if k % 10 == 0:
            host.dyn(340.0)
        emu.tick(t)
        t += 0.001
        for _, d in host.receive():
            if not isinstance(d, DecodedFrame):
                continue
            if d.name == "MC_Feedback1":
                speed_err.append(d["motor_speed_radps"] - emu.output.velocity[0])
            elif d.name == "DYN_Feedback":
                torque_err.append(d["dyn_shaft_torque_nm"] - emu.output.effort[5])
    assert np.mean(torque_err) == pytest.approx(5.0, abs=0.05)     # 0.1 N·m resolution
    assert np.std(torque_err) < 0.05                               # no noise configured
    assert np.std(speed_err) == pytest.approx(0.5, rel=0.1)
    assert abs(np.mean(speed_err)) < 0.05


# ---- faults ---------------------------------------------------------------------------------

def test_bus_off_silences_the_bench_and_reports_like_socketcan(bench) -> None:
    prof, host, make = bench
    emu = make()
    core = BridgeCore(prof)
    listener = FrameListener(BenchCodec(prof.dbc_path), core)
    t, _ = _run(emu, host, 10.0, 20)
    emu.set_fault("bus_off")
    host.command(40.0, 1)
    emu.tick(t)
    frames = host.receive()
    errs = [m for m, d in frames if m.is_error_frame]
    assert len(errs) == 1 and errs[0].arbitration_id & CAN_ERR_BUSOFF
    assert all(m.is_error_frame for m, _ in frames)        # nothing else: silent
    listener.on_message_received(errs[0])
    assert core.state is BridgeState.FAULT
    assert emu.counters["ignored_while_bus_off"] >= 1
    t, frames = _run(emu, host, t + 0.001, 10)
    assert all(m.is_error_frame for m, _ in frames)
    emu.clear_fault("bus_off")
    t, frames = _run(emu, host, t, 20)
    errs = [m for m, d in frames if m.is_error_frame]
    assert len(errs) == 1 and errs[0].arbitration_id & CAN_ERR_RESTARTED
    listener.on_message_received(errs[0])
    assert core.state is BridgeState.DISARMED             # back, re-arm required
    assert host.latest(frames, "MC_Feedback1")            # the bench talks again
    assert emu.status()["mc_state"] == "RUNNING"


def _faulted(bench, fault: str, periods: int):
    """Run a fresh emulator 5 periods, inject ``fault``, run ``periods`` more: (host, frames)."""
    _, host, make = bench
    emu = make()
    t, _ = _run(emu, host, 10.0, 5)
    emu.set_fault(fault)
    _, frames = _run(emu, host, t, periods)
    return host, frames


def test_frozen_feedback_repeats_counter_and_is_rejected(bench) -> None:
    host, frames = _faulted(bench, "frozen_feedback", 10)
    reps = [d for _, d in frames if isinstance(d, Rejection)]
    assert reps and all(d.reason is RejectReason.REPEATED_COUNTER for d in reps)
    assert not [d for _, d in frames if isinstance(d, DecodedFrame) and d.name in (
        "MC_Feedback1", "DYN_Feedback")]


@pytest.mark.parametrize("fault", ["mc_silent", "dyn_silent", "bad_crc"])
def test_silent_nodes_and_bad_crc(bench, fault: str) -> None:
    host, frames = _faulted(bench, fault, 20)
    names = {d.name for _, d in frames if isinstance(d, DecodedFrame)}
    if fault == "mc_silent":
        assert names == {"DYN_Feedback", "DYN_VehicleSim", "DYN_Status"}
    elif fault == "dyn_silent":
        assert names and not names & {"DYN_Feedback", "DYN_VehicleSim", "DYN_Status"}
    else:
        assert not names
        assert host.codec.stats.rejected[RejectReason.BAD_CRC] > 20


def test_mc_and_dyn_faults_and_the_estop_button(bench) -> None:
    _, host, make = bench
    emu = make()
    t, _ = _run(emu, host, 10.0, 20)
    emu.set_fault("mc_overtemp")
    t, frames = _run(emu, host, t, 20)
    st = host.latest(frames, "MC_Status")
    assert st["mc_state"] == 4 and st["fault_overtemp"] == 1 and emu.applied_torque_nm == 0.0
    emu.clear_fault("mc_overtemp")
    emu.set_fault("dyn_drive")
    t, frames = _run(emu, host, t, 20)
    ds = host.latest(frames, "DYN_Status")
    assert ds["dyn_state"] == 4 and ds["dyn_fault_drive"] == 1 and emu.applied_load_nm == 0.0
    emu.clear_fault("dyn_drive")
    emu.set_fault("mc_estop")
    _, frames = _run(emu, host, t, 20)
    assert host.latest(frames, "MC_Status")["mc_state"] == 5       # ESTOP, latched
    with pytest.raises(EmulatorError, match="unknown fault"):
        emu.set_fault("meteor")
    assert "bus_off" in FAULTS


def test_dyn_speed_mode_holds_the_wheel_speed(bench) -> None:
    _, host, make = bench
    emu = make()
    target = emu.output.velocity[5]
    t = 10.0
    for k in range(1000):
        host.command(60.0, 1)                  # more torque than needed: the dyno brakes
        if k % 10 == 0:
            host.dyn(mode="SPEED", speed=target)
        emu.tick(t)
        t += 0.001
    host.receive()
    assert emu.dyn_state == 3                                    # SPEED_CONTROL
    assert emu.output.velocity[5] == pytest.approx(target, rel=0.01)
    assert emu.applied_load_nm > 40.0


# ---- configuration --------------------------------------------------------------------------

def test_perturbed_parameters() -> None:
    p = perturbed_params("paper", scales={"drivetrain.i_m": 1.03, "drivetrain.k_a": 0.95},
                         overrides={"inverter.dead_time_s": 1e-6})
    assert p.drivetrain.i_m == pytest.approx(PARAMS.drivetrain.i_m * 1.03)
    assert p.drivetrain.k_a == pytest.approx(PARAMS.drivetrain.k_a * 0.95)
    assert p.inverter.dead_time_s == 1e-6
    with pytest.raises(EmulatorError, match="drivetrain.nope"):
        perturbed_params("paper", scales={"drivetrain.nope": 1.1})


def test_configuration_is_validated(tmp_path) -> None:
    cfg = emulator_config_from_mapping({"latency_ms": 2, "noise": {"te_nm": 0.1},
                                        "faults": ["frozen_feedback"]})
    assert cfg.latency_s == pytest.approx(0.002) and cfg.faults == ("frozen_feedback",)
    for bad, match in (({"latency": 1}, "unknown key 'latency'"),
                       ({"latency_ms": -1}, "latency_s"),
                       ({"drop_rate": 2}, "drop_rate"),
                       ({"faults": ["fire"]}, "fault 'fire'")):
        with pytest.raises(EmulatorError, match=match):
            emulator_config_from_mapping(bad)
    path = tmp_path / "emu.yaml"
    path.write_text("emulator:\n  jitter_ms: 0.5\n  bias: {dyn_shaft_torque_nm: 5}\n")
    assert load_emulator_config(path).bias["dyn_shaft_torque_nm"] == 5.0
    with pytest.raises(EmulatorError, match="not a feedback signal"):
        BenchEmulator(_profile(), PARAMS, EmulatorConfig(noise={"torque_ref_nm": 1.0}))
    from ieds_bench_bridge.can.profile import CONFIG_DIR

    ref = load_emulator_config(CONFIG_DIR / "emulator_reference_bench.yaml")
    assert ref.bias["dyn_shaft_torque_nm"] == 5.0 and ref.latency_s > 0


def test_feedback_cycles_must_be_multiples_of_the_plant_period() -> None:
    prof = load_profile("bench_socketcan.yaml")           # loop frames at 4 ms: 4 ticks
    emu = BenchEmulator(prof, PARAMS)
    assert emu._cycles["MC_Feedback1"] == 4 and emu._cycles["MC_Status"] == 10
    bad = prof.with_changes(cycle_times_s={**prof.cycle_times_s, "MC_Feedback1": 0.0025})
    with pytest.raises(EmulatorError, match="whole multiples"):
        BenchEmulator(bad, PARAMS)


# ---- the emulator's own thread against the host's BenchBus ---------------------------------

#: Longest wait for what happens within milliseconds here: a hang detector, not a bound.
HANG_S = 10.0


@pytest.fixture(scope="module")
def threaded_loop_run():
    """The emulator in its own thread against a BenchBus: armed, 40 N·m commanded every 2 ms
    for 0.6 s with a 40 N·m load; what the plant and the host saw, and the largest gap between
    two of the test's own commands (the watchdog judges exactly those)."""
    prof = _profile(periodic="thread")
    emu = BenchEmulator(prof, PARAMS, initial_speed_rad_s=W3000, initial_load_nm=40.0,
                        road_load=False)
    host = BenchBus(prof)
    try:
        emu.start()
        host.start()
        deadline = time.monotonic() + HANG_S
        res = None
        while time.monotonic() < deadline:
            host.core.on_command(0.5, None, time.monotonic())
            res = host.core.arm(time.monotonic())
            if res.ok:
                break
            time.sleep(0.01)
        assert res is not None and res.ok, res
        t_end = time.monotonic() + 0.6
        last = time.monotonic()
        gap_max = 0.0
        while time.monotonic() < t_end:
            now = time.monotonic()
            gap_max = max(gap_max, now - last)
            last = now
            host.core.on_command(40.0, (0.0, 0.0, 0.0, 0.0), now)
            host.core.on_load_torque(40.0, now)
            time.sleep(0.002)
        out = {"running": emu.running, "plant_time_s": emu.plant_time_s,
               "applied_nm": emu.applied_torque_nm, "plant_speed": float(emu.output.velocity[0]),
               "js_speed": float(host.core.joint_states().velocity[0]),
               "rejected": host.codec.stats.total_rejected, "gap_max_s": gap_max,
               "trips": host.core.counters["watchdog_trips"], "watchdog_s": prof.watchdog_age_s,
               "emu_stats": emu.stats()}
    finally:
        host.stop()
        emu.stop()
    return out


def test_threaded_emulator_closes_the_loop_with_benchbus(threaded_loop_run) -> None:
    run = threaded_loop_run
    assert run["running"] and run["plant_time_s"] > 0.0 and run["rejected"] == 0
    # the host's joint state is the plant's speed, through the DBC, read a few feedback periods
    # after the frame it came from: the plant's speed ripple and drift in between (measured up
    # to 0.2 rad/s) stay well below 1 rad/s
    assert run["js_speed"] == pytest.approx(run["plant_speed"], abs=1.0)
    # the watchdog trips only where the commands stopped for longer than its age
    if run["trips"]:
        assert run["gap_max_s"] > run["watchdog_s"], run
    else:
        assert run["applied_nm"] == pytest.approx(40.0)    # the command reached the plant


@pytest.mark.realtime
def test_threaded_emulator_holds_the_operating_point_timing(threaded_loop_run, timing) -> None:
    run = threaded_loop_run
    timing.check(run["trips"] == 0, "commands every 2 ms never stop for the watchdog age",
                 f"largest gap between the test's commands {run['gap_max_s'] * 1e3:.0f} ms, "
                 f"watchdog {run['watchdog_s'] * 1e3:.0f} ms; emulator late ticks "
                 f"{run['emu_stats']['late_ticks']}, skipped {run['emu_stats']['skipped_ticks']}")
    assert run["applied_nm"] == pytest.approx(40.0)
    assert run["js_speed"] == pytest.approx(W3000, rel=0.02)     # 40 N·m against 40 N·m


# ---- ieds bench-emulator --------------------------------------------------------------------

def test_cli_runs_the_emulator_for_a_duration(capsys, tmp_path) -> None:
    import json

    from ieds_tools.cli import main
    from ieds_tools.commands import bench_emulator

    log = tmp_path / "emu.blf"
    code = main(["bench-emulator", "--profile", "bench_virtual.yaml", "--channel",
                 f"test-cli-{uuid.uuid4().hex[:8]}", "--scenario", "steady_3000rpm_40Nm",
                 "--scale", "drivetrain.k_a=-5%", "--scale", "drivetrain.i_m=1.03",
                 "--bias", "dyn_shaft_torque_nm=5", "--latency-ms", "0.5",
                 "--fault", "mc_estop", "--duration", "0.4", "--status-period", "0",
                 "--log", str(log), "--json"])
    assert code == 0
    out = json.loads(capsys.readouterr().out)
    assert out["status"]["mc_state"] == "ESTOP" and out["status"]["faults"] == ["mc_estop"]
    assert out["stats"]["ticks"] > 200 and out["stats"]["feedback_sent"] > 1000
    assert log.stat().st_size > 0
    args = argparse_namespace(bench_emulator, ["--profile", "bench_virtual.yaml", "--scale",
                                               "drivetrain.k_a=-5%", "--initial-speed-rpm",
                                               "1000", "--no-road-load"])
    emu = bench_emulator.build(args)
    assert emu.params.drivetrain.k_a == pytest.approx(PARAMS.drivetrain.k_a * 0.95)
    assert emu.initial == (pytest.approx(1000 * math.pi / 30), 0.0, False)
    with pytest.raises(EmulatorError, match="NAME=NUMBER"):
        bench_emulator.build(argparse_namespace(bench_emulator, ["--profile",
                                                                 "bench_virtual.yaml",
                                                                 "--noise", "te_nm"]))


def argparse_namespace(module, argv: list[str]):
    import argparse

    p = argparse.ArgumentParser()
    module.add_arguments(p)
    return p.parse_args(argv)


def test_dyno_bench_moves_the_vehicle_inertia_onto_the_dynamometer() -> None:
    from ieds_bench_bridge.emulator import DYNO_RESIDUAL_INERTIA, dyno_bench_params

    d = PARAMS.drivetrain
    b = dyno_bench_params(PARAMS).drivetrain
    assert b.i_v == DYNO_RESIDUAL_INERTIA
    assert 2 * b.i_w + b.i_v == pytest.approx(2 * d.i_w + d.i_v)     # total inertia kept
    assert (b.k_a, b.k_w, b.i_m) == (d.k_a, d.k_w, d.i_m)
    emu = BenchEmulator(_profile(), PARAMS)
    assert emu.model_params is PARAMS and emu.params.drivetrain.i_v == DYNO_RESIDUAL_INERTIA
    full = BenchEmulator(_profile(), PARAMS, EmulatorConfig(dyno_bench=False))
    assert full.params is PARAMS


def test_closed_loop_over_the_bench_dbc_is_deterministic() -> None:
    from ieds_bench_bridge.emulator import run_closed_loop

    a = run_closed_loop("steady_3000rpm_40Nm", "hci", duration_s=0.3)
    b = run_closed_loop("steady_3000rpm_40Nm", "hci", duration_s=0.3)
    assert a["metrics"]["bridge_state"] == "ARMED"
    assert a["metrics"]["torque_saturated_steps"] == 0
    np.testing.assert_array_equal(a["motor_speed_radps"], b["motor_speed_radps"])
    assert a["t_s"][-1] > 0.25                      # the plant ran (hold ended at arming)
    assert np.abs(a["motor_speed_radps"] - W3000).max() < 3.0     # the 6th-order ripple
    exact = run_closed_loop("steady_3000rpm_40Nm", "hci", duration_s=0.3, feedback="exact")
    # the feedback quantisation changes the motor speed by well under the ripple here
    assert np.abs(exact["motor_speed_radps"] - a["motor_speed_radps"]).max() < 0.5
    with pytest.raises(EmulatorError, match="feedback"):
        run_closed_loop("steady_3000rpm_40Nm", feedback="ideal")


def test_pd_hci_over_the_can_loop_within_10pct_of_offline_speed_ripple_within_15pct() -> None:
    """PD-HCI through the whole CAN path (lockstep) against the offline run, both scenarios:
    within 10 % on torque fluctuation and THD, 15 % on the chaotic speed ripple (below).

    The bench emulates the road vehicle (``dyno_bench=False``: the dynamometer's road-load
    simulation, its vehicle speed in DYN_VehicleSim), which is the plant of the offline run.
    Guards the DBC fixes of docs/can.md section 7: with the former ±50 V harmonic voltages the
    HCI was clamped (THD 0.57 %) and with the former 0.001 rad/s wheel speed the PD oscillated
    (speed pp 108 rpm, half-shaft fluctuation 16.6 %, THD 4.4 %). The THD is compared on the
    bench's own sampling (10 kHz MC_PhaseCurrentFD samples, the same window), which the offline
    full-rate current is resampled to: the bench cannot carry more. The load reversal guards
    the on-change DYN_Command (a load step that waited for the 10 ms cycle reached the dyno
    after the controller's feed-forward: peak half-shaft torque -897 instead of -533 N·m) and
    the vehicle speed (fed the wheel speed, PD-HCI peaks at -1075 N·m on the dyno bench).
    """
    from ieds_bench_bridge.emulator import run_closed_loop
    from ieds_controller import metrics as M
    from ieds_controller.paper_results import run_metrics
    from ieds_controller.scenarios import load_scenario
    from ieds_controller.simulate import run_scenario

    road = EmulatorConfig(dyno_bench=False)
    sc = load_scenario("steady_3000rpm_40Nm")
    off = run_scenario(PARAMS, sc, "pd-hci")
    ref = run_metrics(off, sc, PARAMS)
    step = int(round(1e-4 / off.batch_dt_s))
    t10, ia10 = off.t_full_s[step - 1::step], off.i_abc_full[step - 1::step, 0]
    t0, t1 = sc.window("thd")
    pick = (t10 >= t0) & (t10 < t1)
    thd10 = M.thd(ia10[pick], 1e-4, sc.initial_speed_rad_s * PARAMS.motor.pole_pairs
                  / (2 * math.pi)).thd_pct
    got = run_closed_loop("steady_3000rpm_40Nm", "pd-hci", config=road)["metrics"]
    assert got["bridge_state"] == "ARMED" and got["torque_saturated_steps"] == 0

    def rel(a: float, b: float) -> float:
        return abs(a - b) / abs(b)

    assert rel(got["half_shaft_fluctuation_pct"], ref["torque_fluctuation_pct"]) < 0.10, got
    # the motor-speed peak-to-peak comes from the stage-1 gear rattle (docs/results.md), a
    # chaotic signal: the CAN path's quantisation moves it by 8-12 % run to run; 15 % guards
    # against the 10x error the quantised wheel speed used to cause
    assert rel(got["speed_fluctuation_pct"], ref["speed_fluctuation_pct"]) < 0.15, got
    # measured 0.437 % vs 0.427 % (+2.4 %): harmonic-current and speed quantisation
    assert rel(got["thd_pct"], thd10) < 0.10, (got, thd10)
    assert got["h5_pct"] < 0.5   # HCI over the bench path: 5th 8.2 % -> ~0.4 %

    lr = load_scenario("load_reversal")
    off = run_scenario(PARAMS, lr, "pd-hci")
    can_run = run_closed_loop("load_reversal", "pd-hci", config=road)
    t, hs = can_run["t_s"], can_run["half_shaft_nm"]
    peak_off = off.effort[off.t_s > 3.0, 5].min()
    peak_can = hs[t > 3.0].min()
    assert rel(peak_can, peak_off) < 0.05, (peak_can, peak_off)     # measured -533.1 / -532.8


def test_reference_bag_is_deterministic_and_reads_back(tmp_path, capsys) -> None:
    from ieds_tools.bags.reader import BagReader
    from ieds_tools.bags.signals import extract_signals
    from ieds_tools.cli import main

    bags = []
    for name in ("a", "b"):
        out = tmp_path / name / "ref"
        assert main(["bench-emulator", "--reference-bag", str(out), "--duration", "0.4"]) == 0
        bags.append(out)
    mcaps = [next(b.glob("*.mcap")).read_bytes() for b in bags]
    assert mcaps[0] == mcaps[1]                           # byte for byte
    with BagReader(bags[0]) as r:
        assert {"/ieds/drivetrain/joint_states", "/ieds/command/motor_torque",
                "/ieds/command/speed_reference", "/ieds/motor/harmonic_current"} <= set(r.topics)
        assert r.topics["/ieds/drivetrain/joint_states"].count > 350
    sig = extract_signals(bags[0])
    hs = sig.get("half_shaft_torque")
    assert np.mean(hs.v) == pytest.approx(378.1 * 1.0 + 5.0, abs=3.0)    # the 5 N·m offset
    assert sig.get("motor_speed").v.mean() == pytest.approx(3000.0, abs=5.0)
    meta = (bags[0] / "metadata.yaml").read_text()
    assert "drivetrain.k_a" in meta and "dyn_shaft_torque_nm" in meta   # documented in the bag


def _fifo_permitted() -> bool:
    from ieds_common.environment import sched_fifo_permitted

    return sched_fifo_permitted(10)[0]


def test_tick_thread_runs_one_fifo_priority_above_its_starter(bench) -> None:
    """The emulated bench must pre-empt the node's main thread: its tick thread takes the
    starting thread's SCHED_FIFO priority + 1 (where FIFO is permitted; else the normal
    scheduler, reported as 0), and the starter keeps its own."""
    import threading

    from ieds_common.environment import apply_thread_rt_priority, current_fifo_priority

    prof, host, make = bench
    permitted = _fifo_permitted()
    seen: dict[str, int] = {}

    def starter() -> None:            # a thread of its own: the test process keeps its policy
        seen["starter"] = apply_thread_rt_priority(20)
        emu = make()
        emu.start()
        seen["emulator"] = emu.stats()["rt_priority"]
        seen["starter_after"] = current_fifo_priority()
        emu.stop()
        plain = make(rt_priority=0)
        plain.start()
        seen["plain"] = plain.stats()["rt_priority"]
        plain.stop()

    t = threading.Thread(target=starter)
    t.start()
    t.join(10.0)
    if permitted:
        assert seen == {"starter": 20, "emulator": 21, "starter_after": 20, "plain": 0}
    else:
        assert seen == {"starter": 0, "emulator": 0, "starter_after": 0, "plain": 0}


def test_wake_slack_is_checked(bench) -> None:
    prof, host, make = bench
    with pytest.raises(EmulatorError, match="wake_slack_s = 0.5"):
        make(wake_slack_s=0.5)
