"""``ieds analyze`` end to end, as a subprocess (``python -m ieds_tools.cli analyze``)."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

REPO = Path(__file__).resolve().parents[1]
PAPER_YAML = REPO / "ieds_plant" / "ieds_plant" / "config" / "paper.yaml"


def _run(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    proc = subprocess.run([sys.executable, "-m", "ieds_tools.cli", "analyze", *args],
                          capture_output=True, text=True, cwd=REPO, timeout=120)
    if check:
        assert proc.returncode == 0, proc.stderr
    return proc


@pytest.fixture(scope="module")
def paper_json():
    proc = _run("--json")
    return json.loads(proc.stdout), proc.stderr


def test_json_keys(paper_json):
    data, stderr = paper_json
    assert stderr == ""      # warnings go into the JSON, not to stderr
    f = data["natural_frequencies_hz"]
    assert len(f) == 6 and all(isinstance(v, float) for v in f) and f == sorted(f)
    assert len(data["natural_frequencies_iso_hz"]) == 6
    assert data["table4_hz"] == [11.28, 40.07, 458.92, 1114.69, 1771.65, 4319.99]
    speeds = data["critical_speeds_rpm"]
    assert {"11", "34", "24", "23"} <= set(speeds) and len(speeds) == 5
    for key, vals in speeds.items():
        assert len(vals) == 6
        assert vals[0] == pytest.approx(60.0 * f[0] / float(key), rel=1e-4)
    red = data["reduction_from_table2"]
    assert set(red) >= {"Ime", "Ive", "ke", "ce", "ig"}
    assert red["Ive"] == 161.8
    tf = data["transfer_function_table5"]
    assert len(tf["num"]) == 2 and len(tf["den"]) == 3 and tf["den"][0] == 1.0
    assert tf["num"][1] == pytest.approx(185.96, rel=0.01)
    poles = data["poles_table5"]
    assert len(poles) == 2 and all(len(p) == 2 for p in poles)
    assert poles[0][0] == pytest.approx(-1.68, abs=0.01)
    assert abs(poles[0][1]) == pytest.approx(60.2, abs=0.05)
    assert data["damping_ratio_table5"] == pytest.approx(0.028, abs=5e-4)
    assert set(data["mesh_stiffness_n_per_m"]) == {"stage1", "stage2"}
    assert set(data["mesh_stiffness_scale"]) == {"stage1", "stage2"}
    assert len(data["consistent"]["natural_frequencies_hz"]) == 6
    assert data["calibration"] is None


def test_json_warnings_are_the_ratio_mismatch(paper_json):
    data, _ = paper_json
    w = data["warnings"]
    assert len(w) == 2 and all(isinstance(s, str) for s in w)
    assert "3.0771" in w[0] and "3.0000" in w[0]
    assert "3.0717" in w[1] and "2.8333" in w[1]


def test_json_scales_are_paper_yaml(paper_json):
    data, _ = paper_json
    raw = yaml.safe_load(PAPER_YAML.read_text())
    assert data["mesh_stiffness_scale"]["stage1"] == raw["stage1"]["stiffness_scale"]
    assert data["mesh_stiffness_scale"]["stage2"] == raw["stage2"]["stiffness_scale"]


def test_consistent_set_has_no_warnings():
    data = json.loads(_run("--params", "consistent", "--json").stdout)
    assert data["warnings"] == []
    assert data["mesh_stiffness_scale"] == {"stage1": 1.0, "stage2": 1.0}
    assert data["natural_frequencies_hz"] == pytest.approx(
        data["consistent"]["natural_frequencies_hz"])


def test_calibrate_mesh_says_so(tmp_path):
    proc = _run("--calibrate-mesh")
    assert "fitting" in proc.stdout and "stiffness_scale" in proc.stdout
    raw = yaml.safe_load(PAPER_YAML.read_text())
    assert f"{raw['stage1']['stiffness_scale']:.6g}" in proc.stdout
    data = json.loads(_run("--calibrate-mesh", "--json").stdout)
    cal = data["calibration"]
    assert cal["scale1"] == pytest.approx(raw["stage1"]["stiffness_scale"], rel=2e-5)
    assert cal["scale2"] == pytest.approx(raw["stage2"]["stiffness_scale"], rel=2e-5)
    assert "minimax" in cal["method"] and cal["max_rel_err"] < 0.10


def test_text_table_puts_paper_beside_ours():
    out = _run().stdout
    for s in ("Table 4", "Table 5", "1114.69", "ISO only", "consistent", "0.056", "13.21",
              "14322.6", "2ξ"):
        assert s in out, s


def test_out_writes_three_pngs(tmp_path):
    out = tmp_path / "nested" / "analysis"
    _run("--json", "--out", str(out))
    for name in ("campbell.png", "mode_shapes.png", "pole_zero.png"):
        path = out / name
        assert path.is_file() and path.stat().st_size > 10_000, name
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_bad_params_is_one_clear_error(tmp_path):
    proc = _run("--params", str(tmp_path / "missing.yaml"), check=False)
    assert proc.returncode == 1
    assert "missing.yaml" in proc.stderr and "Traceback" not in proc.stderr


def test_analyze_json_has_pd_synthesis():
    """Table 5 gains within 5 % of the paper's, poles at the target (ξ = 1)."""
    import json
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-m", "ieds_tools.cli", "analyze", "--json"],
                         capture_output=True, text=True, timeout=120, check=True)
    d = json.loads(out.stdout)
    g = d["pd_gains_table5"]
    assert abs(g["Kp"] / 1.51 - 1) < 0.05 and abs(g["Kd"] / 0.46 - 1) < 0.05
    assert g["Gain"] == 1.5
    poles = d["closed_loop_poles_table5"]
    wn = (3628.46) ** 0.5
    for re, im in poles:
        assert abs(re + wn) < 0.05 * wn and abs(im) < 1e-3
