"""ROS helpers without a ROS graph: CDR layouts vs rclpy's serializer, parameter descriptors,
and the torque supervisor (watchdog, fallback ramp, bumpless resume)."""
from __future__ import annotations

import dataclasses
import math
import warnings
from pathlib import Path

import numpy as np
import pytest
from geometry_msgs.msg import Vector3Stamped, WrenchStamped
from rclpy.serialization import deserialize_message, serialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from ieds_common import cdr, stats
from ieds_common import contract as C
from ieds_common import diagnostics as dg
from ieds_common import environment as env
from ieds_common import node as rn
from ieds_plant import supervisor as sv
from ieds_plant.params import SECTIONS, load_params
from ieds_plant.plant_node import plant_param_descriptors, ros_to_plant_value

P = 1e-3
PNS = 1_000_000


def _js(names, pos, vel, eff, frame_id="", stamp=(3, 250)) -> JointState:
    m = JointState()
    m.header.stamp.sec, m.header.stamp.nanosec = stamp
    m.header.frame_id = frame_id
    m.name = list(names)
    m.position, m.velocity, m.effort = list(pos), list(vel), list(eff)
    return m


@pytest.mark.parametrize("values", [{}, {"a": 1.5, "n": 3}, {"steps_per_s": 999.87,
                                     "state": "fault", "nan": math.nan, "é": "ü", "x" * 7: ""}])
def test_diagnostics_cdr_is_what_rclpy_serializes(values) -> None:
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

    arr = DiagnosticArray()
    arr.header.stamp.sec, arr.header.stamp.nanosec = 1234, 567890123
    st = DiagnosticStatus(level=bytes([2]), name="ieds/plant_node", message="timed out",
                          hardware_id="ieds-sim")
    st.values = [KeyValue(key=k, value=dg._fmt(v)) for k, v in values.items()]
    arr.status = [st]
    raw = dg.diagnostic_array_cdr(1_234_567_890_123, 2, "ieds/plant_node", "timed out",
                                  "ieds-sim", values)
    # same layout (rclpy leaves its padding bytes uninitialised: compare length and content)
    assert len(raw) == len(serialize_message(arr))
    assert deserialize_message(raw, DiagnosticArray) == arr


@pytest.mark.parametrize("names,n", [(C.JOINT_NAMES, (7, 7, 7)), (C.HARMONIC_NAMES, (4, 1, 0)),
                                     (C.HARMONIC_NAMES, (4, 0, 0)),
                                     (C.ABC_BATCH_NAMES, (40, 40, 40))])
def test_joint_state_layout_is_what_rclpy_reads(names, n) -> None:
    rng = np.random.default_rng(1)
    fid = "dt_ns=25000" if n[0] == 40 else ""
    lay = cdr.joint_state_layout(names, *n, frame_id=fid)
    buf = lay.buffer()
    buf.set_stamp(3 * cdr.NS + 250)
    vals = [rng.normal(size=c) for c in n]
    for key, v in zip(("position", "velocity", "effort"), vals):
        buf[key][:] = v
    msg = deserialize_message(buf.tobytes(), JointState)     # our bytes, rclpy's reader
    assert list(msg.name) == list(names) and msg.header.frame_id == fid
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (3, 250)
    for got, v in zip((msg.position, msg.velocity, msg.effort), vals):
        np.testing.assert_array_equal(np.asarray(got), v)
    ref = serialize_message(_js(names, *vals, frame_id=fid))  # rclpy's bytes, our reader
    assert lay.matches(ref)
    assert cdr.read_stamp_ns(ref) == 3 * cdr.NS + 250
    for key, v in zip(("position", "velocity", "effort"), vals):
        np.testing.assert_array_equal(lay.read(ref, key), v)


def test_vector_wrench_clock_layouts() -> None:
    v = cdr.vector3_stamped_layout().buffer()
    v.set_stamp(7 * cdr.NS + 9)
    v["vector"][:] = (1.5, -2.0, 3.25)
    m = deserialize_message(v.tobytes(), Vector3Stamped)
    assert (m.vector.x, m.vector.y, m.vector.z) == (1.5, -2.0, 3.25)
    w = cdr.wrench_stamped_layout().buffer()
    w.set_stamp(1)
    w["force"][:] = (40.0, 2.0, 0.0)
    w["torque"][2] = 41.5
    m = deserialize_message(w.tobytes(), WrenchStamped)
    assert m.wrench.force.x == 40.0 and m.wrench.force.y == 2.0 and m.wrench.torque.z == 41.5
    assert m.header.stamp.nanosec == 1
    ref = WrenchStamped()
    ref.wrench.torque.z = -3.0
    ref.header.stamp.sec = 2
    stamp, force, torque = rn.WrenchStampedReader().read(serialize_message(ref))
    assert stamp == 2 * cdr.NS and torque[2] == -3.0
    # the load topic's reading: stamp and torque z, None (counted by the node) when unreadable
    assert rn.WrenchStampedReader().load_torque(serialize_message(ref)) == (2 * cdr.NS, -3.0)
    assert rn.WrenchStampedReader().load_torque(b"\x00\x01") is None
    c = cdr.clock_layout().buffer()
    c.set_stamp(12 * cdr.NS + 5)
    m = deserialize_message(c.tobytes(), Clock)
    assert (m.clock.sec, m.clock.nanosec) == (12, 5)


def test_readers_fall_back_to_names_and_frame_ids() -> None:
    names = list(C.JOINT_NAMES)[::-1]                   # another publisher's order
    pos = np.arange(7.0)
    msg = _js(names, pos, pos * 2, pos * 3, frame_id="bench")
    stamp, p, v, e = rn.JointStateReader(C.JOINT_NAMES, 7, 7, 7).read(serialize_message(msg))
    np.testing.assert_array_equal(p, pos[::-1])
    np.testing.assert_array_equal(e, 3 * pos[::-1])
    bad = _js(["a", "b"], [1.0, 2.0], [], [])
    with pytest.raises(ValueError, match="lack"):
        rn.JointStateReader(C.JOINT_NAMES, 7, 7, 7).read(serialize_message(bad))
    vs = Vector3Stamped()
    vs.header.frame_id = "dyno"
    vs.vector.y = 4.0
    assert rn.Vector3StampedReader().read(serialize_message(vs))[1][1] == 4.0


def test_every_plant_parameter_has_a_descriptor_with_its_range() -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        params = load_params("paper")
    desc = plant_param_descriptors(params)
    flat = params.to_flat()
    assert set(desc) == set(flat) - {"name"}
    for sec in SECTIONS:
        for f in dataclasses.fields(getattr(params, sec)):
            key = f"{sec}.{f.name}"
            val, d = desc[key]
            assert d.description, key
            lo, hi = f.metadata.get("lo"), f.metadata.get("hi")
            if isinstance(f.default, bool):
                assert isinstance(val, bool)
                continue
            if isinstance(f.default, str):
                assert isinstance(val, str) and not d.floating_point_range, key
                continue
            rng = d.integer_range or d.floating_point_range
            if lo is not None or hi is not None or f.default is None:
                assert rng, key
                if f.default is None:      # None spelled 0.0 (base radii) or -1.0 (rules)
                    lo = 0.0 if f.name.startswith("rb_") else -1.0
                if lo is not None:
                    assert rng[0].from_value == pytest.approx(lo), key
                if hi is not None:
                    assert rng[0].to_value == pytest.approx(hi), key
    assert desc["solver.loop_period_s"][1].read_only
    # "computed from the geometry" is 0.0 in ROS, None in PlantParams
    cons = load_params("consistent", warn=False)
    assert plant_param_descriptors(cons)["stage1.rb_p_mm"][0] == 0.0
    assert ros_to_plant_value("stage1.rb_p_mm", 0.0, cons) is None
    assert ros_to_plant_value("stage1.rb_p_mm", 16.2, cons) == 16.2
    # "the ISO split" is -1.0 in ROS, None in PlantParams; 0.0 stays a share of zero
    assert ros_to_plant_value("stage1.te_pinion_share", -1.0, cons) is None
    assert ros_to_plant_value("stage1.te_pinion_share", 0.0, cons) == 0.0


def test_controller_config_parameters_cover_the_configuration() -> None:
    from ieds_controller.controller_config import load_controller_config
    from ieds_controller.controller_node import config_descriptors

    cfg = load_controller_config()
    desc = config_descriptors(cfg)
    assert set(desc) == set(cfg.to_flat())
    for key, (val, d) in desc.items():
        assert d.description, key
        assert type(val) in (bool, int, float, str), key


# --- the supervisor ----------------------------------------------------------------------------

def _run(sv, cmd, rx_times, n, t0=0, step=PNS):
    """Tick every `step` ns from t0; commands `cmd(t)` last received at the latest rx <= t."""
    out, events = [], []
    for k in range(n):
        now = t0 + k * step
        rx = max((r for r in rx_times if r <= now), default=0)
        a, ev = sv.update(now, cmd(now), rx)
        out.append(a)
        if ev:
            events.append((k, ev))
    return np.array(out), events


def test_timeout_is_reported_within_three_periods() -> None:
    # commands arrive 0.3 ms after each tick until they stop; worst case phases included
    for phase in (0.05, 0.3, 0.7, 0.99):
        sup = sv.TorqueSupervisor(P, 2 * P, "zero_ramp", 400.0, 400.0)
        sup.start(40.0)
        stop_ns = 100 * PNS
        rx = [int((k + phase) * PNS) for k in range(100)]
        _, events = _run(sup, lambda t: 40.0, rx, 200)
        kind = [e for _, e in events if e.kind == "timeout"]
        assert len(kind) == 1
        assert kind[0].now_ns - kind[0].last_rx_ns <= 3 * PNS
        assert kind[0].now_ns - stop_ns <= 3 * PNS


def test_fallback_ramp_and_bumpless_resume() -> None:
    sup = sv.TorqueSupervisor(P, 2 * P, "zero_ramp", 400.0, 300.0)
    sup.start(40.0)
    rx = [k * PNS for k in range(50)] + [k * PNS for k in range(400, 600)]
    applied, events = _run(sup, lambda t: 40.0 if t < 400 * PNS else 25.0, rx, 600)
    steps = np.abs(np.diff(applied))
    assert steps.max() <= 0.4 + 1e-9                   # max(ramp, resume) x period
    assert applied[52] < 40.0 and np.all(applied[160:400] == 0.0)   # 40 N·m / 0.4 per ms
    kinds = [e.kind for _, e in events]
    assert kinds == ["timeout", "resumed", "resume_done"]
    assert applied[-1] == 25.0 and sup.state == "ok"
    k_done = [k for k, e in events if e.kind == "resume_done"][0]
    assert k_done - 400 == pytest.approx(25.0 / 0.3, abs=2)


@pytest.mark.parametrize("mode,expect", [("zero", 0.0), ("hold", 40.0)])
def test_other_fallbacks(mode, expect) -> None:
    sup = sv.TorqueSupervisor(P, 2 * P, mode)
    sup.start(40.0)
    applied, _ = _run(sup, lambda t: 40.0, [0], 20)
    assert applied[-1] == expect and not sup.harmonics_enabled
    with pytest.raises(ValueError, match="fallback"):
        sv.TorqueSupervisor(P, 2 * P, "brake")


def test_run_stats_and_json_safe() -> None:
    r = stats.RingStats(bin_width=1.0, n_bins=100)
    assert math.isnan(r.percentile(99))
    for x in range(200):
        r.add(float(x % 50))
    assert r.n == 200 and r.max == 49.0 and r.mean == pytest.approx(24.5)
    assert r.percentile(50) == pytest.approx(24.5, abs=1.0)
    assert r.percentile(99) == pytest.approx(49.0, abs=1.0)
    r.add(1e6)                                   # beyond the last bin: reported as the max
    assert r.percentile(100) == 1e6
    assert dg.json_safe({"a": float("nan"), "b": 1.0}) == {"a": None, "b": 1.0}


def test_local_env_keeps_ros_on_this_machine() -> None:
    e = env.local_ros_env({"PATH": "/bin"}, domain_id=42)
    assert e["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST" and e["ROS_DOMAIN_ID"] == "42"
    e = env.local_ros_env({"ROS_DOMAIN_ID": "7", "ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET"})
    assert e["ROS_DOMAIN_ID"] == "7" and e["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "SUBNET"
    e = env.local_ros_env({"PATH": "/bin"})          # none set: this process's claimed id
    assert e["ROS_DOMAIN_ID"] == str(env.process_domain_id())
    assert env.DOMAIN_RANGE[0] <= env.process_domain_id() <= env.DOMAIN_RANGE[1] <= 101


def test_local_env_points_fast_dds_at_the_suites_discovery_profile() -> None:
    """Discovery announced every 0.25 s (a node's services are found within that, not at the
    next 3 s announcement); a profiles file the user set is kept."""
    e = env.local_ros_env({"PATH": "/bin"}, domain_id=42)
    xml = Path(e[env.PROFILES_ENV])
    assert xml == env.DISCOVERY_PROFILES and xml.is_file()
    text = xml.read_text()
    assert 'is_default_profile="true"' in text and "<nanosec>250000000</nanosec>" in text
    assert env.local_ros_env({env.PROFILES_ENV: "/mine.xml"})[env.PROFILES_ENV] == "/mine.xml"
    assert env.PROFILES_ENV not in env.local_ros_env({"FASTDDS_DEFAULT_PROFILES_FILE": "/x.xml"})
