"""Rebuild a closed-loop run from a recorded bag, in the shape of
:class:`ieds_controller.simulate.SimRun`, so the paper's metrics and plots are computed from bags
with exactly the code the offline runner uses (:mod:`ieds_controller.paper_results`,
:mod:`ieds_controller.plots`)."""
from __future__ import annotations

import os

import numpy as np

from ieds_controller.simulate import SimRun
from ieds_tools.bags import topics as T
from ieds_tools.bags.reader import BagReader
from ieds_tools.bags.signals import R_TYRE_M, extract_waveforms, read_topics
from ieds_tools.errors import BagError


def run_from_bag(path: str | os.PathLike[str], *, mode: str = "?", scenario: str = "?",
                 tyre_radius_m: float = R_TYRE_M, recover: bool = False) -> SimRun:
    """Read joint states, speed reference and the full-rate batches of a bag into a SimRun.

    Times are the messages' header stamps (sim time in lockstep). Loop-rate signals the bag does
    not carry (controller internals) are NaN. A bench bag (``sim-can``, ``hil``) has no
    full-rate torque: its Te, motor speed and half-shaft torque come from joint_states
    (the loop rate), linearly interpolated onto the phase-current batch's sample times (no new
    extremes: the peak-to-peak is the loop-rate one). A bench without a phase-current batch
    (classic CAN) gives NaN phase currents (no THD) on the loop-rate time base. Both contracts:
    a v2 bag's state and command carry the same signals
    (:func:`ieds_tools.bags.signals.read_topics`).

    Raises:
        MissingTopicError: the bag lacks joint states, or a plant bag its phase-current batch.
    """
    reader = BagReader(path, recover=recover)
    reader.require([T.JOINT_STATES])
    batch = reader.topics.get(T.CURRENT_ABC_BATCH)
    if (batch is None or not batch.count) and T.TORQUE_BATCH in reader.topics and (
            reader.topics[T.TORQUE_BATCH].count):
        reader.require([T.CURRENT_ABC_BATCH])           # a plant bag has both
    cols = [(f"{f}.{j}", f, j) for f in ("velocity", "effort") for j in T.JOINT_NAMES]
    data = read_topics(reader, {T.JOINT_STATES: cols,
                                T.SPEED_REFERENCE: [("ref", "vector", 0), ("load", "vector", 1)]})
    st, js = data[T.JOINT_STATES]
    if st.size == 0:
        raise BagError(f"bag {path}: no joint states")
    vel = np.stack([js[f"velocity.{j}"] for j in T.JOINT_NAMES], axis=1)
    eff = np.stack([js[f"effort.{j}"] for j in T.JOINT_NAMES], axis=1)
    ref_t: np.ndarray | list[float] = []
    if T.SPEED_REFERENCE in data:
        rst, rc = data[T.SPEED_REFERENCE]
        ref_t, ref_v, load_v = rst / 1e9, rc["ref"], rc["load"]
    t_s = st / 1e9
    order = np.argsort(t_s, kind="stable")
    # one sample per stamp: a lockstep bridge re-sends a state set (same stamp) when the
    # controller is slow to answer; the first copy is the one answered
    keep = np.ones(len(order), dtype=bool)
    keep[1:] = np.diff(t_s[order]) != 0
    order = order[keep]
    t_s = t_s[order]
    velocity = vel[order]
    effort = eff[order]
    if len(ref_t):
        rt = np.asarray(ref_t)
        speed_ref = np.interp(t_s, rt, np.asarray(ref_v))
        load = np.interp(t_s, rt, np.asarray(load_v))
    else:
        speed_ref = np.full(len(t_s), np.nan)
        load = np.full(len(t_s), np.nan)
    lo, hi = float(t_s[0]) - 0.01, float(t_s[-1]) + 0.01
    if batch is None or not batch.count:     # a classic bench: no waveforms, the loop rate
        dt = float(np.median(np.diff(t_s))) if len(t_s) > 1 else 1e-3
        torque_full = _loop_rate_torque(t_s, t_s, velocity, effort)
        n = len(t_s)
        nan = np.full(n, np.nan)
        return SimRun(scenario=scenario, mode=mode, t_s=t_s, velocity=velocity, effort=effort,
                      i_dq=np.full((n, 2), np.nan), harmonic_current=np.full((n, 4), np.nan),
                      speed_ref_rad_s=speed_ref, load_torque_nm=load, torque_ref_nm=nan,
                      torque_target_nm=nan, pd_correction_nm=nan,
                      harmonic_v=np.full((n, 4), np.nan), batch_dt_s=dt,
                      i_abc_full=np.full((n, 3), np.nan), torque_full=torque_full,
                      tyre_radius_m=tyre_radius_m, full_t0_s=float(t_s[0]))
    ia = extract_waveforms(reader, T.CURRENT_ABC_BATCH, lo, hi)
    names_i = list(ia)
    i_abc_full = np.stack([ia[n].v for n in names_i[:3]], axis=1)
    info = reader.topics.get(T.TORQUE_BATCH)
    if info is not None and info.count:
        tq = extract_waveforms(reader, T.TORQUE_BATCH, lo, hi)
        names_t = list(tq)
        torque_full = np.stack([tq[n].v for n in names_t[:3]], axis=1)
        dt_full = float(tq[names_t[0]].dt_s)
        t0_full = float(tq[names_t[0]].t[0])
    else:                   # a bench bag: the loop-rate signals on the current's time base
        w = ia[names_i[0]]
        tb = np.asarray(w.t, dtype=float)
        torque_full = _loop_rate_torque(tb, t_s, velocity, effort)
        dt_full = float(w.dt_s)
        t0_full = float(tb[0])
    n_full = min(len(torque_full), len(i_abc_full))
    nan = np.full(len(t_s), np.nan)
    run = SimRun(scenario=scenario, mode=mode, t_s=t_s, velocity=velocity, effort=effort,
                 i_dq=np.full((len(t_s), 2), np.nan), harmonic_current=np.full((len(t_s), 4),
                                                                              np.nan),
                 speed_ref_rad_s=speed_ref, load_torque_nm=load, torque_ref_nm=nan,
                 torque_target_nm=nan, pd_correction_nm=nan,
                 harmonic_v=np.full((len(t_s), 4), np.nan), batch_dt_s=dt_full,
                 i_abc_full=i_abc_full[:n_full], torque_full=torque_full[:n_full],
                 tyre_radius_m=tyre_radius_m, full_t0_s=t0_full)
    return run


def _loop_rate_torque(t_full_s: np.ndarray, t_s: np.ndarray, velocity: np.ndarray,
                      effort: np.ndarray) -> np.ndarray:
    """(N, 3) Te, motor speed, half-shaft torque of the loop-rate signals, linearly
    interpolated onto ``t_full_s`` (the ``torque_full`` columns of a SimRun)."""
    return np.stack([np.interp(t_full_s, t_s, effort[:, 0]),
                     np.interp(t_full_s, t_s, velocity[:, 0]),
                     np.interp(t_full_s, t_s, effort[:, 5])], axis=1)


def bench_sampled(run: SimRun, current_dt_s: float = 1e-4) -> SimRun:
    """``run`` as the bench samples it, to compare a simulated run with a bench (CAN) run like
    with like: the torque signals at the loop rate only (joint_states: the bench has no
    full-rate torque, :func:`run_from_bag`) and the phase currents decimated to the bench's
    MC_PhaseCurrentFD sampling (every ``current_dt_s``, the last sample of each interval).

    Args:
        run: a full-rate run (offline, or a lockstep bag of the plant node).
        current_dt_s: the bench's phase-current sample period [s] (a multiple of the run's).
    """
    import dataclasses

    step = int(round(current_dt_s / run.batch_dt_s))
    if step < 1 or abs(step * run.batch_dt_s - current_dt_s) > 1e-3 * current_dt_s:
        raise BagError(f"bench sampling {current_dt_s} s is not a multiple of the run's "
                       f"{run.batch_dt_s} s")
    t_full = run.t_full_s
    tb = t_full[step - 1::step]
    ia = run.i_abc_full[step - 1::step]
    torque = _loop_rate_torque(tb, run.t_s, run.velocity, run.effort)
    return dataclasses.replace(run, batch_dt_s=step * run.batch_dt_s, i_abc_full=ia,
                               torque_full=torque, full_t0_s=float(tb[0]))
