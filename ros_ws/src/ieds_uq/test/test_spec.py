"""Spec validation: every refusal names the key and the value."""
from __future__ import annotations

import pytest

from ieds_uq.errors import SpecError
from ieds_uq.spec import load_spec, spec_from_dict

BASE = {"name": "t", "outputs": ["modes"], "sampler": {"method": "lhs", "samples": 4},
        "parameters": {"drivetrain.k_a": {"dist": "uniform", "low": 0.9, "high": 1.1,
                                          "relative": True}}}


def spec(**changes):
    d = {**BASE, **changes}
    return spec_from_dict(d, source="t.yaml")


def test_default_spec_loads_with_real_keys():
    s = load_spec()
    assert s.model == "ieds" and s.sampler == "saltelli"
    assert "drivetrain.k_a" in s.keys and "stage1.backlash_um" in s.keys
    assert s.digest() == load_spec().digest()


@pytest.mark.parametrize("changes, words", [
    ({"parameters": {"drivetrain.k_x": {"dist": "uniform", "low": 1, "high": 2}}},
     ["drivetrain.k_x", "k_a"]),
    ({"parameters": {"gearbox.k": {"dist": "uniform", "low": 1, "high": 2}}}, ["gearbox.k"]),
    ({"parameters": {"drivetrain.k_a": {"dist": "normal", "mean": 1, "sd": -0.1}}},
     ["parameters.drivetrain.k_a.sd", "-0.1"]),
    ({"parameters": {"drivetrain.k_a": {"dist": "uniform", "low": 2, "high": 1}}},
     ["drivetrain.k_a", "high = 1.0", "low = 2.0"]),
    ({"parameters": {"drivetrain.k_a": {"dist": "gauss", "mean": 1}}}, ["dist", "'gauss'"]),
    ({"parameters": {"drivetrain.k_a": {"dist": "normal", "mean": "abc", "sd": 1}}},
     ["parameters.drivetrain.k_a.mean", "'abc'"]),
    ({"parameters": {"drivetrain.k_a": {"dist": "normal", "mean": 1}}}, ["needs sd"]),
    ({"parameters": {"drivetrain.k_a": {"dist": "uniform", "low": 1, "high": 2, "w": 3}}},
     ["unknown field", "w"]),
    ({"sampler": {"method": "sobolx"}}, ["sampler.method", "'sobolx'"]),
    ({"sampler": {"method": "mc", "samples": 0}}, ["sampler.samples", "0"]),
    ({"sampler": {"method": "mc", "seed": 1.5}}, ["sampler.seed", "1.5"]),
    ({"controllers": ["pd-hcx"]}, ["controllers", "'pd-hcx'"]),
    ({"outputs": ["modez"]}, ["outputs", "'modez'"]),
    ({"limits": {"f1_hz": {"min": 3, "max": 2}}}, ["limits.f1_hz", "max = 2.0"]),
    ({"colour": "red"}, ["unknown key", "colour"]),
    ({"model": "lorenz"}, ["model", "'lorenz'"]),
    ({"outputs": ["metrics"], "scenarios": []}, ["metrics", "scenarios"]),
    ({"params": "nope_set"}, ["params", "nope_set"]),
])
def test_bad_specs_name_key_and_value(changes, words):
    with pytest.raises(SpecError) as exc:
        spec(**changes)
    msg = str(exc.value)
    assert msg.startswith("t.yaml")
    for w in words:
        assert w in msg, msg


def test_saltelli_needs_parameters_and_ishigami_three():
    with pytest.raises(SpecError, match="saltelli"):
        spec(parameters={}, sampler={"method": "saltelli"})
    with pytest.raises(SpecError, match="exactly 3"):
        spec(model="ishigami")


def test_missing_scenario_file_is_named(tmp_path):
    p = tmp_path / "s.yaml"
    p.write_text("outputs: [metrics]\nscenarios: [missing.yaml]\n")
    with pytest.raises(SpecError, match="missing.yaml"):
        load_spec(p)
