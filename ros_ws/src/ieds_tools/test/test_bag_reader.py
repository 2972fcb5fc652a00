"""BagReader: bags other tools wrote (rosbags sqlite3, bare MCAP from mcap-ros2-support and the
mcap library), missing topics named, extra topics tolerated, streaming in time order."""
from __future__ import annotations

import numpy as np
import pytest
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter
from mcap_ros2.writer import Writer as Ros2McapWriter
from rosbags.rosbag2 import StoragePlugin, Writer

from ieds_tools.bags import topics as T
from ieds_tools.bags.reader import BagReader
from ieds_tools.bags.signals import R_TYRE_M, extract_signals, extract_waveforms
from ieds_tools.bags.writer import BagWriter
from ieds_tools.errors import BagError, MissingTopicError

N = 400
R_TYRE = R_TYRE_M  # the paper set's rolling radius (the tools' default)


def _state(k: int) -> tuple[int, np.ndarray, np.ndarray, np.ndarray]:
    st = 2_000_000_000 + 1_000_000 * k  # 2 s + k ms (sim time)
    pos = np.arange(7.0) * k
    vel = np.array([100.0 + k, 0, 0, 0, 0, 12.0 + 0.01 * k, 11.0 + 0.02 * k])
    eff = np.array([40.0, 0, 0, 0, 0, 340.0 + (k % 7), -5.0])
    return st, pos, vel, eff


def _rosbags_sqlite3_bag(path):
    """Written by rosbags directly (as `ros2 bag record -s sqlite3` would), not by BagWriter."""
    with Writer(path, version=8, storage_plugin=StoragePlugin.SQLITE3) as w:
        cj = w.add_connection(T.JOINT_STATES, T.JOINT_STATE, typestore=T.TYPESTORE)
        cr = w.add_connection(T.SPEED_REFERENCE, T.VECTOR3_STAMPED, typestore=T.TYPESTORE)
        cx = w.add_connection("/rosout_like", "std_msgs/msg/String", typestore=T.TYPESTORE)
        for k in range(N):
            st, pos, vel, eff = _state(k)
            w.write(cj, st, T.serialize(T.joint_state_msg(st, T.JOINT_NAMES, pos, vel, eff)))
            w.write(cr, st, T.serialize(T.vector3_stamped(st, 50.0 * (k >= 100), 40.0)))
            if k % 50 == 0:
                w.write(cx, st, T.serialize(T.msg_class("std_msgs/msg/String")(data=f"k={k}")))


def _check_signals(sig, n=N):
    ks = np.arange(n)
    np.testing.assert_allclose(sig.motor_speed.t, 2.0 + ks * 1e-3, atol=1e-12)
    np.testing.assert_allclose(sig.motor_speed.v, (100.0 + ks) * 60 / (2 * np.pi))
    np.testing.assert_allclose(sig.vehicle_speed.v, (11.0 + 0.02 * ks) * R_TYRE * 3.6)
    np.testing.assert_allclose(sig.half_shaft_torque.v, 340.0 + ks % 7)
    # d/dt of (11 + 0.02 k) * r [m/s] with k in ms: 20 * r m/s^2 (a line: exact, edges too)
    np.testing.assert_allclose(sig.acceleration.v, 20.0 * R_TYRE, rtol=1e-9)
    assert sig.speed_reference.v[99] == 0.0 and sig.speed_reference.v[100] == 50.0


def test_reads_a_rosbags_sqlite3_bag(tmp_path):
    path = tmp_path / "sqlite_bag"
    _rosbags_sqlite3_bag(path)
    with BagReader(path) as r:
        assert r.storage == "sqlite3" and r.complete
        assert r.topics[T.JOINT_STATES].count == N
        assert r.topics["/rosout_like"].msgtype == "std_msgs/msg/String"
        texts = [m.decode().data for m in r.messages(["/rosout_like"])]
        assert texts == [f"k={k}" for k in range(0, N, 50)]
        sig = extract_signals(r)
    _check_signals(sig)
    assert sig.t0_ns == 0  # sim time: the paper's windows keep their meaning


def test_reads_a_bare_mcap_written_by_mcap_ros2_support(tmp_path):
    path = tmp_path / "foxglove_like.mcap"
    js_def = T.TYPESTORE.generate_msgdef(T.JOINT_STATE, ros_version=2)[0]
    v3_def = T.TYPESTORE.generate_msgdef(T.VECTOR3_STAMPED, ros_version=2)[0]
    with path.open("wb") as f:
        w = Ros2McapWriter(f, chunk_size=8192, compression=CompressionType.ZSTD)
        sj = w.register_msgdef(T.JOINT_STATE, js_def)
        sv = w.register_msgdef(T.VECTOR3_STAMPED, v3_def)
        for k in range(N):
            st, pos, vel, eff = _state(k)
            hdr = {"stamp": {"sec": st // 10**9, "nanosec": st % 10**9}, "frame_id": ""}
            w.write_message(T.JOINT_STATES, sj, {
                "header": hdr, "name": list(T.JOINT_NAMES), "position": pos.tolist(),
                "velocity": vel.tolist(), "effort": eff.tolist()}, log_time=st)
            w.write_message(T.SPEED_REFERENCE, sv, {
                "header": hdr, "vector": {"x": 50.0 * (k >= 100), "y": 40.0, "z": 0.0}},
                log_time=st)
        w.finish()
    with BagReader(path) as r:
        assert r.storage == "mcap" and r.metadata is None and r.complete
        assert r.backend == "rosbags"
        assert r.topics[T.JOINT_STATES].count == N
        sig = extract_signals(r)
    _check_signals(sig)


def test_reads_a_bare_mcap_with_a_non_ros2_profile(tmp_path):
    """rosbags refuses profiles other than ros2; the sequential scanner reads it anyway."""
    path = tmp_path / "generic.mcap"
    with path.open("wb") as f:
        w = McapWriter(f, compression=CompressionType.NONE)
        w.start(profile="", library="test")
        sid = w.register_schema(
            T.JOINT_STATE, "ros2msg",
            T.TYPESTORE.generate_msgdef(T.JOINT_STATE, ros_version=2)[0].encode(),
        )
        cid = w.register_channel(T.JOINT_STATES, "cdr", sid)
        for k in range(N):
            st, pos, vel, eff = _state(k)
            data = T.serialize(T.joint_state_msg(st, T.JOINT_NAMES, pos, vel, eff))
            w.add_message(cid, log_time=st, data=data, publish_time=st)
        w.finish()
    with BagReader(path) as r:
        assert r.backend == "scan" and r.complete
        assert r.topics[T.JOINT_STATES].count == N
        sig = extract_signals(r)
    np.testing.assert_allclose(sig.half_shaft_torque.v, 340.0 + np.arange(N) % 7)


def test_our_mcap_file_opens_without_its_directory(tmp_path):
    path = tmp_path / "ours"
    with BagWriter(path, [T.JOINT_STATES, T.SPEED_REFERENCE]) as w:
        for k in range(N):
            st, pos, vel, eff = _state(k)
            w.write(T.JOINT_STATES, st, T.joint_state_msg(st, T.JOINT_NAMES, pos, vel, eff))
            w.write(T.SPEED_REFERENCE, st, T.vector3_stamped(st, 50.0 * (k >= 100), 40.0))
    for target in (path, path / "ours.mcap"):
        with BagReader(target) as r:
            _check_signals(extract_signals(r))


def test_missing_topic_is_named_and_extra_topics_are_ignored(tmp_path):
    path = tmp_path / "partial"
    with BagWriter(path, [T.SPEED_REFERENCE]) as w:
        w.add_topic("/camera/info", "std_msgs/msg/String")
        w.write(T.SPEED_REFERENCE, 1, T.vector3_stamped(1, 0.0))
        w.write("/camera/info", 1, T.msg_class("std_msgs/msg/String")(data="x"))
    with BagReader(path) as r:
        with pytest.raises(MissingTopicError) as ei:
            r.require([T.JOINT_STATES, T.SPEED_REFERENCE])
        msg = str(ei.value)
        assert msg.startswith(f"bag {path} lacks {T.JOINT_STATES} (has: ")
        assert T.SPEED_REFERENCE in msg and "/camera/info" in msg
        assert ei.value.missing == [T.JOINT_STATES]
        with pytest.raises(MissingTopicError, match="lacks /nope"):
            list(r.messages(["/nope"]))
    with pytest.raises(MissingTopicError, match=f"lacks {T.JOINT_STATES}"):
        extract_signals(path)
    with pytest.raises(BagError, match="not a bag"):
        BagReader(tmp_path)


def test_streaming_time_order_and_blocks_equal_messages(tmp_path):
    """Written out of order across topics: messages() yields in time order; blocks() (the
    indexed numpy path) carries exactly the same bytes."""
    path = tmp_path / "order"
    rng = np.random.default_rng(5)
    with BagWriter(path, [T.JOINT_STATES, T.CURRENT_ABC, T.CURRENT_ABC_BATCH]) as w:
        for k in range(3000):  # enough for several 1 MiB chunks
            st = 1_000_000 * k
            w.write(T.CURRENT_ABC_BATCH, st, T.batch_msg(
                st, 50_000, T.ABC_BATCH_NAMES, rng.normal(size=20), np.zeros(20), np.zeros(20)))
            w.write(T.JOINT_STATES, st + 500_000, T.joint_state_msg(st, T.JOINT_NAMES, [k] * 7))
            if k % 2:
                w.write(T.CURRENT_ABC, st - 1_500_000 if k > 2 else st, T.vector3_stamped(st, k))
    with BagReader(path) as r:
        logs = [m.log_ns for m in r.messages()]
        assert logs == sorted(logs) and len(logs) == 3000 * 2 + 1500
        for topic in (T.JOINT_STATES, T.CURRENT_ABC, T.CURRENT_ABC_BATCH):
            msgs = list(r.messages([topic]))
            blocks = list(r.blocks([topic]))
            assert len(blocks) > 1 and all(b.rows is not None for b in blocks)
            got = sorted(
                (int(t), row.tobytes()) for b in blocks for t, row in zip(b.log_ns, b.rows)
            )
            assert got == sorted((m.log_ns, bytes(m.data)) for m in msgs)
        window = list(r.messages([T.JOINT_STATES], start_ns=1_000_500_000, stop_ns=1_010_500_000))
        assert len(window) == 10 and window[0].log_ns == 1_000_500_000
        wf = extract_waveforms(r, T.CURRENT_ABC_BATCH, 1.0, 1.01, channels=["i_a"])["i_a"]
    assert wf.dt_s == 5e-5 and wf.gaps == 0
    np.testing.assert_allclose(wf.t, 1.0 + 5e-5 * np.arange(201), atol=1e-12)
