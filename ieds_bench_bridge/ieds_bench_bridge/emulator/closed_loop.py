"""The closed loop through the whole CAN path, in lockstep and without threads: the controller
core, the host side of the bridge and the bench emulator on a private virtual bus
(:func:`run_closed_loop`). No ROS; a recorder (``ieds_tools.bags.reference``) may be plugged in.
"""
from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import can
import numpy as np

from ieds_bench_bridge.can.bus import (
    open_bus,
)
from ieds_bench_bridge.can.mapping import BATCH_ROLES, HARMONIC_CURRENT_ROLES
from ieds_bench_bridge.emulator.config import EmulatorConfig
from ieds_bench_bridge.emulator.emulator import BenchEmulator
from ieds_bench_bridge.errors import EmulatorError
from ieds_plant.params import PlantParams, load_params

if TYPE_CHECKING:                     # the controller is imported when the loop runs
    from ieds_controller.pdhci import StepValues

_BATCH_A = tuple(trio[0] for trio in BATCH_ROLES)


class PeriodRecorder(Protocol):
    """What :func:`run_closed_loop` hands every period to (e.g. a reference bag writer)."""

    def period(self, stamp: int, core: Any, out_c: StepValues, ref: float, load: float,
               now_s: float, plant_t_s: float) -> None: ...

    def close(self) -> None: ...


#: Builds a recorder once the scenario, mode and emulator exist.
RecorderFactory = Callable[[Any, str, BenchEmulator], PeriodRecorder]


#: Stamp of the first period a recorder gets from :func:`run_closed_loop` (2026-01-01 UTC).
REFERENCE_EPOCH_NS = 1_767_225_600 * 1_000_000_000
def run_closed_loop(
    scenario: str,
    mode: str = "pd-hci",
    *,
    params: PlantParams | None = None,
    config: EmulatorConfig | None = None,
    profile: str | Path = "bench_sim_can.yaml",
    delay_periods: int = 0,
    feedback: str = "can",
    duration_s: float | None = None,
    recorder: RecorderFactory | None = None,
    epoch_ns: int = REFERENCE_EPOCH_NS,
) -> dict[str, Any]:
    """The controller core against the emulated bench through the whole CAN path, in lockstep.

    Every loop period: the host (:class:`BridgeCore` + strict codec, as the bridge) sends its due
    frames, the emulator ticks (decodes them, runs the plant, encodes feedback), the host decodes
    the feedback, and :class:`ieds_controller.pdhci.PdHciController` answers the decoded state;
    its command reaches the bus ``delay_periods`` periods later than in the lockstep ROS run
    (0 = the same one-period latency). No threads or wall clock: what differs from the
    simulation is only the bench -- the DBC's quantisation, the dynamometer-bench plant, the
    emulator's deviations and the delay -- which is how the costs of latency and quantisation are
    measured (docs/can.md, "Bridge node and bench emulator").

    Args:
        scenario: scenario name or YAML (initial point, references, metric windows).
        mode: controller mode ``none | pd | hci | pd-hci``.
        params: plant parameters of the model (the controller's; the bench is derived from them
            by :func:`dyno_bench_params` unless the config says otherwise).
        config: emulator deviations (default: an ideal bench).
        profile: bench profile (cycle times; its bus is a private virtual channel here).
        delay_periods: extra command delay [loop periods].
        feedback: ``can`` (decoded frames, what the bridge publishes) or ``exact`` (the
            emulated plant's own outputs; vehicle speed as DYN_VehicleSim reports it): the
            difference is the cost of the feedback quantisation.
        duration_s: override the scenario's duration [s].
        recorder: builds a :class:`PeriodRecorder` from ``(scenario, mode, emulator)``; it gets
            every period what the bridge would publish from the decoded frames and the
            controller's commands, stamped ``epoch_ns`` + the period index (bench time,
            wall-clock-like), commands stamped with the state they answer
            (``ieds_tools.bags.reference.ReferenceBagWriter`` writes them as a bag).
        epoch_ns: stamp of the first period [ns since the epoch].

    Returns:
        ``{"metrics": {...}, "t_s", "motor_speed_radps", "half_shaft_nm", "torque_ref_nm"}``;
        metrics: speed and half-shaft torque peak-to-peak, mean and fluctuation rate over the
        scenario's ``fluctuation`` window, i_a THD and 5th/7th over its ``thd`` window (10 kHz
        MC_PhaseCurrentFD samples), torque saturation count, bridge state at the end.
    """
    import uuid

    from ieds_bench_bridge.can.bridge_core import BridgeCore
    from ieds_bench_bridge.can.bus import FrameListener
    from ieds_bench_bridge.can.profile import load_profile
    from ieds_controller import metrics as M
    from ieds_controller.pdhci import Measurement, PdHciController
    from ieds_controller.scenarios import load_scenario

    if feedback not in ("can", "exact"):
        raise EmulatorError(f"feedback must be can or exact, got {feedback!r}")
    sc = load_scenario(scenario)
    model = params if params is not None else load_params("paper", warn=False)
    prof = load_profile(profile).with_changes(
        interface="virtual", channel=f"ieds-loop-{uuid.uuid4().hex[:10]}")
    now = [1000.0]
    clock = lambda: now[0]  # noqa: E731 - the simulated steady clock
    emu = BenchEmulator(prof, model, config, bus=open_bus(prof),
                        initial_speed_rad_s=sc.initial_speed_rad_s,
                        initial_load_nm=sc.initial_load_nm, road_load=sc.road_load, clock=clock)
    emu._own_bus = True
    core = BridgeCore(prof)
    codec = prof.codec()
    host_bus = open_bus(prof)
    listener = FrameListener(codec, core, clock=clock)
    ctrl = PdHciController(model, mode, emu.period_s)
    period = emu.period_s
    n = int(round((duration_s or sc.duration_s) / period))
    queue: list[tuple[float, tuple[float, ...]]] = []
    t_motor = float(emu.output.effort[1] + model.motor.viscous_b_nms * sc.initial_speed_rad_s)
    ts = np.zeros(n)
    w_m, t_hs, t_ref = np.zeros(n), np.zeros(n), np.zeros(n)
    ia: list[np.ndarray] = []
    saturated = 0
    armed = False
    bag = recorder(sc, mode, emu) if recorder is not None else None
    try:
        for k in range(n):
            t = k * period
            for name, sig in core.frames_due(now[0]):
                frame = codec.encode_frame(name, sig, clamp=True)
                host_bus.send(can.Message(arbitration_id=frame.arbitration_id, data=frame.data,
                                          is_extended_id=False, is_fd=True,
                                          bitrate_switch=True))
            emu.tick(now[0])
            while (msg := host_bus.recv(0.0)) is not None:
                listener.on_message_received(msg)
            js = core.joint_states()
            have = core.received("harmonic_current_d5") and core.received("i_d")
            if feedback == "exact" or not have:
                out = emu.output
                wm, ww, we = float(out.velocity[0]), float(out.velocity[5]), float(out.omega_e)
                wv = ww if emu.config.dyno_bench else float(out.velocity[6])
                hc = np.asarray(out.harmonic_current, dtype=float).copy()
                i_dq = (float(out.i_dq[0]), float(out.i_dq[1]))
            else:
                wm, ww, we = js.velocity[0], js.velocity[5], core.omega_e_radps()
                wv = js.velocity[6]
                hc = np.array(core.values(HARMONIC_CURRENT_ROLES))
                i_d, i_q = core.values(("i_d", "i_q"))
                i_dq = (i_d, i_q)
            ref, load = sc.speed_ref(t), sc.load_torque(t)
            if k == 0:
                ctrl.reset(Measurement(t, wm, ww, hc, we, ref, load, i_dq,
                                       omega_vehicle_rad_s=wv), torque_nm=t_motor)
            out_c = ctrl.step_values(t, wm, ww, hc, we, ref, load, i_dq, wv)
            saturated += int(bool(out_c.torque_saturation))
            queue.append((out_c.torque_ref_nm, tuple(out_c.harmonic_v)))
            torque, hv = queue.pop(0) if len(queue) > delay_periods else (t_motor, (0.0,) * 4)
            core.on_command(torque, hv, now[0])
            core.on_load_torque(load, now[0])
            if not armed:
                armed = core.arm(now[0]).ok
            if core.received("phase_batch_a_0"):
                ia.append(np.array(core.values(_BATCH_A)))
            ts[k], w_m[k], t_hs[k] = emu.plant_time_s, wm, js.effort[5]
            t_ref[k] = out_c.torque_ref_nm
            if bag is not None:
                bag.period(epoch_ns + int(round(k * period * 1e9)), core, out_c, ref, load,
                           now[0], emu.plant_time_s)
            now[0] += period
    finally:
        emu.stop()
        host_bus.shutdown()
        if bag is not None:
            bag.close()
    res: dict[str, Any] = {"scenario": sc.name, "mode": mode, "delay_periods": delay_periods,
                           "feedback": feedback, "bridge_state": core.state.name,
                           "torque_saturated_steps": saturated}
    lo, hi = sc.window("fluctuation") if "fluctuation" in sc.windows else (0.0, sc.duration_s)
    sel = (ts > lo) & (ts <= hi)
    if sel.any():
        fs, fh = M.fluctuation(w_m[sel] * 30 / math.pi), M.fluctuation(t_hs[sel])
        res.update(speed_pp_rpm=fs.peak_to_peak, speed_mean_rpm=fs.mean,
                   speed_fluctuation_pct=fs.rate_pct, half_shaft_pp_nm=fh.peak_to_peak,
                   half_shaft_mean_nm=fh.mean, half_shaft_fluctuation_pct=fh.rate_pct)
    if "thd" in sc.windows and ia:
        t0, t1 = sc.window("thd")
        wave = np.concatenate(ia)
        tw = np.repeat(ts[: len(ia)], 10) - period + np.tile(np.arange(1, 11) * 1e-4, len(ia))
        pick = (tw >= t0) & (tw < t1)
        f1 = sc.initial_speed_rad_s * model.motor.pole_pairs / (2 * math.pi)
        if pick.sum() > 20 and f1 > 0:
            th = M.thd(wave[pick], 1e-4, f1)
            res.update(thd_pct=th.thd_pct, h5_pct=th.harmonics.get(5, math.nan),
                       h7_pct=th.harmonics.get(7, math.nan))
    return {"metrics": res, "t_s": ts, "motor_speed_radps": w_m, "half_shaft_nm": t_hs,
            "torque_ref_nm": t_ref}


