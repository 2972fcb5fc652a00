"""The plant node's real-time loop (docs/ros.md, Real time), ROS-free: the node is a
:class:`~ieds_plant.run_io.PlantPort`.

Paced by the steady clock at 1 / ``solver.loop_period_s``; stamps are wall time (state 0 =
the wall time when the loop starts, then exactly one period apart), no ``/clock``. At each tick
the plant waits for the answer to its latest state at most ``command_grace_periods``, then
applies the newest command it holds, steps and publishes ``/ieds/state`` at once; the period's
batch samples go out when the answer is in (or at 60 % of the period). Like the motor controller
behind CAN, it keeps applying the newest command it holds when an answer is late and falls back
to zero torque only when no command came for ``command_timeout_ms`` (the bench's watchdog age):
a period that ran on a command older than one period is a *late command* (graded), a fallback
is a *command timeout* (graded at 0).
"""
from __future__ import annotations

import time
from typing import TYPE_CHECKING

import numpy as np

from ieds_common.errors import StartupTimeout
from ieds_plant.lockstep_run import first_period
from ieds_plant.run_io import PlantPort

if TYPE_CHECKING:
    from ieds_plant.plant import PlantOutput

NS = 1_000_000_000
#: Re-publish an unanswered state at the start this often [ns] (a best-effort state lost on
#: the way is not a dead controller).
RESEND_NS = 100_000_000
#: Serve the lifecycle and parameter services at the latest this often [ns].
HOUSEKEEPING_NS = 100_000_000
#: Steady publication times kept for the command-age statistics (a power of two).
RING = 4096


def handshake(node: PlantPort, stamp: int, what: str, out: PlantOutput) -> bool:
    """Wait for the answer to the state stamped ``stamp`` (False: stopped), serving the
    services meanwhile and publishing the state again every 100 ms.

    Raises:
        StartupTimeout: no answer within ``startup_timeout_s``.
    """
    timeout = node.settings.startup_timeout_s
    deadline = time.monotonic_ns() + int(timeout * NS)
    resend = time.monotonic_ns() + RESEND_NS
    while node.cmd.stamp != stamp:
        now = time.monotonic_ns()
        if now >= deadline:
            raise StartupTimeout(f"realtime: no answer to {what} within startup_timeout_s = "
                                 f"{timeout} s")
        if node.stop or node.end_reason is not None:
            return False
        if now >= resend:
            resend = now + RESEND_NS
            node.publish_state(out, stamp)
        node.loop.spin_once(min(deadline, resend) - now)
        node.loop.housekeeping()
    return True


def run_realtime(node: PlantPort) -> None:  # noqa: C901 - one period's steps in order
    """Run until the duration, a signal, or a lifecycle cleanup/shutdown; then finish.

    Raises:
        StartupTimeout: the controller never answered the first state.
    """
    s = node.settings
    stats, cmd, loop, sv = node.stats, node.cmd, node.loop, node.supervisor
    period = node.period_ns
    n_end = int(round(s.duration_s / (period / NS))) if s.duration_s > 0 else -1
    base = time.time_ns()                           # wall stamp of state 0
    pub_steady = np.zeros(RING, dtype=np.int64)     # state k published at (steady)
    mask = RING - 1
    last_out = first_period(node)
    node.publish_state(last_out, base)
    node.publish_rest(last_out, base)
    pub_steady[0] = time.monotonic_ns()
    if not handshake(node, base, "the first state", last_out):
        return
    sv.start(cmd.t_ref)
    k = 0
    t_next = time.monotonic_ns() + period
    wall0 = time.monotonic()
    stats.loop_t0 = wall0
    next_diag = wall0 + s.diagnostics_period_s
    next_prog = wall0 + (s.progress_period_s or 1e9)
    last_rx_seen = cmd.rx_ns
    reason = "duration reached"
    half = period // 2
    grace_ns = int(s.command_grace_periods * period)
    hk_due = time.monotonic_ns() + HOUSEKEEPING_NS
    while True:
        if not node.active:
            # lifecycle pause: the plant holds; on activation state k goes out again,
            # stamped now (stamps stay wall time), and its answer restarts the clock
            paused = node.pause()
            if node.end_reason is None and not node.stop:
                base += paused
                stamp = base + k * period
                node.publish_state(last_out, stamp)
                pub_steady[k & mask] = time.monotonic_ns()
                if not handshake(node, stamp, f"state {k} after the pause", last_out):
                    reason = "stopped by signal"
                    break
                sv.start(cmd.t_ref)
                t_next = time.monotonic_ns() + period
        if node.end_reason is not None:
            reason = node.end_reason
            break
        # wait for the tick, taking commands as they come
        while True:
            now = time.monotonic_ns()
            if now >= t_next:
                break
            loop.spin_once(t_next - now)
        if node.stop:
            reason = "stopped by signal"
            break
        if k == n_end:
            break
        late = now - t_next
        miss = late > half
        if miss:
            stats.overruns += 1
        # the answer to the latest state: wait for it within the grace time
        want = base + k * period
        if cmd.stamp != want:
            grace_end = t_next + grace_ns
            while cmd.stamp != want:
                now = time.monotonic_ns()
                if now >= grace_end:
                    break
                loop.spin_once(grace_end - now, triggers_only=True)
            now = time.monotonic_ns()
        # which state does the newest command answer? older than the latest: a late command
        j = (cmd.stamp - base) // period
        if j != k:
            stats.late_commands += 1
            miss = True
        if 0 <= k - j <= mask:
            stats.command_age.add(now - pub_steady[j & mask])
        if cmd.rx_ns != last_rx_seen:
            last_rx_seen = cmd.rx_ns
            if 0 <= k - j <= mask:
                stats.round_trip.add(cmd.rx_ns - pub_steady[j & mask])
        if miss:
            stats.deadline_misses += 1
        torque, ev = sv.update(now, cmd.t_ref, cmd.rx_ns)
        node.loads.update(want)
        node.apply_pending_params()
        out = last_out = node.plant.step(torque, cmd.hv if sv.harmonics_enabled else None,
                                         node.loads.load)
        k += 1
        stats.steps = k
        stamp = base + k * period
        node.publish_state(out, stamp)
        done = time.monotonic_ns()
        pub_steady[k & mask] = done
        stats.work.add(done - now)
        stats.tick_late.add(late)
        # let the controller have the CPU: the rest goes out once the answer is in (or at
        # 60 % of the period)
        rest_at = t_next + (6 * period) // 10
        while cmd.stamp != stamp:
            now3 = time.monotonic_ns()
            if now3 >= rest_at:
                break
            loop.spin_once(rest_at - now3, triggers_only=True)
        node.publish_rest(out, stamp)
        if ev is not None:
            node.event(ev, stamp, k)
        # lifecycle and parameter services (polled at most 20 times a second): with a third
        # of the period left before the next tick, and at the latest every 100 ms however
        # late the loop runs (else a request would starve)
        now_hk = time.monotonic_ns()
        if now_hk >= hk_due:
            loop.housekeeping(force=True)
            hk_due = now_hk + HOUSEKEEPING_NS
        elif t_next + period - now_hk > period // 3:
            loop.housekeeping()
        t_next += period
        now2 = time.monotonic_ns()
        if now2 - t_next > 10 * period:      # far behind (suspended?): resynchronise
            skipped = (now2 - t_next) // period
            stats.skipped_periods += int(skipped)
            t_next += skipped * period
        wall = time.monotonic()
        if wall >= next_diag:
            next_diag = wall + s.diagnostics_period_s
            node.diagnose(stamp)
            loop.housekeeping(force=True)
        if wall >= next_prog:
            next_prog = wall + s.progress_period_s
            node.progress(k * period / NS, k / (wall - wall0) if wall > wall0 else 0.0)
    stats.loop_t1 = time.monotonic()
    node.flush(base + k * period)
    node.finish(base + k * period, reason)
