"""The reference bench bag: what the bridge and the controller would publish during
:func:`ieds_bench_bridge.emulator.closed_loop.run_closed_loop`, written with the bag writer.
"""
from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from ieds_bench_bridge.can.mapping import BATCH_ROLES, HARMONIC_CURRENT_ROLES
from ieds_bench_bridge.emulator import BenchEmulator
from ieds_bench_bridge.emulator.config import FD_SAMPLES
from ieds_bench_bridge.errors import EmulatorError
from ieds_controller.pdhci import StepValues
from ieds_plant.params import PlantParams, load_params
from ieds_tools.bags import topics as T
from ieds_tools.bags.writer import BagWriter


class ReferenceBagWriter:
    """What the bridge and the controller would publish, written with BagWriter (rosbags)."""

    def __init__(self, path: str | Path, scenario: Any, mode: str, emu: BenchEmulator,
                 custom_data: Mapping[str, str] | None, topics: Sequence[str] | None = None,
                 batch_window_s: tuple[float, float] | None = None) -> None:
        self.T = T
        every = [T.JOINT_STATES, T.HARMONIC_CURRENT, T.CURRENT_DQ, T.CURRENT_ABC,
                 T.CURRENT_ABC_BATCH, T.MOTOR_TORQUE, T.HARMONIC_VOLTAGE, T.SPEED_REFERENCE,
                 T.LOAD_TORQUE, T.DIAGNOSTICS]
        if topics is not None:
            bad = [t for t in topics if t not in every]
            if bad:
                raise EmulatorError(f"cannot record {', '.join(bad)} (can: {', '.join(every)})")
        self.topics = list(topics) if topics is not None else every
        self.want = set(self.topics)
        self.batch_window = batch_window_s
        cfg = emu.config
        meta = {
            "ieds.source": "bench-emulator (run_closed_loop: the whole CAN path, lockstep)",
            "ieds.scenario": scenario.name, "ieds.controller": mode, "ieds.mode": "bench",
            "ieds.rate_hz": f"{1.0 / emu.period_s:g}",
            "ieds.duration_s": f"{scenario.duration_s:g}",
            "ieds.bench.dyno_bench": str(cfg.dyno_bench).lower(),
            "ieds.bench.plant": json.dumps(_param_diff(emu.model_params)),
            "ieds.bench.emulator": json.dumps({
                "latency_ms": cfg.latency_s * 1e3, "jitter_ms": cfg.jitter_s * 1e3,
                "command_latency_ms": cfg.command_latency_s * 1e3, "drop_rate": cfg.drop_rate,
                "noise": dict(cfg.noise), "bias": dict(cfg.bias), "seed": cfg.seed}),
            **(custom_data or {}),
        }
        self.writer = BagWriter(path, self.topics, flush_interval_s=None, strict=True,
                                custom_data=meta)
        self.last_load: float | None = None
        self.next_diag = 0.0

    def period(self, stamp: int, core: Any, out_c: StepValues, ref: float, load: float,
               now_s: float, plant_t_s: float) -> None:
        T, w, want = self.T, self.writer, self.want
        if not all(core.received(r) for r in ("motor_speed", "shaft_torque", "road_load")):
            return                    # as the bridge: no state before the first feedback
        if T.JOINT_STATES in want:
            js = core.joint_states()
            w.write(T.JOINT_STATES, stamp, T.joint_state_msg(stamp, js.name, js.position,
                                                             js.velocity, js.effort))
        if core.received("harmonic_current_d5") and T.HARMONIC_CURRENT in want:
            w.write(T.HARMONIC_CURRENT, stamp, T.joint_state_msg(
                stamp, ("d5", "q5", "d7", "q7"), tuple(core.values(HARMONIC_CURRENT_ROLES)),
                (core.omega_e_radps(),)))
        if core.received("i_d") and T.CURRENT_DQ in want:
            i_d, i_q, theta = core.values(("i_d", "i_q", "theta_e"))
            w.write(T.CURRENT_DQ, stamp, T.vector3_stamped(stamp, i_d, i_q, theta))
        if core.received("phase_batch_a_0") and (T.CURRENT_ABC in want
                                                  or T.CURRENT_ABC_BATCH in want):
            ia, ib, ic = ([*core.values([trio[p] for trio in BATCH_ROLES])] for p in range(3))
            dt_ns = int(core.value("phase_batch_sample_period")) * 1000
            if T.CURRENT_ABC in want:
                w.write(T.CURRENT_ABC, stamp, T.vector3_stamped(stamp, ia[-1], ib[-1], ic[-1]))
            win = self.batch_window
            if T.CURRENT_ABC_BATCH in want and (win is None or win[0] <= plant_t_s <= win[1]):
                first = stamp - (FD_SAMPLES - 1) * dt_ns
                w.write(T.CURRENT_ABC_BATCH, first, T.batch_msg(
                    first, dt_ns, ("i_a", "i_b", "i_c"), ia, ib, ic))
        if load != self.last_load and T.LOAD_TORQUE in want:
            self.last_load = load
            w.write(T.LOAD_TORQUE, stamp, T.wrench_stamped(stamp, torque=(0.0, 0.0, load)))
        if T.SPEED_REFERENCE in want:
            w.write(T.SPEED_REFERENCE, stamp, T.vector3_stamped(stamp, ref, load))
        if T.HARMONIC_VOLTAGE in want:
            w.write(T.HARMONIC_VOLTAGE, stamp, T.joint_state_msg(
                stamp, ("d5", "q5", "d7", "q7"), out_c.harmonic_v))
        if T.MOTOR_TORQUE in want:
            force = (out_c.torque_target_nm, out_c.pd_correction_nm, load)
            w.write(T.MOTOR_TORQUE, stamp,
                    T.wrench_stamped(stamp, force, (0.0, 0.0, out_c.torque_ref_nm)))
        if now_s >= self.next_diag and T.DIAGNOSTICS in want:
            self.next_diag = now_s + 1.0
            d = core.diagnostics(now_s)
            w.write(T.DIAGNOSTICS, stamp, T.diagnostic_array(
                stamp, [("ieds/bridge_node", d["level_code"], d["message"], d["values"])],
                hardware_id="bench-emulator"))

    def close(self) -> None:
        self.writer.close()


def _param_diff(params: PlantParams) -> dict[str, Any]:
    """Plant parameters that differ from the paper set (the bench's perturbations)."""
    base = load_params("paper", warn=False).to_flat()
    return {k: v for k, v in params.to_flat().items() if base.get(k) != v and k != "name"}
