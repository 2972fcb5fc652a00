"""ROS direct without ROS: the engine's /ieds/state is the StateWriter's message byte for byte
(stamp de-jittering, unwrapped angles, NaN where the bench lacks a signal, the i_abc choice),
and a command the engine applies itself puts the very frames on the bus that the safety core's
decision puts there (lockstep one-process bench, both directions from the CAN logs), without
reviving an earlier arming's torque after a re-arm."""
from __future__ import annotations

import math
import uuid
import warnings
from pathlib import Path

import can
import pytest

from conftest import DrivenHost
from ieds_bench_bridge.bridge_config import set_reference
from ieds_bench_bridge.can import native
from ieds_bench_bridge.can.bridge_core import BridgeCore, BridgeState
from ieds_bench_bridge.can.native_host import NativeHost
from ieds_bench_bridge.can.profile import load_profile
from ieds_bench_bridge.direct import DirectPath, RclFunctions, state_plan
from ieds_bench_bridge.emulator import BenchEmulator
from ieds_bench_bridge.stamps import StampSmoother
from ieds_bench_bridge.state_out import StateWriter

_canio = native.engine()
NS = 1_000_000_000
PERIOD_S = 0.001
PROFILES = ("bench_sim_can.yaml", "bench_vendor_fd.yaml", "bench_vendor_classic.yaml")
NO_RCL = RclFunctions(0, 0, 0)


def _profile(name: str):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return load_profile(name).with_changes(channel=f"dr-{uuid.uuid4().hex[:6]}")


def _bench(prof, log: Path | None = None):
    clock = {"t": 1000.0}
    core = BridgeCore(prof)
    rx = prof.received_by_host
    fastest = min(prof.cycle_times_s[n] for n in rx)
    members = frozenset(n for n in rx if prof.cycle_times_s[n] <= fastest * 1.0001)
    hub = _canio.LoopbackHub()
    host = NativeHost(prof, core, state_set=members, set_ref=set_reference(members, prof),
                      log_path=log, hub=hub, clock=lambda: clock["t"], driven=True)
    driven = DrivenHost(host)
    emu = BenchEmulator(prof, hub=hub, driven=True, host=driven, clock=lambda: clock["t"],
                        initial_speed_rad_s=314.159, initial_load_nm=40.0)
    emu.port.start()
    return core, host, emu, driven, clock, fastest


@pytest.mark.parametrize("profile", PROFILES)
def test_engine_state_is_the_state_writers_message(profile) -> None:
    prof = _profile(profile)
    core, host, emu, driven, clock, set_cycle = _bench(prof)
    period_ns = int(round(set_cycle * NS))
    offset = 1_797_000_000 * NS + 12_345
    host.ep.ros_set_state(state_plan(host, core, StampSmoother(period_ns),
                                     mono_to_wall_ns=offset), 0)
    host.ep.ros_enable(True, False)
    writer = StateWriter(core, 10, "test")
    smoother = StampSmoother(period_ns)
    compared = 0
    for k in range(500):
        t = clock["t"]
        if k == 20:
            assert core.arm(t).ok
            host.sync(t)
        core.on_command(40.0 + 5.0 * math.sin(k / 16), (0.5 * math.sin(k / 7), -0.25,
                                                      0.125, 0.0), t)
        before = len(driven.sets)
        clock["t"] = t + PERIOD_S
        emu.tick(clock["t"])
        new = driven.sets[before:]
        built = host.ep.take_built_states()
        assert len(built) == len(new), k
        for info, data in zip(new, built, strict=True):
            stamp = smoother.update(info.host_ns + offset, info.periods)
            if len(new) == 1:              # the core's values are this set's
                assert data == writer.state(stamp), (profile, k)
                compared += 1
    host.close()
    emu.stop()
    assert compared >= 100, compared        # the classic bench: a set every 4 ms


def _command_run(profile: str, log: Path, direct: bool, rearm: bool = False,
                 periods: int = 400):
    prof = _profile(profile)
    core, host, emu, _, clock, set_cycle = _bench(prof, log)
    path = None
    if direct:
        plan = state_plan(host, core, StampSmoother(int(round(set_cycle * NS))),
                      mono_to_wall_ns=0)
        path = DirectPath(host, NO_RCL, subscription=0, publisher=0, state=plan, wake_every=10)
        path.enable(True, True)
    for k in range(periods):
        t = clock["t"]
        if k == 20 or (rearm and k == 260):
            assert core.arm(t).ok, core.diagnostics(t)["message"]
            host.sync(t)
        if rearm and k == 200:
            core.disarm(t, "test")
            host.sync(t)
        torque = 40.0 + 5.0 * math.sin(2 * math.pi * k / 100)
        hv = (0.5 * math.sin(k / 7), -0.25, 0.125 * math.cos(k / 11), 0.0)
        if not (rearm and k >= 200):        # after the disarm: no command any more
            t_ns = int(round(t * NS))
            if direct:
                host.ep.apply_command([torque, *hv], t_ns, 0, False, t_ns)
            else:
                core.on_command(torque, hv, t)
                host.send_command_frames()
        clock["t"] = t + PERIOD_S
        emu.tick(clock["t"])
    if path is not None:
        path.feed()
    counters = dict(core.counters)
    state = core.state
    host.close()
    emu.stop()
    return prof, counters, state


def _frames(log: Path) -> list[tuple[bool, int, bytes]]:
    return [(m.is_rx, m.arbitration_id, bytes(m.data)) for m in can.LogReader(str(log))]


@pytest.mark.parametrize("profile", ("bench_sim_can.yaml", "bench_vendor_fd.yaml"))
def test_engine_commands_send_the_cores_frames(tmp_path, profile) -> None:
    _, py_c, py_state = _command_run(profile, tmp_path / "python.asc", direct=False)
    _, dr_c, dr_state = _command_run(profile, tmp_path / "direct.asc", direct=True)
    py_frames, dr_frames = _frames(tmp_path / "python.asc"), _frames(tmp_path / "direct.asc")
    assert len(dr_frames) > 1000
    assert dr_frames == py_frames
    assert dr_state is py_state is BridgeState.ARMED
    for key in ("commands_accepted", "commands_while_disarmed", "watchdog_trips", "arms"):
        assert dr_c[key] == py_c[key], key


def test_rearm_does_not_revive_the_previous_armings_torque(tmp_path) -> None:
    prof, counters, state = _command_run("bench_sim_can.yaml", tmp_path / "direct.asc",
                                         direct=True, rearm=True, periods=330)
    codec = prof.codec()
    spec = codec.specs["MC_Command"]
    torques = [codec.decode(fid, data).signals["torque_ref_nm"]
               for rx, fid, data in _frames(tmp_path / "direct.asc")
               if not rx and fid == spec.frame_id]
    assert state is BridgeState.ARMED and counters["arms"] == 2   # armed again, no trip
    assert max(abs(t) for t in torques) > 30.0          # the first arming's commands went out
    # armed again for 70 periods without a command since: every frame carries 0 N·m
    assert torques[-50:] == [0.0] * 50


def test_a_command_after_the_watchdog_deadline_does_not_restart_torque(tmp_path) -> None:
    """The engine's window at a command's receipt: past the deadline it is shut (the core's
    watchdog trips before it takes a command), even when no frame went out in between."""
    prof = _profile("bench_sim_can.yaml")
    core, host, emu, _, clock, set_cycle = _bench(prof, tmp_path / "direct.asc")
    plan = state_plan(host, core, StampSmoother(int(round(set_cycle * NS))),
                      mono_to_wall_ns=0)
    path = DirectPath(host, NO_RCL, subscription=0, publisher=0, state=plan, wake_every=10)
    path.enable(True, True)

    def command(torque: float) -> None:
        t_ns = int(round(clock["t"] * NS))
        host.ep.apply_command([torque, 0.0, 0.0, 0.0, 0.0], t_ns, 0, False, t_ns)

    for k in range(60):
        if k == 20:
            assert core.arm(clock["t"]).ok
            host.sync(clock["t"])
        command(30.0)
        clock["t"] += PERIOD_S
        emu.tick(clock["t"])
    # the controller stalls longer than the watchdog age, no frame in between, then resumes
    clock["t"] += core.config.watchdog_age_s + 0.002
    command(30.0)
    assert host.ep.take_commands()["last"][4] is False      # not into the live content
    for _ in range(20):
        command(30.0)
        clock["t"] += PERIOD_S
        emu.tick(clock["t"])
    path.feed()
    assert core.state is BridgeState.DISARMED
    assert core.counters["watchdog_trips"] == 1
    host.close()
    emu.stop()
    spec = prof.codec().specs["MC_Command"]
    torques = [prof.codec().decode(fid, data).signals["torque_ref_nm"]
               for rx, fid, data in _frames(tmp_path / "direct.asc")
               if not rx and fid == spec.frame_id]
    assert max(torques) == pytest.approx(30.0, abs=0.1)
    assert torques[-15:] == [0.0] * 15              # the 21 commands after the stall: none


def test_command_stamps_recorded_when_asked_after_the_start(tmp_path) -> None:
    """The latency benchmark asks for the armed commands' (round(100 torque), stamp) once the
    node runs: recorded from then on, the disarmed ones not."""
    prof = _profile("bench_sim_can.yaml")
    core, host, emu, _, clock, set_cycle = _bench(prof)
    plan = state_plan(host, core, StampSmoother(int(round(set_cycle * NS))),
                      mono_to_wall_ns=0)
    path = DirectPath(host, NO_RCL, subscription=0, publisher=0, state=plan, wake_every=10)
    path.enable(True, True)
    path.record_stamps(True)
    for k in range(40):
        if k == 20:
            assert core.arm(clock["t"]).ok
            host.sync(clock["t"])
        t_ns = int(round(clock["t"] * NS))
        host.ep.apply_command([10.0 + 0.01 * k, 0.0, 0.0, 0.0, 0.0], t_ns, 1000 + k, False,
                              t_ns)
        clock["t"] += PERIOD_S
        emu.tick(clock["t"])
    path.feed()
    host.close()
    emu.stop()
    assert path.stamps == [(round(100 * (10.0 + 0.01 * k)), 1000 + k) for k in range(20, 40)]
