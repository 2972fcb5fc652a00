"""Offline closed loop: the plant and the PD-HCI controller, one loop period at a time.

The same cores the ROS nodes wrap, called directly (no DDS), so a scenario runs many times
faster than real time and deterministically. :func:`run_scenario` returns every loop-rate signal
and the full-rate waveforms; :mod:`ieds_controller.paper_results` turns them into the paper's
Section 4.1 metrics.
"""
from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ieds_controller.controller_config import ControllerConfig
from ieds_controller.pdhci import Measurement, PdHciController
from ieds_controller.scenarios import Scenario
from ieds_plant import core
from ieds_plant.params import PlantParams
from ieds_plant.plant import Plant


@dataclass
class SimRun:
    """Signals of one closed-loop run (SI units).

    Loop-rate arrays have shape (n,) or (n, k), one row per loop period, sampled at the end of
    the period ``t_s``; full-rate arrays have one row per plant sub-step (``batch_dt_s``).

    Attributes:
        scenario: scenario name.
        mode: controller mode.
        t_s: (n,) time [s].
        velocity: (n, 7) joint speeds [rad/s] (period means, ``JOINT_NAMES`` order).
        effort: (n, 7) joint efforts [N·m] (docs/interfaces.md).
        i_dq: (n, 2) currents [A].
        harmonic_current: (n, 4) d5, q5, d7, q7 [A].
        speed_ref_rad_s: (n,) motor-speed reference.
        load_torque_nm: (n,) motor-side load torque.
        torque_ref_nm, torque_target_nm, pd_correction_nm: (n,) controller outputs [N·m].
        harmonic_v: (n, 4) harmonic voltage commands [V].
        batch_dt_s: full-rate sample period [s].
        i_abc_full: (N, 3) phase currents [A].
        torque_full: (N, 3) Te [N·m], motor speed [rad/s], half-shaft torque [N·m].
        tyre_radius_m: for vehicle speed.
        full_t0_s: time of the first full-rate sample [s] (default: one period before t_s[0]).
        wall_s: wall time of the run [s].
        summary: controller gains and settings.
    """

    scenario: str
    mode: str
    t_s: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray
    i_dq: np.ndarray
    harmonic_current: np.ndarray
    speed_ref_rad_s: np.ndarray
    load_torque_nm: np.ndarray
    torque_ref_nm: np.ndarray
    torque_target_nm: np.ndarray
    pd_correction_nm: np.ndarray
    harmonic_v: np.ndarray
    batch_dt_s: float
    i_abc_full: np.ndarray
    torque_full: np.ndarray
    tyre_radius_m: float
    wall_s: float = 0.0
    summary: dict = field(default_factory=dict)
    full_t0_s: float | None = None

    @property
    def realtime_factor(self) -> float:
        """Simulated seconds per wall second."""
        return float(self.t_s[-1]) / self.wall_s if self.wall_s > 0 else math.inf

    @property
    def t_full_s(self) -> np.ndarray:
        """(N,) time of the full-rate samples [s] (start of each sub-step)."""
        t0 = self.full_t0_s
        if t0 is None:     # offline runs: the first sample opens the first period
            n_sub = self.i_abc_full.shape[0] // len(self.t_s)
            t0 = float(self.t_s[0]) - n_sub * self.batch_dt_s
        return np.arange(self.i_abc_full.shape[0]) * self.batch_dt_s + t0

    @property
    def vehicle_speed_kmh(self) -> np.ndarray:
        """(n,) vehicle speed [km/h]."""
        return self.velocity[:, 6] * self.tyre_radius_m * 3.6


def run_scenario(params: PlantParams, scenario: Scenario, mode: str = "pd-hci", *,
                 config: ControllerConfig | None = None,
                 controller_params: PlantParams | None = None,
                 progress: Callable[[float, float], None] | None = None) -> SimRun:
    """Run a scenario in closed loop.

    The plant starts at the scenario's initial operating point; each period the controller
    answers the plant's output of the previous period (one period of latency, as over DDS
    in lockstep), and the plant advances with that command and the scenario's load.

    Args:
        params: plant parameters (the controller synthesises its gains from the same set
            unless ``controller_params`` is given).
        scenario: the scenario (speed reference, load profile, road load, duration).
        mode: ``none | pd | hci | pd-hci``.
        config: controller configuration (default: the packaged one).
        controller_params: the set the controller's gains are synthesised from (default:
            ``params``); the nominal set here keeps the gains of a car whose plant deviates.
        progress: called as ``progress(t_s, duration_s)`` about every simulated 0.5 s.
    """
    ctl = PdHciController(controller_params or params, mode, params.solver.loop_period_s,
                          config=config)
    plant = Plant(params)
    dt = plant.loop_period_s
    n = int(round(scenario.duration_s / dt))
    w0 = scenario.speed_ref(0.0)
    l0 = scenario.load_torque(0.0)
    t_motor = plant.reset(w0, l0, road_load=scenario.road_load)
    # the first output: one period at the operating point's steady torque
    out = plant.step(t_motor, None, l0)
    ctl.reset(Measurement(out.t_s, out.velocity[0], out.velocity[5], out.harmonic_current,
                          out.omega_e, w0, l0, i_dq_a=out.i_dq,
                          omega_vehicle_rad_s=out.velocity[6]), torque_nm=t_motor)
    n_sub = plant.n_sub
    vec = np.empty((n, core.NO))            # packed loop-rate outputs, core.O_* layout
    full = np.empty((n * n_sub, core.NB))   # full-rate samples
    sref = np.empty(n)
    load = np.empty(n)
    tref = np.empty(n)
    ttgt = np.empty(n)
    corr = np.empty(n)
    hv_all = np.empty((n, 4))
    t = np.arange(1, n + 1) * dt + out.t_s
    every = max(1, int(round(0.5 / dt)))
    o = out.vector
    step_ctl, step_plant = ctl.step_values, plant.step_into
    speed_ref, load_at = scenario.speed_ref, scenario.load_torque
    t0 = time.perf_counter()
    tk = out.t_s
    for k in range(n):
        ref = speed_ref(tk)
        lk = load_at(tk)
        (t_ref, t_tgt, pd_corr, hv, *_rest) = step_ctl(
            tk, o[core.O_VEL], o[core.O_VEL + 5], o[core.O_HARM:core.O_HARM + 4],
            o[core.O_WE], ref, lk, o[core.O_IDQ:core.O_IDQ + 2], o[core.O_VEL + 6])
        tk = float(t[k])
        o = vec[k]
        # the load of this period is the one the controller saw at its start
        step_plant(t_ref, hv, lk, o, full[k * n_sub:(k + 1) * n_sub])
        sref[k], load[k], tref[k], ttgt[k], corr[k] = ref, lk, t_ref, t_tgt, pd_corr
        hv_all[k] = hv
        if progress is not None and (k + 1) % every == 0:
            progress(tk, scenario.duration_s)
    wall = time.perf_counter() - t0
    return SimRun(scenario=scenario.name, mode=mode, t_s=t,
                  velocity=vec[:, core.O_VEL:core.O_VEL + 7],
                  effort=vec[:, core.O_EFF:core.O_EFF + 7],
                  i_dq=vec[:, core.O_IDQ:core.O_IDQ + 2],
                  harmonic_current=vec[:, core.O_HARM:core.O_HARM + 4], speed_ref_rad_s=sref,
                  load_torque_nm=load, torque_ref_nm=tref, torque_target_nm=ttgt,
                  pd_correction_nm=corr, harmonic_v=hv_all, batch_dt_s=plant.dt_s,
                  i_abc_full=full[:, core.B_IA:core.B_IC + 1],
                  torque_full=full[:, core.B_TE:core.B_TSHAFT + 1],
                  tyre_radius_m=params.vehicle.tyre_radius_m, wall_s=wall,
                  summary=ctl.summary())


def stderr_progress(label: str) -> Callable[[float, float], None]:
    """A progress callback printing ``label t/T s (pct)`` on one stderr line."""
    start = time.perf_counter()

    def show(t_s: float, total_s: float) -> None:
        el = time.perf_counter() - start
        end = "\n" if t_s >= total_s - 1e-9 else "\r"
        print(f"  {label}: {t_s:5.2f}/{total_s:.2f} s sim ({100 * t_s / total_s:3.0f} %), "
              f"{t_s / max(el, 1e-9):5.1f}x real time", end=end, file=sys.stderr, flush=True)

    return show
