"""The base package without ROS: the QoS table and its rosbags adapter, the parameter-file
helper, the fixed CDR layouts one message at a time, and the lockstep server's waits."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from ieds_common import cdr, contract
from ieds_common.contract import CONTRACT_TOPICS, QosSpec, qos_from_offers, topic_spec
from ieds_common.errors import ContractError, LockstepTimeout
from ieds_common.lockstep import LockstepServer, loads_agree, wait_until
from ieds_common.paramfile import check_keys, check_number, load_yaml, read_yaml_mapping
from ieds_common.stats import RingStats


class _Err(Exception):
    pass


def test_contract_table_types_and_qos() -> None:
    assert {n: s.msgtype for n, s in CONTRACT_TOPICS.items()} == contract.CONTRACT_TYPES
    assert ({n: s.msgtype for n, s in contract.CONTRACT_TOPICS_V1.items()}
            == contract.CONTRACT_TYPES_V1)
    assert CONTRACT_TOPICS[contract.CLOCK].qos == contract.CLOCK_QOS == QosSpec(depth=1)
    assert all(contract.CONTRACT_TOPICS_V1[t].qos == contract.COMMAND_QOS
               for t in (contract.MOTOR_TORQUE, contract.HARMONIC_VOLTAGE))
    # v2: one state and one command per period, the per-period depth above any recorder window
    assert CONTRACT_TOPICS[contract.COMMAND].qos == contract.PERIOD_COMMAND_QOS
    assert CONTRACT_TOPICS[contract.STATE].qos.depth == contract.PERIOD_DEPTH > 10
    assert set(contract.V2_ONLY_TOPICS).isdisjoint(contract.CONTRACT_TOPICS_V1)
    assert contract.contract_topics(1) is contract.CONTRACT_TOPICS_V1
    assert contract.loop_rate_topics(1) == contract.LOOP_RATE_TOPICS_V1
    with pytest.raises(ContractError, match="unknown contract version 3"):
        contract.contract_topics(3)
    # v1 names stay known (the readers of older bags), and the extra topics too
    assert topic_spec(contract.JOINT_STATES).msgtype == contract.JOINT_STATE
    assert topic_spec(contract.RECORDER_PROGRESS).qos == contract.PROGRESS_QOS
    assert topic_spec("/x", "std_msgs/msg/String").role == "extra"
    with pytest.raises(ContractError, match="not in the interface contract"):
        topic_spec("/x")
    with pytest.raises(ContractError, match="is sensor_msgs/msg/JointState"):
        topic_spec(contract.STATE, "std_msgs/msg/String")


def test_v2_names_and_the_bag_version_key() -> None:
    assert contract.STATE_NAMES[:7] == contract.JOINT_NAMES
    assert contract.STATE_NAMES[7:] == ("i_d", "i_q", "theta_e", "i_a", "i_b", "i_c", "i_d5",
                                        "i_q5", "i_d7", "i_q7", "omega_e")
    names = contract.STATE_NAMES
    assert names[contract.STATE_I_DQ] == ("i_d", "i_q")
    assert names[contract.STATE_I_ABC] == ("i_a", "i_b", "i_c")
    assert names[contract.STATE_HARMONIC] == ("i_d5", "i_q5", "i_d7", "i_q7")
    assert contract.COMMAND_NAMES[contract.COMMAND_HARMONIC] == ("u_d5", "u_q5", "u_d7", "u_q7")
    assert contract.bag_contract_version({}) == 1 == contract.bag_contract_version(None)
    assert contract.bag_contract_version({contract.CONTRACT_KEY: "2"}) == 2
    with pytest.raises(ContractError, match="ieds.contract = 'x' is not a known contract"):
        contract.bag_contract_version({contract.CONTRACT_KEY: "x"})


def _typestore_joint_state(stamp_ns: int, names, pos, vel, eff, frame_id: str = "") -> bytes:
    """The rosbags serializer's bytes of a JointState: the independent oracle of the layouts."""
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    t = ts.types
    sec, nsec = divmod(stamp_ns, 1_000_000_000)
    msg = t["sensor_msgs/msg/JointState"](
        header=t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](
            sec=sec, nanosec=nsec), frame_id=frame_id),
        name=list(names), position=np.asarray(pos, float), velocity=np.asarray(vel, float),
        effort=np.asarray(eff, float))
    return bytes(ts.serialize_cdr(msg, "sensor_msgs/msg/JointState"))


def test_v2_state_and_command_layouts_are_the_typestores_bytes() -> None:
    rng = np.random.default_rng(3)
    pos, vel, eff = rng.normal(size=7), rng.normal(size=7), rng.normal(size=7)
    harm = rng.normal(size=4)
    data = cdr.fill_state(cdr.state_buffer(), 2_000_000_123, pos, vel, eff, (1.5, -2.5), 0.25,
                          (3.0, -1.0, -2.0), harm, 1256.6)
    nan = np.full(11, np.nan)
    want = _typestore_joint_state(
        2_000_000_123, contract.STATE_NAMES,
        [*pos, 1.5, -2.5, 0.25, 3.0, -1.0, -2.0, *harm, 1256.6],
        [*vel, *nan], [*eff, *nan])
    assert data == want
    lay = cdr.state_layout()
    assert lay.matches(data)
    np.testing.assert_array_equal(lay.read(data, "effort")[:7], eff)
    cmd = cdr.command_layout().buffer()
    cmd.set_stamp(7)
    cmd["position"][:] = np.arange(10.0)
    assert cmd.tobytes() == _typestore_joint_state(7, contract.COMMAND_NAMES, np.arange(10.0),
                                                   [], [])


def test_batch_accumulator_full_short_and_discontinuous_batches() -> None:
    dt = 50_000
    acc = cdr.BatchAccumulator(contract.ABC_BATCH_NAMES, 4, 3, dt)
    period = 4 * dt
    out = []
    for k in range(7):                      # 7 periods of 4 samples: 2 full batches, 1 left
        s = np.arange(4.0) + 4 * k
        out += acc.add(k * period, s, -s, 2 * s)
    assert len(out) == 2
    lay = cdr.batch_layout(contract.ABC_BATCH_NAMES, 12, dt)
    assert all(lay.matches(m) for m in out)
    assert [cdr.read_stamp_ns(m) for m in out] == [0, 3 * period]
    np.testing.assert_array_equal(lay.read(out[1], "position"), np.arange(12.0, 24.0))
    assert out[0] == _typestore_joint_state(0, contract.ABC_BATCH_NAMES, np.arange(12.0),
                                            -np.arange(12.0), 2 * np.arange(12.0),
                                            cdr.batch_frame_id(dt))
    # a period missing: the gathered samples go out first as a short batch
    (short,) = acc.add(8 * period, np.zeros(4), np.zeros(4), np.zeros(4))
    assert cdr.read_stamp_ns(short) == 6 * period
    np.testing.assert_array_equal(
        cdr.batch_layout(contract.ABC_BATCH_NAMES, 4, dt).read(short, "position"),
        np.arange(24.0, 28.0))
    last = acc.flush()
    assert last is not None and cdr.read_stamp_ns(last) == 8 * period and acc.flush() is None
    with pytest.raises(ContractError, match="do not fit a batch of 12"):
        acc.add(0, np.zeros(13), np.zeros(13), np.zeros(13))
    with pytest.raises(ContractError, match="must be >= 1"):
        cdr.BatchAccumulator(contract.ABC_BATCH_NAMES, 4, 0, dt)


def test_qos_spec_checks_and_adapts_to_rosbags() -> None:
    assert QosSpec("best-effort").reliability == "best_effort"
    for bad in ({"reliability": "sometimes"}, {"durability": "forever"}, {"depth": 0}):
        with pytest.raises(ContractError):
            QosSpec(**bad)
    q = QosSpec("best_effort", "transient_local", 5).to_rosbags()
    assert q.depth == 5 and q.reliability.name == "BEST_EFFORT"
    assert q.durability.name == "TRANSIENT_LOCAL"
    # the bag's offers -> one profile to publish with (rosbag2 player rules), and back
    assert qos_from_offers([q, QosSpec().to_rosbags()]) == QosSpec("best_effort", "volatile", 10)
    assert qos_from_offers([]) is None


def test_parameter_file_helper(tmp_path) -> None:
    f = tmp_path / "a.yaml"
    f.write_text("")
    assert read_yaml_mapping(f, _Err) == {}
    f.write_text("- 1\n")
    with pytest.raises(_Err, match="top level must be a mapping, got list"):
        read_yaml_mapping(f, _Err)
    f.write_text("x: [1\n")
    with pytest.raises(_Err, match="invalid YAML"):
        read_yaml_mapping(f, _Err)
    with pytest.raises(_Err, match="cannot read the scenario"):
        read_yaml_mapping(tmp_path / "nope.yaml", _Err, "scenario")
    f.write_text("/node:\n  ros__parameters:\n    k: 1\n")
    assert read_yaml_mapping(f, _Err, unwrap=("/node",), ros_parameters=True) == {"k": 1}
    f.write_text("/node:\n  params: {}\n")
    with pytest.raises(_Err, match="must hold 'ros__parameters'"):
        read_yaml_mapping(f, _Err, unwrap=("/node",), ros_parameters=True)
    with pytest.raises(_Err, match=r"here: unknown key 'c' \(allowed: a, b\)"):
        check_keys({"a": 1, "c": 2}, ("a", "b"), _Err, "here")
    assert check_number("k", 2, 0.0, 3.0, _Err) == 2.0
    for bad in (True, math.nan, 4.0, "1"):
        with pytest.raises(_Err, match=r"k = .*: must be a number in \[0, 3\]"):
            check_number("k", bad, 0.0, 3.0, _Err)


def test_load_yaml_reads_every_tracked_yaml_file_as_pyyaml_does() -> None:
    """libyaml's parser where the wheel has it, the same documents as PyYAML's own
    ``safe_load`` (the oracle) on every YAML file of the repository, tags and errors alike."""
    import yaml

    from ieds_common import paramfile

    if yaml.__with_libyaml__:
        assert paramfile._LOADER is yaml.CSafeLoader
    root = Path(__file__).resolve().parents[4]
    files = [f for d in ("ieds_plant", "ieds_controller", "ieds_bench_bridge", "ros_ws", "bags")
             for f in sorted((root / d).rglob("*.yaml"))]
    assert len(files) >= 20, files
    for path in files:
        text = path.read_text(encoding="utf-8")
        assert load_yaml(text) == yaml.safe_load(text), path
    for text in ("a: 1e3\nb: 0x1F\nc: yes\nd: ~\ne: 2026-12-22\n", "x: !!float 3\n"):
        assert load_yaml(text) == yaml.safe_load(text), text
    with pytest.raises(yaml.YAMLError):
        load_yaml("x: [1\n")
    with pytest.raises(yaml.YAMLError):             # safe: no Python objects
        load_yaml("x: !!python/object/apply:os.system ['true']\n")


def test_one_message_layout_matches_reads_and_refuses() -> None:
    lay = cdr.joint_state_layout(contract.HARMONIC_NAMES, 4, 1, 0)
    buf = lay.buffer()
    buf.set_stamp(1_500_000_001)
    buf["position"][:] = [1.0, 2.0, 3.0, 4.0]
    buf["velocity"][:] = [7.0]
    data = buf.tobytes()
    assert lay.matches(data) and lay.matches(data + b"\0" * 8)      # rclpy may append bytes
    assert cdr.read_stamp_ns(data) == 1_500_000_001
    np.testing.assert_array_equal(lay.read(data, "position"), [1.0, 2.0, 3.0, 4.0])
    other = cdr.joint_state_layout(tuple(reversed(contract.HARMONIC_NAMES)), 4, 1, 0)
    assert not other.matches(data) and not lay.matches(data[:-1])
    # the same layout object decodes the message as a one-row block (the bag tools' path)
    rows = np.frombuffer(data, dtype=np.uint8)[None, :]
    assert lay.matches_rows(rows).all() and lay.decode(rows, "stamp_ns")[0] == 1_500_000_001
    assert cdr.parse_batch_dt_ns(cdr.batch_frame_id(25_000)) == 25_000
    with pytest.raises(ContractError):
        cdr.parse_batch_dt_ns("dt_ns=0")


class _Loop:
    """A loop whose spin delivers the answer after ``after`` polls."""

    def __init__(self, deliver, after: int) -> None:
        self.deliver, self.after, self.spins = deliver, after, 0

    def spin_once(self, timeout_ns: int, triggers_only: bool = False) -> int:
        self.spins += 1
        if self.spins == self.after:
            self.deliver()
        return 0

    def housekeeping(self, force: bool = False) -> int:
        return 0


def test_lockstep_server_waits_for_the_answer_then_times_out() -> None:
    stamps = {"motor_torque": -1, "harmonic_voltage": -1}

    def answer() -> None:
        stamps.update(motor_torque=5, harmonic_voltage=5)

    warnings: list[str] = []
    srv = LockstepServer("plant_node", 0.2, _Loop(answer, 3), stop=False, warn=warnings.append)
    srv.wait_answer(5, lambda: dict(stamps), trigger="motor_torque")
    assert srv.wait_stats.n == 1 and srv.loop.spins == 3
    with pytest.raises(LockstepTimeout, match=r"no answer to the state at t = 0\.001000 s on "
                                              r"motor_torque, harmonic_voltage"):
        srv.wait_answer(1_000_000, lambda: dict(stamps))
    # the recorder: behind by more than the window -> wait; stuck -> the same error type
    with pytest.raises(LockstepTimeout, match="the recorder is stuck .*plant_node at"):
        srv.wait_recorder(10_000, lambda: 0, 100)
    assert srv.recorder_waits == 1
    # a lasting load disagreement is warned about once
    srv.sync_load(5, lambda: 40.0, lambda: -40.0, 0.01)
    srv.sync_load(6, lambda: 40.0, lambda: -40.0, 0.01)
    assert len(warnings) == 1 and "disagrees" in warnings[0]
    assert loads_agree(40.0, 40.0 + 1e-12) and not loads_agree(math.nan, 0.0)
    assert wait_until(lambda: True, 0.0) and not wait_until(lambda: False, 0.01, poll_s=0.001)


def test_ring_stats_percentiles() -> None:
    st = RingStats(bin_width=1.0, n_bins=100)
    for x in range(1, 101):
        st.add(float(x))
    assert st.n == 100 and st.max == 100.0 and st.mean == pytest.approx(50.5)
    p50, p99 = st.percentiles((50, 99))
    assert 49.0 <= p50 <= 51.0 and p99 == 100.0


# ---- ROS domain ids: claimed per machine ----------------------------------------------------

_CLAIM_CHILD = """
import sys
from pathlib import Path
from ieds_common import environment as env
env.DOMAIN_LOCK_DIR = Path(sys.argv[3])
print(env.claim_domain_id(int(sys.argv[1]), int(sys.argv[2])), flush=True)
sys.stdin.readline()          # hold the claim until the parent says so
"""


def test_domain_ids_are_claimed_once_per_machine(monkeypatch, tmp_path) -> None:
    import subprocess
    import sys

    from ieds_common import environment as env
    from ieds_common.errors import DomainIdError

    monkeypatch.setattr(env, "DOMAIN_LOCK_DIR", tmp_path)   # a machine of this test's own
    lo, hi = 205, 207         # outside DOMAIN_RANGE: the session's own claims stay untouched
    child = subprocess.Popen([sys.executable, "-c", _CLAIM_CHILD, str(lo), str(hi), str(tmp_path)],
                             stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        theirs = int(child.stdout.readline())
        assert lo <= theirs <= hi
        mine = [env.claim_domain_id(lo, hi), env.claim_domain_id(lo, hi)]
        # the other process's id is never handed out here, nor one id twice
        assert sorted([theirs, *mine]) == [205, 206, 207]
        with pytest.raises(DomainIdError, match=r"no free ROS domain id in 205\.\.207: all 3"):
            env.claim_domain_id(lo, hi)
        env.release_domain_id(mine[0])
        assert env.claim_domain_id(lo, hi) == mine[0]      # given back: free again
    finally:
        child.communicate("\n", timeout=30)
    # the child ended: the kernel dropped its lock, its id is free
    assert env.claim_domain_id(lo, hi) == theirs
    for dom in (205, 206, 207):
        env.release_domain_id(dom)
    with pytest.raises(DomainIdError, match="empty"):
        env.claim_domain_id(9, 8)
