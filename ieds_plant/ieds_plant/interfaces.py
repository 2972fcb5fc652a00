"""The ROS interface contract's names (docs/interfaces.md), in one place and ROS-free.

The plant core, the rclpy nodes (:mod:`ieds_plant.ros_common`) and the bag tools
(:mod:`ieds_bench_bridge.bags.topics`) all take their topic and channel names from here.
"""
from __future__ import annotations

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
