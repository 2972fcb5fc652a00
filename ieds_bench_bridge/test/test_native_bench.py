"""The one-process emulated bench on both paths, in lockstep, without ROS: the compiled path
(engine host + engine emulator on the in-process loopback) sends and receives the very frames
of the Python path (HostLoop + the emulator's python-can port on the virtual bus) -- the same
bytes in the same order, period after period, both directions (read back from each path's
CAN log with python-can's reader) -- and its safety core ends in the same state."""
from __future__ import annotations

import math
import uuid
import warnings
from pathlib import Path

import can
import pytest

from ieds_bench_bridge.can import native
from ieds_bench_bridge.can.bridge_core import BridgeCore, BridgeState
from ieds_bench_bridge.can.bus import HostLoop, open_bus
from ieds_bench_bridge.can.native_host import NativeHost
from ieds_bench_bridge.can.profile import load_profile
from ieds_bench_bridge.emulator import BenchEmulator

_canio = native.engine()
PERIOD_S = 0.001
SET = ("MC_Feedback1", "MC_CurrentDQ", "MC_HarmonicCurrent", "MC_PhaseCurrentFD", "DYN_Feedback",
       "DYN_VehicleSim")


class _Driven:
    """The emulator's host hooks onto a NativeHost driven at simulated times."""

    def __init__(self, host: NativeHost) -> None:
        self.host = host
        self.sets: list = []

    def before_tick(self, now_s: float) -> None:
        self.host.tick(now_s)

    def after_tick(self, now_s: float) -> None:
        self.sets.extend(self.host.receive(now_s))


def _run(path: str, log: Path, periods: int = 600) -> tuple[BridgeCore, dict, int]:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        prof = load_profile("bench_sim_can.yaml").with_changes(
            channel=f"nb-{uuid.uuid4().hex[:6]}")
    clock = {"t": 1000.0}
    now = lambda: clock["t"]  # noqa: E731
    core = BridgeCore(prof)
    sets = []
    if path == "python":
        host = HostLoop(prof, core, open_bus(prof), log, lambda rf: sets.append(rf), clock=now)
        emu = BenchEmulator(prof, bus=open_bus(prof), initial_speed_rad_s=314.159,
                            initial_load_nm=40.0, host=host, clock=now)
        emu._own_bus = True
    else:
        hub = _canio.LoopbackHub()
        host = NativeHost(prof, core, state_set=SET, set_ref="MC_Feedback1", log_path=log,
                          hub=hub, clock=now, driven=True)
        hooks = _Driven(host)
        emu = BenchEmulator(prof, hub=hub, driven=True, initial_speed_rad_s=314.159,
                            initial_load_nm=40.0, host=hooks, clock=now)
    emu.port.start()
    armed_at = None
    for k in range(periods):
        t = clock["t"]
        if armed_at is None and k >= 20:
            if core.arm(t).ok:
                armed_at = k
                if path == "native":
                    host.sync(t)
        torque = 40.0 + 5.0 * math.sin(2 * math.pi * k / 100)
        hv = (0.5 * math.sin(k / 7), -0.25, 0.125 * math.cos(k / 11), 0.0)
        core.on_command(torque, hv, t)
        if k == 300:
            core.on_load_torque(-40.0, t)        # the load reversal goes out on change
        clock["t"] = t + PERIOD_S
        emu.tick(clock["t"])
    st = host.stats()
    host.stop() if path == "python" else host.close()
    emu.stop()
    return core, st, armed_at


def _frames(log: Path) -> list[tuple[bool, int, bytes]]:
    return [(m.is_rx, m.arbitration_id, bytes(m.data)) for m in can.LogReader(str(log))]


def test_compiled_path_sends_and_receives_the_python_paths_frames(tmp_path) -> None:
    core_py, st_py, armed_py = _run("python", tmp_path / "py.blf")
    core_nat, st_nat, armed_nat = _run("native", tmp_path / "nat.blf")
    assert armed_py == armed_nat is not None
    py, nat = _frames(tmp_path / "py.blf"), _frames(tmp_path / "nat.blf")
    assert len(py) > 600 * 8                       # both directions, every period
    first_diff = next((i for i, (a, b) in enumerate(zip(py, nat)) if a != b), None)
    assert first_diff is None and len(py) == len(nat), (
        first_diff, py[first_diff - 2:first_diff + 3] if first_diff else None,
        nat[first_diff - 2:first_diff + 3] if first_diff else None)
    assert st_nat["codec"]["total_rejected"] == st_py["codec"]["total_rejected"] == 0
    assert st_nat["codec"]["accepted"] == st_py["codec"]["accepted"]
    assert st_nat["sent"] == st_py["sent"]
    assert core_nat.state is core_py.state is BridgeState.ARMED
    for key in ("arms", "watchdog_trips", "feedback_lost", "commands_accepted",
                "feedback_frames", "event_frames"):
        assert core_nat.counters[key] == core_py.counters[key], key
    # the load reversal: a DYN_Command with -40 N·m x 8.5 on the wheel side went out at once
    import cantools

    dbc = cantools.database.load_file(str(load_profile("bench_sim_can.yaml").dbc_path))
    dyn = [dbc.decode_message(i, d) for rx, i, d in nat if not rx and i == 0x0B0]
    assert any(math.isclose(m["dyn_load_torque_nm"], -340.0, abs_tol=0.1) for m in dyn)


@pytest.mark.parametrize("fault", ["mc_estop", "bad_crc"])
def test_compiled_path_safety_matches_under_faults(tmp_path, fault) -> None:
    """A latched MC e-stop, and feedback with bad CRCs (every set rejected, the watchdog of the
    feedback disarms): both paths end the same way."""
    results = {}
    for path in ("python", "native"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            prof = load_profile("bench_sim_can.yaml").with_changes(
                channel=f"nf-{uuid.uuid4().hex[:6]}")
        clock = {"t": 1000.0}
        now = lambda c=clock: c["t"]  # noqa: E731
        core = BridgeCore(prof)
        if path == "python":
            host = HostLoop(prof, core, open_bus(prof), None, None, clock=now)
            emu = BenchEmulator(prof, bus=open_bus(prof), host=host, clock=now)
            emu._own_bus = True
        else:
            hub = _canio.LoopbackHub()
            host = NativeHost(prof, core, state_set=SET, set_ref="MC_Feedback1", hub=hub,
                              clock=now, driven=True)
            emu = BenchEmulator(prof, hub=hub, driven=True, host=_Driven(host), clock=now)
        emu.port.start()
        for k in range(400):
            t = clock["t"]
            if k == 30:
                assert core.arm(t).ok, core.diagnostics(t)["message"]
                if path == "native":
                    host.sync(t)
            if k == 100:
                emu.set_fault(fault)
            core.on_command(5.0, None, t)
            clock["t"] = t + PERIOD_S
            emu.tick(clock["t"])
            if path == "native":
                host.poll()
        results[path] = (core.state, dict(core.counters), emu.status()["mc_state"])
        host.stop() if path == "python" else host.close()
        emu.stop()
    assert results["native"][0] is results["python"][0]
    assert results["native"][0] is not BridgeState.ARMED
    for key in ("estops", "feedback_lost", "watchdog_trips", "arms"):
        assert results["native"][1][key] == results["python"][1][key], key
    assert results["native"][2] == results["python"][2]
