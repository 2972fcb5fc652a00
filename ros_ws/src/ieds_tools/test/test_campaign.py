"""Campaigns without ROS: the file's checks (clear errors before anything runs), the packaged
paper campaign, verdicts on synthetic bags (metric limits, signal windows, a reference bag),
the JUnit XML read back by junitparser, the report, resume keys, the domain pool and the
live view's layout and schemas."""
from __future__ import annotations

import json
import textwrap

import numpy as np
import pytest
from junitparser import Error, Failure, JUnitXml, Skipped

from ieds_controller.paper_results import PAPER_SECTION_4_1
from ieds_tools.bags import topics as T
from ieds_tools.bags.reader import BagReader
from ieds_tools.benchmarks.compare import write_synthetic_bag
from ieds_tools.campaign import (
    ERROR,
    FAILED,
    INCONCLUSIVE,
    PASSED,
    CampaignResult,
    CaseResult,
    DomainPool,
    load_campaign,
)
from ieds_tools.campaign.evaluate import RunInfo, evaluate_case
from ieds_tools.campaign.report import write_junit, write_markdown
from ieds_tools.campaign.runner import case_key, plan
from ieds_tools.errors import CampaignError

STEADY = "steady_3000rpm_40Nm"


@pytest.fixture(scope="module")
def bags(tmp_path_factory):
    """A synthetic 2.6 s run and a 'bench' copy of it: 10 ms later, +5 N·m torque offset."""
    d = tmp_path_factory.mktemp("campaign_bags")
    write_synthetic_bag(d / "run", 2.6)
    write_synthetic_bag(d / "bench", 2.6, delay_s=0.01, torque_offset=5.0)
    return d


def _campaign(tmp_path, body: str, name: str = "c.yaml"):
    path = tmp_path / name
    path.write_text(textwrap.dedent(body))
    return path


def _joint_states(bag):
    """(t [s], motor speed [rpm]) of a bag (v2 /ieds/state or v1 joint_states: the joints
    first in both), decoded with rosbags (not the signal code)."""
    t, w = [], []
    with BagReader(bag) as r:
        topic = T.STATE if T.STATE in r.topics else T.JOINT_STATES
        for m in r.messages([topic]):
            msg = m.decode()
            t.append(msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9)
            w.append(msg.velocity[T.JOINT_NAMES.index("motor")] * 30.0 / np.pi)
    return np.array(t), np.array(w)


def test_paper_campaign_covers_section_4_1_with_the_papers_numbers():
    camp = load_campaign("paper")
    assert len(camp.cases) >= 8
    runs = {(c.scenario, c.controller) for c in camp.cases if c.profile == "sim"}
    assert runs >= {(s, m) for s in (STEADY, "load_reversal")
                    for m in ("none", "pd", "hci", "pd-hci")}
    assert any(c.profile == "sim-can" for c in camp.cases)
    assert all(c.lockstep for c in camp.cases)
    # the motor-speed claim is written as an expected failure, on the shared PD-HCI run
    speed = [c for c in camp.cases if c.expect_fail]
    assert [m.key for c in speed for m in c.metrics] == ["speed_fluctuation_pct"]
    pdhci = camp.case("steady-pd-hci")
    assert pdhci.run_spec() == speed[0].run_spec()
    assert len(plan(camp, "v")) == len(camp.cases) - 1
    # limits are the paper's values, not typed again
    lim = {m.key: m.max for m in pdhci.metrics}
    assert lim["torque_fluctuation_pct"].value == PAPER_SECTION_4_1["pd-hci"][
        "torque_fluctuation_pct"]
    assert lim["thd_pct"].source == "paper PD-HCI"
    none = {m.key: m for m in camp.case("steady-none").metrics}
    np.testing.assert_allclose(none["torque_fluctuation_pct"].max.value,
                               1.2 * PAPER_SECTION_4_1["none"]["torque_fluctuation_pct"],
                               rtol=1e-12)


@pytest.mark.parametrize("case, match", [
    ("{id: a, profile: nope, scenario: steady_3000rpm_40Nm, controller: pd-hci}",
     "case a: unknown launch profile 'nope'"),
    ("{id: a, profile: sim, scenario: steady_3000rpm_40Nm, controller: pd-hci, expect: {metrics: "
     "{torque_ripple: {max: 1}}}}", "unknown metric key 'torque_ripple'"),
    ("{id: a, profile: sim, scenario: steady_3000rpm_40Nm, controller: pd-hci, expect: {metrics: "
     "{settling_time_torque_s: {max: 1}}}}", "has no load_step event"),
    ("{id: a, profile: sim, scenario: steady_3000rpm_40Nm, controller: pd-hci, expect: {metrics: "
     "{realtime_factor: {min: 1}}}}", "realtime_factor is the offline runner"),
    ("{id: a, profile: sim, scenario: steady_3000rpm_40Nm, controller: pd-hci, expect: {signals: "
     "[{signal: speed, from_s: 1, to_s: 2, max: 1}]}}", "unknown signal 'speed'"),
    ("{id: a, profile: sim, scenario: steady_3000rpm_40Nm, controller: pd-hci, expect: "
     "{reference: {bag: missing_bag, r2_min: {motor_speed: 0.9}}}}",
     "reference bag .*missing_bag.* not found"),
    ("{id: a, profile: sim, scenario: steady_3000rpm_40Nm, controller: pid}",
     "controller 'pid' must be one of"),
    ("{id: a, profile: sim, scenario: steady_3000rpm_40Nm, controller: pd, expect: {metrics: "
     "{thd_pct: {max: {paper: pd}}}}}", "gives values for none, pd-hci"),
    ("{id: a, profile: sim, scenario: steady_3000rpm_40Nm, controller: pd, colour: red}",
     "unknown key.*'colour'"),
])
def test_bad_campaign_files_fail_before_anything_runs(tmp_path, case, match):
    path = _campaign(tmp_path, f"name: bad\ncases:\n  - {case}\n")
    with pytest.raises(CampaignError, match=match):
        load_campaign(path)


def test_duplicate_ids_and_the_command_exit_code(tmp_path, capsys):
    from ieds_tools.cli import main

    case = "{id: a, profile: sim, scenario: steady_3000rpm_40Nm, controller: pd}"
    path = _campaign(tmp_path, f"name: dup\ncases:\n  - {case}\n  - {case}\n")
    with pytest.raises(CampaignError, match="repeated: a"):
        load_campaign(path)
    assert main(["campaign", str(path), "--out", str(tmp_path / "o")]) == 2
    assert "repeated: a" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()          # nothing started


def test_verdicts_on_a_synthetic_run(tmp_path, bags):
    """Metric limits, signal windows and the reference comparison on a synthetic bag: the
    window's extremes are those of the bag's own samples; a limit below the value fails and
    says by how much; the aligned, offset-free bench copy meets r2_min, the raw one does not."""
    path = _campaign(tmp_path, f"""
        name: synthetic
        defaults: {{profile: sim, scenario: {STEADY}, controller: pd-hci}}
        cases:
          - id: window
            expect:
              signals:
                - {{signal: motor_speed_rpm, from_s: 1.0, to_s: 2.0, min: 0.0, max: 10000.0}}
          - id: tight
            expect:
              signals:
                - {{signal: motor_speed_rpm, from_s: 1.0, to_s: 2.0, max: 100.0}}
          - id: metrics
            expect:
              metrics:
                torque_fluctuation_pct: {{max: 1000.0}}
          - id: reference
            expect:
              reference:
                bag: {bags / 'bench'}
                align: speed-command
                remove_offset: [torque]
                r2_min: {{motor_speed: 0.99, half_shaft_torque: 0.99}}
          - id: reference-raw
            expect:
              reference:
                bag: {bags / 'bench'}
                align: none
                mae_max: {{half_shaft_torque: 1.0}}
        """)
    camp = load_campaign(path)
    run = RunInfo(0, "scenario complete", str(bags / "run"), True)
    res = {c.id: evaluate_case(c, run, tmp_path / c.id) for c in camp.cases}
    t, w = _joint_states(bags / "run")
    sel = (t >= 1.0) & (t <= 2.0)
    win = res["window"]
    assert win.verdict == PASSED, win.reason
    vals = {c["bound"]: c["value"] for c in win.checks}
    assert vals == {"min": pytest.approx(w[sel].min(), rel=1e-12),
                    "max": pytest.approx(w[sel].max(), rel=1e-12)}
    tight = res["tight"]
    assert tight.verdict == FAILED
    assert f"> max 100 (by {w[sel].max() - 100:.4g})" in tight.reason
    assert res["metrics"].verdict == PASSED and "torque_fluctuation_pct" in res[
        "metrics"].metrics
    assert res["reference"].verdict == PASSED, res["reference"].reason
    assert res["reference-raw"].verdict == FAILED
    assert "reference half_shaft_torque mae" in res["reference-raw"].reason
    assert (tmp_path / "window" / "window.png").stat().st_size > 10_000
    assert (tmp_path / "reference" / "reference_reference.png").is_file()
    # the same run marked invalid: inconclusive, unless the case does not require validity
    bad = RunInfo(5, "run INVALID", str(bags / "run"), False, "deadline misses 3 %")
    r = evaluate_case(camp.case("tight"), bad, tmp_path / "tight2", plots=False)
    assert r.verdict == INCONCLUSIVE and "deadline misses 3 %" in r.reason
    # a run that failed, or left no bag: error with why
    r = evaluate_case(camp.case("window"), RunInfo(1, "plant_node died"), tmp_path / "e")
    assert r.verdict == ERROR and "plant_node died" in r.reason


def _result(tmp_path, cases):
    from ieds_tools.campaign.spec import Campaign

    return CampaignResult(Campaign("demo", (), "", "demo.yaml"), tmp_path, cases, 12.5, 2,
                          "v1", "2026-01-01T00:00:00+00:00")


def test_junit_read_back_by_junitparser(tmp_path):
    chk = {"kind": "metric", "name": "torque_fluctuation_pct", "bound": "max", "limit": 0.01,
           "limit_source": "0.01", "value": 1.94, "passed": False, "detail": "",
           "message": "torque_fluctuation_pct = 1.94 > max 0.01 (by 1.93)"}
    run = {"bag": "/b/bag", "valid": True, "wall_s": 3.0}
    case = {"profile": "sim", "scenario": STEADY, "controller": "pd-hci", "mode": "lockstep"}
    results = [
        CaseResult("ok", PASSED, "1 check(s)", [{**chk, "passed": True, "limit": 5.0}],
                   {"torque_fluctuation_pct": 1.94}, run=run, case=case),
        CaseResult("tight", FAILED, chk["message"], [chk], {"torque_fluctuation_pct": 1.94},
                   run=run, case=case),
        CaseResult("claim", FAILED, chk["message"], [chk], expect_fail="known", run=run,
                   case=case),
        CaseResult("invalid", INCONCLUSIVE, "run invalid: deadline misses", run=run,
                   case=case),
        CaseResult("broken", ERROR, "the run failed", case=case),
    ]
    res = _result(tmp_path, results)
    assert not res.ok and res.counts() == {PASSED: 1, FAILED: 1, ERROR: 1, INCONCLUSIVE: 1,
                                           "expected_failures": 1}
    xml = JUnitXml.fromfile(str(write_junit(res, tmp_path / "out.xml")))
    suite = next(iter(xml))
    assert (suite.tests, suite.failures, suite.errors, suite.skipped) == (5, 1, 2, 1)
    cases = {tc.name: tc for tc in suite}
    assert cases["ok"].is_passed
    (failure,) = cases["tight"].result
    assert isinstance(failure, Failure)
    assert "torque_fluctuation_pct = 1.94 > max 0.01" in failure.message
    assert isinstance(cases["claim"].result[0], Skipped)
    assert "known" in cases["claim"].result[0].message
    assert isinstance(cases["invalid"].result[0], Error)
    assert cases["invalid"].result[0].type == INCONCLUSIVE
    props = {p.get("name"): p.get("value")
             for p in cases["tight"]._elem.find("properties")}
    assert props["bag"] == "/b/bag" and props["metric.torque_fluctuation_pct"] == "1.94"
    text = write_markdown(res).read_text()
    assert "| ❌ | [tight](#tight)" in text and "failed (expected)" in text


def test_plan_shares_runs_and_keys_follow_the_inputs(tmp_path):
    body = """
        name: keys
        defaults: {profile: sim, scenario: steady_3000rpm_40Nm, controller: pd-hci}
        cases:
          - {id: a, expect: {metrics: {thd_pct: {max: 2.0}}}}
          - {id: b, expect: {metrics: {thd_pct: {max: 3.0}}}}
          - {id: c, duration_s: 2.6, expect: {metrics: {thd_pct: {max: 2.0}}}}
        """
    camp = load_campaign(_campaign(tmp_path, body))
    runs = plan(camp, "v1")
    assert [[c.id for c in r.cases] for r in runs] == [["a", "b"], ["c"]]
    assert [r.run_id for r in runs] == ["a", "c"]
    ka, kb = (case_key(c, runs[0].key) for c in runs[0].cases)
    assert ka != kb                                   # other criteria, same run
    assert plan(camp, "v2")[0].key != runs[0].key     # another code version: run again
    assert case_key(camp.case("a"), runs[0].key) == ka


def test_domain_pool_never_hands_out_an_id_twice(tmp_path, monkeypatch):
    from ieds_common import environment

    monkeypatch.setattr(environment, "DOMAIN_LOCK_DIR", tmp_path)   # this test's claims only
    pool = DomainPool(90, 93)
    got = [pool.acquire() for _ in range(4)]
    assert sorted(got) == [90, 91, 92, 93]
    with pytest.raises(CampaignError, match="no free ROS domain id"):
        pool.acquire()
    pool.release(91)
    assert pool.acquire() == 91
    for d in got:
        pool.release(d)


def test_shipped_layout_is_built_from_the_contract():
    from ieds_common.contract import CONTRACT_TOPICS
    from ieds_tools.live.layout import LAYOUT_PATH, build_layout
    from ieds_tools.live.server import live_topics, ros2msg_schema

    shipped = json.loads(LAYOUT_PATH.read_text())
    assert shipped == build_layout()
    text = LAYOUT_PATH.read_text()
    paths = [p["value"] for p in _walk(shipped) if isinstance(p, dict) and "value" in p]
    assert len(paths) >= 10
    for p in paths:
        assert p.split(".")[0] in CONTRACT_TOPICS, p
    assert '"DiagnosticSummary"' in text or "Diagnostic" in text
    from ieds_common.contract import CONTRACT_TOPICS_V1

    served = live_topics()
    assert {t: served[t] for t in CONTRACT_TOPICS} == {t: s.msgtype for t, s in
                                                       CONTRACT_TOPICS.items()}
    assert set(served) == set(CONTRACT_TOPICS) | set(CONTRACT_TOPICS_V1)   # old bags too
    schema = ros2msg_schema(T.JOINT_STATE).decode()
    assert schema.splitlines()[0] == "std_msgs/Header header"
    assert "MSG: builtin_interfaces/Time" in schema


def _walk(obj):
    if isinstance(obj, dict):
        yield obj
        for v in obj.values():
            yield from _walk(v)
    elif isinstance(obj, list):
        for v in obj:
            yield from _walk(v)
