"""The one-process emulated bench on both paths, in lockstep, without ROS: the compiled path
(engine host + engine emulator on the in-process loopback) sends and receives the very frames
of the Python path (HostLoop + the emulator's python-can port on the virtual bus) -- the same
bytes in the same order, period after period, both directions (read back from each path's
CAN log with python-can's reader) -- and its safety core ends in the same state. On the
shipped bench and on the example vendor bench (29-bit ids, other units, XOR / CRC-8 AUTOSAR /
E2E profile 1 / sum-complement protection, a multiplexed status message, a float speed), in
its CAN FD and its classic variant; the example run's frames, read back with plain cantools and
the example DBC, carry the commanded torques and the emulator's speeds."""
from __future__ import annotations

import math
import uuid
import warnings
from pathlib import Path

import can
import cantools
import numpy as np
import pytest

from conftest import DrivenHost
from ieds_bench_bridge.bridge_config import set_reference
from ieds_bench_bridge.can import native
from ieds_bench_bridge.can.bridge_core import BridgeCore, BridgeState
from ieds_bench_bridge.can.bus import HostLoop, open_bus
from ieds_bench_bridge.can.native_host import NativeHost
from ieds_bench_bridge.can.profile import load_profile
from ieds_bench_bridge.emulator import BenchEmulator

_canio = native.engine()
PERIOD_S = 0.001
PROFILES = ("bench_sim_can.yaml", "bench_vendor_fd.yaml", "bench_vendor_classic.yaml")


def _profile(name: str):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return load_profile(name).with_changes(channel=f"nb-{uuid.uuid4().hex[:6]}")


def _state_set(prof) -> tuple[frozenset[str], str]:
    """The received messages of the shortest cycle (the bridge's rule) and the reference."""
    rx = prof.received_by_host
    fastest = min(prof.cycle_times_s[n] for n in rx)
    members = frozenset(n for n in rx if prof.cycle_times_s[n] <= fastest * 1.0001)
    return members, set_reference(members, prof)


def _bench(path: str, prof, log: Path | None, on_frame=None, **emu_kw):
    """(core, host, emulator) of one path on ``prof`` in lockstep at a simulated clock."""
    clock = {"t": 1000.0}
    now = lambda: clock["t"]  # noqa: E731
    core = BridgeCore(prof)
    members, ref = _state_set(prof)
    emu_kw.setdefault("initial_speed_rad_s", 314.159)
    emu_kw.setdefault("initial_load_nm", 40.0)
    if path == "python":
        host = HostLoop(prof, core, open_bus(prof), log, on_frame, clock=now)
        emu = BenchEmulator(prof, bus=open_bus(prof), host=host, clock=now, **emu_kw)
        emu._own_bus = True
    else:
        hub = _canio.LoopbackHub()
        host = NativeHost(prof, core, state_set=members, set_ref=ref, log_path=log, hub=hub,
                          clock=now, driven=True)
        emu = BenchEmulator(prof, hub=hub, driven=True, host=DrivenHost(host), clock=now,
                            **emu_kw)
    emu.port.start()
    return core, host, emu, clock


def _run(path: str, log: Path, periods: int = 600, profile: str = "bench_sim_can.yaml",
         record=None) -> tuple[BridgeCore, dict, int]:
    prof = _profile(profile)
    core, host, emu, clock = _bench(path, prof, log, on_tick=record)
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


@pytest.mark.parametrize("profile", PROFILES)
def test_compiled_path_sends_and_receives_the_python_paths_frames(tmp_path, profile) -> None:
    core_py, st_py, armed_py = _run("python", tmp_path / "py.blf", profile=profile)
    core_nat, st_nat, armed_nat = _run("native", tmp_path / "nat.blf", profile=profile)
    assert armed_py == armed_nat is not None
    py, nat = _frames(tmp_path / "py.blf"), _frames(tmp_path / "nat.blf")
    per_period = 8 if "classic" not in profile else 2   # both directions, every period
    assert len(py) > 600 * per_period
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
    # the load reversal: a dynamometer command with -40 N·m x 8.5 on the wheel side went out
    prof = _profile(profile)
    b = prof.bench_map.binding("dyn_load_torque")
    dbc = cantools.database.load_file(str(prof.dbc_path))
    msg = dbc.get_message_by_name(b.message)
    dyn = [msg.decode(d) for rx, i, d in nat if not rx and i == msg.frame_id]
    assert any(math.isclose(m[b.signal], -340.0, abs_tol=0.1) for m in dyn)
    assert core_nat.value("dc_bus_voltage") == core_py.value("dc_bus_voltage") == 350.0


def test_example_bench_frames_read_back_with_cantools(tmp_path) -> None:
    """The example FD bench's CAN log, decoded by plain cantools with the example DBC (its
    units: N·m with an offset, rpm, km/h, a negative sign on the torque flange): the torque
    frames carry the commanded torques, the feedback frames the emulator's speeds and
    torques, every frame its protection (computed here from the definitions, bit by bit)."""
    seen: list[tuple[float, float, float, float]] = []

    def record(emu) -> None:      # after each tick: what the plant reports this period
        out = emu.output
        j = 5 if emu.config.dyno_bench else 6       # the vehicle the dynamometer emulates
        seen.append((float(out.velocity[0]), float(out.velocity[5]), float(out.effort[5]),
                     float(out.velocity[j])))

    core, _, armed = _run("native", tmp_path / "ex.blf", profile="bench_vendor_fd.yaml",
                          record=record)
    db = cantools.database.load_file(str(_profile("bench_vendor_fd.yaml").dbc_path))
    frames = list(can.LogReader(str(tmp_path / "ex.blf")))
    by: dict[str, list[tuple[can.Message, dict]]] = {}
    for m in frames:
        assert m.is_extended_id
        msg = db.get_message_by_frame_id(m.arbitration_id)
        by.setdefault(msg.name, []).append((m, msg.decode(m.data, decode_choices=False)))
    # the commands: every torque frame while armed carries that period's command (0.1 N·m)
    live = [d["InvCtrl_TqReq"] for _, d in by["PC_InvCtrl"] if d["InvCtrl_Mode"] == 2]
    want = [40.0 + 5.0 * math.sin(2 * math.pi * k / 100) for k in range(armed, 600)]
    assert len(live) >= 500
    np.testing.assert_allclose(live, want[:len(live)], atol=0.05 + 1e-9)
    disarmed = [d for _, d in by["PC_InvCtrl"][:armed]]
    assert all(d["InvCtrl_TqReq"] == 0.0 and d["InvCtrl_Mode"] == 1 for d in disarmed)
    # the feedback: the emulator's speeds and the flange torque (positive braking: -Ta)
    rpm = 2 * math.pi / 60
    fast = by["INV_Fast"]
    dyno = by["DYNO_Fast"]
    veh = by["DYNO_VehSim"]
    n = min(len(fast), len(seen))
    assert n >= 590
    ref = np.array(seen[:n])
    np.testing.assert_allclose([d["Fast_MotSpd"] * rpm for _, d in fast[:n]], ref[:, 0],
                               atol=0.001 * rpm + 1e-9)
    np.testing.assert_allclose([d["Dy_WhlSpd"] * rpm for _, d in dyno[:n]], ref[:, 1],
                               atol=0.000125 * rpm + 1e-9)
    np.testing.assert_allclose([-d["Dy_ShaftTq"] for _, d in dyno[:n]], ref[:, 2], atol=0.05)
    np.testing.assert_allclose([d["Vs_VehSpd"] / 3.6 / 0.315 for _, d in veh[:n]],
                               ref[:, 3], rtol=2e-7)
    # the protection, from the definitions (bitwise CRCs, not the package's tables)
    def crc8_bitwise(data: bytes, poly: int, init: int, xorout: int) -> int:
        crc = init
        for byte in data:
            crc ^= byte
            for _ in range(8):
                crc = ((crc << 1) ^ poly) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        return crc ^ xorout

    def xor(data: bytes) -> int:
        out = 0
        for byte in data:
            out ^= byte
        return out

    for m, _ in by["PC_InvCtrl"]:
        assert m.data[0] == xor(m.data[1:])
    for m, _ in by["PC_InvHarm"]:
        assert m.data[7] == crc8_bitwise(m.data[:7], 0x2F, 0xFF, 0xFF)
    ctrs = []
    for m, d in by["PC_DynoCmd"]:
        assert m.data[0] == crc8_bitwise(bytes((0x20, 0x0B)) + m.data[1:], 0x1D, 0x00, 0x00)
        ctrs.append(d["DynCmd_E2ECtr"])
    assert max(ctrs) == 14 and all((b - a) % 15 == 1 for a, b in zip(ctrs, ctrs[1:]))
    for m, _ in by["PC_Alive"]:
        assert m.data[3] == 0xFF - (sum(m.data[:3]) & 0xFF)
    for m, _ in by["INV_Currents"]:
        assert m.data[7] == crc8_bitwise(m.data[:7], 0x07, 0x00, 0x00)
    for m, _ in by["INV_Status"]:
        assert m.data[7] == crc8_bitwise(m.arbitration_id.to_bytes(4, "little") + m.data[:7],
                                         0x1D, 0xFF, 0xFF)
    # the multiplexed status: its pages take turns, the bridge knows both
    pages = [d["St_Page"] for _, d in by["INV_Status"]]
    assert pages[:4] in ([0, 1, 0, 1], [1, 0, 1, 0]) and len(pages) >= 59
    assert core.value("dc_bus_voltage") == 350.0
    assert core.map.binding("inverter_state").state_of(core.value("inverter_state")) == "running"


@pytest.mark.parametrize("profile, fault", [
    ("bench_sim_can.yaml", "mc_estop"), ("bench_sim_can.yaml", "bad_crc"),
    ("bench_vendor_fd.yaml", "mc_estop"), ("bench_vendor_fd.yaml", "bad_crc"),
    ("bench_vendor_fd.yaml", "mc_overtemp")])
def test_compiled_path_safety_matches_under_faults(tmp_path, profile, fault) -> None:
    """A latched MC e-stop, feedback with bad checksums (every set rejected, the watchdog of
    the feedback disarms) and an inverter fault bit (the example bench: on page 0 of its
    multiplexed status): both paths end the same way."""
    results = {}
    for path in ("python", "native"):
        prof = _profile(profile)
        core, host, emu, clock = _bench(path, prof, None, initial_speed_rad_s=0.0,
                                        initial_load_nm=0.0)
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
        results[path] = (core.state, dict(core.counters), emu.status()["mc_state"],
                         core.diagnostics(clock["t"])["values"]["faults"])
        host.stop() if path == "python" else host.close()
        emu.stop()
    assert results["native"][0] is results["python"][0]
    assert results["native"][0] is not BridgeState.ARMED
    for key in ("estops", "feedback_lost", "watchdog_trips", "arms"):
        assert results["native"][1][key] == results["python"][1][key], key
    assert results["native"][2] == results["python"][2]
    assert results["native"][3] == results["python"][3]
    if fault == "mc_overtemp":
        assert results["native"][1]["mc_fault_disarms"] >= 1
        assert results["native"][3] == "motor controller overtemp"
    if fault == "mc_estop":
        assert results["native"][0] is BridgeState.ESTOP
