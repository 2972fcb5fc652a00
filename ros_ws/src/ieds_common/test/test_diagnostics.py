"""``/diagnostics`` without a ROS graph: the raw CDR of several statuses against rclpy's own
deserializer (an independent oracle), and the board's transitions, staleness and log limits on a
fake clock."""
from __future__ import annotations

import math

import pytest

from ieds_common import diagnostics as dg
from ieds_common.diagnostics import ComponentStatus, DiagnosticsBoard, message_class


class FakeClock:
    """A settable monotonic clock [s]."""

    def __init__(self, t: float = 100.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


STATUSES = [
    ComponentStatus("ieds/bridge_node/can_bus", "can0", dg.ERROR, "bus off",
                    {"tx_frames": 12, "busload_pct": 41.25, "state": "off"}),
    ComponentStatus("ieds/bridge_node/dds_loop", "ieds-sim", dg.OK, "", {}),
    ComponentStatus("é/ü", "x" * 3, dg.STALE, "no update for 2.0 s",
                    {"nan": math.nan, "n": -3, "": ""}),
    ComponentStatus("ieds/bridge_node/watchdog", "mc", dg.WARN, "odd length name!",
                    {"k" * 5: 1e-9}),
]


@pytest.mark.parametrize("n", [0, 1, 2, 4])
def test_cdr_of_n_statuses_is_what_rclpy_reads(n: int) -> None:
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.serialization import deserialize_message, serialize_message

    sts = STATUSES[:n]
    raw = dg.diagnostic_statuses_cdr(1_234_567_890_123, sts)
    msg = deserialize_message(raw, DiagnosticArray)
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (1234, 567_890_123)
    assert msg.header.frame_id == ""
    assert len(msg.status) == n
    for got, want in zip(msg.status, sts):
        assert got.level == bytes([want.level])
        assert (got.name, got.message, got.hardware_id) == (want.name, want.message,
                                                           want.hardware_id)
        assert [(kv.key, kv.value) for kv in got.values] == [
            (k, dg._fmt(v)) for k, v in want.values.items()]
    # same length as rclpy's own serialization of what it read (padding bytes aside)
    assert len(raw) == len(serialize_message(msg))


def test_one_status_form_equals_the_array_form() -> None:
    s = STATUSES[0]
    assert dg.diagnostic_array_cdr(5, s.level, s.name, s.message, s.hardware_id,
                                   s.values) == dg.diagnostic_statuses_cdr(5, [s])


def test_component_status_checks_level_and_name() -> None:
    with pytest.raises(ValueError, match="0..3"):
        ComponentStatus("a", "h", 4, "")
    with pytest.raises(ValueError, match="name"):
        ComponentStatus("", "h", dg.OK, "")
    assert ComponentStatus("a", "h", dg.STALE, "").level_name == "STALE"


def test_message_class_ignores_numbers_only() -> None:
    assert message_class("no command for 2.3 ms") == message_class("no command for 12 ms")
    assert message_class("lost 1e-3") == message_class("lost 5")
    assert message_class("bus off") != message_class("bus passive")


def test_same_level_100_times_logs_one_line_per_change() -> None:
    clk = FakeClock()
    b = DiagnosticsBoard("ieds/x", clock=clk, log_interval_s=5.0)
    b.add("can_bus", hardware_id="can0")
    assert b.statuses()[0].level == dg.STALE           # declared, no update yet
    assert b.update("can_bus", dg.OK, "bus active") is not None   # first: a transition
    for i in range(100):
        clk.t += 0.01
        assert b.update("can_bus", dg.OK, "bus active", frames=i) is None
    assert b.log_lines() == []                         # a component that starts OK is quiet
    tr = None
    for i in range(100):
        clk.t += 0.01
        tr = b.update("can_bus", dg.WARN, f"{i} frames lost") or tr
        b.check()
    assert tr is not None and tr.old_level == dg.OK and tr.level == dg.WARN
    lines = b.log_lines()
    assert lines == [dg.LogLine(dg.WARN, "can_bus: OK -> WARN: 0 frames lost")]
    st = b.statuses()[0]
    # the published status is the latest update, not the first of the state
    assert (st.name, st.hardware_id, st.level, st.message) == (
        "ieds/x/can_bus", "can0", dg.WARN, "99 frames lost")
    assert st.values == {} and b.worst_level() == dg.WARN
    clk.t += 10.0
    b.update("can_bus", dg.OK, "bus active")
    assert b.log_lines() == [dg.LogLine(dg.OK, "can_bus: WARN -> OK: bus active")]


def test_stale_after_timeout_and_back() -> None:
    clk = FakeClock()
    b = DiagnosticsBoard(clock=clk, log_interval_s=0.0)
    b.add("mc_link", hardware_id="mc", stale_after_s=0.5)
    b.update("mc_link", dg.OK, "frames on time", age_ms=1.0)
    clk.t += 0.5
    assert b.check() == [] and b.level("mc_link") == dg.OK     # not older than 0.5 s yet
    clk.t += 0.25
    (tr,) = b.check()
    assert (tr.name, tr.old_level, tr.level) == ("mc_link", dg.OK, dg.STALE)
    st = b.statuses()[0]
    assert st.level == dg.STALE and st.message == "no update for 0.8 s"
    assert st.values == {"age_ms": 1.0}                # the last values stay
    clk.t += 2.0
    assert b.check() == []                             # still stale: no new transition
    assert b.statuses()[0].message == "no update for 2.8 s"
    assert b.log_lines() == [dg.LogLine(dg.STALE, "mc_link: OK -> STALE: no update for 0.8 s")]
    b.update("mc_link", dg.OK, "frames on time")
    assert b.log_lines() == [dg.LogLine(dg.OK, "mc_link: STALE -> OK: frames on time")]
    assert b.statuses()[0].level == dg.OK


def test_flapping_is_rate_limited_with_a_count() -> None:
    clk = FakeClock()
    b = DiagnosticsBoard(clock=clk, log_interval_s=2.0)
    lines = []
    for i in range(20):                                # WARN / OK every 0.1 s for 2 s
        b.update("recorder", dg.WARN if i % 2 == 0 else dg.OK, "messages lost" if i % 2 == 0
                 else "writing")
        b.check()
        lines += b.log_lines()
        clk.t += 0.1
    assert len(b.transitions) == 20
    assert lines == [dg.LogLine(dg.WARN, "recorder: WARN: messages lost")]
    clk.t += 0.05                                       # 2.05 s after the first line
    b.check()
    # held-back lines come out as the current state with their count
    assert b.log_lines() == [dg.LogLine(dg.OK, "recorder: OK: writing (19 more suppressed)")]
    assert b.log_lines() == []
    clk.t += 5.0
    b.update("recorder", dg.WARN, "messages lost")
    clk.t += 0.1                                        # within the interval, but an escalation
    b.update("recorder", dg.ERROR, "cannot write")
    b.update("recorder", dg.WARN, "messages lost")     # held back
    b.update("recorder", dg.ERROR, "cannot write")     # not above the last line's level
    assert b.log_lines() == [dg.LogLine(dg.WARN, "recorder: OK -> WARN: messages lost"),
                             dg.LogLine(dg.ERROR, "recorder: WARN -> ERROR: cannot write")]


def test_events_share_the_limit() -> None:
    clk = FakeClock()
    b = DiagnosticsBoard(clock=clk, log_interval_s=1.0)
    assert b.event("can_bus", dg.WARN, "bad frame 0x101")
    assert not b.event("can_bus", dg.WARN, "bad frame 0x102")
    assert not b.event("can_bus", dg.WARN, "bad frame 0x103")
    clk.t += 1.0
    assert b.event("can_bus", dg.WARN, "bad frame 0x104")
    assert [ln.text for ln in b.log_lines()] == [
        "can_bus: bad frame 0x101", "can_bus: bad frame 0x104 (2 more suppressed)"]


def test_changed_flag_and_bad_arguments() -> None:
    clk = FakeClock()
    b = DiagnosticsBoard("n", clock=clk)
    b.update("a", dg.OK, "fine")
    assert b.changed
    b.statuses()
    assert not b.changed
    b.update("a", dg.OK, "fine")
    assert not b.changed
    b.update("a", dg.OK, "other")                      # message class changed, same level
    assert b.changed and b.names == ("a",)
    assert b.log_lines() == [dg.LogLine(dg.OK, "a: OK: other")]
    with pytest.raises(ValueError, match="0..3"):
        b.update("a", 7, "x")
    with pytest.raises(ValueError, match="stale_after_s"):
        b.add("b", stale_after_s=0.0)
    with pytest.raises(ValueError, match="log_interval_s"):
        DiagnosticsBoard(log_interval_s=-1.0)
    # values named like the arguments are values
    b.update("a", dg.OK, "fine", name="x", level=3, message="m")
    assert b.statuses()[0].values == {"name": "x", "level": 3, "message": "m"}


def test_a_quiet_update_and_its_return_to_ok_log_nothing() -> None:
    clk = FakeClock()
    b = DiagnosticsBoard("ieds/x", clock=clk, log_interval_s=0.0)
    b.add("mc_link")
    b.update("mc_link", dg.OK, "feedback fresh")
    clk.t += 1.0
    assert b.update_quiet("mc_link", dg.WARN, "waiting for the first frames: A") is not None
    assert b.statuses()[0].level == dg.WARN            # published as any other state
    clk.t += 1.0
    assert b.update("mc_link", dg.OK, "feedback fresh") is not None
    assert b.log_lines() == []
    clk.t += 1.0
    b.update("mc_link", dg.WARN, "stale feedback: A")  # a real loss is said
    assert b.log_lines() == [dg.LogLine(dg.WARN, "mc_link: OK -> WARN: stale feedback: A")]
