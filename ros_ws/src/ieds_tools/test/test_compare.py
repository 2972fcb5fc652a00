"""The Section 4.2 comparison: self-compare is exact, a perturbed copy gives the known errors,
alignment recovers the delay, offset removal removes the offset; the 4.1 metrics of a bag match
their formulas; the ``ieds compare`` command's table, JSON and plots."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from ieds_tools.bags import topics as T
from ieds_tools.bags.compare import (
    PAPER_SECTION_4_2,
    SIGNALS,
    CompareOptions,
    command_start,
    compare_bags,
)
from ieds_tools.bags.signals import R_TYRE_M, Series
from ieds_tools.bags.writer import BagWriter
from ieds_tools.benchmarks.compare import write_synthetic_bag
from ieds_tools.cli import main as cli_main
from ieds_tools.errors import BagError

DT = 1e-3
N = 4000
T_CMD = 0.5
IG = 8.5
R_TYRE = R_TYRE_M  # the paper set's rolling radius (the tools' default)
F_E = 200.0  # electrical frequency in the batch window [Hz]


def omega_m(t):
    s = np.clip(t - T_CMD, 0, None)
    rise = np.where(t >= T_CMD, 300.0 * (1 - np.exp(-s / 0.3)), 0.0)
    return rise + 2.0 * np.sin(2 * np.pi * 50 * t)


def torque(t):
    s = np.clip(t - T_CMD, 0, None)
    osc = np.where(t >= T_CMD, 30.0 * np.exp(-s / 0.6) * np.sin(2 * np.pi * 11.28 * s), 0.0)
    return 340.0 * (t >= T_CMD) + osc + 5.0 * np.sin(2 * np.pi * 100 * t)


def speed_ref(t, ramp=False):
    if ramp:
        return np.clip(t - T_CMD, 0, None) * 1000.0
    return np.where(t >= T_CMD, 300.0, 0.0)


def write_bag(path, t_phys, stamps_s, *, w_noise=None, t_noise=None, t_offset=0.0, ramp=False,
              batches=True, reference=True):
    """A bag with joint_states, speed_reference, harmonic_current and (in 1.9..2.6 s) the
    batches; the physics is evaluated at ``t_phys``, stamped at ``stamps_s``."""
    w_m = omega_m(t_phys) + (0 if w_noise is None else w_noise)
    tq = torque(t_phys) + t_offset + (0 if t_noise is None else t_noise)
    w_v = (omega_m(t_phys) - 2.0 * np.sin(2 * np.pi * 50 * t_phys)) / IG
    ref = speed_ref(t_phys, ramp)
    topics = [T.JOINT_STATES, T.HARMONIC_CURRENT, T.CURRENT_ABC_BATCH, T.TORQUE_BATCH]
    if reference:
        topics.append(T.SPEED_REFERENCE)
    sub = np.arange(20) * 50e-6
    with BagWriter(path, topics) as w:
        for k in range(t_phys.size):
            st = int(round(stamps_s[k] * 1e9))
            vel = [w_m[k], 0, 0, 0, 0, w_v[k], w_v[k]]
            eff = [tq[k] / IG, 0, 0, 0, 0, tq[k], 0]
            js = T.joint_state_msg(st, T.JOINT_NAMES, np.zeros(7), vel, eff)
            w.write(T.JOINT_STATES, st, js)
            if reference:
                w.write(T.SPEED_REFERENCE, st, T.vector3_stamped(st, ref[k], 40.0))
            w.write(T.HARMONIC_CURRENT, st, T.joint_state_msg(
                st, T.HARMONIC_NAMES, [0, 0, 0, 0], [2 * np.pi * F_E]))
            if batches and 1.9 <= t_phys[k] <= 2.6:
                ts = t_phys[k] + sub
                th = 2 * np.pi * F_E * ts
                ia = 100 * (np.sin(th) + 0.0828 * np.sin(5 * th) + 0.0168 * np.sin(7 * th))
                half = 380.0 + 5.9 * np.sin(2 * np.pi * 100 * ts) + t_offset
                wm = 314.0 + 0.15 * np.sin(2 * np.pi * 100 * ts)
                w.write(T.CURRENT_ABC_BATCH, st, T.batch_msg(
                    st, 50_000, T.ABC_BATCH_NAMES, ia, np.zeros(20), np.zeros(20)))
                w.write(T.TORQUE_BATCH, st, T.batch_msg(
                    st, 50_000, T.TORQUE_BATCH_NAMES, half / IG, wm, half))


@pytest.fixture(scope="module")
def bags(tmp_path_factory):
    d = tmp_path_factory.mktemp("cmp")
    t = np.arange(N) * DT
    rng = np.random.default_rng(42)
    delay = 0.2503
    w_noise = rng.normal(0, 0.05, N)  # rad/s
    t_noise = rng.normal(0, 1.5, N)  # N*m
    write_bag(d / "a", t, t)
    write_bag(d / "b", t, t + delay, w_noise=w_noise, t_noise=t_noise, t_offset=12.0)
    return {"a": d / "a", "b": d / "b", "delay": delay, "w_noise": w_noise,
            "t_noise": t_noise, "t": t, "dir": d}


def _expected(ref, err):
    """Independent formulas for the four metrics."""
    ss_tot = float(np.sum((ref - ref.mean()) ** 2))
    return {
        "mae": float(np.mean(np.abs(err))),
        "rmse": math.sqrt(float(np.mean(err**2))),
        "max_error": float(np.max(np.abs(err))),
        "r2": 1.0 - float(np.sum(err**2)) / ss_tot,
    }


def test_self_compare_is_exact(bags):
    res, _, _ = compare_bags(bags["a"], bags["a"], CompareOptions(remove_offset=("torque",)))
    for name in SIGNALS:
        s = res.signals[name]
        assert (s["mae"], s["rmse"], s["max_error"], s["r2"]) == (0.0, 0.0, 0.0, 1.0), name
    assert res.align["delay_s"] == 0.0
    assert res.offsets["half_shaft_torque"]["offset"] == 0.0
    assert res.n_points == N


def test_perturbed_copy_gives_the_known_errors(bags):
    res, _, _ = compare_bags(bags["a"], bags["b"], CompareOptions(remove_offset=("torque",)))
    assert res.align["delay_s"] == pytest.approx(bags["delay"], abs=1e-9)
    assert res.n_points == N
    t = bags["t"]
    # offset: the mean of (offset + noise) over the standstill before the command, 0 .. t_cmd -
    # 10 ms, where t_cmd is where the step 0 -> 300 crosses 1 % of its range: 0.499 + 0.01 ms
    off = res.offsets["half_shaft_torque"]
    assert off["why"] == "standstill before the command"
    assert res.align["t_start_a"] == pytest.approx(0.499 + 0.01 * DT, abs=1e-12)
    assert off["window"] == pytest.approx([0.0, 0.499 + 0.01 * DT - 0.01], abs=1e-12)
    win = t <= off["window"][1]
    assert off["offset"] == pytest.approx(12.0 + bags["t_noise"][win].mean(), abs=1e-9)
    assert off["offset"] == pytest.approx(12.0, abs=0.5)
    rpm = 60 / (2 * np.pi)
    exp = {
        "motor_speed": _expected(omega_m(t) * rpm, bags["w_noise"] * rpm),
        "half_shaft_torque": _expected(torque(t), bags["t_noise"] - bags["t_noise"][win].mean()),
    }
    for name, e in exp.items():
        for key, val in e.items():
            assert res.signals[name][key] == pytest.approx(val, rel=1e-9, abs=1e-12), (name, key)
    for name in ("vehicle_speed", "acceleration"):  # noiseless in B: only alignment matters
        assert res.signals[name]["max_error"] < 1e-9
        assert res.signals[name]["r2"] == pytest.approx(1.0)


def test_without_offset_removal_the_offset_shows(bags):
    res, _, _ = compare_bags(bags["a"], bags["b"], CompareOptions(), metrics=False)
    tq = res.signals["half_shaft_torque"]
    assert res.offsets == {}
    assert tq["mean_error"] == pytest.approx(12.0 + bags["t_noise"].mean(), abs=1e-9)
    assert tq["mae"] > 11.0


def test_without_alignment_the_delay_ruins_the_agreement(bags):
    res, _, _ = compare_bags(bags["a"], bags["b"], CompareOptions(align="none"), metrics=False)
    assert res.align["delay_s"] == 0.0
    assert res.signals["motor_speed"]["r2"] < 0.9
    assert res.n_points < N  # B starts 0.25 s later: only the overlap is compared


def test_alignment_on_a_different_time_grid_with_a_ramp_command(tmp_path):
    t = np.arange(N) * DT
    write_bag(tmp_path / "a", t, t, ramp=True, batches=False)
    tb = np.arange(N) * DT + 0.00037  # B samples on its own grid
    write_bag(tmp_path / "b", tb - 0.1, tb, ramp=True, batches=False)  # physics 0.1 s behind
    res, _, _ = compare_bags(tmp_path / "a", tmp_path / "b", metrics=False)
    assert res.align["delay_s"] == pytest.approx(0.1, abs=1e-6)
    for name in ("vehicle_speed", "motor_speed", "acceleration"):
        assert res.signals[name]["r2"] > 0.9999, name
    # linear interpolation onto A's times: at the kink where the speed starts to rise (slope
    # 0 -> 1000 rad/s^2) the error is 1000 * 0.37 ms * 0.63 ms / 1 ms = 0.233 rad/s, plus at most
    # h^2/8 * w^2 * 2 rad/s = 0.025 rad/s from the 50 Hz ripple
    ms = res.signals["motor_speed"]
    assert 0.2 * 60 / (2 * np.pi) < ms["max_error"] < 0.26 * 60 / (2 * np.pi)
    assert ms["rmse"] < 0.025 * 60 / (2 * np.pi)
    # the torque steps by 340 N*m at the command: the one sample interpolated across the step on
    # a grid 0.37 ms away carries up to 340 * 0.37 = 126 N*m; everything else agrees closely
    tq = res.signals["half_shaft_torque"]
    assert tq["max_error"] == pytest.approx(340 * 0.37, rel=0.05)
    assert tq["r2"] > 0.999 and tq["mae"] < 0.2


def test_command_start_definition():
    t = np.arange(10) * 0.1
    s = Series(t, np.array([5.0, 5, 5, 5, 6, 8, 10, 10, 10, 10]), "rad/s", "ref")
    tc, thr = command_start(s)  # threshold 1 % of the range (5) = 0.05: crossed between 3 and 4
    assert thr == pytest.approx(0.05)
    assert tc == pytest.approx(0.3 + 0.1 * 0.05, abs=1e-12)
    assert command_start(s, threshold=2.0)[0] == pytest.approx(0.45)
    with pytest.raises(BagError, match="never changes"):
        command_start(Series(t, np.ones(10), "rad/s", "ref"))


def test_section41_metrics_match_their_formulas(bags):
    res, _, _ = compare_bags(bags["a"], bags["b"], CompareOptions(remove_offset=("torque",)))
    ma, mb = res.metrics["a"], res.metrics["b"]
    assert ma["window"] == [2.0, 2.5]
    assert ma["half_shaft_torque"]["source"] == T.TORQUE_BATCH
    fa, fb = ma["half_shaft_torque"], mb["half_shaft_torque"]
    assert fa["fluctuation_pct"] == pytest.approx(100 * 11.8 / 380.0, rel=1e-9)
    assert fb["fluctuation_pct"] == pytest.approx(100 * 11.8 / 392.0, rel=1e-9)  # B: offset 12
    # motor speed: the loop-rate joint states (as ieds_controller.paper_results defines it)
    tw = bags["t"][(bags["t"] >= 2.0 - 1e-9) & (bags["t"] <= 2.5 + 1e-9)]
    w = omega_m(tw)
    assert ma["motor_speed"]["source"] == T.JOINT_STATES
    assert ma["motor_speed"]["fluctuation_pct"] == pytest.approx(100 * np.ptp(w) / w.mean(),
                                                                 rel=1e-6)
    for m in (ma, mb):  # B's window is found through the alignment (its stamps are 0.25 s later)
        thd = m["thd_ia"]
        assert thd["f1_source"] == "omega_e" and thd["f1_hz"] == pytest.approx(F_E)
        assert thd["periods"] == 10 and thd["window"] == [2.0, 2.05]
        assert thd["thd_pct"] == pytest.approx(math.hypot(8.28, 1.68), rel=1e-6)
        assert thd["h5_pct"] == pytest.approx(8.28, rel=1e-6)
        assert thd["h7_pct"] == pytest.approx(1.68, rel=1e-6)


def test_missing_reference_needs_align_none(bags, tmp_path):
    t = np.arange(1000) * DT
    write_bag(tmp_path / "noref", t, t, reference=False, batches=False)
    with pytest.raises(BagError, match="--align none"):
        compare_bags(bags["a"], tmp_path / "noref", metrics=False)
    res, _, _ = compare_bags(tmp_path / "noref", tmp_path / "noref",
                             CompareOptions(align="none"), metrics=False)
    assert res.signals["motor_speed"]["r2"] == 1.0


def test_cli_table_json_and_plots(bags, tmp_path, capsys):
    out = tmp_path / "out"
    rc = cli_main(["compare", str(bags["a"]), str(bags["b"]), "--remove-offset", "torque",
                   "--out", str(out)])
    assert rc == 0
    table = capsys.readouterr().out
    for name in SIGNALS:
        assert name in table
        for v in PAPER_SECTION_4_2[name].values():
            assert f"{v:.4f}" in table
    assert "B delayed by +0.2503 s" in table and "i_a THD" in table
    assert (out / "compare_overlay.png").stat().st_size > 10_000
    assert cli_main(["compare", str(bags["a"]), str(bags["b"]), "--remove-offset", "torque",
                     "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert set(d["signals"]) == set(SIGNALS)
    for name in SIGNALS:
        assert {"mae", "rmse", "max_error", "r2"} <= set(d["signals"][name])
    assert d["align"]["delay_s"] == pytest.approx(0.2503, abs=1e-9)
    assert "thd_pct" in d["metrics"]["a"]["thd_ia"]
    saved = json.loads((out / "compare.json").read_text())
    assert saved["signals"] == d["signals"]
    assert cli_main(["compare", str(bags["a"]), str(bags["b"]), "--remove-offset", "bogus"]) == 1


def test_benchmark_generator_writes_every_contract_topic_and_compares(tmp_path):
    counts = write_synthetic_bag(tmp_path / "a", 2.0, seed=1)
    assert set(counts) == set(T.CONTRACT_TOPICS)
    for name, spec in T.CONTRACT_TOPICS.items():
        if spec.rate == "loop rate":
            assert counts[name] == 2000, name
    assert counts[T.DIAGNOSTICS] == 2 and counts[T.LOAD_TORQUE] >= 1
    write_synthetic_bag(tmp_path / "b", 2.0, delay_s=0.25, torque_offset=5.0,
                        speed_noise_rpm=0.5, torque_noise=2.0, seed=2)
    res, _, _ = compare_bags(tmp_path / "a", tmp_path / "b",
                             CompareOptions(remove_offset=("torque",)))
    assert res.align["delay_s"] == pytest.approx(0.25, abs=1e-9)
    assert res.offsets["half_shaft_torque"]["offset"] == pytest.approx(5.0, abs=0.5)
    assert res.signals["motor_speed"]["rmse"] == pytest.approx(0.5, rel=0.1)
    assert res.metrics["a"]["thd_ia"]["h5_pct"] == pytest.approx(8.28, rel=0.01)


def test_cli_refuses_a_truncated_bag_unless_recover(bags, tmp_path, capsys):
    import shutil

    cut = tmp_path / "b_cut"
    shutil.copytree(bags["b"], cut)
    mcap = cut / "b.mcap"
    (cut / "metadata.yaml").unlink()  # the recorder was killed
    data = mcap.read_bytes()
    mcap.write_bytes(data[: int(len(data) * 0.7)])
    assert cli_main(["compare", str(bags["a"]), str(cut)]) == 1
    err = capsys.readouterr().err
    assert "INCOMPLETE" in err and "--recover" in err
    assert cli_main(["compare", str(bags["a"]), str(cut), "--recover", "--json"]) == 0
    cap = capsys.readouterr()
    d = json.loads(cap.out)
    assert "B recovered" in cap.err and "Readable:" in d["health"]["b"]["lost"]
    assert not d["health"]["b"]["complete"]
    assert d["align"]["delay_s"] == pytest.approx(0.2503, abs=1e-9)
    assert 0 < d["n_points"] < N


def test_v1_and_v2_bags_of_one_run_compare_identically(tmp_path):
    """The same run written in both contracts (v2: one state, one command, 10-period batches;
    v1: the older bags' topics) gives the same Section 4.2 signals and 4.1 metrics, to the
    bit: the readers map both onto one extraction."""
    c2 = write_synthetic_bag(tmp_path / "v2", 2.0, seed=3, speed_noise_rpm=0.5, contract=2)
    c1 = write_synthetic_bag(tmp_path / "v1", 2.0, seed=3, speed_noise_rpm=0.5, contract=1)
    assert T.STATE in c2 and T.JOINT_STATES in c1 and T.JOINT_STATES not in c2
    assert c2[T.CURRENT_ABC_BATCH] == c1[T.CURRENT_ABC_BATCH] // T.BATCH_PERIODS
    res, _, _ = compare_bags(tmp_path / "v2", tmp_path / "v1", CompareOptions())
    assert res.align["delay_s"] == 0.0
    for name, s in res.signals.items():
        assert s["max_error"] == 0.0, name
    assert res.metrics["a"] == res.metrics["b"]
    assert res.metrics["a"]["thd_ia"]["gaps"] == 0
