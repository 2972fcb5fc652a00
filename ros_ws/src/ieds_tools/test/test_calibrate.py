"""``ieds calibrate``: the reference bench bag (metadata stripped) and bags recorded here through
the bench emulator with other deviation sets (among them a rotor-only inertia error with noise and
a fractional latency), the evidence in the parameter file, the manoeuvre suggestion, the
self-test (two short benches); bad input.

Oracles are independent of the fit: the deviations the emulator is told to apply (the reference
bench's :data:`REFERENCE_SCALES` and its configuration file; the options given here) and the
emulator's timing rule -- a feedback frame due ``L`` after its sample and a command applied
``C`` after its reception act on the 1 ms tick grid, so the command-to-plant delay is the
lockstep period plus ``ceil(L / period)`` plus ``ceil(C / period)`` periods.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from ieds_plant.errors import IdentificationError
from ieds_plant.params import load_params
from ieds_tools.benchmarks.calibrate import REFERENCE_BAG, stripped_copy
from ieds_tools.calibrate import (
    LOAD_INERTIA,
    bag_digest,
    calibrate,
    read_evidence,
    write_params_atomic,
)
from ieds_tools.errors import BagError, CalibrationError, MissingTopicError

PERIOD_MS = 1.0
SCENARIO = """\
name: calib_test_step
description: short load reversal for calibration tests (0.7 s, step at 0.2 s)
duration_s: 0.7
road_load: false
initial: {speed_rpm: 3000.0, load_torque_nm: 40.0}
speed_reference:
  - {t_s: 0.0, speed_rpm: 3000.0}
load_torque:
  - {t_s: 0.0, torque_nm: 40.0}
  - {t_s: 0.2, torque_nm: -40.0}
"""


RAMP = """\
name: calib_test_ramp
description: speed ramp 2000 -> 2600 rpm in 0.3 s on the dynamometer bench (0.8 s)
duration_s: 0.8
road_load: false
initial: {speed_rpm: 2000.0, load_torque_nm: 20.0}
speed_reference:
  - {t_s: 0.0, speed_rpm: 2000.0}
  - {t_s: 0.2, speed_rpm: 2000.0}
  - {t_s: 0.5, speed_rpm: 2600.0}
load_torque:
  - {t_s: 0.0, torque_nm: 20.0}
"""
#: The step scenario without its step: steady 3000 rpm, 40 N·m.
STEADY = SCENARIO.replace("calib_test_step", "calib_test_steady").replace(
    "  - {t_s: 0.2, torque_nm: -40.0}\n", "")


def expected_delay_ms(latency_ms: float, jitter_ms: float, command_latency_ms: float) -> float:
    """The emulator's timing rule (module docstring)."""
    fb = math.ceil((latency_ms + jitter_ms) / PERIOD_MS - 1e-9) if latency_ms + jitter_ms else 0
    cmd = math.ceil(command_latency_ms / PERIOD_MS - 1e-9) if command_latency_ms else 0
    return PERIOD_MS * (1 + fb + cmd)


def _files(d: Path) -> set[str]:
    return {p.name for p in d.iterdir()}


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """``ieds calibrate BAG --fit drivetrain.i_m,drivetrain.k_a --json`` on the stripped
    reference bag (the end-to-end CLI run; the must-show object)."""
    from ieds_tools.cli import main

    tmp = tmp_path_factory.mktemp("calib_ref")
    bag = stripped_copy(REFERENCE_BAG, tmp / "bench")
    meta = (bag / "metadata.yaml").read_text()
    assert "ieds.bench.plant" not in meta and "ieds.bench.emulator" not in meta
    out = tmp / "calibrated.yaml"
    return main, bag, out


def test_reference_bag_cli_recovers_the_bench(reference, capsys):
    from ieds_bench_bridge.can.profile import CONFIG_DIR
    from ieds_bench_bridge.emulator import load_emulator_config
    from ieds_tools.commands.bench_emulator import REFERENCE_CONFIG, REFERENCE_SCALES

    main, bag, out = reference
    rc = main(["calibrate", str(bag), "--fit", "drivetrain.i_m,drivetrain.k_a",
               "--out", str(out), "--json"])
    assert rc == 0
    cap = capsys.readouterr()
    d = json.loads(cap.out)                                   # one object, strict JSON
    assert "[calibrate" in cap.err                            # the progress line
    paper = load_params("paper", warn=False).drivetrain
    fitted = d["fitted"]
    # an inertia key fits the rotor and the load side (wheels + vehicle) apart
    assert set(fitted) == {"drivetrain.i_m", LOAD_INERTIA, "drivetrain.k_a"}
    assert d["inertia"] == "rotor-load"
    # within 0.1 % of what the reference bench applied, inside the 95 % interval
    im = fitted["drivetrain.i_m"]
    true_im = paper.i_m * REFERENCE_SCALES["drivetrain.i_m"]
    assert im["nominal"] == paper.i_m
    assert abs(im["value"] / true_im - 1) < 0.001
    assert im["ci95"][0] <= true_im <= im["ci95"][1]
    assert im["identifiable"] is True
    load = fitted[LOAD_INERTIA]
    for key in ("drivetrain.i_w", "drivetrain.i_v"):
        true = getattr(paper, key.split(".")[1]) * REFERENCE_SCALES[key]
        assert abs(load["scaled_keys"][key] / true - 1) < 0.001
    ka = fitted["drivetrain.k_a"]
    true_ka = paper.k_a * REFERENCE_SCALES["drivetrain.k_a"]
    assert abs(ka["value"] / true_ka - 1) < 0.001
    assert ka["ci95"][0] <= true_ka <= ka["ci95"][1]
    assert ka["identifiable"] is True
    # a strong correlation of rotor inertia and stiffness is shown, with what it costs
    names = d["correlation"]["names"]
    r = d["correlation"]["matrix"][names.index("drivetrain.i_m")][names.index("drivetrain.k_a")]
    assert ("were drivetrain.k_a known" in im.get("note", "")) == (abs(r) > 0.95)
    # sensor offset and delay, against the emulator configuration it was recorded with
    cfg = load_emulator_config(CONFIG_DIR / REFERENCE_CONFIG)
    off = d["offsets"]["half_shaft_torque"]
    assert off["value"] == pytest.approx(cfg.bias["dyn_shaft_torque_nm"], abs=0.3)
    assert len(off["ci95"]) == 2
    delay = expected_delay_ms(cfg.latency_s * 1e3, cfg.jitter_s * 1e3,
                              cfg.command_latency_s * 1e3)
    assert delay == 3.0
    assert d["delay_ms"]["value"] == pytest.approx(delay, abs=0.3)
    assert len(d["delay_ms"]["ci95"]) == 2
    for when in ("before", "after"):
        assert set(d[when]) == {"vehicle_speed", "motor_speed", "acceleration",
                                "half_shaft_torque"}
        for m in d[when].values():
            assert set(m) == {"mae", "rmse", "max_error", "r2"}
    assert d["after"]["motor_speed"]["r2"] >= 0.999
    assert d["after"]["half_shaft_torque"]["r2"] >= 0.999
    assert d["before"]["motor_speed"]["r2"] < 0.9           # there was something to remove
    # the file: base + only the fitted values, loads as a parameter set
    assert d["out"] == str(out)
    text = out.read_text()
    assert text.startswith("# calibrated by ieds calibrate") and str(bag) in text
    p = load_params(out)
    assert p.drivetrain.k_a == pytest.approx(ka["value"])
    assert p.drivetrain.i_v == pytest.approx(load["scaled_keys"]["drivetrain.i_v"])
    assert p.drivetrain.k_w == paper.k_w                      # not fitted: the base's
    # ... and its evidence: the bag's hash (of the data, not of the stripped metadata), the
    # intervals and verdicts as the JSON reported them
    ev = read_evidence(out)
    import hashlib

    mcap = next(bag.glob("*.mcap"))
    assert ev["bags"][0]["sha256"] == hashlib.sha256(mcap.read_bytes()).hexdigest()
    assert ev["bags"][0]["sha256"] == bag_digest(REFERENCE_BAG)["sha256"]
    assert d["bag_sha256"][str(bag)] == ev["bags"][0]["sha256"]
    for key, e in fitted.items():
        assert ev["fitted"][key]["ci95"] == pytest.approx(e["ci95"], rel=1e-6)
        assert ev["fitted"][key]["identifiable"] == e["identifiable"]
    assert ev["identifiable"] is d["identifiable"]
    assert ev["delay_ms"]["value"] == pytest.approx(d["delay_ms"]["value"], rel=1e-6)
    assert set(ev["misfit"]) == set(d["misfit"])


def _record(tmp: Path, name: str, *opts: str) -> Path:
    from ieds_tools.cli import main

    scen = tmp / "calib_test_step.yaml"
    if not scen.exists():
        scen.write_text(SCENARIO)
    out = tmp / name
    assert main(["bench-emulator", "--reference-bag", str(out), "--scenario", str(scen),
                 "--noise", "dyn_shaft_torque_nm=1.0", "--noise", "motor_speed_radps=0.02",
                 "--seed", "11", *opts]) == 0
    return out


def test_generated_bag_stiffness_damping_offset_latency(tmp_path):
    bag = _record(tmp_path, "set_a", "--scale", "drivetrain.k_a=0.9", "--scale",
                  "drivetrain.c_a=1.5", "--bias", "dyn_shaft_torque_nm=-3", "--latency-ms", "1.5")
    paper = load_params("paper", warn=False).drivetrain
    cal = calibrate([bag], fit=["drivetrain.k_a", "drivetrain.c_a"],
                    out=str(tmp_path / "a.yaml"))
    d = cal.as_dict()
    ka, ca = d["fitted"]["drivetrain.k_a"], d["fitted"]["drivetrain.c_a"]
    assert abs(ka["value"] / (0.9 * paper.k_a) - 1) < 0.01
    assert ka["ci95"][0] <= 0.9 * paper.k_a <= ka["ci95"][1]
    assert abs(ca["value"] / (1.5 * paper.c_a) - 1) < 0.05
    assert ka["identifiable"] and ca["identifiable"]
    assert d["offsets"]["half_shaft_torque"]["value"] == pytest.approx(-3.0, abs=0.3)
    assert d["delay_ms"]["value"] == pytest.approx(expected_delay_ms(1.5, 0, 0), abs=0.3)
    assert d["after"]["half_shaft_torque"]["r2"] >= 0.999
    assert cal.recordings[0].dyno_bench            # from the metadata the emulator wrote


def test_generated_bag_unexcited_parameter_is_not_identifiable(tmp_path):
    # the dynamometer bench has no road load: the aerodynamic drag does nothing in this run
    bag = _record(tmp_path, "set_b", "--scale", "drivetrain.k_a=1.05", "--scale",
                  "vehicle.drag_cd=1.3", "--bias", "dyn_shaft_torque_nm=2")
    paper = load_params("paper", warn=False)
    cal = calibrate([bag], fit=["drivetrain.k_a", "vehicle.drag_cd"],
                    out=str(tmp_path / "b.yaml"))
    d = cal.as_dict()
    cd = d["fitted"]["vehicle.drag_cd"]
    assert cd["identifiable"] is False
    assert "flat direction" in cd["reason"]
    ka = d["fitted"]["drivetrain.k_a"]
    assert ka["identifiable"] is True
    assert abs(ka["value"] / (1.05 * paper.drivetrain.k_a) - 1) < 0.01
    assert d["offsets"]["half_shaft_torque"]["value"] == pytest.approx(2.0, abs=0.3)
    assert d["delay_ms"]["value"] == pytest.approx(expected_delay_ms(0, 0, 0), abs=0.3)
    assert d["identifiable"] is False


ROTOR_ONLY_TRUTH = {"drivetrain.i_m": 1.06, "drivetrain.k_a": 0.91}


@pytest.fixture(scope="module")
def rotor_only_bag(tmp_path_factory):
    """A bench whose rotor inertia alone is off (+6 %), the half-shaft 9 % softer, a -3 N·m
    torque-sensor bias, noise on torque and speed and a 1.5 ms feedback latency (between two
    ticks), the deviations stripped from the metadata."""
    from ieds_tools.calibrate import strip_deviations

    tmp = tmp_path_factory.mktemp("calib_rotor")
    bag = strip_deviations(_record(tmp, "rotor", "--scale", "drivetrain.i_m=1.06",
                                   "--scale", "drivetrain.k_a=0.91", "--bias",
                                   "dyn_shaft_torque_nm=-3", "--latency-ms", "1.5"))
    assert "ieds.bench.plant" not in (bag / "metadata.yaml").read_text()
    paper = load_params("paper", warn=False).drivetrain
    return bag, {k: f * getattr(paper, k.split(".")[1]) for k, f in ROTOR_ONLY_TRUTH.items()}


def test_rotor_only_inertia_error_with_noise_and_a_fractional_latency(rotor_only_bag):
    """The default fit (rotor and load side apart) is within 1 % with the truth inside its
    interval."""
    bag, truth = rotor_only_bag
    d = calibrate([bag], fit=["drivetrain.i_m", "drivetrain.k_a"]).as_dict()
    for key, true in truth.items():
        e = d["fitted"][key]
        assert abs(e["value"] / true - 1) < 0.01, (key, e)
        assert e["ci95"][0] <= true <= e["ci95"][1], (key, e)
    assert d["fitted"][LOAD_INERTIA]["scale"]["value"] == pytest.approx(1.0, abs=0.01)
    assert d["offsets"]["half_shaft_torque"]["value"] == pytest.approx(-3.0, abs=0.3)
    assert d["delay_ms"]["value"] == pytest.approx(expected_delay_ms(1.5, 0, 0), abs=0.3)
    for name, m in d["misfit"].items():          # nothing systematic left beside the noise
        assert m["systematic"] <= max(0.5 * m["noise"], 1e-3), (name, m)


def test_one_common_inertia_scale_on_that_bench_claims_no_tight_interval(rotor_only_bag):
    """One common scale on rotor, wheels and vehicle cannot be right on that bench: the
    estimate slides along the inertia-stiffness correlation, and the report must then say
    so instead of a tight interval beside the truth."""
    bag, truth = rotor_only_bag
    tied = calibrate([bag], fit=["drivetrain.i_m", "drivetrain.k_a"], inertia="scale",
                     suggest=False).as_dict()
    for key, true in truth.items():
        e = tied["fitted"][key]
        assert (e["ci95"][0] <= true <= e["ci95"][1]) or (
            not e["identifiable"] and "not separately identifiable from this bag" in e["reason"]
            and "add a bag of another manoeuvre" in e["reason"]), (key, e)
    assert tied["misfit"]["motor_speed"]["systematic"] > tied["misfit"]["motor_speed"]["noise"]


def test_suggestion_ranks_a_manoeuvre_that_separates_the_parameters(tmp_path):
    """--suggest: a bag of a speed ramp (inertia times acceleration) on the same bench would
    separate the rotor inertia from the stiffness better than another steady run."""
    bag = _record(tmp_path, "sugg", "--scale", "drivetrain.k_a=0.95")
    ramp = tmp_path / "ramp.yaml"
    ramp.write_text(RAMP)
    steady = tmp_path / "steady.yaml"
    steady.write_text(STEADY)
    cal = calibrate([bag], fit=["drivetrain.i_m", "drivetrain.k_a"],
                    suggest=[str(ramp), str(steady)])
    rows = cal.as_dict()["suggestion"]
    assert [r["scenario"] for r in rows] == ["calib_test_ramp", "calib_test_steady"]
    ramp_row, steady_row = rows
    now = ramp_row["max_abs_correlation"][0]
    assert ramp_row["max_abs_correlation"][1] < now
    assert steady_row["max_abs_correlation"][1] == pytest.approx(now, abs=0.05)
    assert ramp_row["ci95_ratio"]["drivetrain.i_m"] < steady_row["ci95_ratio"]["drivetrain.i_m"]
    assert all(0 < v <= 1 + 1e-9 for v in ramp_row["ci95_ratio"].values())


def test_self_test_two_short_benches(tmp_path, capsys):
    """``ieds calibrate --self-test 2``: two emulated benches with drawn deviations, calibrated;
    the table, the JSON study, the error-against-interval plot."""
    from ieds_tools.calibrate_selftest import DeviationRanges, draw_benches
    from ieds_tools.cli import main

    scen = tmp_path / "calib_test_step.yaml"
    scen.write_text(SCENARIO)
    report = tmp_path / "study"
    rc = main(["calibrate", "--self-test", "2", "--seed", "31", "--scenario", str(scen),
               "--report", str(report), "--json"])
    assert rc == 0
    cap = capsys.readouterr()
    d = json.loads(cap.out)
    assert "bench 2/2" in cap.err and "ETA" in cap.err
    assert d["benches"] == 2 and len(d["rows"]) == 2 and not d["failed"]
    draws = draw_benches(2, 31)
    r = DeviationRanges()
    paper = load_params("paper", warn=False).drivetrain
    for row, draw in zip(d["rows"], draws):
        assert row["draw"]["scales"] == draw.scales            # what the emulator was told
        assert all(abs(v - 1) <= r.inertia_pct / 100 for k, v in draw.scales.items()
                   if k != "drivetrain.k_a")
        assert 0 <= draw.latency_ms <= 3 and 0 <= draw.drop_rate <= 0.01
        im = row["params"]["drivetrain.i_m"]
        assert im["truth"] == pytest.approx(paper.i_m * draw.scales["drivetrain.i_m"])
        assert im["error_pct"] == pytest.approx(100 * (im["value"] / im["truth"] - 1))
        assert im["covered"] == (im["ci95"][0] <= im["truth"] <= im["ci95"][1])
        assert abs(im["error_pct"]) < 3 and abs(row["params"]["drivetrain.k_a"]["error_pct"]) < 3
    hits = [row["params"][k]["covered"] for row in d["rows"]
            for k in ("drivetrain.i_m", "drivetrain.k_a")]
    assert d["calibrate_coverage_95"] == pytest.approx(sum(hits) / 4)
    errs = [abs(row["params"][k]["error_pct"]) for row in d["rows"]
            for k in ("drivetrain.i_m", "drivetrain.k_a")]
    assert d["calibrate_error_pct_max"] == pytest.approx(max(errs))
    s = d["summary"]["drivetrain.k_a"]
    assert set(s) >= {"bias_pct", "rms_pct", "median_abs_pct", "max_abs_pct", "coverage"}
    assert (report / "error_vs_interval.png").stat().st_size > 10_000
    assert "coverage" in (report / "self_test.txt").read_text()


def test_self_test_bad_input():
    from ieds_tools.calibrate_selftest import DeviationRanges, draw_benches
    from ieds_tools.cli import main

    with pytest.raises(CalibrationError, match=">= 1"):
        draw_benches(0, 1)
    with pytest.raises(CalibrationError, match="latency_ms"):
        DeviationRanges(latency_ms=(3.0, 1.0))
    assert main(["calibrate", "--self-test", "2", "some_bag"]) != 0
    assert main(["calibrate"]) != 0


# ---- bad input: a clear error naming the cause, no file left behind --------------------------


@pytest.fixture(scope="module")
def small_bag(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("calib_small")
    return tmp, _record(tmp, "small", "--duration", "0.2")


def test_bag_without_the_commands(tmp_path, small_bag):
    from ieds_bench_bridge.emulator import run_closed_loop
    from ieds_tools.bags import topics as T

    tmp, _ = small_bag
    bag = tmp_path / "no_cmd"      # a bench recording without /ieds/command/motor_torque
    from ieds_tools.bags.reference import ReferenceBagWriter

    def recorder(scenario, mode, emulator):
        return ReferenceBagWriter(bag, scenario, mode, emulator, None,
                                  [T.JOINT_STATES, T.SPEED_REFERENCE])

    run_closed_loop(str(tmp / "calib_test_step.yaml"), "none", duration_s=0.2,
                    recorder=recorder)
    out = tmp_path / "x.yaml"
    with pytest.raises(MissingTopicError, match="/ieds/command/motor_torque"):
        calibrate([bag], fit=["drivetrain.k_a"], out=str(out))
    assert not out.exists() and _files(tmp_path) == {"no_cmd"}


def test_cut_bag_is_refused(tmp_path, small_bag):
    import shutil

    _, bag = small_bag
    cut = tmp_path / "cut"
    shutil.copytree(bag, cut)
    mcap = next(cut.glob("*.mcap"))
    data = mcap.read_bytes()
    mcap.write_bytes(data[: len(data) // 2])
    (cut / "metadata.yaml").unlink()
    out = tmp_path / "x.yaml"
    with pytest.raises(BagError, match="cut"):
        calibrate([cut], fit=["drivetrain.k_a"], out=str(out))
    assert not out.exists()


@pytest.mark.parametrize("key, words", [("drivetrain.k_q", "unknown parameter 'drivetrain.k_q'"),
                                        ("stage1.z_p", "'stage1.z_p' cannot be fitted"),
                                        ("solver.dt_s", "'solver.dt_s' cannot be fitted")])
def test_bad_keys(tmp_path, small_bag, key, words):
    _, bag = small_bag
    out = tmp_path / "x.yaml"
    with pytest.raises(IdentificationError, match=words):
        calibrate([bag], fit=[key], out=str(out))
    assert not out.exists() and not list(tmp_path.iterdir())


def test_cli_error_is_one_line_and_no_file(tmp_path, small_bag, capsys):
    from ieds_tools.cli import main

    _, bag = small_bag
    out = tmp_path / "x.yaml"
    rc = main(["calibrate", str(bag), "--fit", "drivetrain.nope", "--out", str(out)])
    assert rc != 0
    err = capsys.readouterr().err
    assert "drivetrain.nope" in err and "Traceback" not in err
    assert not out.exists()


def test_atomic_write_leaves_nothing_on_error(tmp_path):
    out = tmp_path / "p.yaml"
    with pytest.raises(CalibrationError, match="do not load"):
        write_params_atomic(out, {"base": "paper", "drivetrain": {"k_a": -5.0}}, "header")
    assert not list(tmp_path.iterdir())
    out.write_text("base: paper\n")                       # an existing file stays as it was
    with pytest.raises(CalibrationError):
        write_params_atomic(out, {"base": "nope"}, "header")
    assert out.read_text() == "base: paper\n" and _files(tmp_path) == {"p.yaml"}
    write_params_atomic(out, {"base": "paper", "name": "p", "drivetrain": {"k_a": 8000.0}}, "h")
    assert load_params(out).drivetrain.k_a == 8000.0
    with pytest.raises(CalibrationError, match="ends in .yaml"):
        write_params_atomic(tmp_path / "p.txt", {"base": "paper"}, "h")
    assert np.isfinite(load_params(out).drivetrain.i_m)


def test_multi_start_mapper_runs_on_a_local_dask_cluster():
    """--workers: the starts go through a real LocalCluster (127.0.0.1) and come back in order."""
    import argparse
    import operator

    from ieds_tools.commands.calibrate import _mapper

    with _mapper(argparse.Namespace(workers=1, scheduler=None)) as mapper:
        assert mapper is not map
        assert list(mapper(operator.neg, [1, 2, 3])) == [-1, -2, -3]
    with _mapper(argparse.Namespace(workers=None, scheduler=None)) as mapper:
        assert mapper is map


def _as_v2(src: Path, dst: Path) -> None:
    """The v1 bag ``src`` rewritten in contract v2 (what the bridge publishes now): one state
    per joint_states stamp from the four v1 state topics, one command from the three command
    topics, the other topics as they are. Only the shared extraction reads it back."""
    from ieds_tools.bags import topics as T
    from ieds_tools.bags.reader import BagReader
    from ieds_tools.bags.signals import read_topics
    from ieds_tools.bags.writer import BagWriter

    state_cols = {T.JOINT_STATES: [(f"{f}{j}", f, j) for f in ("position", "velocity", "effort")
                                   for j in range(7)],
                  T.CURRENT_DQ: [(f"v{i}", "vector", i) for i in range(3)],
                  T.CURRENT_ABC: [(f"v{i}", "vector", i) for i in range(3)],
                  T.HARMONIC_CURRENT: [(f"h{i}", "position", i) for i in range(4)]
                  + [("we", "velocity", 0)]}
    cmd_cols = {T.MOTOR_TORQUE: [("tref", "torque", 2)] + [(f"f{i}", "force", i)
                                                            for i in range(3)],
                T.HARMONIC_VOLTAGE: [(f"u{i}", "position", i) for i in range(4)],
                T.SPEED_REFERENCE: [("ref", "vector", 0), ("load", "vector", 1)]}
    with BagReader(src) as r:
        data = read_topics(r, {**state_cols, **cmd_cols})
        others = [(m.topic, m.log_ns, bytes(m.data))
                  for m in r.messages([t for t in r.topics if t not in data])]
        custom = dict(r.custom_data)

    def on(stamps: np.ndarray, topic: str, col: str) -> np.ndarray:
        if topic not in data:                 # not recorded: a channel the reader never uses
            return np.zeros(stamps.size)
        st, cols = data[topic]
        idx = np.searchsorted(st, stamps)
        assert np.array_equal(st[np.minimum(idx, st.size - 1)], stamps), topic
        return cols[col][idx]

    st = data[T.JOINT_STATES][0]
    js = data[T.JOINT_STATES][1]
    pos = np.column_stack([js[f"position{j}"] for j in range(7)]
                          + [on(st, T.CURRENT_DQ, f"v{i}") for i in range(3)]
                          + [on(st, T.CURRENT_ABC, f"v{i}") for i in range(3)]
                          + [on(st, T.HARMONIC_CURRENT, f"h{i}") for i in range(4)]
                          + [on(st, T.HARMONIC_CURRENT, "we")])
    nan = np.full((st.size, 11), np.nan)
    vel = np.column_stack([np.column_stack([js[f"velocity{j}"] for j in range(7)]), nan])
    eff = np.column_stack([np.column_stack([js[f"effort{j}"] for j in range(7)]), nan])
    cs = data[T.MOTOR_TORQUE][0]
    cmd = np.column_stack([on(cs, T.MOTOR_TORQUE, "tref")]
                          + [on(cs, T.MOTOR_TORQUE, f"f{i}") for i in range(3)]
                          + [on(cs, T.HARMONIC_VOLTAGE, f"u{i}") for i in range(4)]
                          + [on(cs, T.SPEED_REFERENCE, "ref"), on(cs, T.SPEED_REFERENCE, "load")])
    topics = [T.STATE, T.COMMAND] + sorted({t for t, _, _ in others})
    rows = [(T.STATE, int(s), bytes(b)) for s, b in zip(
        st, T.state_layout().encode(st.size, stamp_ns=st, position=pos, velocity=vel,
                                    effort=eff))]
    rows += [(T.COMMAND, int(s), bytes(b)) for s, b in zip(
        cs, T.command_layout().encode(cs.size, stamp_ns=cs, position=cmd))]
    rows += others
    with BagWriter(dst, topics, custom_data=custom) as w:
        w.write_many_raw(sorted(rows, key=lambda x: x[1]))


def test_v2_bag_reads_as_its_v1_original(tmp_path, small_bag):
    """calibrate's extraction (ieds_tools.bags.signals) takes a v2 bag: the recording of a v2
    copy of a bench bag equals the v1 original's, command by command, sample by sample."""
    from ieds_tools.bags.reader import BagReader
    from ieds_tools.calibrate import read_recording

    _, bag = small_bag
    v2 = tmp_path / "small_v2"
    _as_v2(bag, v2)
    with BagReader(v2) as r:
        assert r.contract_version == 2 and "/ieds/drivetrain/joint_states" not in r.topics
    params = load_params("paper", warn=False)
    a, b = read_recording(bag, params), read_recording(v2, params)
    np.testing.assert_array_equal(a.t_s, b.t_s)
    np.testing.assert_array_equal(a.inputs.torque_ref_nm, b.inputs.torque_ref_nm)
    np.testing.assert_array_equal(a.inputs.load_torque_nm, b.inputs.load_torque_nm)
    # the v1 original has no harmonic voltages (None: zero); a v2 command always carries them
    hv_a = np.zeros((a.t_s.size, 4)) if a.inputs.harmonic_v is None else a.inputs.harmonic_v
    np.testing.assert_array_equal(hv_a, b.inputs.harmonic_v)
    assert a.source == b.source and a.dyno_bench == b.dyno_bench
    for name, v in a.measurements.values.items():
        np.testing.assert_array_equal(v, b.measurements.values[name], err_msg=name)
