"""The ROS interface contract (docs/interfaces.md) in one place, ROS-free: v2, which the nodes
speak, and v1, the format of older bags, which the bag tools still read.

- topic, joint and channel names, and each topic's ROS type (:data:`CONTRACT_TYPES`,
  :data:`CONTRACT_TYPES_V1`);
- v2's per-period messages: one state (:data:`STATE`, names :data:`STATE_NAMES`, index
  :data:`STATE_INDEX`) and one command (:data:`COMMAND`, :data:`COMMAND_NAMES`,
  :data:`COMMAND_INDEX`); their fixed CDR layouts are :mod:`ieds_common.cdr`;
- the QoS table: :class:`QosSpec` (a plain record), the named profiles (:data:`COMMAND_QOS`,
  :data:`PERIOD_COMMAND_QOS`, :data:`CLOCK_QOS`, :data:`DIAGNOSTICS_QOS`, :data:`STATE_QOS`)
  and the per-topic tables :data:`CONTRACT_TOPICS` (v2) and :data:`CONTRACT_TOPICS_V1`;
  adapters turn a spec into a rosbags ``Qos`` (:meth:`QosSpec.to_rosbags`) or an rclpy
  ``QoSProfile`` (:func:`ieds_common.node.to_rclpy`);
- :func:`bag_contract_version`: which contract a bag was recorded in (``ieds.contract`` in its
  metadata's custom_data; none: v1);
- :func:`qos_from_offers`: one profile to publish with from the profiles a bag recorded.

The plant core, the nodes and the bag tools all take their names from here.
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from ieds_common.errors import ContractError

#: The contract the nodes speak; bags carry it as ``ieds.contract`` in custom_data.
CONTRACT_VERSION = 2
#: metadata.yaml custom_data key of the contract version (absent in v1 bags).
CONTRACT_KEY = "ieds.contract"

# --- topic names ----------------------------------------------------------------------------

CLOCK = "/clock"
#: v2: the state of one loop period (joints and the motor's electrical channels).
STATE = "/ieds/state"
#: v2: the controller's answer to one state (torque, harmonic voltages, references).
COMMAND = "/ieds/command"
CURRENT_ABC_BATCH = "/ieds/motor/current_abc_batch"
TORQUE_BATCH = "/ieds/drivetrain/torque_batch"
LOAD_TORQUE = "/ieds/bench/load_torque"
DIAGNOSTICS = "/diagnostics"
#: Lockstep flow control between the plant and the recorder (docs/ros.md; not a data topic).
RECORDER_PROGRESS = "/ieds/recorder/progress"
#: Hardware vs host receive stamps of the bench feedback (bridge only; not recorded).
TIME_REFERENCE = "/ieds/bench/time_reference"
# v1 (older bags): three state topics and three command topics per period
JOINT_STATES = "/ieds/drivetrain/joint_states"
CURRENT_DQ = "/ieds/motor/current_dq"
CURRENT_ABC = "/ieds/motor/current_abc"
HARMONIC_CURRENT = "/ieds/motor/harmonic_current"
MOTOR_TORQUE = "/ieds/command/motor_torque"
HARMONIC_VOLTAGE = "/ieds/command/harmonic_voltage"
SPEED_REFERENCE = "/ieds/command/speed_reference"

# --- names inside the messages --------------------------------------------------------------

#: Joint names (v1 joint_states; the first seven names of the v2 state), in state order.
JOINT_NAMES: tuple[str, ...] = ("motor", "stage1_pinion", "stage1_gear", "stage2_pinion",
                                "stage2_gear", "wheel", "vehicle")
#: v2 state: the motor's electrical channels after the joints; the value is in ``position``
#: [A, rad, rad/s], velocity and effort are NaN. i_d5..i_q7: the low-pass-filtered
#: harmonic-frame currents (v1 harmonic_current).
ELECTRICAL_NAMES: tuple[str, ...] = ("i_d", "i_q", "theta_e", "i_a", "i_b", "i_c", "i_d5",
                                     "i_q5", "i_d7", "i_q7", "omega_e")
#: v2 state names, in message order.
STATE_NAMES: tuple[str, ...] = JOINT_NAMES + ELECTRICAL_NAMES
#: name -> index in the v2 state's arrays.
STATE_INDEX: dict[str, int] = {n: i for i, n in enumerate(STATE_NAMES)}
#: v2 state: slices of ``position`` (joints, i_d/i_q, i_a/i_b/i_c, the four harmonic currents).
STATE_JOINTS = slice(0, len(JOINT_NAMES))
STATE_I_DQ = slice(STATE_INDEX["i_d"], STATE_INDEX["i_q"] + 1)
STATE_I_ABC = slice(STATE_INDEX["i_a"], STATE_INDEX["i_c"] + 1)
STATE_HARMONIC = slice(STATE_INDEX["i_d5"], STATE_INDEX["i_q7"] + 1)
#: v2 command names, values in ``position`` [N*m, V, rad/s]; velocity and effort empty.
#: load_assumed: the load the command assumes (v1 motor_torque force.z); omega_ref and
#: load_scenario: the scenario's speed reference and load (v1 speed_reference x, y).
COMMAND_NAMES: tuple[str, ...] = ("t_ref", "t_target", "pd_correction", "load_assumed", "u_d5",
                                  "u_q5", "u_d7", "u_q7", "omega_ref", "load_scenario")
#: name -> index in the v2 command's ``position``.
COMMAND_INDEX: dict[str, int] = {n: i for i, n in enumerate(COMMAND_NAMES)}
#: v2 command: the harmonic-frame voltages u_d5, u_q5, u_d7, u_q7 in ``position``.
COMMAND_HARMONIC = slice(COMMAND_INDEX["u_d5"], COMMAND_INDEX["u_q7"] + 1)
#: Harmonic-frame channels (v1 harmonic_current and harmonic_voltage).
HARMONIC_NAMES: tuple[str, ...] = ("d5", "q5", "d7", "q7")
ABC_BATCH_NAMES: tuple[str, ...] = ("i_a", "i_b", "i_c")
TORQUE_BATCH_NAMES: tuple[str, ...] = ("te", "omega_m", "half_shaft")
#: Default number of loop periods per batch message (and per /clock, per recorder progress).
BATCH_PERIODS = 10

#: ROS type names used by the contract.
JOINT_STATE = "sensor_msgs/msg/JointState"
VECTOR3_STAMPED = "geometry_msgs/msg/Vector3Stamped"
WRENCH_STAMPED = "geometry_msgs/msg/WrenchStamped"
CLOCK_TYPE = "rosgraph_msgs/msg/Clock"
DIAGNOSTIC_ARRAY = "diagnostic_msgs/msg/DiagnosticArray"
TIME_REFERENCE_TYPE = "sensor_msgs/msg/TimeReference"

#: v2 topic -> ROS type name (``pkg/msg/Type``), in contract order.
CONTRACT_TYPES: dict[str, str] = {
    CLOCK: CLOCK_TYPE,
    STATE: JOINT_STATE,
    COMMAND: JOINT_STATE,
    CURRENT_ABC_BATCH: JOINT_STATE,
    TORQUE_BATCH: JOINT_STATE,
    LOAD_TORQUE: WRENCH_STAMPED,
    DIAGNOSTICS: DIAGNOSTIC_ARRAY,
}
#: v1 topic -> ROS type name, in contract order.
CONTRACT_TYPES_V1: dict[str, str] = {
    CLOCK: CLOCK_TYPE,
    JOINT_STATES: JOINT_STATE,
    CURRENT_DQ: VECTOR3_STAMPED,
    CURRENT_ABC: VECTOR3_STAMPED,
    HARMONIC_CURRENT: JOINT_STATE,
    CURRENT_ABC_BATCH: JOINT_STATE,
    TORQUE_BATCH: JOINT_STATE,
    MOTOR_TORQUE: WRENCH_STAMPED,
    HARMONIC_VOLTAGE: JOINT_STATE,
    SPEED_REFERENCE: VECTOR3_STAMPED,
    LOAD_TORQUE: WRENCH_STAMPED,
    DIAGNOSTICS: DIAGNOSTIC_ARRAY,
}

#: v2 topics whose newest stamp holds the recorder's progress back (each one published per
#: period or per batch; the progress is the minimum over those with a publisher).
LOOP_RATE_TOPICS: tuple[str, ...] = (CLOCK, STATE, COMMAND, CURRENT_ABC_BATCH, TORQUE_BATCH)
#: The same for v1 (one message per period each).
LOOP_RATE_TOPICS_V1: tuple[str, ...] = (CLOCK, JOINT_STATES, CURRENT_DQ, CURRENT_ABC,
                                        HARMONIC_CURRENT, CURRENT_ABC_BATCH, TORQUE_BATCH,
                                        MOTOR_TORQUE, HARMONIC_VOLTAGE, SPEED_REFERENCE)
#: Topics only v2 has (their presence makes a bag v2).
V2_ONLY_TOPICS: tuple[str, ...] = (STATE, COMMAND)


def bag_contract_version(custom_data: Mapping[str, Any] | None) -> int:
    """The contract a bag was recorded in, from its metadata's custom_data: the value of
    ``ieds.contract``; a bag without the key is v1 (bags from before v2).

    Raises:
        ContractError: the key holds something other than a known version.
    """
    value = (custom_data or {}).get(CONTRACT_KEY)
    if value is None or str(value).strip() == "":
        return 1
    try:
        version = int(str(value).strip())
    except ValueError:
        version = -1
    if version not in (1, 2):
        raise ContractError(f"custom_data {CONTRACT_KEY} = {value!r} is not a known contract "
                            f"version (1 or 2)")
    return version


# --- v1 signals in v2 ------------------------------------------------------------------------

#: Where each v1 per-period topic's signals are in v2 (docs/interfaces.md, v1 -> v2).
V1_TOPIC_IN_V2: dict[str, str] = {JOINT_STATES: STATE, CURRENT_DQ: STATE, CURRENT_ABC: STATE,
                                  HARMONIC_CURRENT: STATE, MOTOR_TORQUE: COMMAND,
                                  HARMONIC_VOLTAGE: COMMAND, SPEED_REFERENCE: COMMAND}
_V1_VECTORS: dict[tuple[str, str], tuple[str, ...]] = {
    (CURRENT_DQ, "vector"): ("i_d", "i_q", "theta_e"),
    (CURRENT_ABC, "vector"): ("i_a", "i_b", "i_c"),
    (MOTOR_TORQUE, "force"): ("t_target", "pd_correction", "load_assumed"),
    (MOTOR_TORQUE, "torque"): ("", "", "t_ref"),
    (SPEED_REFERENCE, "vector"): ("omega_ref", "load_scenario", ""),
    (HARMONIC_CURRENT, "velocity"): ("omega_e",),
}


def v1_signal_in_v2(topic: str, field_name: str, selector: str | int) -> tuple[str, str, str]:
    """Where a v1 signal, addressed as (topic, field, joint name or index) the way the bag
    tools address it, is in v2: ``(v2 topic, "position" | "velocity" | "effort", name)``.

    Examples: ``(joint_states, "velocity", "motor")`` -> ``(/ieds/state, "velocity",
    "motor")``; ``(motor_torque, "torque", 2)`` -> ``(/ieds/command, "position", "t_ref")``.

    Raises:
        ContractError: not a v1 signal with a v2 counterpart.
    """
    def bad() -> ContractError:
        return ContractError(f"v1 signal {topic} {field_name}[{selector!r}] has no v2 "
                             f"counterpart (docs/interfaces.md, v1 -> v2)")

    if topic == JOINT_STATES and field_name in ("position", "velocity", "effort"):
        if isinstance(selector, int):
            if not 0 <= selector < len(JOINT_NAMES):
                raise bad()
            selector = JOINT_NAMES[selector]
        if selector not in JOINT_NAMES:
            raise bad()
        return STATE, field_name, selector
    if topic in (HARMONIC_CURRENT, HARMONIC_VOLTAGE) and field_name == "position":
        name = HARMONIC_NAMES[selector] if isinstance(selector, int) and 0 <= selector < 4 \
            else selector
        if name not in HARMONIC_NAMES:
            raise bad()
        prefix = "i_" if topic == HARMONIC_CURRENT else "u_"
        return V1_TOPIC_IN_V2[topic], "position", prefix + str(name)
    names = _V1_VECTORS.get((topic, field_name))
    if names is None or not isinstance(selector, int) or not 0 <= selector < len(names) \
            or not names[selector]:
        raise bad()
    return V1_TOPIC_IN_V2[topic], "position", names[selector]


# --- QoS ------------------------------------------------------------------------------------

RELIABILITIES = ("reliable", "best_effort")
DURABILITIES = ("volatile", "transient_local")
HISTORIES = ("keep_last", "keep_all")


@dataclass(frozen=True)
class QosSpec:
    """A ROS-free QoS profile: the one representation the nodes, the recorder, the bag writer
    and the replay share (adapters: :meth:`to_rosbags`, :func:`ieds_common.node.to_rclpy`).

    Attributes:
        reliability: ``reliable`` | ``best_effort`` (``best-effort`` is accepted).
        durability: ``volatile`` | ``transient_local``.
        depth: history depth (keep-last) [messages], >= 1.
        history: ``keep_last`` | ``keep_all``.

    Raises:
        ContractError: an unknown setting or a depth below 1.
    """

    reliability: str = "reliable"
    durability: str = "volatile"
    depth: int = 10
    history: str = "keep_last"

    def __post_init__(self) -> None:
        rel = str(self.reliability).replace("-", "_")
        dur = str(self.durability).replace("-", "_")
        for value, allowed in ((rel, RELIABILITIES), (dur, DURABILITIES),
                               (self.history, HISTORIES)):
            if value not in allowed:
                raise ContractError(f"unknown QoS setting {value!r} (one of "
                                    f"{', '.join(allowed)})")
        if int(self.depth) < 1:
            raise ContractError(f"QoS depth must be >= 1, got {self.depth}")
        object.__setattr__(self, "reliability", rel)
        object.__setattr__(self, "durability", dur)
        object.__setattr__(self, "depth", int(self.depth))

    def as_dict(self) -> dict[str, Any]:
        """``{"reliability", "durability", "depth", "history"}``."""
        return {"reliability": self.reliability, "durability": self.durability,
                "depth": self.depth, "history": self.history}

    def to_rosbags(self) -> Any:
        """The offered profile as rosbag2 records it (rosbags ``Qos``: keep-last, infinite
        deadline/lifespan, automatic liveliness)."""
        from rosbags.interfaces import (
            Qos,
            QosDurability,
            QosHistory,
            QosLiveliness,
            QosReliability,
            QosTime,
        )

        infinite = QosTime(9223372036, 854775807)   # ROS "infinite" as rosbag2 writes it
        return Qos(
            history=(QosHistory.KEEP_ALL if self.history == "keep_all"
                     else QosHistory.KEEP_LAST),
            depth=self.depth,
            reliability=(QosReliability.BEST_EFFORT if self.reliability == "best_effort"
                         else QosReliability.RELIABLE),
            durability=(QosDurability.TRANSIENT_LOCAL if self.durability == "transient_local"
                        else QosDurability.VOLATILE),
            deadline=infinite,
            lifespan=infinite,
            liveliness=QosLiveliness.AUTOMATIC,
            liveliness_lease_duration=infinite,
            avoid_ros_namespace_conventions=False,
        )


def qos(reliability: str = "reliable", depth: int = 10, durability: str = "volatile"
        ) -> QosSpec:
    """A keep-last :class:`QosSpec` (argument order of the node parameters)."""
    return QosSpec(reliability, durability, depth)


#: keep-last depth of the per-period topics (v2 /ieds/state and /ieds/command): above the
#: lockstep recorder window (a few batches of periods), so a sample the recorder has to ask
#: again for is still in the writer's history. Depth does not change the cost per message.
PERIOD_DEPTH = 100
#: Commands on change (load_torque; the v1 commands): reliable, keep-last 10, volatile.
COMMAND_QOS = qos("reliable", 10)
#: The per-period command (v2 /ieds/command): reliable, keep-last :data:`PERIOD_DEPTH`.
PERIOD_COMMAND_QOS = qos("reliable", PERIOD_DEPTH)
#: /clock: reliable keep-last 1.
CLOCK_QOS = qos("reliable", 1)
#: /diagnostics: reliable keep-last 10.
DIAGNOSTICS_QOS = qos("reliable", 10)
#: Default state QoS (measured in docs/ros.md): reliable keep-last :data:`PERIOD_DEPTH`
#: (real time chooses best effort: the nodes' ``state_qos.reliability: auto``).
STATE_QOS = qos("reliable", PERIOD_DEPTH)
#: Batches (every N periods): reliable keep-last 10.
BATCH_QOS = qos("reliable", 10)
#: The recorder's progress: reliable keep-last 1, transient local (a late plant sees it).
PROGRESS_QOS = qos("reliable", 1, "transient_local")


def _enum_name(value: object) -> str:
    return str(getattr(value, "name", value)).lower()


def qos_from_offers(offers: Sequence[Any]) -> QosSpec | None:
    """One profile to publish with from the offered profiles recorded in a bag.

    Like rosbag2's player: reliable only if every recorded publisher offered reliable,
    transient-local only if every one did; the largest keep-last depth (at least 1); keep-all if
    any publisher kept all. ``None`` when the bag recorded no profile.

    Args:
        offers: ``rosbags.interfaces.Qos`` profiles (or anything with the same attributes).
    """
    if not offers:
        return None
    rel = ["best_effort" if _enum_name(q.reliability) == "best_effort" else "reliable"
           for q in offers]
    dur = ["transient_local" if _enum_name(q.durability) == "transient_local" else "volatile"
           for q in offers]
    hist = ["keep_all" if _enum_name(q.history) == "keep_all" else "keep_last" for q in offers]
    depth = max([int(getattr(q, "depth", 0) or 0) for q in offers] + [1])
    return QosSpec(
        reliability="reliable" if all(r == "reliable" for r in rel) else "best_effort",
        durability="transient_local" if all(d == "transient_local" for d in dur) else "volatile",
        depth=depth,
        history="keep_all" if "keep_all" in hist else "keep_last",
    )


# --- the table ------------------------------------------------------------------------------


@dataclass(frozen=True)
class TopicSpec:
    """One row of the contract: name, ROS type, offered QoS, nominal rate, meaning."""

    name: str
    msgtype: str
    qos: QosSpec = STATE_QOS
    rate: str = "loop rate"
    role: str = "state"  # "clock" | "state" | "batch" | "command" | "diagnostics" | "extra"
    meaning: str = ""


#: The topics v2 kept as v1 had them (the last rows of both tables).
_IN_V1_AND_V2 = (
    TopicSpec(LOAD_TORQUE, WRENCH_STAMPED, COMMAND_QOS, rate="on change", role="command",
              meaning="torque.z = dynamometer load torque, motor side [N*m]"),
    TopicSpec(DIAGNOSTICS, DIAGNOSTIC_ARRAY, DIAGNOSTICS_QOS, rate="1 Hz",
              role="diagnostics", meaning="health of every node"),
)

# State topics: reliable -- in lockstep the state the controller answers must arrive; the
# recorder passes the QoS its publishers actually offer when the run chooses best-effort for
# real time.
CONTRACT_TOPICS: dict[str, TopicSpec] = {
    s.name: s
    for s in (
        TopicSpec(CLOCK, CLOCK_TYPE, CLOCK_QOS, rate="every N periods", role="clock",
                  meaning="simulation time (lockstep)"),
        TopicSpec(STATE, JOINT_STATE,
                  meaning="7 joints (position rad, velocity rad/s, effort N*m; wheel: 2*Ta), "
                          "then i_d, i_q, theta_e, i_a, i_b, i_c, i_d5, i_q5, i_d7, i_q7, "
                          "omega_e in position (velocity, effort NaN)"),
        TopicSpec(COMMAND, JOINT_STATE, PERIOD_COMMAND_QOS, role="command",
                  meaning="t_ref, t_target, pd_correction, load_assumed [N*m], u_d5..u_q7 "
                          "[V], omega_ref [rad/s], load_scenario [N*m] in position"),
        TopicSpec(CURRENT_ABC_BATCH, JOINT_STATE, BATCH_QOS, rate="every N periods",
                  role="batch", meaning="full-rate i_a,i_b,i_c samples of N periods; "
                                        "frame_id dt_ns=<n>"),
        TopicSpec(TORQUE_BATCH, JOINT_STATE, BATCH_QOS, rate="every N periods", role="batch",
                  meaning="full-rate Te, omega_m, 2*Ta samples of N periods; "
                          "frame_id dt_ns=<n>"),
        *_IN_V1_AND_V2,
    )
}

#: v1 (bags recorded before v2; ``ieds replay`` republishes them as they are).
CONTRACT_TOPICS_V1: dict[str, TopicSpec] = {
    s.name: s
    for s in (
        TopicSpec(CLOCK, CLOCK_TYPE, CLOCK_QOS, role="clock", meaning="simulation time"),
        TopicSpec(JOINT_STATES, JOINT_STATE, qos("reliable", 10),
                  meaning="7 joints: position rad, velocity rad/s, effort N*m (wheel: 2*Ta)"),
        TopicSpec(CURRENT_DQ, VECTOR3_STAMPED, qos("reliable", 10),
                  meaning="x=i_d, y=i_q [A], z=theta_e [rad]"),
        TopicSpec(CURRENT_ABC, VECTOR3_STAMPED, qos("reliable", 10),
                  meaning="x,y,z = i_a,i_b,i_c [A]"),
        TopicSpec(HARMONIC_CURRENT, JOINT_STATE, qos("reliable", 10),
                  meaning="d5,q5,d7,q7 harmonic-frame currents [A]; velocity[0]=omega_e"),
        TopicSpec(CURRENT_ABC_BATCH, JOINT_STATE, BATCH_QOS, role="batch",
                  meaning="full-rate i_a,i_b,i_c samples; frame_id dt_ns=<n>"),
        TopicSpec(TORQUE_BATCH, JOINT_STATE, BATCH_QOS, role="batch",
                  meaning="full-rate Te, omega_m, 2*Ta samples; frame_id dt_ns=<n>"),
        TopicSpec(MOTOR_TORQUE, WRENCH_STAMPED, COMMAND_QOS, role="command",
                  meaning="torque.z=T_ref; force.x=T_target, force.y=PD correction, "
                          "force.z=the load the command assumes"),
        TopicSpec(HARMONIC_VOLTAGE, JOINT_STATE, COMMAND_QOS, role="command",
                  meaning="d5,q5,d7,q7 harmonic-frame voltages [V]"),
        TopicSpec(SPEED_REFERENCE, VECTOR3_STAMPED, COMMAND_QOS, role="command",
                  meaning="x=motor speed reference [rad/s], y=scenario load torque [N*m]"),
        *_IN_V1_AND_V2,
    )
}

#: Topics outside the recorded contract: the recorder's flow control and the bridge's stamps.
EXTRA_TOPICS: dict[str, TopicSpec] = {
    s.name: s
    for s in (
        TopicSpec(RECORDER_PROGRESS, CLOCK_TYPE, PROGRESS_QOS, rate="every N periods",
                  role="extra", meaning="newest stamp the recorder has of every stream"),
        TopicSpec(TIME_REFERENCE, TIME_REFERENCE_TYPE, qos("reliable", 10),
                  rate="every N sets", role="extra",
                  meaning="hardware receive stamp of the feedback vs host receive time"),
    )
}


def contract_topics(version: int = CONTRACT_VERSION) -> dict[str, TopicSpec]:
    """The topic table of contract ``version`` (1 or 2).

    Raises:
        ContractError: an unknown version.
    """
    if version == 2:
        return CONTRACT_TOPICS
    if version == 1:
        return CONTRACT_TOPICS_V1
    raise ContractError(f"unknown contract version {version!r} (1 or 2)")


def loop_rate_topics(version: int = CONTRACT_VERSION) -> tuple[str, ...]:
    """:data:`LOOP_RATE_TOPICS` of contract ``version``."""
    contract_topics(version)
    return LOOP_RATE_TOPICS if version == 2 else LOOP_RATE_TOPICS_V1


def topic_spec(name: str, msgtype: str | None = None) -> TopicSpec:
    """The contract row of ``name`` (v2, else v1, else the extra topics); a topic outside
    the contract needs its ``msgtype``.

    Raises:
        ContractError: the type disagrees with the contract, or an unknown topic has none.
    """
    spec = CONTRACT_TOPICS.get(name) or CONTRACT_TOPICS_V1.get(name) or EXTRA_TOPICS.get(name)
    if spec is not None:
        if msgtype is not None and msgtype != spec.msgtype:
            raise ContractError(f"topic {name} is {spec.msgtype} in the contract, not {msgtype}")
        return spec
    if msgtype is None:
        known = list(dict.fromkeys([*CONTRACT_TOPICS, *CONTRACT_TOPICS_V1]))
        raise ContractError(
            f"topic {name} is not in the interface contract; give its message type "
            f"(contract topics: {', '.join(known)})"
        )
    return TopicSpec(name, msgtype, role="extra")


def contract_qos(topic: str) -> QosSpec | None:
    """The contract's QoS of ``topic`` (docs/interfaces.md; v2, else v1, else the extra
    topics), ``None`` outside the contract."""
    spec = CONTRACT_TOPICS.get(topic) or CONTRACT_TOPICS_V1.get(topic) or EXTRA_TOPICS.get(topic)
    return None if spec is None else spec.qos
