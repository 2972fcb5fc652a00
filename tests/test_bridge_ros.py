"""bridge_node over DDS with the bench emulator in the same process, on both CAN paths: the
compiled path (the engine's threads on the in-process loopback) and the Python path (python-can's
virtual bus, the host loop shared with the emulator's thread or on its own).

Each test gets its own rclpy context with its own ROS_DOMAIN_ID (LOCALHOST discovery) and its
own channel. The bridge node runs in a thread of this process; a tester node publishes the
controller's commands (``/ieds/command``), calls the arming services and reads /diagnostics;
every CAN frame the bridge sends is recorded and decoded with the strict codec: on the Python path
at send time (``on_sent``, the frame's wall-clock stamp), on the compiled path by a third node on
the bus (an engine endpoint on the same loopback, stamped when it takes the frame).

Fault tests: controller stops -> a zero-torque frame within the watchdog age; bus-off
-> disarm and ERROR, then recovery when the bus returns; a command arriving while disarmed never
reaches the bus; NaN / out-of-range commands refused / clamped and reported.
"""
from __future__ import annotations

import math
import os
import threading
import time
from collections.abc import Callable

import numpy as np
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState

from ieds_bench_bridge.bridge_node import BridgeNode
from ieds_bench_bridge.can.bridge_core import BridgeState
from ieds_bench_bridge.can.codec import BenchCodec, DecodedFrame
from ieds_common import cdr
from ieds_common import contract as C
from ieds_common import node as rn
from ieds_common.lockstep import wait_until

pytestmark = pytest.mark.ros

W3000 = 3000 * 2 * math.pi / 60
WATCHDOG_S = 0.250          # the test bench profile (bench_sim_can.yaml, 2 ms cycles, 250 ms)
CYCLE_S = 0.002             # MC_Command cycle
#: Scheduling allowance on a loaded 2-core machine: the bus thread (emulator + host frames)
#: was measured up to ~20 ms late (``emulator.tick_late_ms_max`` in /diagnostics).
SLACK_S = 0.025
#: Longest wait for what the bridge does at once or within a few cycles (a reply, a state
#: change, a /diagnostics report published on every transition): a hang detector, not a bound;
#: the `realtime` tests bound how fast where the machine can hold it.
HANG_S = 10.0
#: The bridge's periodic /diagnostics (``diagnostics_period_s`` of the rig): a value it reports
#: there shows up within two periods.
DIAG_PERIOD_S = 1.0


class _Flag:
    def __init__(self) -> None:
        self.value = False

    def __bool__(self) -> bool:
        return self.value


def _test_profile(directory, periodic: str = "auto") -> str:
    """bench_sim_can.yaml with the loop frames at 2 ms (half the CPU of this one test process:
    bridge, emulator, tester) and a 250 ms watchdog: the bridge's main loop was seen to stall
    for 100+ ms when other sessions load the 2 cores, which must not trip it mid-test."""
    import yaml

    from ieds_bench_bridge.can.profile import CONFIG_DIR

    doc = yaml.safe_load((CONFIG_DIR / "bench_sim_can.yaml").read_text())
    doc["cycle_times_ms"] = {k: (2 if v == 1 else v) for k, v in doc["cycle_times_ms"].items()}
    doc["staleness_ms"] = {k: 3 * v for k, v in doc["staleness_ms"].items()}
    doc["watchdog_age_ms"] = int(WATCHDOG_S * 1000)
    doc["periodic"] = periodic
    path = directory / f"bench_test_{periodic}.yaml"
    path.write_text(yaml.safe_dump(doc))
    return str(path)


class Rig:
    """Bridge node (+ in-process emulator) and a tester node on a private domain."""

    def __init__(self, profile: str, domain: int, **params: object) -> None:
        self.domain = domain
        os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=self.domain,
                   signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
        base: dict[str, object] = {
            "profile": profile, "channel": "unique", "emulator.enabled": True,
            "emulator.initial_speed_rad_s": W3000, "emulator.initial_load_nm": 40.0,
            "emulator.road_load": False, "auto_arm": "off", "switch_interval_s": 0.001,
            "diagnostics_period_s": DIAG_PERIOD_S, "progress_period_s": 0.0,
        }
        base.update(params)
        self.flag = _Flag()
        self.node = BridgeNode(self.flag, context=self.ctx,
                               parameter_overrides=[Parameter(k, value=v)
                                                    for k, v in base.items()])
        self.codec = BenchCodec()
        self.frames: list[tuple[float, DecodedFrame]] = []
        self._lock = threading.Lock()
        self.node.start()
        bench = self.node.bench
        self.emulator = bench.emulator
        self.sniffer = None
        if bench.path == "native":             # a third node on the loopback takes the frames
            from ieds_bench_bridge.can import native

            host = bench.host
            self.sniffer = native.engine().Endpoint(
                native.plan(host.codec, host.profile, host.names), 15)
            self.sniffer.attach_loopback(bench.hub)
            self.sniffer.set_rx([host.index[n] for n in host.host_names])
            self.sniffer.set_queue_rx(True)
            self.sniffer.set_ignore_foreign(True)
            self._names = host.names
            self._signals = host.signal_names
        elif hasattr(bench.host, "sender"):    # BenchBus: the PeriodicSender's hook
            bench.host.sender.on_sent = self._on_sent
        else:
            bench.host.on_sent = self._on_sent
        self.runner = threading.Thread(target=self.node.run, name="bridge-run", daemon=True)
        self.runner.start()
        self.tester = rclpy.create_node("bridge_tester", context=self.ctx)
        self.pub_cmd = self.tester.create_publisher(JointState, C.COMMAND,
                                                    rn.PERIOD_COMMAND_QOS)
        self.diag: list[tuple[float, int, str, dict[str, str]]] = []
        from diagnostic_msgs.msg import DiagnosticArray

        self.tester.create_subscription(DiagnosticArray, C.DIAGNOSTICS, self._on_diag,
                                        rn.DIAGNOSTICS_QOS)
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.tester)
        self.spinner = threading.Thread(target=self._spin, daemon=True)
        self.spinner.start()
        self.m_cmd = cdr.command_layout().buffer()
        assert self.wait(lambda: self.pub_cmd.get_subscription_count() >= 1, HANG_S)
        assert self.wait(lambda: not self.node.core.stale_messages(time.monotonic())
                         and self.node.core.latest("MC_Status") is not None, HANG_S)

    # -- plumbing --
    def _spin(self) -> None:
        while not self.flag and self.ctx.ok():
            try:
                self.executor.spin_once(timeout_sec=0.005 if self.sniffer else 0.05)
            except Exception:  # noqa: BLE001 - shutting down
                return
            if self.sniffer is not None:
                self._sniff()

    def _sniff(self) -> None:
        """The compiled path: the frames the sniffer node took from the bus (accepted by its
        strict check: CRC, counter), stamped with the wall clock when taken."""
        self.sniffer.poll(-1, 0)
        items = self.sniffer.take_rx()
        if not items:
            return
        now = time.time()
        with self._lock:
            for msg, reject, fid, _, counter, _, _, _, values in items:
                if reject >= 0:
                    continue
                name = self._names[msg]
                self.frames.append((now, DecodedFrame(name, fid, dict(zip(self._signals[name],
                                                                          values)), counter)))

    def _on_sent(self, msg) -> None:
        d = self.codec.decode(msg.arbitration_id, msg.data, is_fd=msg.is_fd)
        if isinstance(d, DecodedFrame):
            with self._lock:
                self.frames.append((msg.timestamp, d))

    def _on_diag(self, msg) -> None:
        for st in msg.status:
            if st.name == "ieds/bridge_node":
                self.diag.append((time.time(), st.level[0] if isinstance(st.level, bytes)
                                  else int(st.level), st.message,
                                  {kv.key: kv.value for kv in st.values}))

    @staticmethod
    def wait(cond: Callable[[], bool], timeout: float) -> bool:
        return wait_until(cond, timeout, poll_s=0.01)

    def command(self, torque: float, hv: tuple[float, ...] | None = None) -> float:
        """Publish one ``/ieds/command`` (T_ref and the harmonic voltages, 0 if None)."""
        m = self.m_cmd
        m.set_stamp(time.time_ns())
        pos = m["position"]
        pos[:] = 0.0
        pos[C.COMMAND_INDEX["t_ref"]] = torque
        if hv is not None:
            pos[C.COMMAND_HARMONIC] = hv
        t = time.time()
        self.pub_cmd.publish(m.tobytes())
        return t

    def stream(self, torque: float, seconds: float, hv=None, rate: float = 500.0) -> float:
        """Publish commands at ``rate`` for ``seconds``; returns the last publish time."""
        end = time.monotonic() + seconds
        last = 0.0
        while time.monotonic() < end:
            last = self.command(torque, hv)
            time.sleep(1.0 / rate)
        return last

    def stream_until(self, torque: float, cond: Callable[[], bool], timeout: float,
                     hv=None) -> bool:
        """Keep commanding (the watchdog stays fed) until ``cond`` or ``timeout``."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if cond():
                return True
            self.command(torque, hv)
            time.sleep(0.002)
        return cond()

    def call(self, service: str, feed: float | None = None) -> tuple[bool, str]:
        """Call a Trigger service of the bridge; ``feed``: keep commanding this torque until the
        answer is in, as a controller does at its loop rate (a new client's discovery and the
        round trip can take longer than the watchdog age on a loaded machine)."""
        from std_srvs.srv import Trigger

        def until(cond: Callable[[], bool]) -> bool:
            return (self.wait(cond, HANG_S) if feed is None
                    else self.stream_until(feed, cond, HANG_S))

        cli = self.tester.create_client(Trigger, f"/bridge_node/{service}")
        assert until(cli.service_is_ready)
        fut = cli.call_async(Trigger.Request())
        assert until(fut.done), (
            f"{service}: no answer (bridge loop alive {self.runner.is_alive()}, tester alive "
            f"{self.spinner.is_alive()}, main loop gap max "
            f"{self.node.counters.loop_gap_max_s:.3f} s)")
        res = fut.result()
        self.tester.destroy_client(cli)
        return res.success, res.message

    def arm(self, torque: float = 0.5) -> None:
        """Arm with fresh commands flowing (so the watchdog does not trip right away): the
        command must have reached the bridge first (a loaded machine can take > 20 ms), and
        commands keep coming while the arm request is on its way (the watchdog counts from the
        last command, not from the arming: a 230 ms round trip once left 20 ms). Arming needs
        every required message fresh at one moment; on a loaded machine one of them can be late
        a moment -- the bridge then refuses, rightly, and is asked again (only then)."""
        end = time.monotonic() + HANG_S
        while True:
            n = self.node.counters.commands
            self.command(torque)
            assert self.wait(lambda n=n: self.node.counters.commands > n, HANG_S), (
                "command never arrived")
            ok, msg = self.call("arm", feed=torque)
            if ok:
                return
            assert "stale feedback" in msg and time.monotonic() < end, msg
            time.sleep(0.01)

    def torque_frames(self, since: float = 0.0) -> list[tuple[float, float, int]]:
        with self._lock:
            return [(t, d["torque_ref_nm"], int(d["enable"])) for t, d in self.frames
                    if d.name == "MC_Command" and t >= since]

    def frames_of(self, name: str, since: float = 0.0) -> list[tuple[float, DecodedFrame]]:
        with self._lock:
            return [(t, d) for t, d in self.frames if d.name == name and t >= since]

    def diag_since(self, t0: float) -> list[tuple[float, int, str, dict[str, str]]]:
        return [d for d in self.diag if d[0] >= t0]

    def close(self) -> None:
        self.flag.value = True
        self.runner.join(5.0)
        self.spinner.join(2.0)
        self.node.shutdown()
        if self.sniffer is not None:
            self.sniffer.stop()
        self.node.loop.destroy()
        self.executor.shutdown(timeout_sec=1.0)
        self.tester.destroy_node()
        self.node.destroy_node()
        rclpy.shutdown(context=self.ctx)


#: The CAN paths of the rig's profile: the compiled path, and the Python host loop.
PATHS = {"native": "auto", "python": "loop"}


@pytest.fixture
def rig_factory(tmp_path, ros_domain_ids):
    made: list[Rig] = []

    def make(path: str = "native", **params: object) -> Rig:
        r = Rig(_test_profile(tmp_path, PATHS[path]), ros_domain_ids()[0], **params)
        assert r.node.bench.path == path
        made.append(r)
        return r

    yield make
    for r in made:
        r.close()


# ---- the controller stops: the watchdog ---------------------------------------------------

@pytest.fixture(scope="module", params=["native", "shared", "separate"])
def watchdog_run(request, tmp_path_factory, module_ros_domain_id):
    """Armed, 5 N·m commanded at 500 Hz for 0.4 s, then none: the frames the bridge sent, when
    it took the last command, and how late the emulator's thread (the sender with the shared
    bus thread) ran. ``native``: the compiled path; ``shared``/``separate``: the Python path's
    host loop driven by the emulator's thread or on its own."""
    native = request.param == "native"
    rig = Rig(_test_profile(tmp_path_factory.mktemp("watchdog"), "auto" if native else "loop"),
              module_ros_domain_id, **({} if native else {"bus_thread": request.param}))
    try:
        rig.arm()
        n_disarmed = rig.node.core.counters["commands_while_disarmed"]
        rig.stream(5.0, 0.4)
        # commands taken while disarmed: the watchdog tripped while they were still coming
        # (a gap longer than its age: the test's publisher or DDS held up on a loaded machine)
        early = rig.node.core.counters["commands_while_disarmed"] > n_disarmed
        # when the bridge took the last command (steady clock -> wall clock of the frame stamps)
        now = time.monotonic()
        age = rig.node.core.command_age_s(now)
        last_rx = time.time() - age
        assert rig.wait(lambda: rig.node.core.state is BridgeState.DISARMED, HANG_S)
        assert rig.wait(lambda: any(lvl == 2 and "watchdog" in m for _, lvl, m, _ in rig.diag),
                        HANG_S)
        assert rig.wait(lambda: rig.emulator.applied_torque_nm == 0.0, HANG_S)
        n = len(rig.torque_frames())
        assert rig.wait(lambda: len(rig.torque_frames()) > n + 5, HANG_S)   # frames go on
        return {"bus_thread": request.param, "frames": rig.torque_frames(), "last_rx": last_rx,
                "counters": dict(rig.node.core.counters), "early_trip": early,
                "command_gap_max_s": rig.node.counters.cmd_gap.max / 1e9,
                "late_ms": rig.emulator.stats()["tick_late_ms_max"]}
    finally:
        rig.close()


def test_controller_stops_zero_torque_after_the_watchdog_age(watchdog_run) -> None:
    run = watchdog_run
    frames, last_rx = run["frames"], run["last_rx"]
    live = [i for i, (_, tq, _) in enumerate(frames) if tq == pytest.approx(5.0)]
    assert live, "the command never reached the bus"
    # in send order: the command's frames, then only 0 N·m -- the trip acts on the very next
    # frame (content at send time) and nothing leaks after it
    after = frames[live[-1] + 1:]
    assert after and all(tq == 0.0 for _, tq, _ in after), after[:5]
    assert run["counters"]["watchdog_trips"] == 1 and run["counters"]["feedback_lost"] == 0
    if run["early_trip"]:     # it tripped while commands still came: on a gap of its age
        assert run["command_gap_max_s"] >= WATCHDOG_S, run["command_gap_max_s"]
        return
    # never before the watchdog age: a frame's content is decided before its stamp is taken
    # (5 ms: the two clock reads that map the bridge's steady clock onto the stamps)
    gap = after[0][0] - last_rx
    assert gap >= WATCHDOG_S - 0.005, f"zero torque {gap * 1e3:.1f} ms after the last command"


@pytest.mark.realtime
def test_controller_stops_zero_torque_timing(watchdog_run, timing) -> None:
    run = watchdog_run
    frames, last_rx = run["frames"], run["last_rx"]
    timing.check(not run["early_trip"], "commands at 500 Hz reach the bridge without a gap of "
                 "the watchdog age", f"largest gap {run['command_gap_max_s'] * 1e3:.0f} ms, "
                 f"watchdog {WATCHDOG_S * 1e3:.0f} ms")
    last_live = max(t for t, tq, _ in frames if tq == pytest.approx(5.0))
    first_zero = next(t for t, tq, _ in frames if t > last_live and tq == 0.0)
    # the first zero frame is the next cyclic one after the watchdog age: within a send cycle
    # plus the send thread's scheduling allowance
    timing.check(first_zero - last_rx <= WATCHDOG_S + CYCLE_S + SLACK_S,
                 "first zero frame within the watchdog age + a cycle + the scheduling allowance",
                 f"{(first_zero - last_rx) * 1e3:.1f} ms after the last command, bound "
                 f"{(WATCHDOG_S + CYCLE_S + SLACK_S) * 1e3:.0f} ms ({run['bus_thread']} bus "
                 f"thread; emulator thread late up to {run['late_ms']:.1f} ms)")
    # the last command frame went out within the watchdog age (+ the stamp's lag behind it)
    timing.check(last_live - last_rx < WATCHDOG_S + 0.005,
                 "last command frame within the watchdog age + 5 ms",
                 f"{(last_live - last_rx) * 1e3:.1f} ms after the last command")


@pytest.mark.parametrize("path", list(PATHS))
def test_bus_off_disarms_with_error_then_recovers(rig_factory, path) -> None:
    rig = rig_factory(path)
    rig.arm()
    rig.stream(3.0, 0.2)
    assert rig.node.core.armed
    t0 = time.time()
    rig.emulator.set_fault("bus_off")
    stop = threading.Event()

    def keep_commanding() -> None:
        while not stop.is_set():
            rig.command(3.0)
            time.sleep(0.004)

    th = threading.Thread(target=keep_commanding, daemon=True)
    th.start()
    try:
        assert rig.wait(lambda: rig.node.core.state is BridgeState.FAULT, HANG_S)
        assert not rig.node.core.armed
        assert rig.wait(lambda: any(lvl == 2 and "bus-off" in m
                                    for _, lvl, m, _ in rig.diag_since(t0)), HANG_S)
        t_fault = time.time()
        time.sleep(0.1)
        assert all(tq == 0.0 and en == 0 for _, tq, en in rig.torque_frames(t_fault + 0.01))
        ok, msg = rig.call("arm")
        assert not ok and "bus fault" in msg
        t1 = time.time()
        rig.emulator.clear_fault("bus_off")      # the bus returns (error frame: restarted)
        assert rig.wait(lambda: rig.node.core.state is BridgeState.DISARMED, HANG_S)
        assert rig.wait(lambda: any(lvl == 1 and "recovered" in m
                                    for _, lvl, m, _ in rig.diag_since(t1)), HANG_S)
        rig.arm(3.0)                  # once the feedback is fresh again
        t2 = time.time()
        assert rig.wait(lambda: any(tq == pytest.approx(3.0) for _, tq, _ in
                                    rig.torque_frames(t2)), HANG_S)
        assert rig.node.core.counters["bus_off"] == 1
        assert rig.node.core.counters["bus_recovered"] == 1
    finally:
        stop.set()
        th.join(1.0)


@pytest.mark.parametrize("path", list(PATHS))
def test_command_while_disarmed_never_reaches_the_bus(rig_factory, path) -> None:
    rig = rig_factory(path)
    assert rig.stream_until(0.7, lambda: rig.node.core.counters["commands_while_disarmed"] > 50,
                            HANG_S)                      # disarmed: never on the bus
    ok, msg = rig.call("arm")                            # arming after them...
    assert ok, msg
    t_arm = time.time()
    assert rig.wait(lambda: rig.node.core.state is BridgeState.DISARMED, HANG_S)  # watchdog
    frames = rig.torque_frames()
    assert frames and all(tq == 0.0 for _, tq, _ in frames)            # ...sends none
    assert any(en == 1 for t, _, en in frames if t >= t_arm)            # armed: enable 1
    assert rig.emulator.counters["plant_steps"] > 0      # enabled once: the plant ran
    assert rig.emulator.applied_torque_nm == 0.0
    # a command that arrives while armed does reach the bus
    rig.arm(0.8)
    t3 = time.time()
    # commands keep coming until the frame is seen: bridge, emulator and this streaming loop
    # share one process, so the frame can trail the command by more than a fixed stream's length
    assert rig.stream_until(0.8, lambda: any(tq == pytest.approx(0.8) for _, tq, _ in
                                             rig.torque_frames(t3)), HANG_S)
    assert not any(tq == pytest.approx(0.7) for _, tq, _ in rig.torque_frames())


def test_live_parameters_set_on_the_running_bridge(rig_factory) -> None:
    """A live parameter set while the bridge runs reaches its settings; a bad ``auto_arm`` is
    refused with the reason and changes nothing (the parameter callback is the bridge's own,
    not the state-set handler of the same name it once was)."""
    rig = rig_factory("native")
    res = rig.node.set_parameters([Parameter("duration_s", value=1000.0)])
    assert [r.successful for r in res] == [True], res
    assert rig.node.cfg.duration_s == 1000.0
    res = rig.node.set_parameters([Parameter("auto_arm", value="sometimes")])
    assert not res[0].successful and "auto_arm" in res[0].reason, res
    assert rig.node.cfg.auto_arm == "off"


def _report_matches_its_values(events: list[str], lvl: int, msg: str,
                               vals: dict[str, str]) -> None:
    """A disarmed bridge's report: OK "disarmed, ready" with no warnings; WARN only with the
    warnings it carries, every message it calls stale having gone stale in the node's
    ``events`` (a frame late on a loaded machine), never ERROR."""
    if not vals["warnings"]:
        assert (lvl, msg) == (0, "disarmed, ready"), (lvl, msg, vals)
        return
    assert (lvl, msg) == (1, vals["warnings"]), (lvl, msg, vals)
    for name in filter(None, vals["stale"].split(",")):
        assert any(e.startswith(name) and "stale" in e for e in events), (name, events[-5:])


def _reported(rig: Rig, t0: float, word: str) -> bool:
    return any(lvl >= 1 and (word in m or word in v.get("warnings", ""))
               for _, lvl, m, v in rig.diag_since(t0))


def test_nan_and_out_of_range_commands_refused_or_clamped_and_reported(rig_factory) -> None:
    rig = rig_factory()
    rig.arm()
    rig.stream(2.0, 0.1, hv=(0.0, 0.0, 0.0, 0.0))
    t0 = time.time()
    end = time.monotonic() + 5.0
    while rig.node.core.counters["commands_refused_nonfinite"] < 10 and time.monotonic() < end:
        rig.command(math.nan)                      # NaN between good ones: the watchdog stays
        rig.command(2.0, (0.0, 0.0, 0.0, 0.0))     # fed by the good commands only
        time.sleep(0.002)
    rig.stream(2.0, 0.05, hv=(0.0, 0.0, 0.0, 0.0))
    assert rig.node.core.armed
    # ROS direct: the engine took the good commands and published the states itself, and
    # handed the NaN ones to the node, whose core refused them
    assert rig.node.direct is not None
    assert rig.node.bench.host.ep.stats()["states_published"] > 0
    assert rig.node.core.counters["commands_refused_nonfinite"] >= 10
    assert all(tq == pytest.approx(2.0) for _, tq, _ in rig.torque_frames(t0))   # held
    # reported at once (WARN) and in the next periodic report (DIAG_PERIOD_S)
    assert rig.stream_until(2.0, lambda: _reported(rig, t0, "refused"), HANG_S)
    assert rig.stream_until(2.0, lambda: max(int(v["commands_refused_nonfinite"])
                                             for _, _, _, v in rig.diag_since(t0)) >= 10,
                            HANG_S)
    if not rig.node.core.armed:                    # a stall longer than the watchdog age
        rig.arm(2.0)
    t1 = time.time()
    rig.stream(500.0, 0.1, hv=(150.0, 0.0, -150.0, 1.0))   # out of range: clamped
    tq = [q for _, q, _ in rig.torque_frames(t1 + 0.02)]
    assert tq and max(tq) == pytest.approx(180.0)
    hv = [d for _, d in rig.frames_of("MC_HarmonicVoltage", t1 + 0.02)]
    assert hv and hv[-1]["u_d5_v"] == pytest.approx(100.0)
    assert hv[-1]["u_d7_v"] == pytest.approx(-100.0) and hv[-1]["u_q7_v"] == pytest.approx(1.0)
    assert rig.node.core.armed                            # clamping does not disarm
    assert rig.node.core.counters["commands_clamped"] > 0
    assert rig.stream_until(2.0, lambda: _reported(rig, t1, "clamped"), HANG_S)


# ---- states, stamps, batches, diagnostics --------------------------------------------------

@pytest.fixture(scope="module")
def states_run(tmp_path_factory, module_ros_domain_id):
    """The disarmed bridge at 3000 rpm: 300+ state sets received raw (joint states, harmonic
    currents, phase-current batches, time references), its /diagnostics reports, the emulator's
    tick statistics."""
    from sensor_msgs.msg import TimeReference

    rig = Rig(_test_profile(tmp_path_factory.mktemp("states")), module_ros_domain_id)
    try:
        got: dict[str, list[tuple[int, bytes]]] = {"js": [], "ab": [], "tr": []}
        for key, topic, typ, qos in (("js", C.STATE, JointState, rn.STATE_QOS),
                                     ("ab", C.CURRENT_ABC_BATCH, JointState, rn.BATCH_QOS),
                                     ("tr", C.TIME_REFERENCE, TimeReference, rn.BATCH_QOS)):
            rig.tester.create_subscription(typ, topic, lambda d, k=key: got[k].append(
                (cdr.read_stamp_ns(d), d)), qos, raw=True)
        t0 = time.time()
        assert rig.wait(lambda: len(got["js"]) > 300 and len(got["tr"]) > 30, HANG_S)
        assert rig.wait(lambda: any(int(v.get("sets_published", 0)) > 300
                                    for _, _, _, v in rig.diag_since(t0)),
                        2 * DIAG_PERIOD_S + HANG_S)
        return {"got": {k: list(v) for k, v in got.items()}, "diag": rig.diag_since(t0),
                "events": list(rig.node.supervisor.events), "emulator": rig.emulator.stats(),
                "effort5": float(rig.emulator.output.effort[5])}
    finally:
        rig.close()


def test_states_stamps_batches_and_diagnostics(states_run) -> None:
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import TimeReference

    got = states_run["got"]
    js_stamps = [s for s, _ in got["js"]]
    assert len(set(js_stamps)) == len(js_stamps)                       # one state per set
    js = deserialize_message(got["js"][-1][1], JointState)
    assert list(js.name) == list(C.STATE_NAMES)
    assert js.velocity[0] == pytest.approx(W3000, rel=1e-3)            # holding 3000 rpm
    assert all(math.isnan(v) for v in js.position[1:5])                # no gear sensors
    assert js.effort[5] == pytest.approx(states_run["effort5"], abs=0.1)
    assert np.all(np.diff(sorted(js_stamps)) > 0)                      # strictly increasing
    omega_e = js.position[C.STATE_INDEX["omega_e"]]
    assert omega_e == pytest.approx(4 * W3000, rel=1e-3)                # omega_e
    assert all(math.isnan(v) for v in js.velocity[len(C.JOINT_NAMES):])   # channels: position
    ab = deserialize_message(got["ab"][-1][1], JointState)
    # batch_periods (10) sets of 10 samples, or fewer where a set was missing
    assert ab.header.frame_id == "dt_ns=100000" and 10 <= len(ab.position) <= 100
    assert sum(len(deserialize_message(r, JointState).position) == 100
               for _, r in got["ab"]) >= 0.9 * len(got["ab"])
    for _, raw in got["tr"][-50:]:
        tr = deserialize_message(raw, TimeReference)
        assert tr.header.frame_id.startswith("host_rx_ns=")
        host = int(tr.header.frame_id.split("=")[1]) * 1e-9
        hw = tr.time_ref.sec + tr.time_ref.nanosec * 1e-9
        stamp = tr.header.stamp.sec + tr.header.stamp.nanosec * 1e-9
        assert host >= hw                          # received after the frame was sent
        assert host >= stamp                       # the smoothed stamp: never after receipt
    tr_stamps = [s for s, _ in got["tr"]]
    js_set = set(js_stamps)
    assert sum(s in js_set for s in tr_stamps) >= 0.95 * len(tr_stamps)   # the set's stamp
    assert states_run["diag"]
    for _, lvl, msg, vals in states_run["diag"]:
        assert vals["state"] == "DISARMED", vals
        _report_matches_its_values(states_run["events"], lvl, msg, vals)


@pytest.mark.realtime
def test_states_stamps_timing(states_run, timing) -> None:
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import TimeReference

    got, est = states_run["got"], states_run["emulator"]
    bench = (f"emulator {est['late_ticks']} late / {est['skipped_ticks']} skipped ticks, late "
             f"up to {est['tick_late_ms_max']:.1f} ms")
    # the stamps are de-jittered against an on-time sender: even, one cycle apart
    stamps = sorted({s for s, _ in got["js"]})
    d = np.diff(stamps[len(stamps) // 2:])
    dev_us = float(np.median(np.abs(d - CYCLE_S * 1e9))) / 1e3
    timing.check(dev_us < 100.0, "de-jittered stamps within 0.1 ms of the 2 ms cycle (median)",
                 f"median deviation {dev_us:.1f} us; {bench}")
    delays = []
    for _, raw in got["tr"][-50:]:
        tr = deserialize_message(raw, TimeReference)
        host = int(tr.header.frame_id.split("=")[1]) * 1e-9
        delays.append((host - (tr.time_ref.sec + tr.time_ref.nanosec * 1e-9),
                       host - (tr.header.stamp.sec + tr.header.stamp.nanosec * 1e-9)))
    worst_hw, worst_stamp = (max(x) * 1e3 for x in zip(*delays))
    timing.check(worst_hw < 50.0 and worst_stamp < 50.0,
                 "received within 50 ms of the frame's send stamp and of the set's stamp",
                 f"worst {worst_hw:.1f} ms / {worst_stamp:.1f} ms; {bench}")
    p50 = max(float(v["hw_to_host_ms_p50"]) for _, _, _, v in states_run["diag"])
    timing.check(p50 < 20.0, "hardware -> host delay p50 below 20 ms (/diagnostics)",
                 f"{p50:.2f} ms; {bench}")


def test_arming_refused_while_feedback_stale_and_staleness_reported_once(rig_factory) -> None:
    rig = rig_factory()
    n0 = len(rig.node.supervisor.events)
    rig.emulator.set_fault("mc_silent")
    assert rig.wait(lambda: "MC_Feedback1" in rig.node.core.stale_messages(time.monotonic()),
                    HANG_S)
    rig.command(0.5)
    ok, msg = rig.call("arm")
    assert not ok and "stale feedback" in msg and "MC_Feedback1" in msg
    time.sleep(0.5)           # silent: no frame can make it fresh, so no second report comes
    stale = [e for e in list(rig.node.supervisor.events)[n0:]
             if e.startswith("MC_Feedback1") and "stale" in e]
    assert len(stale) == 1                               # once per transition, not repeated
    n_events = len(rig.node.supervisor.events)
    rig.emulator.clear_fault("mc_silent")
    assert rig.wait(lambda: any(e.startswith("MC_Feedback1") and "fresh again" in e
                                for e in list(rig.node.supervisor.events)[n_events:]), HANG_S)
    # armed once every required message is fresh at the same moment (on a loaded machine one of
    # them can be late a moment: the arming is refused then, rightly, and asked again)
    rig.arm()
    assert rig.node.core.armed


def test_stamp_smoother_removes_receive_jitter_and_counts_lost_periods() -> None:
    import random

    from ieds_bench_bridge.bridge_node import StampSmoother

    rnd = random.Random(7)
    sm = StampSmoother(1_000_000)
    t0 = 1_800_000_000 * 10**9
    stamps, hosts = [], []
    k = 0
    while k < 3000:
        periods = 3 if k in (1500, 2200) else 1          # two lost sets
        k += periods
        host = t0 + k * 1_000_000 + rnd.randint(50_000, 800_000)   # 0.05-0.8 ms delay
        stamps.append(sm.update(host, periods))
        hosts.append(host)
    st, ho = np.array(stamps), np.array(hosts)
    d = np.diff(st[500:])
    assert np.all(st <= ho) and np.all(np.diff(st) > 0)
    assert np.std(np.diff(ho[500:])) > 150_000               # raw: ~0.2 ms jitter
    assert np.std(d[np.abs(d - 1_000_000) < 500_000]) < 40_000   # smoothed: < 40 us
    assert sorted(np.round(d / 1e6).astype(int))[-2:] == [3, 3]  # the gaps keep their length
    assert sm.resyncs == 0
