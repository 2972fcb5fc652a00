"""Parameter sets: validation messages, YAML loading, ratio-mismatch warning, round trips."""
from __future__ import annotations

import warnings

import pytest
import yaml

from ieds_plant.errors import ParameterError, ParameterWarning
from ieds_plant.params import (
    DrivetrainParams,
    GearStageParams,
    MotorParams,
    PlantParams,
    SolverParams,
    VehicleParams,
    load_params,
    params_from_dict,
)


def _write(tmp_path, text: str):
    path = tmp_path / "set.yaml"
    path.write_text(text)
    return path


# ---- invalid values -----------------------------------------------------------------------
@pytest.mark.parametrize(("cls", "field", "value"), [
    (MotorParams, "ld_h", -1.0),                 # below an open lower bound
    (MotorParams, "psi_f_wb", 0.0),              # at an open lower bound
    (VehicleParams, "rolling_f", 2.5),           # above the upper bound
    (DrivetrainParams, "k_mot", float("nan")),   # not finite
    (MotorParams, "pole_pairs", 2.5),            # not an integer
    (GearStageParams, "time_varying", 1),        # not a bool
    (DrivetrainParams, "i_m", "heavy"),          # not a number
    (DrivetrainParams, "c_a", [1.0]),            # wrong type
])
def test_invalid_value_names_field_and_value(cls, field, value):
    with pytest.raises(ParameterError) as exc:
        cls(**{field: value})
    msg = str(exc.value)
    assert f"{cls.__name__}.{field}" in msg
    assert repr(value) in msg or str(value) in msg


def test_parameter_error_is_value_error():
    assert issubclass(ParameterError, ValueError)


def test_cross_field_checks():
    with pytest.raises(ParameterError, match=r"rb_p_mm=16\.2.*rb_g_mm=None"):
        GearStageParams(rb_p_mm=16.2)
    with pytest.raises(ParameterError, match=r"loop_period_s = 0\.00105"):
        SolverParams(loop_period_s=1.05e-3, dt_s=20e-6)


def test_yaml_invalid_value_names_file_field_and_value(tmp_path):
    path = _write(tmp_path, "drivetrain:\n  k_mot: -5.0\n")
    with pytest.raises(ParameterError) as exc:
        load_params(path, warn=False)
    msg = str(exc.value)
    assert str(path) in msg and "k_mot" in msg and "-5.0" in msg


@pytest.mark.parametrize(("text", "needle"), [
    ("motorr:\n  ld_h: 1e-3\n", "motorr"),                       # unknown section
    ("motor:\n  ld: 1e-3\n", "motor.ld"),                        # unknown field
    ("motor:\n  ld_h: abc\n", "'abc'"),                          # bad type (string)
    ("motor:\n  pole_pairs: [4]\n", "[4]"),                      # bad type (list)
    ("motor: 3\n", "'motor' must be a mapping"),                  # section not a mapping
    ("- 1\n- 2\n", "top level must be a mapping"),              # not a mapping at all
    ("motor: {ld_h: [\n", "invalid YAML"),                       # syntax error
    ("base: nonsense\n", "base must be one of"),                 # bad base
])
def test_bad_yaml_refused(tmp_path, text, needle):
    with pytest.raises(ParameterError) as exc:
        load_params(_write(tmp_path, text), warn=False)
    assert needle in str(exc.value)


def test_missing_set_refused():
    with pytest.raises(ParameterError, match="no_such_set"):
        load_params("no_such_set")


def test_yaml_numeric_text_accepted(tmp_path):
    """YAML 1.1 reads 1.2e5 (no exponent sign) as a string; it is accepted as a number."""
    p = load_params(_write(tmp_path, "drivetrain:\n  k_mot: 1.3e5\n"), warn=False)
    assert p.drivetrain.k_mot == 1.3e5


def test_overrides_validated():
    p = PlantParams()
    assert p.with_overrides({"stage1.stiffness_scale": 1.2}).stage1.stiffness_scale == 1.2
    with pytest.raises(ParameterError, match="stage1.nope"):
        p.with_overrides({"stage1.nope": 1.0})
    with pytest.raises(ParameterError, match="stiffness_scale = 0.0"):
        p.with_overrides({"stage1.stiffness_scale": 0.0})


# ---- the two sets -------------------------------------------------------------------------
def test_paper_warns_ratio_mismatch_with_both_numbers():
    with pytest.warns(ParameterWarning) as rec:
        load_params("paper")
    msgs = [str(w.message) for w in rec if issubclass(w.category, ParameterWarning)]
    assert len(msgs) == 2
    assert "stage1" in msgs[0] and "3.0771" in msgs[0] and "3.0000" in msgs[0]
    assert "stage2" in msgs[1] and "3.0717" in msgs[1] and "2.8333" in msgs[1]


def test_consistent_does_not_warn():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        p = load_params("consistent")
    assert p.ratio_mismatches() == []
    assert p.stage1.radius_ratio == pytest.approx(69 / 23, rel=1e-12)
    assert p.stage2.radius_ratio == pytest.approx(85 / 30, rel=1e-12)


def test_consistent_base_radii():
    p = load_params("consistent", warn=False)
    radii_mm = [r * 1e3 for r in (*p.stage1.base_radii_m, *p.stage2.base_radii_m)]
    assert radii_mm == pytest.approx([16.3, 48.9, 32.2, 91.3], abs=0.05)


def test_paper_keeps_printed_radii():
    p = load_params("paper", warn=False)
    radii_mm = [r * 1e3 for r in (*p.stage1.base_radii_m, *p.stage2.base_radii_m)]
    assert radii_mm == pytest.approx([16.21, 49.88, 30.53, 93.78], rel=1e-12)
    assert p.kinematic_ratio == pytest.approx(9.45, abs=0.01)
    assert p.ig == pytest.approx(8.5)


# ---- round trips --------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["paper", "consistent"])
def test_flat_round_trip(name):
    p = load_params(name, warn=False)
    flat = p.to_flat()
    assert all("." in k for k in flat if k != "name")
    nested: dict = {}
    for key, val in flat.items():
        if key == "name":
            nested["name"] = val
            continue
        sec, fname = key.split(".", 1)
        nested.setdefault(sec, {})[fname] = val
    assert params_from_dict(nested, warn=False) == p
    overrides = {k: v for k, v in flat.items() if k != "name"}
    assert PlantParams(name=p.name).with_overrides(overrides) == p


@pytest.mark.parametrize("name", ["paper", "consistent"])
def test_yaml_round_trip(tmp_path, name):
    p = load_params(name, warn=False)
    path = tmp_path / f"{name}_copy.yaml"
    path.write_text(yaml.safe_dump(p.to_dict()))
    assert load_params(path, warn=False) == p
