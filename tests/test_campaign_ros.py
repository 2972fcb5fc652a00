"""``ieds campaign`` end to end: a tiny campaign of two short lockstep runs (sim and sim-can) on
two Dask workers, three cases (one passes, one has a deliberately unmeetable limit, one is an
expected failure); the exit code names the case and the limit, the JUnit XML reads back with
junitparser, the report and plots are written, and --resume runs nothing again."""
from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import pytest
from junitparser import Failure, JUnitXml, Skipped

pytestmark = pytest.mark.ros

CAMPAIGN = """
name: tiny
defaults: {profile: sim, scenario: steady_3000rpm_40Nm, controller: pd-hci, duration_s: 2.55}
cases:
  - id: torque-ok
    expect:
      metrics:
        torque_fluctuation_pct: {max: {paper: pd-hci}}
      signals:
        - {signal: motor_speed_rpm, from_s: 2.0, to_s: 2.5, min: 2990.0, max: 3010.0}
  - id: unmeetable
    expect:
      metrics:
        torque_fluctuation_pct: {max: 0.01}
  - id: simcan-speed-claim
    profile: sim-can
    expect_fail: the paper's motor-speed claim (docs/results.md)
    expect:
      metrics:
        speed_fluctuation_pct: {max: {paper: pd-hci}}
"""


def _run(args, env):
    return subprocess.run([sys.executable, "-m", "ieds_tools.cli", "campaign", *args],
                          env=env, capture_output=True, text=True, timeout=400)


def test_tiny_campaign_verdicts_junit_and_resume(tmp_path):
    path = tmp_path / "tiny.yaml"
    path.write_text(textwrap.dedent(CAMPAIGN))
    out, xml = tmp_path / "out", tmp_path / "out.xml"
    env = dict(os.environ)
    env.pop("ROS_DOMAIN_ID", None)         # the campaign picks a domain per run
    p = _run([str(path), "--out", str(out), "--junit", str(xml), "--workers", "2"], env)
    assert p.returncode == 1, p.stdout + p.stderr
    assert "unmeetable" in p.stderr and "torque_fluctuation_pct" in p.stderr
    assert "> max 0.01" in p.stderr
    assert "ok   torque-ok: passed" in p.stdout
    assert "ok   simcan-speed-claim: failed (expected)" in p.stdout
    assert "2 runs" in p.stdout and "2 worker(s)" in p.stdout
    assert "ETA" in p.stderr
    suite = next(iter(JUnitXml.fromfile(str(xml))))
    assert (suite.tests, suite.failures, suite.errors, suite.skipped) == (3, 1, 0, 1)
    cases = {tc.name: tc for tc in suite}
    assert cases["torque-ok"].is_passed
    assert isinstance(cases["unmeetable"].result[0], Failure)
    assert "max 0.01" in cases["unmeetable"].result[0].message
    assert isinstance(cases["simcan-speed-claim"].result[0], Skipped)
    props = {e.get("name"): e.get("value")
             for e in cases["torque-ok"]._elem.find("properties")}
    assert props["bag"] == str(out / "torque-ok" / "bag")
    assert float(props["metric.torque_fluctuation_pct"]) < 1.96
    # the two sim cases share one run; the report has the plots of both
    assert (out / "torque-ok" / "bag" / "metadata.yaml").is_file()
    assert not (out / "unmeetable" / "bag").exists()
    assert (out / "simcan-speed-claim" / "bag" / "metadata.yaml").is_file()
    report = (out / "report.md").read_text()
    for case in ("torque-ok", "unmeetable", "simcan-speed-claim"):
        assert (out / case / f"{case}.png").stat().st_size > 10_000
        assert f"({case}/{case}.png)" in report
    # --resume: the same inputs, nothing to run again, the same verdicts
    r = _run([str(path), "--out", str(out), "--resume", "--workers", "2"], env)
    assert r.returncode == 1
    assert "0 runs, 3 resumed" in r.stdout
    assert "unmeetable: failed (resumed)" in r.stdout
