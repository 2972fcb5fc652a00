"""Replay of a bag: playback planning (:mod:`.playback`) and the controller re-run
(:mod:`.rerun`, which takes its time window from the first); both ROS-free, the rclpy playback
is :mod:`ieds_tools.replay_node`."""
from ieds_tools.replay.playback import (
    DEFAULT_QOS,
    Progress,
    ReplayEvent,
    ReplayOptions,
    TopicPlan,
    WallSchedule,
    clock_cdr,
    plan_topics,
    replay_events,
    window_ns,
)
from ieds_tools.replay.rerun import (
    CHANNELS,
    CUSTOM_CONFIG,
    CUSTOM_MODE,
    CUSTOM_PLANT,
    ChannelDiff,
    ControllerSetup,
    RerunOptions,
    RerunResult,
    controller_custom_data,
    format_rerun,
    recorded_controller,
    rerun_controller,
    resolve_controller,
)

__all__ = [
    "CHANNELS", "CUSTOM_CONFIG", "CUSTOM_MODE", "CUSTOM_PLANT", "DEFAULT_QOS", "ChannelDiff",
    "ControllerSetup", "Progress", "ReplayEvent", "ReplayOptions", "RerunOptions", "RerunResult",
    "TopicPlan", "WallSchedule", "clock_cdr", "controller_custom_data", "format_rerun",
    "plan_topics", "recorded_controller", "replay_events", "rerun_controller",
    "resolve_controller", "window_ns",
]
