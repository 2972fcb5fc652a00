"""``ieds sweep`` refusals: one line naming the key and value, exit 1, nothing started."""
from __future__ import annotations

import json

from ieds_tools.cli import main as ieds


def test_bad_spec_is_one_line_with_key_and_value(tmp_path, write_spec, capsys):
    spec = write_spec(tmp_path / "s.yaml", {
        "outputs": ["modes"],
        "parameters": {"drivetrain.k_a": {"dist": "uniform", "low": 2.0, "high": 1.0}}})
    assert ieds(["sweep", str(spec), "--out", str(tmp_path / "o")]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("ieds sweep: error:") and "drivetrain.k_a" in err and "2.0" in err
    assert len(err.splitlines()) == 1
    assert not (tmp_path / "o").exists()


def test_existing_results_need_resume_and_the_same_spec(tmp_path, write_spec, capsys):
    spec = write_spec(tmp_path / "s.yaml", {
        "outputs": ["modes"], "sampler": {"method": "mc", "samples": 3},
        "parameters": {"drivetrain.k_a": {"dist": "uniform", "low": 0.9, "high": 1.1,
                                          "relative": True}}})
    out = tmp_path / "o"
    (out / "parts").mkdir(parents=True)
    (out / "sweep.json").write_text(json.dumps({"digest": "0" * 64}))
    assert ieds(["sweep", str(spec), "--out", str(out)]) == 1
    assert "--resume" in capsys.readouterr().err
    assert ieds(["sweep", str(spec), "--out", str(out), "--resume"]) == 1
    assert "another spec" in capsys.readouterr().err


def test_samples_must_be_positive(tmp_path, capsys):
    assert ieds(["sweep", "--samples", "0", "--out", str(tmp_path / "o")]) == 1
    assert "sampler.samples" in capsys.readouterr().err
