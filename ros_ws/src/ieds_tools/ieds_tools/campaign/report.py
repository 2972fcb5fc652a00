"""Campaign reports: JUnit XML for CI, Markdown for people.

JUnit (the format Jenkins, GitLab and GitHub test reporters read): one ``<testsuite>`` per
campaign, one ``<testcase>`` per case (``classname`` = campaign.profile, ``name`` = case id,
``time`` = the run's wall time) with ``<properties>`` (every metric of the run as
``metric.KEY``, the bag path, the run's validity, profile, scenario, controller, mode) and

- passed: no child element;
- failed: ``<failure type="limit" message="KEY = VALUE > max LIMIT (by X)">`` (every failed
  check in the text);
- error: ``<error type="error">`` with why;
- inconclusive: ``<error type="inconclusive">`` (an invalid run is no pass: CI shows it red);
- failed as expected (``expect_fail``): ``<skipped type="expected-failure">`` with the reason
  and the failed checks (pytest's convention for xfail); passed although expected to fail:
  ``<failure type="unexpected-pass">``.

Markdown (``report.md``): the summary table, then per case its checks, the reason, the bag
and its plots.
"""
from __future__ import annotations

import socket
import xml.etree.ElementTree as ET
from pathlib import Path

from ieds_tools.campaign.evaluate import ERROR, FAILED, INCONCLUSIVE, PASSED, CaseResult
from ieds_tools.campaign.runner import CampaignResult


def _fmt(v: object) -> str:
    return f"{v:.6g}" if isinstance(v, float) else str(v)


def junit_tree(res: CampaignResult) -> ET.ElementTree:
    """The JUnit XML of a campaign (module docstring)."""
    c = res.counts()
    failures = sum(1 for r in res.results if (r.verdict == FAILED and not r.expect_fail)
                   or (r.verdict == PASSED and r.expect_fail))
    errors = sum(1 for r in res.results if r.verdict in (ERROR, INCONCLUSIVE))
    skipped = c["expected_failures"]
    root = ET.Element("testsuites", name=f"ieds campaign {res.campaign.name}",
                      tests=str(len(res.results)), failures=str(failures),
                      errors=str(errors), skipped=str(skipped), time=f"{res.wall_s:.3f}")
    suite = ET.SubElement(root, "testsuite", name=res.campaign.name,
                          tests=str(len(res.results)), failures=str(failures),
                          errors=str(errors), skipped=str(skipped), time=f"{res.wall_s:.3f}",
                          timestamp=res.started, hostname=socket.gethostname())
    props = ET.SubElement(suite, "properties")
    for k, v in (("campaign_file", res.campaign.source), ("code_version", res.code_version),
                 ("workers", res.workers), ("out", res.out_dir)):
        ET.SubElement(props, "property", name=k, value=str(v))
    for r in res.results:
        _testcase(suite, r, res.campaign.name)
    ET.indent(root)
    return ET.ElementTree(root)


def _testcase(suite: ET.Element, r: CaseResult, campaign: str) -> None:
    profile = r.case.get("profile", "")
    tc = ET.SubElement(suite, "testcase", classname=f"{campaign}.{Path(profile).stem}",
                       name=r.id, time=f"{float(r.run.get('wall_s', 0.0)):.3f}")
    props = ET.SubElement(tc, "properties")
    for k in ("profile", "scenario", "controller", "mode"):
        ET.SubElement(props, "property", name=k, value=str(r.case.get(k, "")))
    ET.SubElement(props, "property", name="bag", value=str(r.run.get("bag", "")))
    ET.SubElement(props, "property", name="run_valid", value=str(r.run.get("valid")))
    ET.SubElement(props, "property", name="verdict", value=r.outcome)
    if r.expect_fail:
        ET.SubElement(props, "property", name="expect_fail", value=r.expect_fail)
    for k, v in sorted(r.metrics.items()):
        ET.SubElement(props, "property", name=f"metric.{k}", value=_fmt(v))
    failed = [c["message"] for c in r.checks if not c["passed"]]
    if r.expect_fail and r.verdict == FAILED:
        el = ET.SubElement(tc, "skipped", type="expected-failure",
                           message=f"failed as expected ({r.expect_fail}): {r.reason}")
        el.text = "\n".join(failed)
    elif r.expect_fail and r.verdict == PASSED:
        el = ET.SubElement(tc, "failure", type="unexpected-pass",
                           message=f"expected to fail ({r.expect_fail}) but passed")
        el.text = "\n".join(c["message"] for c in r.checks)
    elif r.verdict == FAILED:
        el = ET.SubElement(tc, "failure", type="limit", message=r.reason)
        el.text = "\n".join(failed)
    elif r.verdict in (ERROR, INCONCLUSIVE):
        el = ET.SubElement(tc, "error", type=r.verdict, message=r.reason)
        el.text = r.reason
    out = ET.SubElement(tc, "system-out")
    out.text = "\n".join(("PASS " if c["passed"] else "FAIL ") + c["message"]
                         for c in r.checks) or r.reason


def write_junit(res: CampaignResult, path: str | Path) -> Path:
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    junit_tree(res).write(p, encoding="utf-8", xml_declaration=True)
    return p


_MARK = {PASSED: "✅", FAILED: "❌", ERROR: "⚠️", INCONCLUSIVE: "❔"}


def _mark(r: CaseResult) -> str:
    if r.expect_fail and r.verdict == FAILED:
        return "☑️"
    if r.expect_fail and r.verdict == PASSED:
        return "❌"
    return _MARK.get(r.verdict, "")


def write_markdown(res: CampaignResult, path: str | Path | None = None) -> Path:
    """``report.md`` in the campaign's directory (module docstring)."""
    out = Path(path) if path else res.out_dir / "report.md"
    base = out.parent
    camp = res.campaign
    lines = [f"# Campaign `{camp.name}`", ""]
    if camp.description:
        lines += [camp.description, ""]
    lines += [f"**{res.summary_line()}** — {'all as predicted' if res.ok else 'NOT as predicted'}",
              "", f"File `{camp.source}`, code `{res.code_version}`, started {res.started}.", "",
              "| | case | profile | scenario | controller | mode | verdict | why | wall [s] |",
              "|---|---|---|---|---|---|---|---|---|"]
    for r in res.results:
        why = r.reason.replace("|", "\\|")
        if len(why) > 160:
            why = why[:157] + "..."
        lines.append(f"| {_mark(r)} | [{r.id}](#{r.id.lower()}) | "
                     f"{Path(str(r.case.get('profile', ''))).stem} | "
                     f"{Path(str(r.case.get('scenario', ''))).stem} | "
                     f"{r.case.get('controller', '')} | {r.case.get('mode', '')} | "
                     f"{r.outcome}{' (resumed)' if r.resumed else ''} | {why} | "
                     f"{float(r.run.get('wall_s', 0.0)):.1f} |")
    lines.append("")
    for r in res.results:
        lines += [f"## {r.id}", "", f"{_mark(r)} **{r.outcome}**: {r.reason}", ""]
        if r.case.get("description"):
            lines += [str(r.case["description"]), ""]
        if r.expect_fail:
            lines += [f"Expected to fail: {r.expect_fail}", ""]
        for c in r.checks:
            lines.append(f"- {'✓' if c['passed'] else '✗'} {c['message']}")
        if r.checks:
            lines.append("")
        bag = r.run.get("bag")
        if bag:
            valid = r.run.get("valid")
            state = "valid" if valid else ("INVALID" if valid is False else "validity unknown")
            lines += [f"Bag `{bag}` (run {state}; logs `{r.run.get('log_dir', '')}`).", ""]
        for p in r.plots:
            rel = Path(p).resolve().relative_to(base.resolve()) if Path(p).resolve() \
                .is_relative_to(base.resolve()) else Path(p)
            lines += [f"![{r.id}]({rel.as_posix()})", ""]
    out.write_text("\n".join(lines) + "\n")
    return out
