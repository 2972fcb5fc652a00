"""rclpy plumbing of every IEDS node: the only module of ``ieds_common`` that imports rclpy.

- QoS: :func:`to_rclpy` turns a contract :class:`~ieds_common.contract.QosSpec` into an
  rclpy ``QoSProfile`` (the rosbags adapter is :meth:`QosSpec.to_rosbags`); the contract's
  named profiles as rclpy profiles; :func:`spec_of` the other way;
- readers of raw CDR messages with a fallback for messages of another shape
  (:class:`JointStateReader`, :class:`Vector3StampedReader`, :class:`WrenchStampedReader`);
- parameter descriptors (:func:`declare`, with ranges) and set-parameters results;
- :class:`Diagnostics`: the ``/diagnostics`` publisher (one status, or a
  :class:`~ieds_common.diagnostics.DiagnosticsBoard` of components);
- :class:`StopFlag`: SIGINT/SIGTERM set a flag the loops poll (waits are bounded), so a node
  can finish its work (drain, flush, final diagnostics) before rclpy shuts down;
- :class:`FastLoop`: a single-threaded, wait-set based loop for the hot subscriptions, with an
  rclpy executor serving everything else (parameter and lifecycle services) at a low rate;
- :class:`ManagedNode`: an rclpy ``LifecycleNode`` whose transitions never fail silently
  (the reason is logged, kept in :attr:`ManagedNode.transition_error` and the node stays in a
  defined state), with the ``lifecycle.autostart`` parameter for nodes run on their own;
- :func:`init_ros` and :func:`run_node_main`, the start-up and ``main()`` of every node.
"""
from __future__ import annotations

import gc
import os
import signal
import sys
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any, Protocol, TypeVar, cast

import numpy as np
import rclpy
from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    ParameterType,
    SetParametersResult,
)
from rclpy.executors import SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.impl.logging_severity import LoggingSeverity
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from rclpy.utilities import try_shutdown

from ieds_common import contract
from ieds_common.cdr import (
    NS,
    joint_state_layout,
    read_stamp_ns,
    vector3_stamped_layout,
    wrench_stamped_layout,
)
from ieds_common.contract import DIAGNOSTICS, QosSpec
from ieds_common.diagnostics import (
    ERROR,
    SIM_HARDWARE_ID,
    STALE,
    WARN,
    DiagnosticsBoard,
    diagnostic_array_cdr,
    diagnostic_statuses_cdr,
)
from ieds_common.environment import apply_cpu_affinity, apply_rt_priority, ensure_local_discovery
from ieds_common.errors import NodeConfigError
from ieds_common.lifecycle_states import ACTIVE, FINALIZED, INACTIVE, UNCONFIGURED


def msg_type(type_name: str) -> type:
    """The rclpy message class of ``pkg/msg/Type``."""
    pkg, _, name = type_name.partition("/msg/")
    module = __import__(f"{pkg}.msg", fromlist=[name])
    return getattr(module, name)


# --- QoS: the rclpy adapter of the contract's table -------------------------------------------

def to_rclpy(spec: QosSpec) -> QoSProfile:
    """The rclpy ``QoSProfile`` of a :class:`~ieds_common.contract.QosSpec`."""
    rel = (ReliabilityPolicy.BEST_EFFORT if spec.reliability == "best_effort"
           else ReliabilityPolicy.RELIABLE)
    dur = (DurabilityPolicy.TRANSIENT_LOCAL if spec.durability == "transient_local"
           else DurabilityPolicy.VOLATILE)
    if spec.history == "keep_all":
        return QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=rel, durability=dur)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=spec.depth, reliability=rel,
                      durability=dur)


def qos(reliability: str = "reliable", depth: int = 10, durability: str = "volatile"
        ) -> QoSProfile:
    """A keep-last rclpy profile (``reliability``: reliable | best_effort).

    Raises:
        ContractError: an unknown setting or a depth below 1 (a ``ValueError``).
    """
    return to_rclpy(contract.qos(reliability, depth, durability))


def spec_of(profile: QoSProfile) -> QosSpec:
    """The :class:`~ieds_common.contract.QosSpec` of an rclpy profile (e.g. an endpoint's)."""
    rel = "best_effort" if profile.reliability == ReliabilityPolicy.BEST_EFFORT else "reliable"
    dur = ("transient_local" if profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
           else "volatile")
    return QosSpec(rel, dur, max(1, int(profile.depth or 0)))


COMMAND_QOS = to_rclpy(contract.COMMAND_QOS)
PERIOD_COMMAND_QOS = to_rclpy(contract.PERIOD_COMMAND_QOS)
CLOCK_QOS = to_rclpy(contract.CLOCK_QOS)
DIAGNOSTICS_QOS = to_rclpy(contract.DIAGNOSTICS_QOS)
STATE_QOS = to_rclpy(contract.STATE_QOS)
BATCH_QOS = to_rclpy(contract.BATCH_QOS)
PROGRESS_QOS = to_rclpy(contract.PROGRESS_QOS)


# --- readers of raw CDR, with a fallback for messages of another shape ------------------------

class JointStateReader:
    """Reads a JointState's arrays in a fixed name order from raw CDR bytes.

    Fast path: the bytes match the expected layout. Otherwise the message is deserialized and
    the arrays are picked by name (missing names or short arrays raise ``ValueError``).
    """

    def __init__(self, names: Sequence[str], n_pos: int, n_vel: int, n_eff: int) -> None:
        self.names = tuple(names)
        self.layout = joint_state_layout(names, n_pos, n_vel, n_eff)
        self.counts = (n_pos, n_vel, n_eff)
        self._cls = msg_type("sensor_msgs/msg/JointState")

    def read(self, data: bytes) -> tuple[int, np.ndarray, np.ndarray, np.ndarray]:
        """(stamp_ns, position, velocity, effort)."""
        lay = self.layout
        if lay.matches(data):
            return (read_stamp_ns(data), lay.read(data, "position"), lay.read(data, "velocity"),
                    lay.read(data, "effort"))
        msg = deserialize_message(data, self._cls)
        stamp = msg.header.stamp.sec * NS + msg.header.stamp.nanosec
        out = []
        for arr, count in zip((msg.position, msg.velocity, msg.effort), self.counts):
            arr = np.asarray(arr, dtype=float)
            if count == 0:
                out.append(arr[:0])
                continue
            if count == len(self.names):
                try:
                    idx = [list(msg.name).index(n) for n in self.names]
                except ValueError:
                    raise ValueError(f"JointState names {list(msg.name)} lack one of "
                                     f"{list(self.names)}") from None
                if arr.size <= max(idx):
                    raise ValueError(f"JointState array of {arr.size} values for names "
                                     f"{list(msg.name)}")
                out.append(arr[idx])
            else:
                if arr.size < count:
                    raise ValueError(f"JointState array has {arr.size} values, need {count}")
                out.append(arr[:count])
        return stamp, out[0], out[1], out[2]


class Vector3StampedReader:
    """(stamp_ns, (x, y, z)) of a Vector3Stamped from raw CDR bytes (any frame_id)."""

    def __init__(self) -> None:
        self.layout = vector3_stamped_layout()
        self._cls = msg_type("geometry_msgs/msg/Vector3Stamped")

    def read(self, data: bytes) -> tuple[int, np.ndarray]:
        if self.layout.matches(data):
            return read_stamp_ns(data), self.layout.read(data, "vector")
        m = deserialize_message(data, self._cls)
        return (m.header.stamp.sec * NS + m.header.stamp.nanosec,
                np.array([m.vector.x, m.vector.y, m.vector.z]))


class WrenchStampedReader:
    """(stamp_ns, force (3,), torque (3,)) of a WrenchStamped from raw CDR bytes."""

    def __init__(self) -> None:
        self.layout = wrench_stamped_layout()
        self._cls = msg_type("geometry_msgs/msg/WrenchStamped")

    def read(self, data: bytes) -> tuple[int, np.ndarray, np.ndarray]:
        if self.layout.matches(data):
            return (read_stamp_ns(data), self.layout.read(data, "force"),
                    self.layout.read(data, "torque"))
        m = deserialize_message(data, self._cls)
        f, t = m.wrench.force, m.wrench.torque
        return (m.header.stamp.sec * NS + m.header.stamp.nanosec,
                np.array([f.x, f.y, f.z]), np.array([t.x, t.y, t.z]))

    def load_torque(self, data: bytes) -> tuple[int, float] | None:
        """(stamp_ns, torque z [N·m]) of a load-torque message (the contract's load topic
        carries the external load as the wrench's torque about z).

        Returns:
            None for a message that cannot be read: the nodes count it, it is never fatal.
        """
        try:
            stamp, _, torque = self.read(data)
            return stamp, float(torque[2])
        except Exception:  # noqa: BLE001 - any malformed message, whatever it raises
            return None



# --- parameters ------------------------------------------------------------------------------

FLOAT_MAX = sys.float_info.max


def descriptor(description: str, *, lo: float | None = None, hi: float | None = None,
               integer: bool = False, read_only: bool = False,
               choices: Sequence[str] | None = None, additional: str = "") -> ParameterDescriptor:
    """A ParameterDescriptor; numeric ranges become Floating/IntegerRange (step 0)."""
    d = ParameterDescriptor(description=description, read_only=read_only)
    cons = []
    if choices:
        cons.append("one of: " + ", ".join(choices))
    if additional:
        cons.append(additional)
    d.additional_constraints = "; ".join(cons)
    if lo is not None or hi is not None:
        if integer:
            d.integer_range = [IntegerRange(
                from_value=int(lo) if lo is not None else -(2**62),
                to_value=int(hi) if hi is not None else 2**62, step=0)]
        else:
            d.floating_point_range = [FloatingPointRange(
                from_value=float(lo) if lo is not None else -FLOAT_MAX,
                to_value=float(hi) if hi is not None else FLOAT_MAX, step=0.0)]
    return d


def coerce_override(node: Node, name: str, default: Any) -> None:
    """Accept a whole number given for a floating-point parameter (``k_mot: 120000`` in a
    parameter file): rclpy would refuse the INTEGER override of a DOUBLE parameter.

    Uses the node's override table (``Node._parameter_overrides``, filled from
    ``--params-file`` / ``-p``); a no-op if rclpy keeps it elsewhere.
    """
    if not isinstance(default, float):
        return
    table = getattr(node, "_parameter_overrides", None)
    if not isinstance(table, dict) or name not in table:
        return
    p = table[name]
    from rclpy.parameter import Parameter

    if p.type_ == Parameter.Type.INTEGER:
        table[name] = Parameter(name, Parameter.Type.DOUBLE, float(p.value))


def declare_descriptors(node: Node, descriptors: Mapping[str, tuple[Any, Any]]) -> list[str]:
    """Declare every ``name -> (default, ParameterDescriptor)`` of a parameter table (the
    plant's and the controller's dataclass fields) and return the names, in order.

    Raises:
        NodeConfigError: an override of the wrong type or outside a range, naming the
            parameter, the error and the expected type with the default as an example.
    """
    keys: list[str] = []
    for key, (val, desc) in descriptors.items():
        coerce_override(node, key, val)
        try:
            node.declare_parameter(key, val, desc)
        except Exception as exc:  # noqa: BLE001 - type/range errors of a params file
            raise NodeConfigError(f"parameter {key}: {exc} (expected a {type(val).__name__} "
                                  f"like {val!r})") from None
        keys.append(key)
    return keys


def declare(node: Node, name: str, default: Any, description: str, **kw: Any) -> Any:
    """Declare ``name`` with a descriptor (see :func:`descriptor`) and return its value."""
    coerce_override(node, name, default)
    if isinstance(default, bool):
        kw.pop("lo", None)
        kw.pop("hi", None)
    elif isinstance(default, int):
        kw.setdefault("integer", True)
    d = descriptor(description, **kw)
    return node.declare_parameter(name, default, d).value


def declare_choice(node: Node, name: str, default: str, choices: Sequence[str],
                   description: str, read_only: bool = False) -> str:
    """A string parameter restricted to ``choices`` (checked here and by :func:`check_choice`)."""
    val = declare(node, name, default, description, choices=choices, read_only=read_only)
    check_choice(name, val, choices)
    return val


def check_choice(name: str, value: Any, choices: Sequence[str]) -> None:
    """Raise ``ValueError`` (the refusal reason) if ``value`` is not one of ``choices``."""
    if value not in choices:
        raise ValueError(f"{name} must be one of {', '.join(choices)}; got {value!r}")


def assign_live(target: object, params: Iterable[Any], attrs: Mapping[str, str]) -> None:
    """Copy accepted live parameter changes onto attributes: ``attrs`` maps a parameter name
    to the attribute of ``target`` that holds its value."""
    for p in params:
        if p.name in attrs:
            setattr(target, attrs[p.name], p.value)


def refuse(reason: str) -> SetParametersResult:
    """A refusing set-parameters result."""
    return SetParametersResult(successful=False, reason=reason)


def accept() -> SetParametersResult:
    return SetParametersResult(successful=True)


PARAM_TYPE_NAMES = {ParameterType.PARAMETER_BOOL: "bool", ParameterType.PARAMETER_INTEGER: "int",
                    ParameterType.PARAMETER_DOUBLE: "double",
                    ParameterType.PARAMETER_STRING: "string"}



# --- diagnostics -----------------------------------------------------------------------------

class Diagnostics:
    """The ``/diagnostics`` publisher of a node.

    Two ways to use it (both publish raw CDR, :mod:`ieds_common.diagnostics`):

    - one status per call (the original API): :meth:`publish` sends a status named ``name``;
    - a :class:`~ieds_common.diagnostics.DiagnosticsBoard` of components (:attr:`board`,
      statuses named ``<name>/<component>``): the node calls ``diag.board.update(...)`` when a
      component's state is known and :meth:`spin` once per loop pass, which logs one line per
      transition (rate-limited) with the node's logger and publishes every component in one
      array at ``period_s`` and at once after a transition.

    Args:
        node: the rclpy node.
        name: the status name (one-status API) and the prefix of the board's components.
        hardware_id: the hardware id of :meth:`publish` and the board's default.
        period_s: the board's publish period [s] (steady clock).
        log_interval_s: at most one log line per component in this time [s].
        clock: monotonic time [s] (tests: a fake clock).
    """

    def __init__(self, node: Node, name: str, hardware_id: str = SIM_HARDWARE_ID,
                 period_s: float = 1.0, log_interval_s: float = 5.0,
                 clock: Callable[[], float] = time.monotonic) -> None:
        from diagnostic_msgs.msg import DiagnosticArray

        self.name = name
        self.hardware_id = hardware_id
        self.pub = node.create_publisher(DiagnosticArray, DIAGNOSTICS, DIAGNOSTICS_QOS)
        self.count = 0
        self.board = DiagnosticsBoard(name, hardware_id, log_interval_s, clock)
        self.period_s = float(period_s)
        self._clock = clock
        self._next = clock() + self.period_s
        self._logger = node.get_logger()

    def publish(self, stamp_ns: int, level: int, message: str,
                values: Mapping[str, Any]) -> None:
        """One status named :attr:`name` (not the board)."""
        # serialized here (raw CDR, :func:`diagnostic_array_cdr`): building the message
        # objects took 0.7-1.5 ms once a second, which made the 1 kHz loop miss 2-3 periods
        self.pub.publish(diagnostic_array_cdr(stamp_ns, level, self.name, message,
                                              self.hardware_id, values))
        self.count += 1

    def emit_log_lines(self) -> int:
        """The board's pending log lines through the node's logger; returns how many."""
        lines = self.board.log_lines()
        log = self._logger
        for ln in lines:
            if ln.level == ERROR:
                log.error(ln.text)
            elif ln.level in (WARN, STALE):
                log.warning(ln.text)
            else:
                log.info(ln.text)
        return len(lines)

    def spin(self, stamp_ns: int, force: bool = False) -> bool:
        """Once per loop pass: staleness, log lines, and the board's array if the period has
        passed, a transition happened or ``force``. Returns True if it published."""
        board = self.board
        board.check()
        self.emit_log_lines()
        now = self._clock()
        if not (force or board.changed or now >= self._next):
            return False
        self._next = now + self.period_s
        self.publish_board(stamp_ns)
        return True

    def publish_board(self, stamp_ns: int) -> None:
        """Every component of the board in one ``DiagnosticArray``, now."""
        sts = self.board.statuses()
        self.emit_log_lines()
        if sts:
            self.pub.publish(diagnostic_statuses_cdr(stamp_ns, sts))
            self.count += 1



# --- stop flag, start-up and the fast loop ---------------------------------------------------

class StopFlag:
    """SIGINT/SIGTERM handlers that only set a flag (rclpy's own handlers are not installed).

    The loops wait at most :data:`MAX_WAIT_NS`, so a node notices within that time, then
    finishes cleanly (final messages, acks, bag close) before ``rclpy.shutdown``. A second
    signal raises ``KeyboardInterrupt``.
    """

    def __init__(self, signals: Iterable[int] = (signal.SIGINT, signal.SIGTERM)) -> None:
        self.signum: int | None = None
        for s in signals:
            signal.signal(s, self._handler)

    def _handler(self, signum: int, frame: object) -> None:
        if self.signum is not None:
            raise KeyboardInterrupt
        self.signum = signum

    def __bool__(self) -> bool:
        return self.signum is not None


#: Upper bound of a single wait (so signals and shutdown are noticed).
MAX_WAIT_NS = 50_000_000


def init_ros(args: Sequence[str] | None = None) -> None:
    """``rclpy.init`` without rclpy's signal handlers (see :class:`StopFlag`), after
    :func:`apply_cpu_affinity` and :func:`apply_rt_priority`."""
    ensure_local_discovery()
    apply_cpu_affinity()
    apply_rt_priority()
    rclpy.init(args=list(args) if args is not None else sys.argv,
               signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)


Handler = Callable[[Any, dict | None], None]


def _drain(sub: Any, handler: Handler) -> int:
    """Take every message waiting on one subscription and hand each to ``handler``."""
    handle, cls, raw = sub.handle, sub.msg_type, sub.raw
    n = 0
    while True:
        r = handle.take_message(cls, raw)
        if r is None:
            return n
        handler(r[0], r[1])
        n += 1


def _take_one(sub: Any, handler: Handler) -> int:
    """Take one message of a ready subscription (0 if it had none after all)."""
    r = sub.handle.take_message(sub.msg_type, sub.raw)
    if r is None:
        return 0
    handler(r[0], r[1])
    return 1


def raw_publish(pub: Any) -> Callable[[bytes], None]:
    """``pub.publish`` for serialized bytes, without rclpy's per-call wrapper (its destroy
    guard and type dispatch: 3.3 of the 5 µs a publish costs from Python here). Only for a
    loop that ends before its node destroys the publisher (the lockstep and real-time loops of
    the plant and the controller): a call after that is undefined, not an exception."""
    return cast("Callable[[bytes], None]", pub.handle.publish_raw)


def serve_requests(srv: Any) -> int:
    """Answer every request waiting on service ``srv`` now (its callback, then the response);
    returns how many."""
    n = 0
    while True:
        try:
            taken = srv.handle.service_take_request(srv.srv_type.Request)
        except Exception:  # noqa: BLE001 - a shutting-down context
            return n
        if taken is None or taken[0] is None:
            return n
        request, header = taken
        response = srv.callback(request, srv.srv_type.Response())
        srv.send_response(response, header)
        n += 1


class FastLoop:
    """Wait-set loop over a node's hot subscriptions; an executor serves the rest.

    ``add(sub, handler)``: ``handler(msg, info)`` gets the message (bytes for ``raw=True``)
    and rclpy's message info (``publication_sequence_number``, ``source_timestamp``...).
    :meth:`spin_once` waits up to ``timeout_ns`` for any hot subscription, then takes every
    message ready on them. :meth:`housekeeping` runs the node's other entities (parameter
    services) through a ``SingleThreadedExecutor`` at most every ``housekeeping_s``; the
    executor may then also hand a hot message to the subscription's own callback, which is
    why subscriptions are created with :meth:`subscribe` (same handler, ``info = None``).
    """

    def __init__(self, node: Node, housekeeping_s: float = 0.05,
                 take_all_on_trigger: bool = True, take_one: bool = False) -> None:
        self.node = node
        #: after a trigger wake-up take from every hot subscription (True), or from the ready
        #: trigger subscriptions only (False: the others are taken by the next full spin --
        #: a take of an empty subscription costs about as much as a message's)
        self.take_all_on_trigger = take_all_on_trigger
        #: take one message per ready subscription and spin (a node that gets one message per
        #: period: no empty take to find out that nothing more is there; more messages keep
        #: the subscription ready for the next spin), else drain each
        self.take_one = take_one
        self._subs: list[Any] = []
        self._handlers: dict[int, tuple[Any, Handler]] = {}
        self._ws: Any = None
        self._ws_trig: Any = None
        self._triggers: list[Any] = []
        self._guards: list[tuple[Any, Callable[[], Any]]] = []
        self._sub_handles: list[Any] = []
        self._guard_items: list[tuple[Any, int, Callable[[], Any]]] = []
        self._executor = SingleThreadedExecutor(context=node.context)
        self._executor.add_node(node)
        self._hk_ns = int(housekeeping_s * NS)
        self._hk_ws: Any = None
        self._hk_key: tuple[int, int] = (0, 0)
        self._next_hk = 0
        self.taken = 0

    def subscribe(self, msg_cls: type, topic: str, handler: Handler, qos_profile: QoSProfile,
                  raw: bool = True, trigger: bool = False) -> Any:
        """Create a (raw) subscription served by this loop; see :meth:`spin_once` for
        ``trigger``."""
        sub = self.node.create_subscription(msg_cls, topic, lambda m: handler(m, None),
                                            qos_profile, raw=raw)
        self.add(sub, handler, trigger)
        return sub

    def add(self, sub: Any, handler: Handler, trigger: bool = False) -> None:
        self._subs.append(sub)
        self._handlers[sub.handle.pointer] = (sub, handler)
        if trigger:
            self._triggers.append(sub)
        self._resize()

    def add_guard(self, guard: Any, handler: Callable[[], Any]) -> None:
        """Wake :meth:`spin_once` when ``guard`` (an rclpy guard condition) is triggered --
        from any thread, or from C code through :func:`guard_trigger` -- and call
        ``handler()``."""
        self._guards.append((guard, handler))
        self._resize()

    def remove(self, sub: Any) -> None:
        """Stop serving ``sub`` (before the node destroys it); the loop itself goes on, so a
        node may drop and re-create its topics from inside :meth:`housekeeping` (a lifecycle
        cleanup served there)."""
        self._handlers.pop(sub.handle.pointer, None)
        self._subs = [s for s in self._subs if s is not sub]
        self._triggers = [s for s in self._triggers if s is not sub]
        self._resize()

    def _resize(self) -> None:
        # the handles the wait set takes every pass, looked up once
        self._sub_handles = [sub.handle for sub in self._subs]
        self._guard_items = [(g.handle, g.handle.pointer, h) for g, h in self._guards]
        ctx = self.node.context.handle
        self._ws = (_rclpy.WaitSet(len(self._subs), len(self._guards), 0, 0, 0, 0, ctx)
                    if self._subs or self._guards else None)
        self._ws_trig = (_rclpy.WaitSet(len(self._triggers), 0, 0, 0, 0, 0, ctx)
                         if self._triggers else None)

    def take_all(self) -> int:
        """Take every message already waiting on the hot subscriptions (no waiting)."""
        handlers = self._handlers
        n = 0
        for sub in self._subs:
            n += _drain(sub, handlers[sub.handle.pointer][1])
        self.taken += n
        return n

    def spin_once(self, timeout_ns: int, triggers_only: bool = False) -> int:
        """Wait up to ``timeout_ns`` (capped at :data:`MAX_WAIT_NS`) and handle what is ready.

        ``triggers_only``: wake only for the trigger subscriptions (the message a peer sends
        last), then take from every subscription (or only the triggers: ``take_all_on_trigger``
        False): one wake-up of this thread per burst of messages instead of one per message. A
        caller that then still misses a message of the burst (DDS does not order topics) calls
        again with ``triggers_only=False``.
        """
        timeout_ns = max(0, min(int(timeout_ns), MAX_WAIT_NS))
        n = 0
        if triggers_only and self._triggers:
            ws = self._ws_trig
            ws.clear_entities()
            for sub in self._triggers:
                ws.add_subscription(sub.handle)
            ws.wait(timeout_ns)
            if self.take_all_on_trigger:
                return self.take_all()
        else:
            ws = self._ws
            if ws is None:
                time.sleep(timeout_ns / NS)
                return 0
            ws.clear_entities()
            add = ws.add_subscription
            for handle in self._sub_handles:
                add(handle)
            guards = self._guard_items
            for handle, _, _ in guards:
                ws.add_guard_condition(handle)
            ws.wait(timeout_ns)
            if guards:
                fired = ws.get_ready_entities("guard_condition")
                for _, ptr, handler in guards:
                    if ptr in fired:
                        handler()
                        n += 1
        ready = ws.get_ready_entities("subscription")
        handlers = self._handlers
        take = _take_one if self.take_one else _drain
        for ptr in ready:
            sub, h = handlers[ptr]
            n += take(sub, h)
        self.taken += n
        return n

    def housekeeping(self, force: bool = False) -> int:
        """Serve parameter services and the other (cold) subscriptions, rate-limited unless
        ``force``. A wait set over them is polled first (cheap); the executor runs only when
        something is ready. Returns the number of executor passes."""
        now = time.monotonic_ns()
        if not force and now < self._next_hk:
            return 0
        self._next_hk = now + self._hk_ns
        node = self.node
        hot = set(self._handlers)
        services = list(node.services)
        cold = [s for s in node.subscriptions if s.handle.pointer not in hot]
        if not services and not cold:
            return 0
        key = (len(cold), len(services))
        if self._hk_ws is None or self._hk_key != key:     # one wait set while they last
            self._hk_ws = _rclpy.WaitSet(len(cold), 0, 0, 0, len(services), 0,
                                         node.context.handle)
            self._hk_key = key
        ws = self._hk_ws
        ws.clear_entities()
        for s in cold:
            ws.add_subscription(s.handle)
        for srv in services:
            ws.add_service(srv.handle)
        ws.wait(0)
        ready_srv = set(ws.get_ready_entities("service"))
        # services are answered here, directly: an executor pass takes the first ready entity
        # and prefers subscriptions, so a 1 kHz command stream starved a lifecycle request
        n_srv = sum(serve_requests(srv) for srv in services if srv.handle.pointer in ready_srv)
        n_ready = len(ws.get_ready_entities("subscription"))
        for _ in range(min(n_ready, 32)):
            self._executor.spin_once(timeout_sec=0.0)
        return n_ready + n_srv

    def destroy(self) -> None:
        self._executor.remove_node(self.node)
        self._executor.shutdown(timeout_sec=0.1)


def _librcl() -> Any:
    """This process's librcl (ctypes, not loaded again)."""
    import ctypes

    path = next((line.split()[-1] for line in Path("/proc/self/maps").read_text().splitlines()
                 if line.rstrip().endswith("/librcl.so")), None)
    if path is None:
        raise RuntimeError("librcl.so is not loaded in this process")
    return ctypes.CDLL(path, mode=os.RTLD_NOLOAD)


def _address(fn: Any) -> int:
    import ctypes

    return int(ctypes.cast(fn, ctypes.c_void_p).value or 0)


def rcl_functions() -> tuple[int, int, int]:
    """Addresses of ``rcl_take_serialized_message``, ``rcl_publish_serialized_message`` and
    ``rcl_subscription_set_on_new_message_callback``: compiled code (the CAN engine's ROS
    direct mode) takes and publishes on entities this process's rclpy created.

    Raises:
        RuntimeError: librcl is not loaded in this process, or lacks one of them.
    """
    lib = _librcl()
    try:
        return (_address(lib.rcl_take_serialized_message),
                _address(lib.rcl_publish_serialized_message),
                _address(lib.rcl_subscription_set_on_new_message_callback))
    except AttributeError as exc:
        raise RuntimeError(f"librcl lacks {exc}") from None


def raw_subscription(node: Node, msg_cls: type, topic: str, qos_profile: QoSProfile) -> Any:
    """An rcl subscription on ``node`` that no executor waits on (it is not in the node's
    list): for compiled code that takes from it (its ``pointer``). Destroy it with
    ``destroy_when_not_in_use()`` before the node."""
    with node.handle:
        return _rclpy.Subscription(node.handle, msg_cls, topic,
                                   qos_profile.get_c_qos_profile())


def guard_trigger(guard: Any) -> tuple[int, int]:
    """``(address of rcl_trigger_guard_condition, address of guard's rcl guard condition)``:
    C code (the compiled CAN path's thread) wakes a :class:`FastLoop` with ``fn(arg)``, no
    interpreter involved (rcl guard conditions are made to be triggered from any thread).

    Raises:
        RuntimeError: librcl is not loaded in this process (no rclpy).
    """
    return _address(_librcl().rcl_trigger_guard_condition), int(guard.handle.pointer)


def wait_all_acked(publishers: Iterable[Any], timeout_s: float) -> bool:
    """``Publisher.wait_for_all_acked`` over several publishers within one time budget."""
    from rclpy.duration import Duration

    end = time.monotonic() + timeout_s
    ok = True
    for pub in publishers:
        left = max(0.0, end - time.monotonic())
        try:
            ok = pub.wait_for_all_acked(Duration(nanoseconds=int(left * NS))) and ok
        except Exception:  # noqa: BLE001 - best-effort publishers or a shut-down context
            ok = False
    return ok



# --- managed (lifecycle) nodes ----------------------------------------------------------------

#: Lifecycle primary states a run loop acts on (lifecycle_msgs/msg/State labels; defined in
#: :mod:`ieds_common.lifecycle_states`, re-exported here for the nodes).
LIFECYCLE_STATES = (UNCONFIGURED, INACTIVE, ACTIVE, FINALIZED)


class FastLogger:
    """A node's rcutils logger without rclpy's per-call caller lookup.

    ``RcutilsLogger.log`` finds its caller with ``inspect.getframeinfo`` and ``realpath`` on
    every call (it keys its throttle/once filters by call site): measured 10-40 ms per line on
    the 2-core VM, on the thread that also takes the 1 kHz commands. This one hands the same
    record (name, severity, message, function, file, line) to rcutils directly; it has no
    filters (the nodes rate-limit their lines themselves: diagnostics.py).

    Args:
        logger: the node's ``RcutilsLogger`` (``Node.get_logger()``).
    """

    def __init__(self, logger: Any) -> None:
        self._logger = logger
        self.name: str = logger.name

    def _log(self, severity: Any, message: str) -> bool:
        if not self._logger.is_enabled_for(severity):
            return False
        f = sys._getframe(2)
        _rclpy.rclpy_logging_rcutils_log(severity, self.name, str(message), f.f_code.co_name,
                                         f.f_code.co_filename, f.f_lineno)
        return True

    def debug(self, message: str) -> bool:
        return self._log(LoggingSeverity.DEBUG, message)

    def info(self, message: str) -> bool:
        return self._log(LoggingSeverity.INFO, message)

    def warning(self, message: str) -> bool:
        return self._log(LoggingSeverity.WARN, message)

    warn = warning

    def error(self, message: str) -> bool:
        return self._log(LoggingSeverity.ERROR, message)

    def fatal(self, message: str) -> bool:
        return self._log(LoggingSeverity.FATAL, message)

    def get_effective_level(self) -> Any:
        return self._logger.get_effective_level()

    def set_level(self, level: Any) -> Any:
        return self._logger.set_level(level)


class FastLogging:
    """Mixin for the suite's nodes: ``get_logger()`` is a :class:`FastLogger`."""

    _fast_logger: FastLogger | None = None

    def get_logger(self) -> Any:
        if self._fast_logger is None:
            self._fast_logger = FastLogger(super().get_logger())  # type: ignore[misc]
        return self._fast_logger


class ManagedNode(FastLogging, LifecycleNode):
    """A lifecycle node (``lifecycle_msgs`` services ``~/get_state``, ``~/change_state``...)
    whose transitions report why they fail.

    Subclasses implement :meth:`configure_node`, :meth:`activate_node`,
    :meth:`deactivate_node`, :meth:`cleanup_node` and :meth:`shutdown_node` (plain methods that
    raise on failure). A raising transition is logged with its reason, kept in
    :attr:`transition_error` (and :attr:`transition_exc`) and returns FAILURE, so the node
    stays in the state it came from; rclpy itself would turn the exception into an unlogged
    ERROR. Every transition is one log line. The services are served by the node's
    :class:`FastLoop` (housekeeping), so they answer between loop periods, never in them.

    ``lifecycle.autostart`` (default true): :meth:`autostart` configures and activates the
    node itself (a node started by hand or by a test); ``ieds launch`` sets it false and
    drives the transitions over the services, as a lifecycle manager does.
    """

    def __init__(self, node_name: str, **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        self.transition_error = ""
        self.transition_exc: BaseException | None = None
        self.transitions: list[str] = []
        self.autostart_enabled = bool(declare(
            self, "lifecycle.autostart", True,
            "configure and activate at start (false: wait for a lifecycle manager, e.g. "
            "ieds launch, on ~/change_state)", read_only=True))

    # hooks: raise to fail the transition (the node stays where it was)
    def configure_node(self) -> None:
        """unconfigured -> inactive: load parameters, build the core and its I/O."""

    def activate_node(self) -> None:
        """inactive -> active."""

    def deactivate_node(self) -> None:
        """active -> inactive."""

    def cleanup_node(self) -> None:
        """inactive -> unconfigured: release what configure built."""

    def shutdown_node(self) -> None:
        """any state -> finalized."""

    @property
    def lifecycle_state(self) -> str:
        """The primary state's label (``unconfigured``, ``inactive``, ``active``,
        ``finalized``) or the transition state's while one runs."""
        return str(self._state_machine.current_state[1])

    def _guard(self, what: str, hook: Callable[[], None], state: LifecycleState
               ) -> TransitionCallbackReturn:
        try:
            hook()
        except Exception as exc:  # noqa: BLE001 - reported, the node stays where it was
            self.transition_exc = exc
            self.transition_error = f"{what} failed: {exc}"
            self.transitions.append(self.transition_error)
            self.get_logger().error(f"lifecycle: {self.transition_error} (stays "
                                    f"{state.label})")
            return TransitionCallbackReturn.FAILURE
        self.transition_error = ""
        self.transition_exc = None
        self.transitions.append(f"{what} from {state.label}")
        self.get_logger().info(f"lifecycle: {what} (from {state.label})")
        return TransitionCallbackReturn.SUCCESS

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        return self._guard("configure", self.configure_node, state)

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        return self._guard("activate", self.activate_node, state)

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        return self._guard("deactivate", self.deactivate_node, state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        return self._guard("cleanup", self.cleanup_node, state)

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        return self._guard("shutdown", self.shutdown_node, state)

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.get_logger().error(f"lifecycle: error processing from {state.label}: cleaning up")
        try:
            self.cleanup_node()
        except Exception as exc:  # noqa: BLE001 - finalized, with the reason
            self.get_logger().error(f"lifecycle: cleanup after an error failed: {exc}")
            return TransitionCallbackReturn.FAILURE
        return TransitionCallbackReturn.SUCCESS

    def autostart(self) -> None:
        """Configure and activate now (``lifecycle.autostart``); re-raises the reason of a
        failed transition, so ``main`` maps it to its exit code."""
        for label, trigger in ((UNCONFIGURED, self.trigger_configure),
                               (INACTIVE, self.trigger_activate)):
            if self.lifecycle_state != label:
                continue
            if trigger() != TransitionCallbackReturn.SUCCESS:
                exc = self.transition_exc
                if exc is not None:
                    raise exc
                raise RuntimeError(self.transition_error or "lifecycle transition failed")

    def wait_until_active(self, loop: FastLoop, stop: Any) -> bool:
        """Serve the lifecycle services until the node is active (True) or finalized, stopped
        or shut down (False)."""
        while not stop and self.context.ok():
            state = self.lifecycle_state
            if state == ACTIVE:
                return True
            if state == FINALIZED:
                return False
            loop.spin_once(int(0.01 * NS))
            loop.housekeeping(force=True)
        return False


class RunnableNode(Protocol):
    """What :func:`run_node_main` needs of a node: ``run()`` returning the exit code, and
    rclpy's ``destroy_node()``."""

    def run(self) -> int: ...

    def destroy_node(self) -> None: ...


_N = TypeVar("_N", bound=RunnableNode)


def run_node_main(name: str, make: Callable[[StopFlag], _N], argv: Sequence[str] | None,
                  errors: Sequence[tuple[type | tuple[type, ...], str, int]],
                  cleanup: Callable[[_N], None] | None = None) -> int:
    """The ``main()`` of every node: init, build, run, map errors to exit codes, clean up.

    Args:
        name: node name for messages (``plant_node: invalid parameters: ...``).
        make: builds the node from the stop flag.
        argv: command line (``None``: ``sys.argv``).
        errors: ``(exception types, label, exit code)``, first match wins; the message is
            ``"<name>: <label>: <exception>"`` on stderr.
        cleanup: called with the node before it is destroyed (close bags, buses, wait sets).

    Returns:
        The node's exit code (``run()``'s return value, or the mapped error code; 0 on Ctrl-C).
    """
    init_ros(argv if argv is not None else sys.argv)
    stop = StopFlag()
    node = None
    code = 0
    try:
        node = make(stop)
        # everything built so far (rclpy, numba, numpy, the node) lives for the whole run:
        # move it out of the collector so a full collection cannot stall the loop
        gc.collect()
        gc.freeze()
        code = node.run()
    except KeyboardInterrupt:
        code = 0
    except Exception as exc:  # noqa: BLE001 - mapped below or re-raised
        for types, label, exit_code in errors:
            if isinstance(exc, types):
                print(f"{name}: {label}: {exc}", file=sys.stderr, flush=True)
                code = exit_code
                break
        else:
            raise
    finally:
        if node is not None:
            if cleanup is not None:
                cleanup(node)
            elif hasattr(node, "loop"):
                node.loop.destroy()
            node.destroy_node()
        try_shutdown()
    return code
