"""The host messages' send schedule: events at once, the cyclic backstop at the nominal rate, the
rate limit
(pure logic, no bus); then the event path on python-can's virtual bus (BenchBus, both
periodic modes): a command's MC_Command frame is on the wire before the next cyclic due time,
content from the safety core, one counter sequence per message, valid CRC."""
from __future__ import annotations

import time
import uuid

import pytest

from ieds_bench_bridge.can.bridge_core import BridgeCore
from ieds_bench_bridge.can.bus import BenchBus, open_bus
from ieds_bench_bridge.can.codec import BenchCodec, DecodedFrame
from ieds_bench_bridge.can.profile import load_profile
from ieds_bench_bridge.can.schedule import TxSchedule
from ieds_bench_bridge.errors import IedsBridgeError

PERIOD_S = 0.001


def _sibling(name: str):
    """A sibling test module (importlib mode: test directories are not packages)."""
    import importlib.util
    from pathlib import Path

    spec = importlib.util.spec_from_file_location(
        f"_ieds_{name}", Path(__file__).with_name(f"{name}.py"))
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


CRC8_REF = _sibling("test_can_codec").crc8_ref
FEEDBACK = _sibling("test_bridge_core").FEEDBACK


def _crc_ok(frame_id: int, data: bytes) -> bool:
    """The CRC byte by the bitwise reference of test_can_codec.py (not the codec's table)."""
    return CRC8_REF(frame_id.to_bytes(2, "little") + bytes(data[:-1])) == data[-1]


def test_cyclic_only_keeps_the_nominal_rate_and_phase() -> None:
    s = TxSchedule({"A": PERIOD_S})
    sent = sum(len(s.due(k * 0.25e-3)) for k in range(4000))   # 1 s polled at 4 kHz
    assert sent == 1000
    assert s.next_due_s() == pytest.approx(1.0)


def test_event_goes_at_once_and_takes_the_cycles_frame() -> None:
    s = TxSchedule({"A": PERIOD_S, "B": PERIOD_S})
    assert s.due(0.0) == ["A", "B"]
    assert s.event("A", 0.0004)                    # at once, not at 0.001
    assert s.due(0.001, ("A",)) == []              # the cyclic frame does not follow
    # the backstop once 3.2 frames are earned and unspent: 1.6 left at 0.0004 -> 0.002
    assert s.next_due_s(("A",)) == pytest.approx(0.002)
    assert s.due(0.002, ("A",)) == ["A"]
    assert s.due(0.003, ("A",)) == ["A"]          # then cyclic again, one per cycle
    assert s.due(0.0035, ("B",)) == ["B"]          # a late call: one frame, then B's own
    assert s.next_due_s(("B",)) == pytest.approx(0.004)    # phase again (no burst to catch up)


def _simulate(commands_s: list[float], duration_s: float = 1.0, poll_s: float = 25e-6
              ) -> tuple[int, TxSchedule]:
    """A send loop polling every ``poll_s`` (the backstop first when both fall on one poll)
    and commands at ``commands_s``: frames sent, the schedule."""
    s = TxSchedule({"A": PERIOD_S})
    frames = len(s.due(0.0))
    j = 0
    for i in range(1, int(round(duration_s / poll_s)) + 1):
        now = i * poll_s
        due = s.next_due_s()
        if due is not None and due <= now:
            frames += len(s.due(now))
        while j < len(commands_s) and commands_s[j] <= now:
            frames += s.event("A", now)
            j += 1
    return frames, s


def test_commands_slower_than_the_cycle_keep_the_nominal_rate_and_go_at_once() -> None:
    """A controller at 0.94 kHz on a 1 ms message: every command at once, and the backstop
    fills the missing frames between them (1000 frames/s, not 940)."""
    frames, s = _simulate([k / 940.0 for k in range(1, 940)])
    assert 1000 <= frames <= 1002
    assert s.event_deferred["A"] == 0 and s.event_sent["A"] == 939


def test_a_pair_of_commands_after_a_gap_both_go() -> None:
    """DDS delivers a late command together with the next one: both frames go at once (the
    burst) and the frames/s stay nominal."""
    times = [k * PERIOD_S + 0.0003 for k in range(1, 1000)]
    for k in range(50, 1000, 50):            # every 50th command arrives with the next one
        times[k - 1] = times[k]
    frames, s = _simulate(sorted(times))
    assert s.event_deferred["A"] == 0 and s.event_sent["A"] == 999
    assert 1000 <= frames <= 1002


def test_commands_at_the_cycle_rate_do_not_lock_behind_the_backstop() -> None:
    """Commands every cycle, each arriving just when the cyclic frame is due (the send thread
    first): every command after the first goes at once -- a schedule that deferred a command
    to its earned frame (one cycle after the last) would stay one step ahead of the commands
    and defer every one of them by almost a cycle."""
    s = TxSchedule({"A": PERIOD_S})
    assert s.due(0.0) == ["A"]
    at_once = 0
    for k in range(1, 1001):
        t = k * PERIOD_S + 0.0003
        due = s.next_due_s()
        if due is not None and due <= t:          # the send thread wins the tie
            s.due(due)
        at_once += s.event("A", t)
    assert at_once == 1000
    assert s.event_deferred["A"] == 0


def test_events_faster_than_the_cycle_are_rate_limited() -> None:
    # commands at 4 kHz on a 1 ms message: at most one frame per cycle plus the burst
    s = TxSchedule({"A": PERIOD_S}, burst_frames=2.0)
    frames = 0
    for k in range(4000):                          # 1 s
        t = k * 0.25e-3
        frames += len(s.due(t))
        frames += s.event("A", t)
    assert 1000 <= frames <= 1000 + 2 + 2.2     # W / cycle + burst + 2.2 (the bound)
    assert s.event_deferred["A"] > 2500


def test_a_deferred_event_goes_with_the_next_frame() -> None:
    s = TxSchedule({"A": PERIOD_S}, burst_frames=1.0)
    assert s.due(0.0) == ["A"]                     # 1.2 frames left (the backstop's margin)
    assert s.event("A", 0.0001)                    # one more at once: 0.3 left
    assert not s.event("A", 0.0002)                # no frame earned: deferred ...
    # ... to the next frame: the backstop once 2.2 are earned (0.002), or an event before it
    assert s.next_due_s() == pytest.approx(0.002)
    assert s.due(0.0019) == []
    assert s.event("A", 0.0009)                    # a frame earned again: at once
    assert s.due(0.0025) == []                     # it took the backstop's frame
    assert s.next_due_s() == pytest.approx(0.0009 + 2.1 * PERIOD_S)
    assert s.due(0.0030) == ["A"]


def test_schedule_refuses_bad_cycle_times() -> None:
    with pytest.raises(IedsBridgeError, match="cycle time of A = 0"):
        TxSchedule({"A": 0.0})
    with pytest.raises(IedsBridgeError, match="burst_frames"):
        TxSchedule({"A": 1.0}, burst_frames=0.5)


# ---- on the wire -----------------------------------------------------------------------------

SLOW_CYCLE_S = 0.5      # the command frames' cycle: a frame within EVENT_WAIT_S is the event's
EVENT_WAIT_S = 0.1      # generous for a loaded 2-core machine, far below the cycle


def _profile(periodic: str):
    base = load_profile("bench_virtual.yaml")
    cycles = dict(base.cycle_times_s, MC_Command=SLOW_CYCLE_S, MC_HarmonicVoltage=SLOW_CYCLE_S)
    return base.with_changes(channel=f"ieds-test-{uuid.uuid4().hex}", cycle_times_s=cycles,
                             staleness_s={n: 5.0 for n in base.staleness_s},
                             periodic=periodic)


def _arm(core: BridgeCore, codec: BenchCodec) -> None:
    """Fresh feedback for every watched message, then arm."""
    decoder = BenchCodec(db=codec.db)
    frames = []
    for name in core.config.staleness_s:
        f = codec.encode_frame(name, FEEDBACK[name])
        d = decoder.decode(f.arbitration_id, f.data, is_fd=f.is_fd)
        assert isinstance(d, DecodedFrame)
        frames.append(d)
    now = time.monotonic()            # fresh: the watchdog counts from the arming
    for d in frames:
        core.on_feedback(d, now)
    res = core.arm(now)
    assert res.ok, res.reason


def _recv_until(rx, name: str, codec: BenchCodec, deadline_s: float,
                counters: list[int]) -> DecodedFrame | None:
    """The next ``name`` frame on ``rx`` before ``deadline_s`` (CRC checked, decoded; its
    counter appended to ``counters``); None if none came. A zero deadline drains the queue."""
    spec = codec.message(name)
    while True:
        msg = rx.recv(timeout=max(0.0, deadline_s - time.monotonic()))
        if msg is None:
            return None
        if msg.arbitration_id == spec.frame_id:
            assert _crc_ok(msg.arbitration_id, msg.data), f"{name}: bad CRC {bytes(msg.data)!r}"
            d = codec.decode(msg.arbitration_id, msg.data, is_fd=msg.is_fd)
            assert isinstance(d, DecodedFrame), f"{name}: frame rejected: {d}"
            counters.append(d.counter)
            return d


@pytest.mark.parametrize("periodic", ["thread", "bus"])
def test_command_frame_goes_out_when_the_command_arrives(periodic) -> None:
    profile = _profile(periodic)
    rx = open_bus(profile)
    rx_codec = BenchCodec(profile.dbc_path, max_counter_delta=1)   # strict: no gap allowed
    # 4 saved frames: the test's three commands in quick succession all go at once (the rate
    # limit itself is tested above)
    host = BenchBus(profile, burst_frames=4.0).start()
    try:
        core = host.core
        counters: list[int] = []
        assert _recv_until(rx, "MC_Command", rx_codec, time.monotonic() + 1.0,
                           counters) is not None                       # the first cyclic one

        def command(torque_nm: float) -> DecodedFrame | None:
            while _recv_until(rx, "MC_Command", rx_codec, 0.0, counters):
                pass                             # frames before the command are not its own
            t_cmd = time.monotonic()
            core.on_command(torque_nm, (1.0, 0.0, 0.0, 0.0), t_cmd)
            assert host.send_command_frames() == 2
            return _recv_until(rx, "MC_Command", rx_codec, t_cmd + EVENT_WAIT_S, counters)

        # disarmed: the event frame carries 0 N·m and enable 0 (0.5 N·m: inside the arming
        # window of ±1 N·m, so the arming below is not refused for it)
        d = command(0.5)
        assert d is not None, "no MC_Command frame before the next cyclic due time"
        assert (d.signals["torque_ref_nm"], d.signals["enable"]) == (0.0, 0)
        # armed: the commanded torque, at once
        _arm(core, host.codec)
        d = command(12.5)
        assert d is not None, "no MC_Command frame before the next cyclic due time"
        assert d.signals["torque_ref_nm"] == pytest.approx(12.5)
        assert d.signals["enable"] == 1
        # clamped by the core: the DBC range, not the request
        d = command(1e4)
        assert d is not None
        assert d.signals["torque_ref_nm"] == pytest.approx(core.config.torque_limit_nm)
        # one sequence: consecutive alive counters (the strict receiver accepted each frame)
        assert len(counters) >= 4
        assert counters == [(counters[0] + k) % 16 for k in range(len(counters))]
        assert rx_codec.stats.as_dict()["total_rejected"] == 0
        assert host.sender is not None
        assert host.sender.schedule.event_sent["MC_Command"] == 3
    finally:
        host.stop()
        rx.shutdown()


def test_event_and_cyclic_sends_keep_one_counter_sequence_under_load() -> None:
    """Events from this thread while the send thread sends the 1 ms cyclic frames: every
    MC_Command frame on the wire continues the counter (no duplicate, no step back)."""
    base = load_profile("bench_virtual.yaml")
    profile = base.with_changes(channel=f"ieds-test-{uuid.uuid4().hex}", periodic="thread",
                                staleness_s={n: 5.0 for n in base.staleness_s})
    rx = open_bus(profile)
    host = BenchBus(profile).start()
    frame_id = host.codec.message("MC_Command").frame_id
    try:
        end = time.monotonic() + 0.5
        while time.monotonic() < end:
            host.core.on_command(1.0, None, time.monotonic())
            host.send_command_frames()
            time.sleep(0.0003)
    finally:
        host.stop()
    counters = []
    while (msg := rx.recv(timeout=0.0)) is not None:
        if msg.arbitration_id == frame_id:
            counters.append(msg.data[6] & 0x0F)
    rx.shutdown()
    assert len(counters) > 100
    assert all((b - a) % 16 == 1 for a, b in zip(counters, counters[1:])), counters[:40]
    # the rate limit: no more than one frame per cycle plus the saved burst
    assert len(counters) <= 0.5 / 0.001 * 1.1 + 2
