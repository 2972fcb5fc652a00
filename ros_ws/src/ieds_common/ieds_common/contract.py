"""The ROS interface contract v1 (docs/interfaces.md) in one place, ROS-free.

- topic, joint and channel names, and each topic's ROS type (:data:`CONTRACT_TYPES`);
- the QoS table: :class:`QosSpec` (a plain record), the named profiles (:data:`COMMAND_QOS`,
  :data:`CLOCK_QOS`, :data:`DIAGNOSTICS_QOS`, :data:`STATE_QOS`) and the per-topic table
  :data:`CONTRACT_TOPICS`; adapters turn a spec into a rosbags ``Qos``
  (:meth:`QosSpec.to_rosbags`) or an rclpy ``QoSProfile`` (:func:`ieds_common.node.to_rclpy`);
- :func:`qos_from_offers`: one profile to publish with from the profiles a bag recorded.

The plant core, the nodes and the bag tools all take their names from here.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from ieds_common.errors import ContractError

CLOCK = "/clock"
JOINT_STATES = "/ieds/drivetrain/joint_states"
CURRENT_DQ = "/ieds/motor/current_dq"
CURRENT_ABC = "/ieds/motor/current_abc"
HARMONIC_CURRENT = "/ieds/motor/harmonic_current"
CURRENT_ABC_BATCH = "/ieds/motor/current_abc_batch"
TORQUE_BATCH = "/ieds/drivetrain/torque_batch"
MOTOR_TORQUE = "/ieds/command/motor_torque"
HARMONIC_VOLTAGE = "/ieds/command/harmonic_voltage"
SPEED_REFERENCE = "/ieds/command/speed_reference"
LOAD_TORQUE = "/ieds/bench/load_torque"
DIAGNOSTICS = "/diagnostics"
#: Lockstep flow control between the plant and the recorder (docs/ros.md; not a data topic).
RECORDER_PROGRESS = "/ieds/recorder/progress"
#: Hardware vs host receive stamps of the bench feedback (bridge only).
TIME_REFERENCE = "/ieds/bench/time_reference"

#: Joint names of joint_states, in state order.
JOINT_NAMES: tuple[str, ...] = ("motor", "stage1_pinion", "stage1_gear", "stage2_pinion",
                                "stage2_gear", "wheel", "vehicle")
#: Harmonic-frame channels.
HARMONIC_NAMES: tuple[str, ...] = ("d5", "q5", "d7", "q7")
ABC_BATCH_NAMES: tuple[str, ...] = ("i_a", "i_b", "i_c")
TORQUE_BATCH_NAMES: tuple[str, ...] = ("te", "omega_m", "half_shaft")

#: topic -> ROS type name (``pkg/msg/Type``), in contract order.
CONTRACT_TYPES: dict[str, str] = {
    CLOCK: "rosgraph_msgs/msg/Clock",
    JOINT_STATES: "sensor_msgs/msg/JointState",
    CURRENT_DQ: "geometry_msgs/msg/Vector3Stamped",
    CURRENT_ABC: "geometry_msgs/msg/Vector3Stamped",
    HARMONIC_CURRENT: "sensor_msgs/msg/JointState",
    CURRENT_ABC_BATCH: "sensor_msgs/msg/JointState",
    TORQUE_BATCH: "sensor_msgs/msg/JointState",
    MOTOR_TORQUE: "geometry_msgs/msg/WrenchStamped",
    HARMONIC_VOLTAGE: "sensor_msgs/msg/JointState",
    SPEED_REFERENCE: "geometry_msgs/msg/Vector3Stamped",
    LOAD_TORQUE: "geometry_msgs/msg/WrenchStamped",
    DIAGNOSTICS: "diagnostic_msgs/msg/DiagnosticArray",
}

#: ROS type names used by the contract.
JOINT_STATE = "sensor_msgs/msg/JointState"
VECTOR3_STAMPED = "geometry_msgs/msg/Vector3Stamped"
WRENCH_STAMPED = "geometry_msgs/msg/WrenchStamped"
CLOCK_TYPE = "rosgraph_msgs/msg/Clock"
DIAGNOSTIC_ARRAY = "diagnostic_msgs/msg/DiagnosticArray"

#: Topics published once per loop period (the recorder's progress is their minimum stamp).
LOOP_RATE_TOPICS: tuple[str, ...] = (CLOCK, JOINT_STATES, CURRENT_DQ, CURRENT_ABC,
                                     HARMONIC_CURRENT, CURRENT_ABC_BATCH, TORQUE_BATCH,
                                     MOTOR_TORQUE, HARMONIC_VOLTAGE, SPEED_REFERENCE)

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


#: Commands: reliable, keep-last 10, volatile (docs/interfaces.md).
COMMAND_QOS = qos("reliable", 10)
#: /clock: reliable keep-last 1, as rosgraph publishes it.
CLOCK_QOS = qos("reliable", 1)
#: /diagnostics: reliable keep-last 10.
DIAGNOSTICS_QOS = qos("reliable", 10)
#: Default state QoS (measured in docs/ros.md): reliable keep-last 10.
STATE_QOS = qos("reliable", 10)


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


# State topics: reliable keep-last 10 -- in lockstep the state the controller answers must
# arrive; the recorder passes the QoS its publishers actually offer when the run chooses
# best-effort for real time.
CONTRACT_TOPICS: dict[str, TopicSpec] = {
    s.name: s
    for s in (
        TopicSpec(CLOCK, CLOCK_TYPE, CLOCK_QOS, role="clock", meaning="simulation time"),
        TopicSpec(JOINT_STATES, JOINT_STATE,
                  meaning="7 joints: position rad, velocity rad/s, effort N*m (wheel: 2*Ta)"),
        TopicSpec(CURRENT_DQ, VECTOR3_STAMPED, meaning="x=i_d, y=i_q [A], z=theta_e [rad]"),
        TopicSpec(CURRENT_ABC, VECTOR3_STAMPED, meaning="x,y,z = i_a,i_b,i_c [A]"),
        TopicSpec(HARMONIC_CURRENT, JOINT_STATE,
                  meaning="d5,q5,d7,q7 harmonic-frame currents [A]; velocity[0]=omega_e"),
        TopicSpec(CURRENT_ABC_BATCH, JOINT_STATE, role="batch",
                  meaning="full-rate i_a,i_b,i_c samples; frame_id dt_ns=<n>"),
        TopicSpec(TORQUE_BATCH, JOINT_STATE, role="batch",
                  meaning="full-rate Te, omega_m, 2*Ta samples; frame_id dt_ns=<n>"),
        TopicSpec(MOTOR_TORQUE, WRENCH_STAMPED, COMMAND_QOS, role="command",
                  meaning="torque.z=T_ref; force.x=T_target, force.y=PD correction"),
        TopicSpec(HARMONIC_VOLTAGE, JOINT_STATE, COMMAND_QOS, role="command",
                  meaning="d5,q5,d7,q7 harmonic-frame voltages [V]"),
        TopicSpec(SPEED_REFERENCE, VECTOR3_STAMPED, COMMAND_QOS, role="command",
                  meaning="x=motor speed reference [rad/s], y=scenario load torque [N*m]"),
        TopicSpec(LOAD_TORQUE, WRENCH_STAMPED, COMMAND_QOS, rate="on change", role="command",
                  meaning="torque.z = dynamometer load torque, motor side [N*m]"),
        TopicSpec(DIAGNOSTICS, DIAGNOSTIC_ARRAY, DIAGNOSTICS_QOS, rate="1 Hz",
                  role="diagnostics", meaning="health of every node"),
    )
}


def topic_spec(name: str, msgtype: str | None = None) -> TopicSpec:
    """The contract row of ``name``; a topic outside the contract needs its ``msgtype``.

    Raises:
        ContractError: the type disagrees with the contract, or an unknown topic has none.
    """
    if name in CONTRACT_TOPICS:
        spec = CONTRACT_TOPICS[name]
        if msgtype is not None and msgtype != spec.msgtype:
            raise ContractError(f"topic {name} is {spec.msgtype} in the contract, not {msgtype}")
        return spec
    if msgtype is None:
        raise ContractError(
            f"topic {name} is not in the interface contract; give its message type "
            f"(contract topics: {', '.join(CONTRACT_TOPICS)})"
        )
    return TopicSpec(name, msgtype, role="extra")


def contract_qos(topic: str) -> QosSpec | None:
    """The contract's QoS of ``topic`` (docs/interfaces.md), ``None`` outside the contract."""
    spec = CONTRACT_TOPICS.get(topic)
    return None if spec is None else spec.qos
