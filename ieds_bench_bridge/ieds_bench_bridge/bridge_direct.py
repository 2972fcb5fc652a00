"""The bridge node's side of ROS direct (:mod:`~ieds_bench_bridge.direct`): when it runs, how
it starts, and what the node does when the engine wakes it. No rclpy import: the node passes
its rcl handles' addresses and its publishers.
"""
from __future__ import annotations

from typing import TYPE_CHECKING

from ieds_bench_bridge.can.native_host import NativeHost
from ieds_bench_bridge.direct import DirectPath, DirectSet, RclFunctions, state_plan

if TYPE_CHECKING:
    from ieds_bench_bridge.bridge_node import BridgeNode

#: The receipt of a command the engine handed over [ns, steady clock] (its info key).
RX_NS = "ieds_rx_ns"


def refusal(node: BridgeNode) -> str | None:
    """Why the engine cannot take the commands and publish the states itself here (None: it
    can): the ``ros_direct`` parameter, lockstep (the node ticks the bench), the Python CAN
    path."""
    s, bench = node.cfg, node.bench
    if not s.ros_direct:
        return "ros_direct off"
    if s.lockstep:
        return "lockstep (the node ticks the bench)"
    if bench is None or not isinstance(bench.host, NativeHost):
        return "the Python CAN path"
    return None


def attach(node: BridgeNode, rcl: tuple[int, int, int], subscription: int,
           publisher: int) -> DirectPath:
    """Start ROS direct on the node's compiled host side (commands and states off until
    :func:`enable`)."""
    s = node.cfg
    host = node.bench.host if node.bench is not None else None
    assert isinstance(host, NativeHost)
    plan = state_plan(host, node.core, node.smoother, mono_to_wall_ns=node._mono_to_wall_ns)
    direct = DirectPath(host, RclFunctions(*rcl), subscription=subscription,
                        publisher=publisher, state=plan, wake_every=s.batch_periods,
                        record_stamps=node.command_stamps is not None)
    direct.use_values(node.writer.read_values(host.value_index))
    return direct


def enable(node: BridgeNode) -> None:
    """States while active (and once the recorder is there, if it is waited for); commands
    while active (inactive: each goes to the node, which counts and ignores it)."""
    d = node.direct
    if d is not None:
        ready = node.recorder_ready or not node.cfg.wait_for_recorder
        on = node.active and not node.finished
        d.enable(on and ready, on)


def serve(node: BridgeNode) -> None:
    """The engine woke the node: the commands it handed over, then the sets it published
    (their batches, time references and counts)."""
    d = node.direct
    assert d is not None
    forwarded, sets = d.take()
    for rx_ns, data in forwarded:
        node._on_command(data, {RX_NS: rx_ns})
    for ds in sets:
        _on_set(node, ds)
    drain(node)


def _on_set(node: BridgeNode, ds: DirectSet) -> None:
    if ds.stamp_ns == 0:
        return                              # no state went out (inactive, or waiting)
    c = node.counters
    host = ds.host_ns + node._mono_to_wall_ns
    c.hw_delay.add(host - ds.hw_s * 1e9)
    if node.smoother is not None:
        node.smoother.correction.add(host - ds.stamp_ns)
        node.smoother.last = ds.stamp_ns
    if not ds.complete:
        c.incomplete_sets += 1
    try:
        for raw in node.writer.batch(ds.stamp_ns, ds.members, ds.periods, ds.values):
            node.pub_batch.publish(raw)
        tref = node.writer.time_reference(ds.stamp_ns, ds.hw_s, host)
        if tref is not None:
            node.pub_tref.publish(tref)
        c.sets += 1
    except Exception as exc:  # noqa: BLE001 - the run goes on, counted
        c.publish_errors += 1
        node.last_error = f"publish: {exc}"


def drain(node: BridgeNode) -> None:
    """The engine's command statistics into the node's counters (every wake-up and
    supervision period)."""
    d = node.direct
    if d is None:
        return
    if (node.command_stamps is not None) != d.recording:   # asked for after the start
        d.record_stamps(node.command_stamps is not None)
    d.feed()
    c = node.counters
    c.commands += d.commands_taken
    d.commands_taken = 0
    for g in d.gaps_ns:
        c.cmd_gap.add(g)
    for lat in d.latency_ns:
        c.latency.add(lat)
    if node.command_stamps is not None:
        node.command_stamps.extend(d.stamps)
    d.gaps_ns.clear()
    d.latency_ns.clear()
    d.stamps.clear()
