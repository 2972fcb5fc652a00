"""The bridge node's command path on python-can's virtual bus: a command handed to the
node's DDS handler (``_on_command``, the callback the node's wait-set loop runs) puts its
MC_Command frame on the bus at once -- before the next cyclic due time -- with the safety core
deciding its content (0 N·m disarmed, the command armed); the one-process host
(HostLoop driven by the emulator's thread sends the cyclic frames) does the same without a
second counter sequence. Frames are checked by an independent receiver (a strict codec of its
own: consecutive counters, CRC)."""
from __future__ import annotations

import math
import time
import uuid

import pytest
import rclpy
from rclpy.parameter import Parameter

from conftest import bench_feedback
from ieds_bench_bridge.bridge_node import BridgeNode
from ieds_bench_bridge.can.bridge_core import BridgeCore
from ieds_bench_bridge.can.bus import HostLoop, open_bus
from ieds_bench_bridge.can.codec import BenchCodec, DecodedFrame
from ieds_bench_bridge.can.profile import CONFIG_DIR, load_profile
from ieds_bench_bridge.can.schedule import BACKSTOP_MARGIN_FRAMES, DEFAULT_BURST_FRAMES
from ieds_common import cdr
from ieds_common import contract as C

pytestmark = pytest.mark.ros

CYCLE_S = 0.5          # the command frames' cycle: a frame within WAIT_S is the command's own
#: How long to look for a frame the call under test has already put on the bus (it is sent in
#: the calling thread, so only its delivery is waited for).
WAIT_S = 0.1
SHARED_CYCLE_S = 0.2   # the same for the one-process host (its ticks are driven by the test)
#: Longest wait for what comes within a few cycles: a hang detector, not a bound.
HANG_S = 10.0
#: Frames a message has earned and not spent right after a frame went out (the backstop level
#: of can/schedule.py, less the frame): a command event needs one.
AFTER_A_FRAME = DEFAULT_BURST_FRAMES + BACKSTOP_MARGIN_FRAMES - 1.0
#: The healthy bench's feedback with no torque on the shafts.
FEEDBACK = bench_feedback()
FEEDBACK["MC_Feedback1"]["te_nm"] = 0.0
FEEDBACK["DYN_Feedback"]["dyn_shaft_torque_nm"] = 0.0


def _profile_yaml(directory, periodic: str) -> str:
    import yaml

    doc = yaml.safe_load((CONFIG_DIR / "bench_virtual.yaml").read_text())
    doc["cycle_times_ms"].update(MC_Command=int(CYCLE_S * 1000),
                                 MC_HarmonicVoltage=int(CYCLE_S * 1000))
    doc["staleness_ms"] = {k: 5000 for k in doc["cycle_times_ms"] if not k.startswith(
        ("MC_Command", "MC_HarmonicVoltage", "DYN_Command", "HOST_"))}
    doc["watchdog_age_ms"] = 1000
    doc["periodic"] = periodic
    path = directory / "bench_events.yaml"
    path.write_text(yaml.safe_dump(doc))
    return str(path)


def _arm(core: BridgeCore) -> None:
    codec = BenchCodec()
    frames = []
    for name, sig in FEEDBACK.items():
        f = codec.encode_frame(name, sig)
        d = BenchCodec().decode(f.arbitration_id, f.data, is_fd=f.is_fd)
        assert isinstance(d, DecodedFrame)
        frames.append(d)
    now = time.monotonic()
    for d in frames:
        core.on_feedback(d, now)
    res = core.arm(now)
    assert res.ok, res.reason


class Wire:
    """An independent receiver of the command frames on the bench's channel."""

    def __init__(self, profile) -> None:
        self.bus = open_bus(profile)
        self.codec = BenchCodec(profile.dbc_path, max_counter_delta=1)
        self.frame_id = self.codec.message("MC_Command").frame_id
        self.counters: list[int] = []
        self.last_sent_s = 0.0

    def next(self, deadline_s: float) -> DecodedFrame | None:
        while True:
            msg = self.bus.recv(timeout=max(0.0, deadline_s - time.monotonic()))
            if msg is None:
                return None
            if msg.arbitration_id != self.frame_id:
                continue
            d = self.codec.decode(msg.arbitration_id, msg.data, is_fd=msg.is_fd)
            assert isinstance(d, DecodedFrame), f"MC_Command rejected by the receiver: {d}"
            self.counters.append(d.counter)
            self.last_sent_s = msg.timestamp            # the sender's stamp (wall clock)
            return d

    def drain(self) -> None:
        while self.next(0.0) is not None:
            pass

    def consecutive(self) -> bool:
        c = self.counters
        return len(c) >= 2 and all((b - a) % 16 == 1 for a, b in zip(c, c[1:]))


def _command(torque_nm: float) -> bytes:
    """A ``/ieds/command`` carrying ``torque_nm`` as T_ref (the rest 0)."""
    m = cdr.command_layout().buffer()
    m.set_stamp(time.time_ns())
    m["position"][C.COMMAND_INDEX["t_ref"]] = torque_nm
    return m.tobytes()


def _events(node: BridgeNode) -> tuple[int, int]:
    """MC_Command's (events sent, events deferred) in the schedule that decides them: the
    core's (HostLoop) or the send thread's (BenchBus)."""
    sender = getattr(node.bench.host, "sender", None)
    sched = sender.schedule if sender is not None else node.core.schedule
    return sched.event_sent["MC_Command"], sched.event_deferred["MC_Command"]


@pytest.mark.parametrize("periodic", ["loop", "thread"])  # HostLoop; BenchBus's send thread
def test_on_command_puts_the_command_frame_on_the_bus_at_once(tmp_path, periodic,
                                                           ros_domain_id) -> None:
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=ros_domain_id,
               signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    node = BridgeNode(False, context=ctx, parameter_overrides=[
        Parameter("profile", value=_profile_yaml(tmp_path, periodic)),
        Parameter("channel", value="unique"), Parameter("progress_period_s", value=0.0)])
    wire = None
    try:
        node.start()                                   # configure + activate (lifecycle)
        wire = Wire(node.profile)
        assert wire.next(time.monotonic() + HANG_S) is not None     # the first cyclic frame
        wire.drain()
        _arm(node.core)
        time.sleep(0.02)          # a cyclic frame decided before the arming may be in flight
        wire.drain()
        t_cyclic = wire.last_sent_s     # the message's last frame: AFTER_A_FRAME left then
        t0 = time.monotonic()
        node._on_command(_command(0.75), None)           # armed: the command itself, at once
        d = wire.next(t0 + WAIT_S)
        while d is not None and (d.signals["torque_ref_nm"], d.signals["enable"]) == (0.0, 1):
            t_cyclic = wire.last_sent_s    # the armed core's cyclic frame may come first
            d = wire.next(t0 + WAIT_S)
        assert d is not None, f"no MC_Command within {WAIT_S} s (cycle {CYCLE_S} s)"
        assert (d.signals["torque_ref_nm"], d.signals["enable"]) == (pytest.approx(0.75), 1)
        # a second command within the same cycle goes at once too (the burst: DDS delivers
        # commands in pairs); a third one the rate limit defers to the message's next frame
        # (here the backstop, once 3.2 frames are earned again: the bus load budget), and the
        # core decides that frame's content when it goes: disarmed meanwhile -> 0 N·m. Unless
        # most of a cycle has passed since the cyclic frame before the first event (0.2-0.3 s
        # of the 0.5 s went by here on an idle machine: arming builds four codecs; a loaded
        # one took the rest): the third one has earned its frame then, and goes at once. The
        # test assumed it never did, and failed then; now the tokens are counted, not assumed
        node._on_command(_command(0.5), None)
        d = wire.next(time.monotonic() + WAIT_S)
        assert d is not None and d.signals["torque_ref_nm"] == pytest.approx(0.5)
        events = _events(node)
        t3 = time.time()
        node._on_command(_command(0.25), None)
        earned = AFTER_A_FRAME - 2.0 + (t3 - t_cyclic) / CYCLE_S
        node.core.disarm(time.monotonic())
        d = wire.next(time.monotonic() + WAIT_S)
        if abs(earned - 1.0) < 0.02:          # the two clocks' reads apart (10 ms): either way
            earned = 0.0 if d is None else 2.0
        if earned < 1.0:
            assert d is None, f"sent at once with {earned:.2f} frames earned"
            assert _events(node) == (events[0], events[1] + 1)           # deferred
            d = wire.next(t0 + 3.2 * CYCLE_S + HANG_S)
            assert d is not None, "the deferred command frame never came"
            assert (d.signals["torque_ref_nm"], d.signals["enable"]) == (0.0, 0)
        else:
            assert d is not None and d.signals["torque_ref_nm"] == pytest.approx(0.25)
        events = _events(node)
        node._on_command(_command(math.nan), None)       # refused: no frame for it
        assert _events(node) == events                 # neither sent nor deferred
        assert wire.consecutive() and wire.codec.stats.as_dict()["total_rejected"] == 0
    finally:
        node.shutdown()
        if wire is not None:
            wire.bus.shutdown()
        node.loop.destroy()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)


def test_shared_host_event_and_cyclic_frames_share_one_counter_sequence() -> None:
    base = load_profile("bench_virtual.yaml")
    cycles = dict(base.cycle_times_s, MC_Command=SHARED_CYCLE_S,
                  MC_HarmonicVoltage=SHARED_CYCLE_S)
    profile = base.with_changes(channel=f"ieds-test-{uuid.uuid4().hex}", watchdog_age_s=1.0,
                                cycle_times_s=cycles,
                                staleness_s={n: 5.0 for n in base.staleness_s})
    core = BridgeCore(profile)
    host = HostLoop(profile, core, open_bus(profile), None, None)
    wire = Wire(profile)
    try:
        t = time.monotonic()
        host.before_tick(t)                            # every host frame once (cyclic)
        assert wire.next(time.monotonic() + 0.5) is not None
        _arm(core)
        core.on_command(0.5, None, time.monotonic())
        assert host.send_command_frames() == 2         # on this thread, now
        d = wire.next(time.monotonic() + 0.5)
        assert d is not None and d.signals["torque_ref_nm"] == pytest.approx(0.5)
        # the event took the cycle's frame: the emulator's next tick sends no MC_Command
        host.before_tick(time.monotonic())
        assert wire.next(time.monotonic() + 0.05) is None, "a cyclic frame right after the event"
        # the backstop continues the same counter sequence: it comes once 3.2 frames are
        # earned, at most 2 cycles after the event (which left at least 1.2; schedule.py)
        time.sleep(2.05 * SHARED_CYCLE_S)
        host.before_tick(time.monotonic())
        d = wire.next(time.monotonic() + 0.5)
        assert d is not None and d.signals["torque_ref_nm"] == pytest.approx(0.5)
        assert wire.counters == [wire.counters[0] + k for k in range(3)]
    finally:
        host.stop()
        wire.bus.shutdown()
