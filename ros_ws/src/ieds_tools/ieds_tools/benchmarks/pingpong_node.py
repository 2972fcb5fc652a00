"""The bare rclpy ping-pong peer: the ROS benchmark's transport baseline.

Two processes (``--role ping`` and ``--role pong``) exchange the contract's message types
without any node logic; :mod:`ieds_tools.benchmarks.ros` starts them and compares the
nodes' lockstep rate with this round-trip rate. It is a node process of its own, so it imports
rclpy (through :mod:`ieds_common.node`).
"""
from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from typing import Any

from rclpy.executors import SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.utilities import try_shutdown

from ieds_common import cdr, lockstep
from ieds_common import contract as C
from ieds_common import node as rn

PINGPONG_VARIANTS = ("executor", "typed", "raw")


def pingpong(role: str, variant: str = "raw", n: int = 5000, reliability: str = "reliable",
             depth: int = C.PERIOD_DEPTH, timeout_s: float = 60.0) -> float:
    """One side of a bare rclpy ping-pong with the contract's (v2) messages.

    ``ping`` publishes a state (``sensor_msgs/JointState`` of the 18 ``/ieds/state`` names)
    and waits for the command answer (the 10 ``/ieds/command`` names) of ``pong``, ``n`` times;
    returns round trips per second (``pong`` returns 0). Variants: ``executor`` (typed
    messages, ``SingleThreadedExecutor.spin_once``), ``typed`` (typed messages, a wait set),
    ``raw`` (serialized bytes, a wait set: what the nodes do).
    """
    from sensor_msgs.msg import JointState

    if variant not in PINGPONG_VARIANTS:
        raise ValueError(f"variant must be one of {PINGPONG_VARIANTS}, got {variant!r}")
    rn.init_ros([])
    node = Node(f"ieds_pingpong_{role}")
    q = rn.qos(reliability, depth)
    raw = variant == "raw"
    got: list[Any] = []
    if role == "ping":
        pub = node.create_publisher(JointState, "/ieds_bench/ping", q)
        sub = node.create_subscription(JointState, "/ieds_bench/pong", got.append, q, raw=raw)
    else:
        pub = node.create_publisher(JointState, "/ieds_bench/pong", q)
        sub = node.create_subscription(JointState, "/ieds_bench/ping", got.append, q, raw=raw)
    ex = None
    if variant == "executor":
        ex = SingleThreadedExecutor()
        ex.add_node(node)
    ws = _rclpy.WaitSet(1, 0, 0, 0, 0, 0, node.context.handle)
    end = time.monotonic() + timeout_s

    def take_one() -> Any:
        if ex is not None:
            t_try = time.monotonic() + 0.1
            while not got:
                if time.monotonic() > end:
                    raise TimeoutError("ping-pong peer silent")
                if time.monotonic() > t_try:
                    return None
                ex.spin_once(timeout_sec=0.1)
            return got.pop(0)
        while True:
            ws.clear_entities()
            ws.add_subscription(sub.handle)
            ws.wait(100_000_000)
            r = sub.handle.take_message(sub.msg_type, raw)
            if r is not None:
                return r[0]
            if time.monotonic() > end:
                raise TimeoutError("ping-pong peer silent")
            return None

    rate = 0.0
    try:
        if role == "ping":
            if not lockstep.wait_until(lambda: pub.get_subscription_count() > 0
                              and sub.get_publisher_count() > 0, timeout_s):
                raise TimeoutError("ping-pong peer not found")
            time.sleep(0.3)
            m = JointState()
            m.name = list(C.STATE_NAMES)
            m.position = m.velocity = m.effort = [0.0] * len(C.STATE_NAMES)
            lay = cdr.state_buffer()
            warm = max(n // 20, 10)
            t0 = 0.0

            def send(k: int) -> None:
                if raw:
                    lay.set_stamp(k)
                    pub.publish(lay.tobytes())
                else:
                    m.header.stamp.nanosec = k
                    pub.publish(m)

            for k in range(n + warm):
                if k == warm:
                    t0 = time.perf_counter()
                send(k)
                sent = time.monotonic()
                while True:       # the answer to ping k (a lost first ping is sent again)
                    r = take_one()
                    st = -1 if r is None else (cdr.read_stamp_ns(r) if raw
                                               else r.header.stamp.nanosec)
                    if st == k:
                        break
                    if time.monotonic() - sent > 0.5:
                        send(k)
                        sent = time.monotonic()
            rate = n / (time.perf_counter() - t0)
        else:
            w = JointState()
            w.name = list(C.COMMAND_NAMES)
            w.position = [0.0] * len(C.COMMAND_NAMES)
            wl = cdr.command_layout().buffer()
            last = time.monotonic() + timeout_s / 2      # generous before the first ping
            while time.monotonic() - last < 2.0:        # ends 2 s after the last ping
                r = take_one()
                if r is None:
                    continue
                last = time.monotonic()
                if raw:
                    wl.set_stamp(cdr.read_stamp_ns(r))
                    pub.publish(wl.tobytes())
                else:
                    w.header = r.header
                    pub.publish(w)
    except TimeoutError:
        if role == "ping":
            raise
    finally:
        if ex is not None:
            ex.shutdown(timeout_sec=0.1)
        node.destroy_node()
        try_shutdown()
    return rate


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m ...pingpong_node --role ping --variant raw -n 5000``; ping prints
    ``IEDS_PINGPONG <round trips per second>``."""
    ap = argparse.ArgumentParser(description="one side of the bare rclpy ping-pong")
    ap.add_argument("--role", choices=("ping", "pong"), required=True)
    ap.add_argument("--variant", choices=PINGPONG_VARIANTS, default="raw")
    ap.add_argument("-n", type=int, default=5000, help="round trips")
    ap.add_argument("--reliability", choices=("reliable", "best_effort"), default="reliable")
    ap.add_argument("--timeout", type=float, default=60.0, help="[s]")
    ap.add_argument("--depth", type=int, default=C.PERIOD_DEPTH)
    a = ap.parse_args(argv)
    rate = pingpong(a.role, a.variant, a.n, a.reliability, depth=a.depth, timeout_s=a.timeout)
    if a.role == "ping":
        print(f"IEDS_PINGPONG {rate:.1f}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
