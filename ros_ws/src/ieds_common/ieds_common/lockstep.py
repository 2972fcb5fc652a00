"""The lockstep protocol's server side, once for the plant node and the bridge node (ROS-free).

In lockstep a server (the plant node, or the bridge node ticking its bench emulator) publishes
the state stamped ``t`` and advances only when the controller's answer stamped ``t`` is in
(motor_torque and harmonic_voltage), the load the command assumes has arrived, and -- with a
recorder -- the recorder is within a window of periods behind. docs/ros.md describes the
protocol; :class:`LockstepServer` is its one implementation, so both servers fail with the same
texts (:class:`~ieds_common.errors.LockstepTimeout`, exit code 3).

The server only polls; it spins the node through a :class:`Spinner` (``ieds_common.node.FastLoop``
is one), so this module needs no rclpy.
"""
from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from typing import Protocol

from ieds_common.errors import LockstepTimeout
from ieds_common.stats import RingStats

NS = 1_000_000_000
#: Wall time after which a waiting server reports the wait (and at least 3 periods) [ns].
SLOW_ANSWER_NS = 50_000_000
#: How long one poll of the loop may block while waiting [ns].
POLL_NS = 20_000_000


class Spinner(Protocol):
    """What the waits need of a node's loop."""

    def spin_once(self, timeout_ns: int, triggers_only: bool = False) -> int: ...

    def housekeeping(self, force: bool = False) -> int: ...


class Stop(Protocol):
    """A stop flag: true once SIGINT/SIGTERM arrived."""

    def __bool__(self) -> bool: ...


def wait_until(cond: Callable[[], bool], timeout_s: float, loop: Spinner | None = None,
               stop: Stop | None = None, poll_s: float = 0.02) -> bool:
    """Poll ``cond`` (spinning ``loop`` meanwhile) until true, timeout or stop.

    Returns:
        True if ``cond`` became true; False on timeout or stop.
    """
    end = time.monotonic() + timeout_s
    while True:
        if cond():
            return True
        if time.monotonic() >= end or (stop is not None and stop):
            return False
        if loop is not None:
            loop.spin_once(int(poll_s * NS))
            loop.housekeeping()
        else:
            time.sleep(poll_s)


def loads_agree(a: float, b: float) -> bool:
    """Two load torques are the same command (relative 1e-9; NaN -- none yet -- never is)."""
    return abs(a - b) <= 1e-9 * max(1.0, abs(b))


class LockstepServer:
    """The waits of a lockstep server.

    Args:
        who: the server's node name, for messages (``plant_node``, ``bridge_node``).
        timeout_s: ``lockstep_timeout_s``: wall time an answer (or the recorder) may take;
            the node may change :attr:`timeout_s` at run time.
        loop: the node's loop.
        stop: the node's stop flag (a stopped wait returns at once).
        warn: logs a warning (the node's logger).
    """

    def __init__(self, who: str, timeout_s: float, loop: Spinner, stop: Stop,
                 warn: Callable[[str], None]) -> None:
        self.who = who
        self.timeout_s = float(timeout_s)
        self.loop = loop
        self.stop = stop
        self.warn = warn
        #: wall time from the state to its answer [ns]
        self.wait_stats = RingStats()
        #: how often the recorder held the server back
        self.recorder_waits = 0
        self._load_override = False

    def wait_answer(self, stamp_ns: int, answered: Callable[[], Mapping[str, int]], *,
                    period_ns: int = 0, trigger: str | None = None,
                    on_slow: Callable[[], None] | None = None,
                    resend: Callable[[], None] | None = None, resend_s: float = 0.1) -> None:
        """Spin until every answer topic carries ``stamp_ns`` (or stop).

        Args:
            stamp_ns: the stamp of the state just published.
            answered: topic name -> stamp of its newest message.
            period_ns: the loop period (``on_slow`` waits at least 3 of them).
            trigger: the answer topic the controller sends last: while it is missing the loop
                wakes only for the trigger subscriptions (one wake-up per answer), then on
                every topic for a straggler.
            on_slow: called once when the answer takes longer than 3 periods and 50 ms.
            resend: called every ``resend_s`` while waiting (re-publish a best-effort state
                lost on the way: a lost state is not a dead controller).
            resend_s: see ``resend``.

        Raises:
            LockstepTimeout: no complete answer within :attr:`timeout_s`.
        """
        loop = self.loop
        t0 = time.monotonic_ns()
        deadline = t0 + int(self.timeout_s * NS)
        resend_ns = int(resend_s * NS)
        next_resend = t0 + resend_ns
        slow = on_slow is None
        while True:
            missing = [name for name, st in answered().items() if st != stamp_ns]
            if not missing:
                break
            now = time.monotonic_ns()
            if now >= deadline:
                raise LockstepTimeout(
                    f"lockstep: no answer to the state at t = {stamp_ns / NS:.6f} s on "
                    f"{', '.join(missing)} within lockstep_timeout_s = {self.timeout_s} s: is "
                    f"controller_node running (same ROS_DOMAIN_ID)? Stopping the run.")
            if not slow and now - t0 > 3 * period_ns and now - t0 > SLOW_ANSWER_NS:
                slow = True
                on_slow()  # type: ignore[misc]
            if self.stop:
                return
            if resend is not None and now >= next_resend:
                next_resend = now + resend_ns
                resend()
            loop.spin_once(min(deadline - now, POLL_NS), triggers_only=trigger in missing)
        self.wait_stats.add(time.monotonic_ns() - t0)

    def sync_load(self, stamp_ns: int, load: Callable[[], float], assumed: Callable[[], float],
                  timeout_s: float) -> None:
        """Wait until the load torque the command assumes (its force.z, sent on
        /ieds/bench/load_torque ahead of it when it changes) has arrived.

        A lasting disagreement (an operator override, or a publisher that skipped a change) is
        warned about once and not waited for again until the two agree.

        Args:
            stamp_ns: the state's stamp (for the warning).
            load: the newest load_torque received [N·m] (NaN: none yet).
            assumed: the load the command assumes [N·m].
            timeout_s: how long to wait for the load message.
        """
        def agree() -> bool:
            return loads_agree(load(), assumed())

        if agree():
            self._load_override = False
            return
        if self._load_override or wait_until(agree, timeout_s, self.loop, self.stop,
                                             poll_s=0.005):
            return
        if self.stop:
            return
        self._load_override = True
        self.warn(
            f"t = {stamp_ns / NS:.4f} s: /ieds/bench/load_torque ({load()} N·m) disagrees with "
            f"the load the command assumes (motor_torque force.z = {assumed()} N·m); applying "
            f"load_torque (an operator override, or a publisher that skipped a change)")

    def wait_recorder(self, stamp_ns: int, progress: Callable[[], int], window_ns: int) -> None:
        """Flow control: stay within ``window_ns`` of the recorder's progress (when behind,
        wait until it is within half of it).

        Raises:
            LockstepTimeout: the recorder did not move for :attr:`timeout_s`.
        """
        if stamp_ns - progress() <= window_ns:
            return
        self.recorder_waits += 1
        if not wait_until(lambda: stamp_ns - progress() <= window_ns // 2, self.timeout_s,
                          self.loop, self.stop) and not self.stop:
            raise LockstepTimeout(
                f"lockstep: the recorder is stuck at t = {progress() / NS:.4f} s ({self.who} "
                f"at {stamp_ns / NS:.4f} s) for lockstep_timeout_s = {self.timeout_s} s: is "
                f"recorder_node running?")
