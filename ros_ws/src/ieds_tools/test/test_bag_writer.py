"""BagWriter: bags read back by independent readers (mcap-ros2-support, rosbags), QoS and type
hashes recorded, dropped messages counted, clean close on signals, flushed data survives a kill."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
import warnings

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader
from rosbags.interfaces import QosReliability

from ieds_tools.bags import topics as T
from ieds_tools.bags.reader import BagReader
from ieds_tools.bags.recover import inspect_bag
from ieds_tools.bags.writer import BagWriter
from ieds_tools.errors import BagError

N = 300


def _write_all_topics(path, n=N):
    """Every topic of contract v1 (the format of older bags, which the writer keeps writing:
    a repaired copy, a replay's recording), through the typestore builders (independent of
    FixedLayout)."""
    rng = np.random.default_rng(3)
    expect = {}
    with BagWriter(path, list(T.CONTRACT_TOPICS_V1)) as w:
        for k in range(n):
            st = 1_000_000 * k + 7
            msgs = {
                T.CLOCK: T.clock_msg(st),
                T.JOINT_STATES: T.joint_state_msg(
                    st, T.JOINT_NAMES, rng.normal(size=7), rng.normal(size=7), rng.normal(size=7)
                ),
                T.CURRENT_DQ: T.vector3_stamped(st, 1.0, 2.0 + k, 3.0),
                T.CURRENT_ABC: T.vector3_stamped(st, k, -k, 0.5),
                T.HARMONIC_CURRENT: T.joint_state_msg(st, T.HARMONIC_NAMES, [1, 2, 3, 4], [800.0]),
                T.CURRENT_ABC_BATCH: T.batch_msg(
                    st, 50_000, T.ABC_BATCH_NAMES, rng.normal(size=20), rng.normal(size=20),
                    rng.normal(size=20),
                ),
                T.TORQUE_BATCH: T.batch_msg(
                    st, 50_000, T.TORQUE_BATCH_NAMES, np.ones(20), np.ones(20) * k, np.zeros(20)
                ),
                T.MOTOR_TORQUE: T.wrench_stamped(st, (10.0, 0.5, 0.0), (0.0, 0.0, 10.5)),
                T.HARMONIC_VOLTAGE: T.joint_state_msg(st, T.HARMONIC_NAMES, [0.1, 0.2, 0.3, 0.4]),
                T.SPEED_REFERENCE: T.vector3_stamped(st, 314.0 * (k > 50), 40.0),
            }
            if k % 100 == 0:
                msgs[T.LOAD_TORQUE] = T.wrench_stamped(st, torque=(0, 0, 40.0))
                msgs[T.DIAGNOSTICS] = T.diagnostic_array(st, [("plant", 0, "ok", {"misses": 0})])
            for topic, msg in msgs.items():
                assert w.write(topic, st, msg)
                expect.setdefault(topic, []).append((st, msg))
    return expect


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    path = tmp_path_factory.mktemp("w") / "all_topics"
    return path, _write_all_topics(path)


def test_bag_is_a_rosbag2_directory_with_qos_and_type_hashes(bag):
    path, expect = bag
    assert sorted(p.name for p in path.iterdir()) == ["all_topics.mcap", "metadata.yaml"]
    info = yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["storage_identifier"] == "mcap" and info["version"] == 9
    assert info["message_count"] == sum(len(v) for v in expect.values())
    topics = {t["topic_metadata"]["name"]: t for t in info["topics_with_message_count"]}
    assert set(topics) == set(T.CONTRACT_TOPICS_V1)
    assert "ieds.contract" not in (info["custom_data"] or {})  # a v1 bag carries no version
    for name, spec in T.CONTRACT_TOPICS_V1.items():
        md = topics[name]["topic_metadata"]
        assert md["type"] == spec.msgtype
        assert md["type_description_hash"] == T.TYPESTORE.hash_rihs01(spec.msgtype)
        assert md["offered_qos_profiles"][0]["reliability"] == spec.qos.reliability
        assert md["offered_qos_profiles"][0]["depth"] == spec.qos.depth
        assert topics[name]["message_count"] == len(expect[name])


def test_read_back_by_mcap_ros2_support(bag):
    """An independent reader/decoder (mcap + mcap-ros2-support) sees every message."""
    path, expect = bag
    counts: dict[str, int] = {}
    with (path / "all_topics.mcap").open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        for ch in summary.channels.values():
            assert "offered_qos_profiles" in ch.metadata
            assert summary.schemas[ch.schema_id].encoding == "ros2msg"
        for _schema, channel, message, ros in reader.iter_decoded_messages():
            i = counts.get(channel.topic, 0)
            counts[channel.topic] = i + 1
            st, msg = expect[channel.topic][i]
            assert message.log_time == st
            if channel.topic == T.JOINT_STATES:
                assert list(ros.name) == list(T.JOINT_NAMES)
                np.testing.assert_array_equal(ros.position, msg.position)
                np.testing.assert_array_equal(ros.effort, msg.effort)
                assert ros.header.stamp.sec * 10**9 + ros.header.stamp.nanosec == st
            elif channel.topic == T.CURRENT_ABC_BATCH:
                assert ros.header.frame_id == "dt_ns=50000"
                np.testing.assert_array_equal(ros.velocity, msg.velocity)
            elif channel.topic == T.MOTOR_TORQUE:
                assert ros.wrench.torque.z == 10.5 and ros.wrench.force.y == 0.5
            elif channel.topic == T.DIAGNOSTICS:
                assert ros.status[0].values[0].key == "misses"
    assert counts == {k: len(v) for k, v in expect.items()}


def test_read_back_by_rosbags_anyreader(bag):
    path, expect = bag
    with AnyReader([path]) as r:
        assert {c.topic for c in r.connections} == set(T.CONTRACT_TOPICS_V1)
        for c in r.connections:
            q = c.ext.offered_qos_profiles[0]
            assert q.reliability == QosReliability.RELIABLE
        conns = [c for c in r.connections if c.topic == T.SPEED_REFERENCE]
        got = [r.deserialize(raw, c.msgtype) for c, _, raw in r.messages(connections=conns)]
    assert [m.vector.x for m in got] == [m.vector.x for _, m in expect[T.SPEED_REFERENCE]]


def test_v2_bag_carries_its_version_and_reads_back_independently(tmp_path):
    """A bag of contract v2 topics says ``ieds.contract: 2`` (the readers' switch); mcap-ros2
    decodes the state and the command by name; the v2 table's QoS is recorded."""
    from ieds_tools.bags.signals import read_topics

    path = tmp_path / "v2"
    rng = np.random.default_rng(5)
    states, cmds = [], []
    with BagWriter(path, list(T.CONTRACT_TOPICS)) as w:
        for k in range(20):
            st = 1_000_000 * (k + 1)
            pos, vel = rng.normal(size=18), np.r_[rng.normal(size=7), np.full(11, np.nan)]
            states.append((pos, vel))
            w.write(T.STATE, st, T.joint_state_msg(st, T.STATE_NAMES, pos, vel, vel))
            c = rng.normal(size=10)
            cmds.append(c)
            w.write(T.COMMAND, st, T.joint_state_msg(st, T.COMMAND_NAMES, c))
    info = yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["custom_data"]["ieds.contract"] == "2"
    topics = {t["topic_metadata"]["name"]: t for t in info["topics_with_message_count"]}
    assert topics[T.COMMAND]["topic_metadata"]["offered_qos_profiles"][0]["depth"] == 100
    with (path / "v2.mcap").open("rb") as f:
        got = {T.STATE: [], T.COMMAND: []}
        for _s, ch, _m, ros in make_reader(f, decoder_factories=[DecoderFactory()]
                                           ).iter_decoded_messages():
            got[ch.topic].append(ros)
    assert list(got[T.STATE][0].name) == list(T.STATE_NAMES)
    np.testing.assert_array_equal(got[T.STATE][3].position, states[3][0])
    np.testing.assert_array_equal(got[T.COMMAND][7].position, cmds[7])
    # the v1 signals of the shared extraction come out of the v2 messages
    with BagReader(path) as r:
        assert r.contract_version == 2
        r.require([T.JOINT_STATES, T.MOTOR_TORQUE, T.SPEED_REFERENCE])
        data = read_topics(r, {T.JOINT_STATES: [("w", "velocity", "motor")],
                               T.CURRENT_DQ: [("i_q", "vector", 1)],
                               T.HARMONIC_CURRENT: [("w_e", "velocity", 0)],
                               T.MOTOR_TORQUE: [("tref", "torque", 2), ("load", "force", 2)],
                               T.SPEED_REFERENCE: [("ref", "vector", 0)]})
    np.testing.assert_array_equal(data[T.JOINT_STATES][1]["w"], [v[0] for _, v in states])
    np.testing.assert_array_equal(data[T.CURRENT_DQ][1]["i_q"], [p[8] for p, _ in states])
    np.testing.assert_array_equal(data[T.HARMONIC_CURRENT][1]["w_e"], [p[17] for p, _ in states])
    np.testing.assert_array_equal(data[T.MOTOR_TORQUE][1]["tref"], [c[0] for c in cmds])
    np.testing.assert_array_equal(data[T.MOTOR_TORQUE][1]["load"], [c[3] for c in cmds])
    np.testing.assert_array_equal(data[T.SPEED_REFERENCE][1]["ref"], [c[8] for c in cmds])
    assert data[T.MOTOR_TORQUE][0].tolist() == [1_000_000 * (k + 1) for k in range(20)]


def test_fixed_layout_is_byte_identical_to_the_typestore_serializer():
    rng = np.random.default_rng(0)
    cases = [
        (T.JOINT_NAMES, 7, 7, 7, ""),
        (T.ABC_BATCH_NAMES, 20, 20, 20, "dt_ns=50000"),
        (T.HARMONIC_NAMES, 4, 1, 0, ""),
        (("x",), 1, 0, 3, "ab"),
        ((), 0, 0, 0, "frame"),
    ]
    for names, npos, nvel, neff, fid in cases:
        lay = T.joint_state_layout(tuple(names), npos, nvel, neff, fid)
        st = np.array([0, 5, 123_456_789_012])
        pos, vel, eff = (rng.normal(size=(3, k)) for k in (npos, nvel, neff))
        kw = {"stamp_ns": st}
        for key, arr, k in (("position", pos, npos), ("velocity", vel, nvel),
                            ("effort", eff, neff)):
            if k:
                kw[key] = arr
        rows = lay.encode(3, **kw)
        for i in range(3):
            ref = T.serialize(T.joint_state_msg(int(st[i]), names, pos[i], vel[i], eff[i], fid))
            assert rows[i].tobytes() == ref
            assert lay.matches(ref)        # the nodes' per-message check agrees
        assert lay.matches_rows(rows).all()
        np.testing.assert_array_equal(lay.decode(rows, "stamp_ns"), st)
        if npos:
            np.testing.assert_array_equal(lay.decode(rows, "position"), pos)
    v = T.vector3_stamped_layout().encode(1, stamp_ns=[42], vector=[[1.0, 2.0, 3.0]])
    assert v[0].tobytes() == T.serialize(T.vector3_stamped(42, 1.0, 2.0, 3.0))
    wr = T.wrench_stamped_layout().encode(1, stamp_ns=[9], force=[[1, 2, 3]], torque=[[4, 5, 6]])
    assert wr[0].tobytes() == T.serialize(T.wrench_stamped(9, (1, 2, 3), (4, 5, 6)))
    assert T.clock_layout().encode(1, stamp_ns=[3 * 10**9 + 1])[0].tobytes() == T.serialize(
        T.clock_msg(3 * 10**9 + 1)
    )
    # a different joint order is not this layout; garbage in padding bytes is accepted
    other = T.joint_state_layout(("b", "a"), 1, 0, 0)
    lay = T.joint_state_layout(("a", "b"), 1, 0, 0)
    assert not lay.matches_rows(other.encode(1, position=[[1.0]])).any()
    raw = bytearray(T.serialize(T.joint_state_msg(0, ["abc"], [1.0])))
    raw[2] = 0x55  # encapsulation options
    pads = [i for i, c in enumerate(T.joint_state_layout(("abc",), 1, 0, 0).const_mask) if not c]
    for i in pads:
        if i >= 16 and raw[i] == 0:
            raw[i] = 0x47
    rows = np.frombuffer(bytes(raw), dtype=np.uint8)[None, :]
    assert T.joint_state_layout(("abc",), 1, 0, 0).matches_rows(rows).all()
    assert T.joint_state_layout(("abc",), 1, 0, 0).matches(bytes(raw))


def test_write_raw_passes_bytes_through_and_reader_tolerates_trailing_bytes(tmp_path):
    path = tmp_path / "raw"
    msg = T.joint_state_msg(5, T.JOINT_NAMES, np.arange(7.0), np.ones(7), np.zeros(7))
    data = T.serialize(msg)
    with BagWriter(path, [T.JOINT_STATES]) as w:
        assert w.write_raw(T.JOINT_STATES, 5, data)
        # rclpy's serialize_message can append bytes; record them as they come
        assert w.write_raw(T.JOINT_STATES, 6, data + b"\x27\x7f\x00\x00\xb0\x02\x5a\x43")
    with BagReader(path) as r:
        got = [m.decode() for m in r.messages([T.JOINT_STATES])]
    assert len(got) == 2
    for g in got:
        np.testing.assert_array_equal(g.position, np.arange(7.0))


def test_dropped_messages_are_counted_not_raised(tmp_path):
    w = BagWriter(tmp_path / "drops", [T.JOINT_STATES])
    assert not w.write_raw("/not/added", 0, b"\x00\x01\x00\x00")
    assert not w.write(T.JOINT_STATES, 0, T.vector3_stamped(0, 1.0))  # wrong type
    assert not w.write_raw(T.JOINT_STATES, -1, b"\x00\x01\x00\x00")  # negative stamp
    assert w.write(T.JOINT_STATES, 1, T.joint_state_msg(1, ["a"], [1.0]))
    summary = w.close()
    assert not w.write(T.JOINT_STATES, 2, T.joint_state_msg(2, ["a"], [1.0]))  # after close
    assert w.dropped == 4 and summary.dropped == 3
    assert w.dropped_by_topic == {"/not/added": 1, T.JOINT_STATES: 3}
    assert "after bag" in w.last_drop_reason
    assert summary.counts == {T.JOINT_STATES: 1}
    assert w.close() is not None  # idempotent
    info = yaml.safe_load((tmp_path / "drops" / "metadata.yaml").read_text())
    assert "ieds.dropped" in info["rosbag2_bagfile_information"]["custom_data"]
    strict = BagWriter(tmp_path / "strict", [T.JOINT_STATES], strict=True)
    with pytest.raises(BagError, match="not added"):
        strict.write_raw("/x", 0, b"")
    strict.close()
    with pytest.raises(BagError, match="exists already"):
        BagWriter(tmp_path / "strict")
    with pytest.raises(BagError, match="not in the interface contract"):
        BagWriter(tmp_path / "bad", ["/some/topic"])


def test_extra_topic_qos_override_and_sqlite3_storage(tmp_path):
    qos = T.make_qos("best_effort", 5)
    with BagWriter(tmp_path / "db", [T.JOINT_STATES], storage="sqlite3",
                   qos={T.JOINT_STATES: qos}) as w:
        w.add_topic("/extra/text", "std_msgs/msg/String")
        w.write("/extra/text", 1, T.msg_class("std_msgs/msg/String")(data="hello"))
        w.write(T.JOINT_STATES, 1, T.joint_state_msg(1, ["a"], [2.0]))
    assert any(p.suffix == ".db3" for p in (tmp_path / "db").iterdir())
    with BagReader(tmp_path / "db") as r:
        assert r.storage == "sqlite3"
        assert r.topics[T.JOINT_STATES].qos[0].reliability == QosReliability.BEST_EFFORT
        assert r.topics[T.JOINT_STATES].qos[0].depth == 5
        assert [m.decode().data for m in r.messages(["/extra/text"])] == ["hello"]


def test_flush_puts_written_messages_on_disk_before_close(tmp_path):
    """What a SIGKILLed recorder leaves: everything up to the last flush is recoverable."""
    path = tmp_path / "live"
    w = BagWriter(path, [T.JOINT_STATES], flush_interval_s=None)
    for k in range(50):
        w.write(T.JOINT_STATES, k, T.joint_state_msg(k, ["a"], [float(k)]))
    w.flush()
    h = inspect_bag(path)  # the writer is still open: no footer, no metadata.yaml
    assert not h.complete and h.messages_readable == 50 and h.last_stamp_ns == 49
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        with BagReader(path, recover=True) as r:
            assert [m.decode().position[0] for m in r.messages()] == [float(k) for k in range(50)]
    w.close()
    assert inspect_bag(path).complete


# The writing child. argv: bag path, SIGINT disposition at start ("default": as a program
# started from a terminal; "ignored": as one started in the background of a non-interactive
# shell). Without setting it, the child inherits the suite's: a suite started in the background
# (`make test &` in a script, CI) has SIGINT ignored, and the SIGINT case then waited 20 s for
# an exit that never came (the handler closed the bag and the loop wrote on).
_CHILD = textwrap.dedent(
    """
    import signal, sys, time
    from ieds_tools.bags import topics as T
    from ieds_tools.bags.writer import BagWriter, install_signal_close
    signal.signal(signal.SIGINT, signal.default_int_handler if sys.argv[2] == "default"
                  else signal.SIG_IGN)
    w = BagWriter(sys.argv[1], [T.JOINT_STATES], flush_interval_s=0.05)
    install_signal_close(w)
    k = 0
    while True:
        w.write(T.JOINT_STATES, k, T.joint_state_msg(k, ["a"], [float(k)]))
        k += 1
        if k == 200:
            w.flush()
            print("ready", flush=True)
        if k > 200:
            time.sleep(0.0005)
    """
)


def _start_child(path, sigint: str = "default") -> subprocess.Popen:
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    p = subprocess.Popen([sys.executable, "-c", _CHILD, str(path), sigint],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    assert p.stdout.readline().strip() == "ready", p.stderr.read()
    return p


def _run_child(path, sig):
    p = _start_child(path)
    try:
        time.sleep(0.1)
        p.send_signal(sig)
        # the handler closes the bag (milliseconds; at worst after request_close's 5 s wait
        # for a write lock held by another thread, none here) and ends the process: 20 s only
        # tells a hang from a slow machine
        _, err = p.communicate(timeout=20)
    finally:
        if p.poll() is None:
            p.kill()
    return p.returncode, err


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_signal_closes_the_bag_cleanly(tmp_path, sig):
    path = tmp_path / "sig"
    rc, err = _run_child(path, sig)
    if sig == signal.SIGTERM:
        assert rc == -signal.SIGTERM, err
    else:
        assert rc != 0 and "KeyboardInterrupt" in err
    h = inspect_bag(path)
    assert h.complete, h.describe()
    assert h.messages_readable >= 200 and h.messages_lost == 0


def test_an_ignored_signal_neither_stops_the_writer_nor_closes_its_bag(tmp_path):
    path = tmp_path / "ign"
    p = _start_child(path, sigint="ignored")
    try:
        p.send_signal(signal.SIGINT)
        time.sleep(0.5)                           # ~1000 more writes after the signal
        assert p.poll() is None                   # ignored: still writing
        assert not (path / "metadata.yaml").exists()     # and the bag still open
        p.send_signal(signal.SIGTERM)             # not ignored: closes the bag, then ends
        _, err = p.communicate(timeout=20)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == -signal.SIGTERM, err
    h = inspect_bag(path)
    assert h.complete and h.messages_lost == 0, h.describe()
    assert h.messages_readable > 400             # the writes after the ignored SIGINT kept


def test_request_close_in_the_window_around_the_lock_closes_at_once(tmp_path):
    # a signal handler running just after this thread took the write lock (or just before it
    # gives it back) sees no write in progress: it closes at once instead of waiting 5 s
    w = BagWriter(tmp_path / "win", [T.JOINT_STATES])
    with w._lock:
        w.request_close()           # (a plain lock: gave up after 5 s, the bag left open)
        assert w.closed
    assert inspect_bag(tmp_path / "win").complete


def test_sigkill_leaves_a_recoverable_bag(tmp_path):
    path = tmp_path / "killed"
    rc, _ = _run_child(path, signal.SIGKILL)
    assert rc == -signal.SIGKILL
    assert not (path / "metadata.yaml").exists()
    h = inspect_bag(path)
    assert not h.complete and "metadata.yaml missing" in h.reason
    assert h.messages_readable >= 200  # flushed before "ready"
    with pytest.raises(BagError, match="INCOMPLETE"):
        BagReader(path)


def test_fixed_layouts_decode_what_rclpy_serializes():
    """rclpy's own CDR bytes (uninitialised padding and all) decode through the layouts, so the
    recorder's raw=True bytes take the vectorised path (no DDS started: serialization only)."""
    from geometry_msgs.msg import Vector3Stamped
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState

    m = JointState()
    m.header.stamp.sec, m.header.stamp.nanosec = 12, 345
    m.header.frame_id = "dt_ns=50000"
    m.name = list(T.ABC_BATCH_NAMES)
    m.position, m.velocity, m.effort = [1.5] * 20, [2.5] * 20, [-3.5] * 20
    raw = serialize_message(m)
    lay = T.joint_state_layout(T.ABC_BATCH_NAMES, 20, 20, 20, "dt_ns=50000")
    rows = np.frombuffer(raw[: lay.size], dtype=np.uint8)[None, :]
    assert len(raw) >= lay.size and lay.matches_rows(rows).all() and lay.matches(raw)
    assert lay.decode(rows, "stamp_ns")[0] == 12 * 10**9 + 345
    np.testing.assert_array_equal(lay.decode(rows, "effort")[0], [-3.5] * 20)
    assert list(T.decode_cdr(raw, T.JOINT_STATE).velocity) == [2.5] * 20
    v = Vector3Stamped()
    v.vector.x, v.vector.y, v.vector.z = 1.0, 2.0, 3.0
    vrows = np.frombuffer(serialize_message(v), dtype=np.uint8)[None, :]
    vl = T.vector3_stamped_layout()
    assert vl.matches_rows(vrows[:, : vl.size]).all() and vl.matches(serialize_message(v))
    np.testing.assert_array_equal(vl.decode(vrows[:, : vl.size], "vector")[0], [1.0, 2.0, 3.0])
