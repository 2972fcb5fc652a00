"""The bridge node's two run loops: real time (the bench keeps wall-clock time) and lockstep
(the node ticks the in-process emulator one period per answer of the controller). No rclpy
import: the loops work on the node through its loop (:class:`ieds_common.node.FastLoop`), its
publishers and its methods.
"""
from __future__ import annotations

import time
from typing import TYPE_CHECKING, cast

from ieds_bench_bridge.can.native_host import SetInfo
from ieds_common import cdr
from ieds_common.errors import LockstepTimeout
from ieds_common.lifecycle_states import ACTIVE, INACTIVE, UNCONFIGURED

if TYPE_CHECKING:
    from rclpy.publisher import Publisher

    from ieds_bench_bridge.bridge_node import BridgeNode

NS = cdr.NS
EXIT_OK, EXIT_TRIP = 0, 3


def run_realtime(node: BridgeNode) -> int | None:
    """The real-time loop (None: cleaned up, the node waits for configure again).

    The node's one Python thread waits on its command subscriptions and -- on the compiled
    path -- on the guard condition the engine triggers when a state set is queued; between
    them it supervises (staleness, transitions, auto-arm), polls the bus and publishes
    ``/diagnostics`` and the progress line.
    """
    s, loop, c = node.cfg, node.loop, node.counters
    wall0 = time.monotonic()
    next_diag = wall0 + s.diag_period
    next_prog = wall0 + (s.progress_period or 1e9)
    next_sup = wall0
    next_poll = wall0
    last_sets, last_wall = 0, wall0
    last_iter = wall0
    reason = "stopped by signal"
    ctx = node.context
    period = min(s.supervise_period, 0.01)
    wait_ns = int(period * NS)
    # ROS direct: the engine wakes this thread every batch period (about the supervision
    # period); a supervision pass due within a quarter period goes with that wake-up, so the
    # thread wakes once per period, not twice (each wake-up costs the wait set and the kernel)
    slack = 0.25 * period if node.direct is not None else 0.0
    while not node.stop and ctx.ok():
        loop.spin_once(wait_ns if node.direct is None else
                       max(0, int((next_sup - time.monotonic()) * NS)))
        now = time.monotonic()
        gap = now - last_iter
        last_iter = now
        if gap > c.loop_gap_max_s:
            c.loop_gap_max_s = gap
        if now < next_sup - slack:
            continue            # a command or a state set: the callbacks did the period's work
        # the supervision period (10 ms): everything that is not a period's work -- the core
        # guards torque by itself between passes (watchdog, staleness, the engine's window)
        next_sup = now + s.supervise_period
        node.serve_safety_services()
        node.supervise(now)
        if now >= next_poll and node.bench is not None:
            next_poll = now + 0.1
            node.bench.poll()
        if now >= next_diag:
            next_diag = now + s.diag_period
            node.diagnose(now)
        if now >= next_prog:
            next_prog = now + s.progress_period
            rate = (c.sets - last_sets) / max(now - last_wall, 1e-9)
            last_sets, last_wall = c.sets, now
            progress(node, node.run_time_s(), rate)
        if s.duration_s > 0 and node.run_time_s() >= s.duration_s:
            reason = "duration reached"
            break
        if node.supervisor.trip_ends_run(s.end_on_trip, s.auto_arm):
            node.finish(f"safety trip: {node.supervisor.trip_reason}")
            return EXIT_TRIP
        loop.housekeeping()
        report_lifecycle(node, now)
        if node.lifecycle_exit():
            if unconfigured(node):
                return None
            reason = node.end_reason or "shut down (lifecycle)"
            break
    node.finish(reason)
    return EXIT_OK


def run_lockstep(node: BridgeNode) -> int | None:
    """Tick the emulator one period per answer of the controller (simulated clock).

    Period k: the state set stamped ``(k+1)·T`` (sim time, the plant node's convention) is
    published (``/clock`` every ``batch_periods``); once the controller's command stamped so
    has arrived (and the load it assumes), the command goes into the core at the simulated
    time, the clock advances one period and the emulator ticks: the host frames due go out on
    the bus, the emulated MC and dyno decode and apply them, the plant advances, the feedback
    frames come back through the strict codec and form the next set. A set that does not
    complete in its tick (a dropped frame) is published from the newest values and counted.
    """
    s, loop, c = node.cfg, node.loop, node.counters
    bench = node.bench
    assert bench is not None and bench.emulator is not None
    period_s = bench.emulator.period_s
    period_ns = int(round(period_s * NS))
    n_end = int(round(s.duration_s / period_s)) if s.duration_s > 0 else -1
    reason = "duration reached"
    try:
        wait_peers(node)
        if node.stop:
            node.finish("stopped by signal")
            return EXIT_OK
        node.ls_stamp = period_ns
        ls_tick(node)
        wall0 = time.monotonic()
        next_diag = wall0 + s.diag_period
        next_prog = wall0 + (s.progress_period or 1e9)
        while True:
            wait_answer(node, node.ls_stamp)
            while not node.active and not node.lifecycle_exit() and not node.stop:
                loop.spin_once(int(0.01 * NS))     # inactive: the simulated clock holds
                loop.housekeeping(force=True)
                node.serve_safety_services()
            if node.lifecycle_exit():
                if unconfigured(node):
                    return None
                reason = node.end_reason or "shut down (lifecycle)"
                break
            if node.stop or not node.context.ok():
                reason = "stopped by signal"
                break
            if c.steps == n_end:
                break
            now = node.vnow
            node.core.on_command(node.cmd_torque, node.cmd_hv, now)
            node.serve_safety_services()
            node.supervise(now)
            if node.supervisor.trip_ends_run(s.end_on_trip, s.auto_arm):
                node.finish(f"safety trip: {node.supervisor.trip_reason}")
                return EXIT_TRIP
            c.steps += 1
            node.vnow += period_s
            node.ls_stamp += period_ns
            if s.wait_for_recorder:
                node.ls.wait_recorder(node.ls_stamp, lambda: node.recorder_progress,
                                      s.recorder_window * period_ns)
            ls_tick(node)
            wall = time.monotonic()
            if wall >= next_diag:
                next_diag = wall + s.diag_period
                node.diagnose(node.vnow)
            if wall >= next_prog:
                next_prog = wall + s.progress_period
                progress(node, node.run_time_s(), c.steps / max(wall - wall0, 1e-9))
            loop.housekeeping()
    except LockstepTimeout as exc:
        node.get_logger().error(str(exc))
        node.last_error = str(exc)
        node.finish(f"lockstep timeout: {exc}")
        return EXIT_TRIP
    wall = time.monotonic() - wall0
    k = c.steps
    node.get_logger().info(f"lockstep: {k} periods in {wall:.2f} s = "
                           f"{k / wall if wall > 0 else 0:.0f} periods/s")
    node.finish(reason)
    return EXIT_OK


def unconfigured(node: BridgeNode) -> bool:
    """A cleanup (not a shutdown) ended the configured phase: wait for the next configure."""
    return node.end_reason is None and node.lifecycle_state == UNCONFIGURED


def report_lifecycle(node: BridgeNode, now: float) -> None:
    """Report a lifecycle transition in ``/diagnostics`` at once."""
    lc = node.lifecycle_state
    if lc != node.last_lifecycle:
        node.last_lifecycle = lc
        if lc in (ACTIVE, INACTIVE):
            node.diagnose(now)


def wait_peers(node: BridgeNode) -> None:
    """Lockstep: the first state set must find the controller (and the recorder)."""
    s = node.cfg
    wait_s = max(30.0, s.lockstep_timeout)
    deadline = time.monotonic() + wait_s
    need_subs = 1 + (1 if s.wait_for_recorder else 0)
    while not node.stop:
        ok = (node.sub_command.get_publisher_count() >= 1
              and node.pub_state.get_subscription_count() >= need_subs
              and (node.recorder_ready or not s.wait_for_recorder))
        if ok:
            return
        if time.monotonic() >= deadline:
            raise LockstepTimeout(
                f"lockstep: controller_node{' or recorder_node' if need_subs > 1 else ''} not "
                f"seen within {wait_s:.0f} s (publishers of /ieds/command "
                f"{node.sub_command.get_publisher_count()}; /ieds/state subscribers "
                f"{node.pub_state.get_subscription_count()}): same ROS_DOMAIN_ID?")
        node.loop.spin_once(int(0.02 * NS))
        node.loop.housekeeping()


def wait_answer(node: BridgeNode, stamp: int) -> None:
    """Lockstep: spin until the command stamped ``stamp`` is in, and the load it assumes has
    arrived; re-publish the state every 100 ms meanwhile (a state lost on the way is not a
    dead controller)."""
    def resend() -> None:
        node.counters.republished += 1
        republish(node)

    node.ls.wait_answer(stamp, lambda: {"command": node.cmd_stamp}, resend=resend)
    if node.stop:
        return
    # the load message ahead of the command that announces it (another topic: it may come
    # a little later)
    node.ls.sync_load(stamp, lambda: node.last_load, lambda: node.cmd_load, 1.0)


def republish(node: BridgeNode) -> None:
    """Lockstep: the state of the pending period again (same stamp, newest values)."""
    node.pub_state.publish(node.writer.state(node.ls_stamp))


def ls_tick(node: BridgeNode) -> None:
    """Lockstep: /clock (every batch_periods), one emulator tick, the new period's set."""
    if node.counters.steps % node.cfg.batch_periods == 0:
        m = node.m_clock
        m.set_stamp(node.ls_stamp)
        # pub_clock is made in lockstep, the only mode that ticks: no None check here
        cast("Publisher", node.pub_clock).publish(m.tobytes())
    node._ls_published = False
    assert node.bench is not None
    node.bench.tick(node.vnow)
    if not node._ls_published:           # every frame of the set lost: the newest values
        # (or none was due: a bench whose set is slower than the loop, e.g. 4 ms on
        # classic CAN, holds its newest values between two sets; no set is lost)
        emu = node.bench.emulator
        every = max(1, round(node._set_cycle_s / emu.period_s)) if emu else 1
        held = every > 1 and emu is not None and (emu.ticks - 1) % every != 0
        node._on_set(SetInfo(held, int(node.vnow * NS), 0.0, 1, frozenset(),
                             frozenset()))


def progress(node: BridgeNode, t_s: float, rate: float) -> None:
    """The ``IEDS_PROGRESS`` line the launcher reads."""
    emu = node.bench is not None and node.bench.emulator is not None
    mode = ("sim-can-lockstep" if node.cfg.lockstep else "sim-can") if emu else "hil"
    print(f"IEDS_PROGRESS node=bridge_node t={t_s:.3f} duration={node.cfg.duration_s:.3f} "
          f"rate={rate:.0f} mode={mode} state={node.core.state.name}", flush=True)
