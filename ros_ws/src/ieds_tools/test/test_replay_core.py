"""The ROS-free half of ``ieds replay``: topic/QoS plan, the event stream (clock ticks, loops,
windows), the wall schedule, the progress line; and ``--rerun-controller`` on synthetic bags whose
commands the controller core itself produced (difference 0), then perturbed copies (the largest
difference is found at the stamp where it was put), mode/config recovery, bad bags, the CLI."""
from __future__ import annotations

import json
import math
import shutil

import numpy as np
import pytest

from ieds_common.contract import QosSpec, qos_from_offers
from ieds_controller.controller_config import load_controller_config
from ieds_controller.pdhci import Measurement, PdHciController
from ieds_plant.params import load_params
from ieds_tools.bags import topics as T
from ieds_tools.bags.reader import BagReader, TopicInfo
from ieds_tools.bags.writer import BagWriter
from ieds_tools.cli import main as cli_main
from ieds_tools.errors import BagError, BagTruncatedError, MissingTopicError, ReplayError
from ieds_tools.replay import (
    CHANNELS,
    CUSTOM_MODE,
    Progress,
    ReplayOptions,
    RerunOptions,
    WallSchedule,
    clock_cdr,
    controller_custom_data,
    plan_topics,
    recorded_controller,
    replay_events,
    rerun_controller,
)

MS = 1_000_000
N_STEPS = 1200
DT_NS = MS  # 1 kHz
T0_NS = 5 * MS  # first stamp (sim time)



def _cut_copy(src, dst, keep):
    """A copy of the bag ``src`` at ``dst`` whose MCAP keeps ``keep(size)`` bytes (cut off
    mid-write)."""
    shutil.copytree(src, dst)
    mcap = next(dst.glob("*.mcap"))
    data = mcap.read_bytes()
    mcap.write_bytes(data[: keep(len(data))])
    return dst

# --- synthetic recordings ---------------------------------------------------------------------


def _states(n: int = N_STEPS) -> dict[str, np.ndarray]:
    """Plausible run-up states: motor speed rising to 120 rad/s with an 11 Hz torsional
    wobble, harmonic currents, omega_e = 4 omega_m, a load step at 0.6 s."""
    t = np.arange(n) * 1e-3
    ref = np.minimum(np.clip(t - 0.05, 0, None) * 150.0, 120.0)
    w_m = ref - 0.5 + 0.4 * np.sin(2 * np.pi * 11.3 * t)
    w_w = (ref - 0.5 - 0.2 * np.sin(2 * np.pi * 11.3 * t + 0.4)) / 8.1
    te = 20.0 + 5.0 * np.sin(2 * np.pi * 11.3 * t + 1.0)
    hc = np.stack([2.0 * np.sin(2 * np.pi * 7 * t + p) for p in (0.0, 0.7, 1.4, 2.1)], axis=1)
    w_e = 4.0 * w_m
    load = np.where(t > 0.6, 25.0, 10.0)
    return {"t": t, "ref": ref, "w_m": w_m, "w_w": w_w, "te": te, "hc": hc, "w_e": w_e,
            "load": load}


#: The synthetic recordings' vehicle speed: this share of the wheel speed (1: the PD's
#: vehicle-side speed is the wheel's, so its correction stays out of the torque limit and a
#: perturbation shows at its own stamp; a node's bag, in tests/test_ros_nodes.py, has both).
VEHICLE_SHARE = 1.0


def _controller_commands(s: dict, mode: str) -> np.ndarray:
    """The commands of the controller core on ``s``, stepped like the node (the vehicle speed
    beside the wheel's): (n, 7) in CHANNELS order (T_ref, T_target, PD correction, d5, q5, d7,
    q7)."""
    cfg = load_controller_config().with_overrides({"mode": mode})
    ctrl = PdHciController(load_params("paper", warn=False), config=cfg)
    n = s["t"].size
    out = np.empty((n, 7))
    for k in range(n):
        args = (float(s["t"][k] - s["t"][0]), float(s["w_m"][k]), float(s["w_w"][k]),
                s["hc"][k], float(s["w_e"][k]), float(s["ref"][k]), float(s["load"][k]))
        w_v = float(s["w_w"][k]) * VEHICLE_SHARE
        if k == 0:
            ctrl.reset(Measurement(*args, omega_vehicle_rad_s=w_v), torque_nm=float(s["te"][k]))
        r = ctrl.step_values(*args, None, w_v)
        out[k, :3] = r[0], r[1], r[2]
        out[k, 3:] = r[3]
    return out


def write_recording(path, s: dict, cmds: np.ndarray, *, mode: str | None = "pd-hci",
                    diag_mode: str | None = None, drop_command_at: int | None = None,
                    drop_reference_at: int | None = None, extra_state_at: int | None = None,
                    clock: bool = True) -> list[int]:
    """A bag like the controller node's recording; returns the stamps [ns]."""
    topics = [T.JOINT_STATES, T.HARMONIC_CURRENT, T.SPEED_REFERENCE, T.MOTOR_TORQUE,
              T.HARMONIC_VOLTAGE, T.DIAGNOSTICS]
    if clock:
        topics.append(T.CLOCK)
    custom = {}
    if mode is not None:
        custom = controller_custom_data(load_controller_config().with_overrides({"mode": mode}),
                                        "paper")
    stamps = []
    with BagWriter(path, topics, custom_data=custom) as w:
        for k in range(s["t"].size):
            st = T0_NS + k * DT_NS
            stamps.append(st)
            if clock:
                w.write(T.CLOCK, st, T.clock_msg(st))
            vel = [s["w_m"][k], 0, 0, 0, 0, s["w_w"][k], s["w_w"][k] * VEHICLE_SHARE]
            eff = [s["te"][k], 0, 0, 0, 0, 8 * s["te"][k], 0]
            w.write(T.JOINT_STATES, st, T.joint_state_msg(st, T.JOINT_NAMES, np.zeros(7), vel,
                                                          eff))
            w.write(T.HARMONIC_CURRENT, st, T.joint_state_msg(st, T.HARMONIC_NAMES, s["hc"][k],
                                                              [s["w_e"][k]]))
            if k != drop_reference_at:
                w.write(T.SPEED_REFERENCE, st, T.vector3_stamped(st, s["ref"][k], s["load"][k]))
            if k != drop_command_at:
                w.write(T.HARMONIC_VOLTAGE, st, T.joint_state_msg(st, T.HARMONIC_NAMES,
                                                                  cmds[k, 3:]))
                w.write(T.MOTOR_TORQUE, st, T.wrench_stamped(
                    st, (cmds[k, 1], cmds[k, 2], 0.0), (0.0, 0.0, cmds[k, 0])))
            if diag_mode is not None and k % 500 == 0:
                w.write(T.DIAGNOSTICS, st, T.diagnostic_array(
                    st, [("ieds/controller_node", 0, "running",
                          {"mode": diag_mode, "resets": 0})]))
            if extra_state_at is not None and k == extra_state_at:  # a state nobody answered
                st2 = st + DT_NS // 2
                w.write(T.JOINT_STATES, st2, T.joint_state_msg(st2, T.JOINT_NAMES, np.zeros(7),
                                                               vel, eff))
                w.write(T.HARMONIC_CURRENT, st2, T.joint_state_msg(
                    st2, T.HARMONIC_NAMES, s["hc"][k], [s["w_e"][k]]))
    return stamps


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    s = _states()
    cmds = _controller_commands(s, "pd-hci")
    path = tmp_path_factory.mktemp("rec") / "pdhci"
    stamps = write_recording(path, s, cmds)
    return path, s, cmds, stamps


# --- re-run -----------------------------------------------------------------------------------


def test_rerun_of_the_controllers_own_commands_is_exact(recording):
    path, s, cmds, stamps = recording
    # the run must exercise every channel: PD active, HCI on (above 600 rpm), voltages nonzero
    assert np.abs(cmds[:, 2]).max() > 1.0 and np.abs(cmds[:, 3:]).max() > 0.1
    res = rerun_controller(path)
    assert res.passed, res.as_dict()
    assert res.setup.mode == "pd-hci" and res.setup.mode_source == "custom_data"
    assert res.setup.config_source == "custom_data" and res.setup.plant_source == "custom_data"
    assert res.n_states == res.n_answered == res.n_compared == N_STEPS
    assert res.unanswered_states == 0 and res.reference_filled == 0
    for name, _, _ in CHANNELS:
        c = res.channels[name]
        assert c.n == N_STEPS and c.max_abs <= 1e-12 and c.rms <= 1e-12 and c.passed
    np.testing.assert_array_equal(res.stamps_ns, stamps)
    np.testing.assert_allclose(res.rerun, cmds, rtol=0, atol=1e-12)


def test_perturbed_commands_largest_difference_at_the_right_stamp(recording, tmp_path):
    _, s, cmds, _ = recording
    bad = cmds.copy()
    k_t, k_v, k_small = 700, 950, 300
    bad[k_t, 0] += 0.25            # T_ref at stamp k_t
    bad[k_small, 0] -= 0.05        # a smaller one earlier: first over the tolerance
    bad[k_v, 6] -= 0.1             # q7 voltage at k_v
    bad[k_t + 10, 1] += 0.02       # T_target
    path = tmp_path / "perturbed"
    stamps = write_recording(path, s, bad)
    res = rerun_controller(path, RerunOptions(tol_nm=0.01, tol_v=0.01))
    assert not res.passed
    tr = res.channels["torque_ref"]
    assert tr.at_stamp_ns == stamps[k_t]
    assert tr.max_abs == pytest.approx(0.25, abs=1e-9)
    assert tr.recorded == pytest.approx(bad[k_t, 0]) and tr.rerun == pytest.approx(cmds[k_t, 0])
    assert tr.n_over == 2 and tr.first_over_stamp_ns == stamps[k_small]
    assert tr.rms == pytest.approx(math.sqrt((0.25**2 + 0.05**2) / N_STEPS), rel=1e-6)
    assert tr.at_t_s == pytest.approx(stamps[k_t] / 1e9)  # sim-time bag: t = stamp
    q7 = res.channels["harmonic_v_q7"]
    assert q7.at_stamp_ns == stamps[k_v] and q7.max_abs == pytest.approx(0.1, abs=1e-9)
    assert res.channels["torque_target"].at_stamp_ns == stamps[k_t + 10]
    for name in ("pd_correction", "harmonic_v_d5", "harmonic_v_q5", "harmonic_v_d7"):
        assert res.channels[name].passed and res.channels[name].max_abs <= 1e-12
    assert res.worst == "torque_ref"
    assert res.first_over_stamp_ns == stamps[k_small]
    # a looser tolerance passes the same bag
    assert rerun_controller(path, RerunOptions(tol_nm=0.3, tol_v=0.2)).passed
    # the warm-up leaves the early difference out
    res_w = rerun_controller(path, RerunOptions(tol_nm=0.01, tol_v=0.01, warmup_s=0.5))
    assert res_w.n_compared == N_STEPS - 500
    assert res_w.channels["torque_ref"].n_over == 1


def test_another_mode_than_recorded_is_caught(recording):
    path, *_ = recording
    res = rerun_controller(path, RerunOptions(controller="none", tol_nm=0.01, tol_v=0.01))
    assert not res.passed
    assert res.setup.mode == "none" and res.setup.mode_source == "--controller"
    assert any("overrides the recorded mode pd-hci" in n for n in res.setup.notes)
    assert res.channels["pd_correction"].max_abs > 1.0
    # the first difference appears at the very start (the PD correction is on from step 0)
    assert res.first_over_stamp_ns <= T0_NS + 50 * DT_NS


def test_mode_from_diagnostics_or_the_option(tmp_path):
    s = _states(300)
    cmds = _controller_commands(s, "pd")
    p_diag = tmp_path / "diag"
    write_recording(p_diag, s, cmds, mode=None, diag_mode="pd")
    with BagReader(p_diag) as r:
        rec = recorded_controller(r)
    assert rec.mode == "pd" and rec.source == "/diagnostics" and rec.resets == 0
    res = rerun_controller(p_diag)
    assert res.passed and res.setup.mode_source == "/diagnostics"
    assert res.setup.config_source == "defaults" and res.setup.plant_source == "default"
    assert any("configuration" in n for n in res.setup.notes)
    p_none = tmp_path / "nothing"
    write_recording(p_none, s, cmds, mode=None)
    with pytest.raises(ReplayError, match="--controller"):
        rerun_controller(p_none)
    # what `ieds launch --record` stores
    p_launch = tmp_path / "launch"
    with BagWriter(p_launch, [T.DIAGNOSTICS],
                   custom_data={"ieds.controller": "pd", "ieds.mode": "lockstep"}) as w:
        w.write(T.DIAGNOSTICS, 0, T.diagnostic_array(0))
    with BagReader(p_launch) as r:
        assert recorded_controller(r).mode == "pd"
    with BagWriter(tmp_path / "launch_default", [T.DIAGNOSTICS],
                   custom_data={"ieds.controller": "default"}) as w:
        w.write(T.DIAGNOSTICS, 0, T.diagnostic_array(0))
    with BagReader(tmp_path / "launch_default") as r:
        assert recorded_controller(r).mode is None
    res = rerun_controller(p_none, RerunOptions(controller="pd", params="paper"))
    assert res.passed and res.setup.mode_source == "--controller"
    assert res.setup.plant_source == "--params"


def test_unanswered_states_dropped_commands_and_references(tmp_path):
    s = _states(700)
    cmds = _controller_commands(s, "pd-hci")
    path = tmp_path / "gaps"
    stamps = write_recording(path, s, cmds, drop_reference_at=601, extra_state_at=200)
    res = rerun_controller(path)
    # the extra half-period state had no answer: it is not stepped (the node skipped it)
    assert res.n_states == 701 and res.n_answered == 700 and res.unanswered_states == 1
    assert res.reference_filled == 1
    # the reference (load 25 N*m from 0.6 s) at 601 is taken from 600 (10 N*m): the
    # controller answers differently from there on
    assert not res.passed
    assert res.first_over_stamp_ns == stamps[601]
    assert any("previous reference" in n for n in res.notes)
    # a dropped command: that state is not stepped, so the re-run departs from there on
    p2 = tmp_path / "dropped"
    stamps2 = write_recording(p2, s, cmds, drop_command_at=650)
    res2 = rerun_controller(p2, RerunOptions(tol_nm=1e-9, tol_v=1e-9))
    assert res2.n_answered == 699 and res2.unanswered_states == 1
    assert res2.first_over_stamp_ns > stamps2[650]
    assert any("without a recorded /ieds/command/motor_torque" in n for n in res2.notes)


def test_repeated_stamps_missing_topics_and_truncated_bags(tmp_path, recording):
    s = _states(50)
    cmds = _controller_commands(s, "pd")
    p = tmp_path / "two_runs"
    with BagWriter(p, [T.JOINT_STATES, T.HARMONIC_CURRENT, T.SPEED_REFERENCE, T.MOTOR_TORQUE],
                   custom_data={CUSTOM_MODE: "pd"}) as w:
        for run in range(2):  # the plant restarted: stamps start again (logged 1 s later)
            for k in range(50):
                st = T0_NS + k * DT_NS
                log = st + run * 1000 * MS
                w.write(T.JOINT_STATES, log, T.joint_state_msg(
                    st, T.JOINT_NAMES, np.zeros(7), [s["w_m"][k]] + [0] * 6, [0] * 7))
                w.write(T.HARMONIC_CURRENT, log, T.joint_state_msg(st, T.HARMONIC_NAMES,
                                                                   [0] * 4, [0]))
                w.write(T.SPEED_REFERENCE, log, T.vector3_stamped(st, 1.0, 0.0))
                w.write(T.MOTOR_TORQUE, log, T.wrench_stamped(st, (0, 0, 0),
                                                              (0, 0, cmds[k, 0])))
    with pytest.raises(ReplayError, match="more than one run"):
        rerun_controller(p)
    # only the second run (by log time)
    res = rerun_controller(p, RerunOptions(start_s=0.5, controller="pd"))
    assert res.n_answered == 50
    p_miss = tmp_path / "no_cmd"
    with BagWriter(p_miss, [T.JOINT_STATES, T.HARMONIC_CURRENT]) as w:
        w.write(T.JOINT_STATES, 0, T.joint_state_msg(0, T.JOINT_NAMES, [0] * 7, [0] * 7,
                                                     [0] * 7))
    with pytest.raises(MissingTopicError, match="motor_torque"):
        rerun_controller(p_miss)
    with pytest.raises(BagError, match="does not exist"):
        rerun_controller(tmp_path / "nope")
    # cut the recording's MCAP in the middle: refused with a pointer to --recover, then read
    cut = _cut_copy(recording[0], tmp_path / "cut", lambda n: n // 2)
    with pytest.raises(BagTruncatedError, match="recover"):
        rerun_controller(cut)
    with pytest.warns(UserWarning):
        res = rerun_controller(cut, RerunOptions(recover=True))
    assert 0 < res.n_answered < N_STEPS and res.passed


def test_cli_rerun_table_json_and_exit_status(recording, tmp_path, capsys):
    path, s, cmds, stamps = recording
    assert cli_main(["replay", str(path), "--rerun-controller"]) == 0
    out = capsys.readouterr().out
    assert "torque_ref" in out and "PASS" in out and "mode pd-hci (custom_data)" in out
    bad = cmds.copy()
    bad[321, 3] += 1.0
    p = tmp_path / "bad"
    st = write_recording(p, s, bad)
    assert cli_main(["replay", str(p), "--rerun-controller", "--json", "--tol-v", "0.5"]) == 4
    d = json.loads(capsys.readouterr().out)
    assert d["passed"] is False and d["worst"] == "harmonic_v_d5"
    c = d["channels"]["harmonic_v_d5"]
    assert c["at_stamp_ns"] == st[321] and c["max_abs"] == pytest.approx(1.0, abs=1e-9)
    assert d["channels"]["torque_ref"]["passed"] is True
    assert d["controller"]["mode"] == "pd-hci" and d["n_compared"] == N_STEPS
    # a truncated bag: one error line naming --recover, exit 1
    cut = tmp_path / "cut"
    shutil.copytree(path, cut)
    mcap = next(cut.glob("*.mcap"))
    mcap.write_bytes(mcap.read_bytes()[:5000])
    assert cli_main(["replay", str(cut), "--rerun-controller"]) == 1
    assert "--recover" in capsys.readouterr().err


# --- playback planning --------------------------------------------------------------------------


def test_plan_uses_recorded_qos_then_the_contract(tmp_path):
    be = T.make_qos("best_effort", 5)
    p = tmp_path / "qos"
    with BagWriter(p, [T.JOINT_STATES, T.MOTOR_TORQUE, T.CLOCK], qos={T.JOINT_STATES: be}) as w:
        for k in range(3):
            w.write(T.JOINT_STATES, k, T.joint_state_msg(k, T.JOINT_NAMES, [0] * 7))
            w.write(T.MOTOR_TORQUE, k, T.wrench_stamped(k))
            w.write(T.CLOCK, k, T.clock_msg(k))
    with BagReader(p) as r:
        plans, notes = plan_topics(r.topics)
        by = {pl.name: pl for pl in plans}
        assert set(by) == {T.JOINT_STATES, T.MOTOR_TORQUE}  # the recorded /clock is not replayed
        assert any("/clock" in n for n in notes)
        assert by[T.JOINT_STATES].qos == QosSpec("best_effort", "volatile", 5)
        assert by[T.JOINT_STATES].qos_source == "bag"
        assert by[T.MOTOR_TORQUE].qos == QosSpec("reliable", "volatile", 10)
        plans, _ = plan_topics(r.topics, drive_clock=False)
        assert T.CLOCK in {pl.name for pl in plans}
        with pytest.raises(MissingTopicError, match="/nope"):
            plan_topics(r.topics, ["/nope"], bag=str(p))
    # no recorded profile: the contract's, else the default
    infos = {T.CLOCK: TopicInfo(T.CLOCK, T.CLOCK_TYPE, 4),
             "/x": TopicInfo("/x", "std_msgs/msg/String", 2)}
    plans, _ = plan_topics(infos, drive_clock=False)
    by = {pl.name: pl for pl in plans}
    assert by[T.CLOCK].qos.depth == 1 and by[T.CLOCK].qos_source == "contract"
    assert by["/x"].qos_source == "default" and by["/x"].qos.reliability == "reliable"


def test_qos_adaptation_of_several_offers():
    rel, be = T.make_qos("reliable", 10), T.make_qos("best_effort", 20)
    tl = T.make_qos("reliable", 1, "transient_local")
    assert qos_from_offers([rel, be]) == QosSpec("best_effort", "volatile", 20)
    assert qos_from_offers([tl, tl]) == QosSpec("reliable", "transient_local", 1)
    assert qos_from_offers([tl, rel]).durability == "volatile"
    assert qos_from_offers([]) is None


def _small_bag(path, gap_after: int | None = None):
    with BagWriter(path, [T.JOINT_STATES, T.MOTOR_TORQUE, T.CLOCK]) as w:
        t = 1_000 * MS
        for k in range(10):
            if gap_after is not None and k == gap_after:
                t += 50 * MS
            w.write(T.JOINT_STATES, t, T.joint_state_msg(t, T.JOINT_NAMES, [k] * 7))
            w.write(T.MOTOR_TORQUE, t, T.wrench_stamped(t, torque=(0, 0, k)))
            w.write(T.CLOCK, t, T.clock_msg(t))
            t += 10 * MS


def test_events_clock_before_messages_gaps_and_loops(tmp_path):
    p = tmp_path / "small"
    _small_bag(p, gap_after=5)
    with BagReader(p) as r:
        plans, _ = plan_topics(r.topics)
        ev = list(replay_events(r, plans, ReplayOptions(rate=0, clock_hz=0)))
        kinds = [e.kind for e in ev]
        assert kinds.count("message") == 20 and kinds.count("clock") == 10
        # every message's time was on /clock before it; clock strictly increasing
        clock = -1
        for e in ev:
            if e.kind == "clock":
                assert e.bag_ns > clock
                clock = e.bag_ns
            else:
                assert e.bag_ns == clock
        # data bytes are passed through untouched
        first = next(r.messages([T.JOINT_STATES]))
        assert next(e for e in ev if e.topic == T.JOINT_STATES).data == bytes(first.data)
        # a 60 ms gap with clock_hz=100: ticks every 10 ms inside it
        ev = list(replay_events(r, plans, ReplayOptions(rate=0, clock_hz=100)))
        ticks = [e.bag_ns for e in ev if e.kind == "clock"]
        assert len(ticks) == 10 + 5
        assert np.all(np.diff(ticks) <= 10 * MS + 1)
        # topics filter and window
        pl_js, _ = plan_topics(r.topics, [T.JOINT_STATES])
        ev = list(replay_events(r, pl_js, ReplayOptions(start_s=0.02, stop_s=0.05,
                                                        clock_hz=0)))
        msgs = [e for e in ev if e.kind == "message"]
        assert {e.topic for e in msgs} == {T.JOINT_STATES}
        assert [e.bag_ns for e in msgs] == [1_020 * MS, 1_030 * MS, 1_040 * MS]
        # loop: the bag again, a loop event, the clock jumps back
        it = replay_events(r, plans, ReplayOptions(loop=True, clock_hz=0))
        ev = [next(it) for _ in range(2 * 30 + 1)]
        it.close()
        loops = [e for e in ev if e.kind == "loop"]
        assert len(loops) == 1 and loops[0].bag_ns == r.start_ns and loops[0].loop == 1
        assert sum(e.kind == "message" and e.loop == 1 for e in ev) == 20


def test_clock_only_and_empty_selection(tmp_path):
    p = tmp_path / "small"
    _small_bag(p)
    with BagReader(p) as r:
        ev = list(replay_events(r, [], ReplayOptions(clock_hz=100)))
        assert ev and all(e.kind == "clock" for e in ev)
        assert ev[0].bag_ns == r.start_ns and ev[-1].bag_ns <= r.end_ns
        # loop with nothing to play does not spin forever
        assert list(replay_events(r, [], ReplayOptions(clock=False, loop=True))) == []


def test_clock_cdr_is_the_serialized_message():
    for ns in (0, 1, 999_999_999, 1_000_000_000, 1_234_567_890_123):
        assert clock_cdr(ns) == T.serialize(T.clock_msg(ns))


def test_wall_schedule_rates():
    s = WallSchedule(2.0, bag_origin_ns=10 * MS, wall_origin_ns=1_000 * MS)
    assert s.due_ns(10 * MS) == 1_000 * MS
    assert s.due_ns(110 * MS) == 1_050 * MS  # 100 ms of bag at 2x = 50 ms of wall
    assert s.wait_ns(110 * MS, 1_020 * MS) == 30 * MS
    assert s.wait_ns(110 * MS, 1_060 * MS) == 0 and s.max_lag_ns == 10 * MS
    s.rebase(10 * MS, 5_000 * MS)
    assert s.due_ns(30 * MS) == 5_010 * MS
    s0 = WallSchedule(0.0, 0, 7)
    assert s0.due_ns(10**12) == 7 and s0.wait_ns(10**12, 0) == 0
    with pytest.raises(ReplayError):
        WallSchedule(-1.0, 0, 0)
    for bad in (dict(rate=-1), dict(rate=float("nan")), dict(clock_hz=-1),
                dict(start_s=2, stop_s=1)):
        with pytest.raises(ReplayError):
            ReplayOptions(**bad)


def test_progress_line():
    pr = Progress(1_000 * MS, 3_000 * MS, every_s=0.5)
    pr.t_begin = pr._t_last = 100.0
    assert not pr.due(100.2) and pr.due(100.6)
    line = pr.line(2_000 * MS, 5000, now=101.0)
    assert "1.000 s / 2.000 s" in line and "50.0 %" in line and "5000 msg/s" in line
    line = pr.line(3_000 * MS, 6000, loop=2, now=102.0)
    assert "100.0 %" in line and "1000 msg/s" in line and "[loop 2]" in line
    assert pr.mean_rate(6000, now=102.0) == pytest.approx(3000.0)


def test_playback_refuses_missing_and_truncated_bags_before_ros(recording, tmp_path, capsys):
    import subprocess
    import sys

    from ieds_tools.replay_node import run_replay

    with pytest.raises(BagError, match="does not exist"):
        run_replay(tmp_path / "nope")
    cut = _cut_copy(recording[0], tmp_path / "cut", lambda n: 20000)
    with pytest.raises(BagTruncatedError, match=r"recover=True"):     # the Python API's words
        run_replay(cut)
    assert cli_main(["replay", str(cut)]) == 1
    err = capsys.readouterr().err                                       # the command line's
    assert "ieds replay: error:" in err and "--recover" in err and "recover=True" not in err
    with pytest.raises(MissingTopicError, match="/not/there"):
        run_replay(recording[0], ReplayOptions(topics=("/not/there",)))
    # the playback modules import rclpy only when playing
    code = ("import sys, ieds_tools.replay_node, ieds_tools.commands.replay, "
            "ieds_tools.replay; sys.exit('rclpy' in sys.modules)")
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0
