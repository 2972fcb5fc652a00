"""``ieds replay`` over DDS: a player process republishes a small bag; a subscriber in the test
(its own rclpy context on the same, test-unique domain, localhost only) receives every message
byte for byte, the recorded QoS, and /clock (a use_sim_time node ends on the bag's last time);
SIGINT stops a looping player cleanly."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from ieds_tools.bags import topics as T
from ieds_tools.bags.reader import BagReader
from ieds_tools.bags.writer import BagWriter

pytestmark = pytest.mark.ros

MS = 1_000_000
N = 400  # 2 s at 200 Hz
PERIOD_NS = 5 * MS
T0_NS = 10 * MS


def _env(domain: int) -> dict[str, str]:
    env = dict(os.environ)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["ROS_DOMAIN_ID"] = str(domain)
    return env


def _write_bag(path) -> dict[str, list[bytes]]:
    """joint_states (best-effort recorded), motor_torque, harmonic_current and a recorded
    /clock; returns the CDR bytes per topic in bag order."""
    qos = {T.JOINT_STATES: T.make_qos("best_effort", 20)}
    topics = [T.JOINT_STATES, T.MOTOR_TORQUE, T.HARMONIC_CURRENT, T.CLOCK]
    with BagWriter(path, topics, qos=qos) as w:
        for k in range(N):
            st = T0_NS + k * PERIOD_NS
            w.write(T.CLOCK, st, T.clock_msg(st))
            w.write(T.JOINT_STATES, st, T.joint_state_msg(
                st, T.JOINT_NAMES, np.full(7, k * 0.1), np.full(7, 1.0 + k), np.zeros(7)))
            w.write(T.MOTOR_TORQUE, st, T.wrench_stamped(st, torque=(0, 0, float(k))))
            w.write(T.HARMONIC_CURRENT, st, T.joint_state_msg(
                st, T.HARMONIC_NAMES, [k, -k, 0.5 * k, 0], [100.0]))
    out: dict[str, list[bytes]] = {t: [] for t in topics}
    with BagReader(path) as r:
        for m in r.messages():
            out[m.topic].append(bytes(m.data))
    return out


class Listener:
    """Raw subscriptions on the contract topics + /clock, and a use_sim_time node, in their own
    context; spun in a thread."""

    def __init__(self, domain: int, topics: dict[str, str]) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.parameter import Parameter
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from rosgraph_msgs.msg import Clock

        self.rclpy = rclpy
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=domain)
        self.node = rclpy.create_node("replay_listener", context=self.ctx)
        self.sim = rclpy.create_node(
            "replay_sim_time", context=self.ctx,
            parameter_overrides=[Parameter("use_sim_time", Parameter.Type.BOOL, True)])
        self.got: dict[str, list[bytes]] = {t: [] for t in topics}
        self.clock: list[int] = []
        self.lock = threading.Lock()
        for name, msgtype in topics.items():
            pkg, _, cls = msgtype.partition("/msg/")
            mcls = getattr(__import__(f"{pkg}.msg", fromlist=[cls]), cls)
            # deep history so nothing is overwritten; best effort where the bag recorded it
            rel = (ReliabilityPolicy.BEST_EFFORT if name in (T.JOINT_STATES, T.STATE)
                   else ReliabilityPolicy.RELIABLE)
            qos = QoSProfile(depth=5000, reliability=rel)
            self.node.create_subscription(mcls, name, self._cb(name), qos, raw=True)
        self.node.create_subscription(Clock, T.CLOCK, self._on_clock,
                                      QoSProfile(depth=5000), raw=True)
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        self.ex.add_node(self.sim)
        self.running = True
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _cb(self, name):
        def cb(data: bytes) -> None:
            with self.lock:
                self.got[name].append(bytes(data))
        return cb

    def _on_clock(self, data: bytes) -> None:
        sec, nsec = np.frombuffer(data[4:12], dtype="<i4")[0], np.frombuffer(
            data[8:12], dtype="<u4")[0]
        with self.lock:
            self.clock.append(int(sec) * 1_000_000_000 + int(nsec))

    def _spin(self) -> None:
        while self.running and self.rclpy.ok(context=self.ctx):
            self.ex.spin_once(timeout_sec=0.02)

    def wait(self, cond, timeout_s: float) -> bool:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            with self.lock:
                if cond():
                    return True
            time.sleep(0.02)
        return False

    def publisher_qos(self, topic: str, wait_s: float = 0.0):
        """The replay node's offered QoS on ``topic`` (None if it has no publisher there).
        ``wait_s``: poll that long -- the graph learns a participant's node names a little
        after its endpoints, so a loaded machine can deliver messages before the name."""
        end = time.monotonic() + wait_s
        while True:
            infos = [i for i in self.node.get_publishers_info_by_topic(topic)
                     if i.node_name == "ieds_replay"]
            if infos or time.monotonic() >= end:
                return infos[0].qos_profile if infos else None
            time.sleep(0.05)

    def close(self) -> None:
        self.running = False
        self.thread.join(2.0)
        self.ex.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        self.sim.destroy_node()
        self.rclpy.try_shutdown(context=self.ctx)


def _player(bag, domain: int, *args: str) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "ieds_tools.replay_node", str(bag), "--json", *args]
    return subprocess.Popen(cmd, env=_env(domain), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    path = tmp_path_factory.mktemp("replay") / "small"
    return path, _write_bag(path)


#: Longest wait for what comes within a second here (a player's start, its messages, the end
#: of a clock): a hang detector, not a bound; the timing test bounds the players' speed.
HANG_S = 20.0


@pytest.fixture(scope="module")
def replay_10x_run(bag, module_ros_domain_id):
    """The bag played at 10x to a listener (data topics, /clock, a use_sim_time node)."""
    path, recorded = bag
    data_topics = {T.JOINT_STATES: T.JOINT_STATE, T.MOTOR_TORQUE: T.WRENCH_STAMPED,
                   T.HARMONIC_CURRENT: T.JOINT_STATE}
    lis = Listener(module_ros_domain_id, data_topics)
    try:
        p = _player(path, module_ros_domain_id, "--rate", "10", "--wait-subscribers", "10",
                    "--delay", "0.3")
        out, err = p.communicate(timeout=60)
        assert p.returncode == 0, err
        lis.wait(lambda: all(len(lis.got[t]) == N for t in data_topics), HANG_S)
        lis.wait(lambda: lis.clock and lis.clock[-1] == T0_NS + (N - 1) * PERIOD_NS, HANG_S)
        return {"summary": json.loads(out), "err": err, "topics": data_topics,
                "got": {t: list(v) for t, v in lis.got.items()}, "clock": list(lis.clock),
                "sim_now_ns": lis.sim.get_clock().now().nanoseconds, "recorded": recorded}
    finally:
        lis.close()


def test_replay_at_10x_delivers_every_message_qos_and_clock(replay_10x_run):
    run = replay_10x_run
    summary, topics = run["summary"], run["topics"]
    assert summary["sent"] == {t: N for t in topics}
    assert summary["clock_ticks"] == N and not summary["interrupted"]
    assert "100.0 %" in run["err"] and "msg/s" in run["err"]
    assert {t: len(run["got"][t]) for t in topics} == {t: N for t in topics}
    for t in topics:  # byte for byte, in order
        assert run["got"][t] == run["recorded"][t], t
    clock = run["clock"]
    assert clock and clock[-1] == T0_NS + (N - 1) * PERIOD_NS
    assert np.all(np.diff(clock) > 0) and len(clock) >= 0.9 * N
    # a use_sim_time node's clock follows the bag
    assert run["sim_now_ns"] == T0_NS + (N - 1) * PERIOD_NS


@pytest.fixture(scope="module")
def replay_loop_run(bag, module_ros_domain_id):
    """A looping player at 1x on two topics, stopped by SIGINT (its QoS inspected meanwhile),
    then a player at rate 0 (as fast as possible)."""
    from rclpy.qos import DurabilityPolicy, ReliabilityPolicy

    path, recorded = bag
    domain = module_ros_domain_id
    lis = Listener(domain, {T.JOINT_STATES: T.JOINT_STATE, T.MOTOR_TORQUE: T.WRENCH_STAMPED})
    out: dict = {"recorded": recorded}
    try:
        # --loop so the publishers live long enough to inspect; SIGINT ends it
        p = _player(path, domain, "--rate", "1", "--loop", "--topics", T.JOINT_STATES,
                    T.MOTOR_TORQUE, "--wait-subscribers", "10")
        assert lis.wait(lambda: len(lis.got[T.JOINT_STATES]) > 5, HANG_S), p.stderr
        q_js = lis.publisher_qos(T.JOINT_STATES, wait_s=5.0)
        q_mt = lis.publisher_qos(T.MOTOR_TORQUE, wait_s=5.0)
        out["qos"] = (q_js.reliability == ReliabilityPolicy.BEST_EFFORT,   # as recorded
                      q_mt.reliability == ReliabilityPolicy.RELIABLE,  # contract, as recorded
                      q_js.durability == DurabilityPolicy.VOLATILE,
                      lis.publisher_qos(T.HARMONIC_CURRENT) is None)  # filtered out
        t_sig = time.monotonic()
        p.send_signal(signal.SIGINT)
        stdout, err = p.communicate(timeout=HANG_S)
        out["stop_s"] = time.monotonic() - t_sig
        out["loop"] = (p.returncode, err, json.loads(stdout) if stdout else {})
        out["loop_got"] = list(lis.got[T.JOINT_STATES])
        # rate 0: as fast as possible; the reliable topic arrives complete (a best-effort one
        # may lose messages at this rate)
        lis.got[T.MOTOR_TORQUE].clear()
        lis.got[T.JOINT_STATES].clear()
        p = _player(path, domain, "--rate", "0", "--topics", T.JOINT_STATES, T.MOTOR_TORQUE,
                    "--wait-subscribers", "10", "--delay", "0.3")
        stdout, err = p.communicate(timeout=60)
        assert p.returncode == 0, err
        lis.wait(lambda: len(lis.got[T.MOTOR_TORQUE]) == N, HANG_S)
        out["fast"] = json.loads(stdout)
        out["fast_got"] = list(lis.got[T.MOTOR_TORQUE])
        return out
    finally:
        lis.close()


def test_recorded_qos_and_rate_zero(replay_loop_run):
    run = replay_loop_run
    assert all(run["qos"]), run["qos"]
    code, err, summary = run["loop"]
    assert code == 0, err
    assert summary["interrupted"] is True and "interrupted" in err
    assert 0 < summary["sent"][T.JOINT_STATES] < N
    # the messages received are the bag's first ones, in order
    got = run["loop_got"]
    assert got == run["recorded"][T.JOINT_STATES][:len(got)]
    assert run["fast_got"] == run["recorded"][T.MOTOR_TORQUE]


@pytest.mark.realtime
def test_replay_speed_timing(replay_10x_run, replay_loop_run, timing):
    wall = replay_10x_run["summary"]["wall_s"]
    # 2 s of bag at 10x: 0.2 s of wall time (the player paces itself on the steady clock)
    timing.check(0.15 < wall < 1.5, "2 s of bag at 10x in 0.15-1.5 s of wall time",
                 f"{wall:.3f} s")
    # SIGINT is a flag the player notices within 50 ms; 3 s covers its orderly end
    stop = replay_loop_run["stop_s"]
    timing.check(stop < 3.0, "a looping player ends within 3 s of SIGINT", f"{stop:.2f} s")
    fast = replay_loop_run["fast"]
    timing.check(fast["wall_s"] < 2.0 and fast["msgs_per_s"] > 1000,
                 "rate 0: the bag in under 2 s, above 1000 msg/s",
                 f"{fast['wall_s']:.2f} s, {fast['msgs_per_s']:.0f} msg/s")


def _write_v2_bag(path) -> dict[str, list[bytes]]:
    """A contract v2 bag as the nodes record it in real time: the state best effort, the
    command reliable (depth 100), a batch every 10 periods; CDR bytes per topic."""
    qos = {T.STATE: T.make_qos("best_effort", 100)}
    topics = [T.STATE, T.COMMAND, T.CURRENT_ABC_BATCH]
    with BagWriter(path, topics, qos=qos) as w:
        for k in range(N):
            st = T0_NS + k * PERIOD_NS
            w.write(T.STATE, st, T.joint_state_msg(st, T.STATE_NAMES, np.full(18, 0.1 * k),
                                                   np.r_[np.full(7, 1.0), np.full(11, np.nan)],
                                                   np.r_[np.zeros(7), np.full(11, np.nan)]))
            w.write(T.COMMAND, st, T.joint_state_msg(st, T.COMMAND_NAMES, np.full(10, k)))
            if k % 10 == 0:
                w.write(T.CURRENT_ABC_BATCH, st, T.batch_msg(
                    st, PERIOD_NS // 20, T.ABC_BATCH_NAMES, np.arange(200.0), np.zeros(200),
                    np.ones(200)))
    out: dict[str, list[bytes]] = {t: [] for t in topics}
    with BagReader(path) as r:
        assert r.contract_version == 2
        for m in r.messages():
            out[m.topic].append(bytes(m.data))
    return out


def test_a_v2_bag_is_republished_as_v2(tmp_path, ros_domain_id):
    """``ieds replay`` of a v2 bag republishes the v2 topics as recorded (a v1 bag's, above,
    stay v1): byte for byte, the best-effort state to a best-effort subscriber."""
    path = tmp_path / "v2"
    recorded = _write_v2_bag(path)
    domain = ros_domain_id
    topics = {T.STATE: T.JOINT_STATE, T.COMMAND: T.JOINT_STATE,
              T.CURRENT_ABC_BATCH: T.JOINT_STATE}
    lis = Listener(domain, topics)
    try:
        p = _player(path, domain, "--rate", "10", "--wait-subscribers", "10", "--delay", "0.3")
        out, err = p.communicate(timeout=60)
        assert p.returncode == 0, err
        assert json.loads(out)["sent"] == {t: len(v) for t, v in recorded.items()}
        assert lis.wait(lambda: all(len(lis.got[t]) == len(recorded[t]) for t in topics),
                        10.0), {t: len(v) for t, v in lis.got.items()}
        for t in topics:
            assert lis.got[t] == recorded[t], t
        assert lis.got[T.CURRENT_ABC_BATCH] and not lis.got.get(T.JOINT_STATES)
    finally:
        lis.close()
