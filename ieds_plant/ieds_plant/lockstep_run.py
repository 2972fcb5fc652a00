"""The plant node's lockstep loop (docs/ros.md, Lockstep), ROS-free: the node is a
:class:`~ieds_plant.run_io.PlantPort`.

Per period k (t_k = (k + 1) x period, plant time): publish ``/ieds/state`` stamped t_k (and,
every N periods, the batches and ``/clock``), wait for ``/ieds/command`` stamped t_k, make sure
the load the command assumes has arrived, step the plant with the command and that load. With
a recorder the plant stays within ``recorder_window_periods`` of its progress. Deterministic:
nothing depends on wall time.
"""
from __future__ import annotations

import time
from typing import TYPE_CHECKING

from ieds_common import diagnostics as dg
from ieds_common.errors import LockstepTimeout
from ieds_plant.run_io import PlantPort

if TYPE_CHECKING:
    from ieds_plant.plant import PlantOutput

NS = 1_000_000_000
#: Re-publish the first state while it is unanswered, this often [s] (it or its answer may be
#: lost at the start, before both sides have matched -- reliable delivery would repeat it only
#: at the next heartbeat, 3 s; the controller answers a repeated state again, the recorder
#: writes it once). Later states need no resend: reliable delivery is established by then.
RESEND_S = 0.5


def first_period(node: PlantPort) -> PlantOutput:
    """State 0: one period at the operating point's steady torque from the reset state (as
    the offline runner ``ieds_controller.simulate`` starts), so every published state, state 0
    included, is a real period output with its batch."""
    s = node.settings
    t_motor = node.plant.reset(s.initial_speed_rad_s, s.initial_load_nm, s.road_load)
    node.supervisor.applied = t_motor
    return node.plant.step(t_motor, None, s.initial_load_nm)


def run_lockstep(node: PlantPort) -> None:
    """Run until the duration, a signal, or a lifecycle cleanup/shutdown; then finish.

    Raises:
        LockstepTimeout: the controller (or the recorder) stopped answering.
    """
    s = node.settings
    stats, cmd, ls, loop = node.stats, node.cmd, node.ls, node.loop
    period = node.period_ns
    n_end = int(round(s.duration_s / (period / NS))) if s.duration_s > 0 else -1
    k = 0
    t_ns = period                 # stamps are plant time: state 0 is after one period
    out = first_period(node)
    node.publish_state(out, t_ns)
    node.publish_rest(out, t_ns)
    wall0 = time.monotonic()
    stats.loop_t0 = wall0
    next_diag = wall0 + s.diagnostics_period_s
    next_prog = wall0 + (s.progress_period_s or 1e9)
    last_k, last_wall = 0, wall0
    reason = "duration reached"
    answered = {"command": -1}
    last = out

    def resend() -> None:
        node.publish_state(last, t_ns)

    def slow() -> None:
        node.diagnose(t_ns, dg.WARN, "lockstep: waiting for the controller",
                      {"waiting_for_stamp_s": t_ns / NS})

    def stamps() -> dict[str, int]:
        answered["command"] = cmd.stamp
        return answered

    def load() -> float:
        return node.loads.update(t_ns)

    def assumed() -> float:
        return cmd.load_assumed

    try:
        while True:
            ls.wait_answer(t_ns, stamps, period_ns=period, trigger="command", on_slow=slow,
                           resend=resend if k == 0 else None, resend_s=RESEND_S)
            if not node.active:
                node.pause()
            if node.end_reason is not None:
                reason = node.end_reason
                break
            if node.stop:
                reason = "stopped by signal"
                break
            if k == n_end:
                break
            ls.sync_load(t_ns, load, assumed, s.load_sync_timeout_s)
            node.apply_pending_params()
            out = node.plant.step(cmd.t_ref, cmd.hv, node.loads.load)
            node.supervisor.applied = cmd.t_ref
            k += 1
            stats.steps = k
            t_ns = (k + 1) * period
            if s.wait_for_recorder:
                ls.wait_recorder(t_ns, lambda: node.recorder_progress,
                                 s.recorder_window_periods * period)
            node.publish_state(out, t_ns)
            node.publish_rest(out, t_ns)
            last = out
            now = time.monotonic()
            if now >= next_diag:
                rate = (k - last_k) / (now - last_wall)
                last_k, last_wall = k, now
                next_diag = now + s.diagnostics_period_s
                node.diagnose(t_ns, extra={"steps_per_s": rate})
                loop.housekeeping(force=True)
            if now >= next_prog:
                next_prog = now + s.progress_period_s
                node.progress(t_ns / NS, (k / (now - wall0)) if now > wall0 else 0.0)
            loop.housekeeping()
    except LockstepTimeout:
        node.diagnose(t_ns, dg.ERROR, "lockstep: controller timeout")
        raise
    stats.loop_t1 = time.monotonic()
    wall = stats.loop_t1 - wall0
    node.flush(t_ns)
    node.finish(t_ns, reason if k != n_end else "duration reached")
    node.log_info(f"lockstep: {k} steps in {wall:.2f} s = "
                  f"{k / wall if wall > 0 else 0:.0f} steps/s")
