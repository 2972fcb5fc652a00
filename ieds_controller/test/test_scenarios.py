"""Scenario files: the packaged ones load; bad YAML is refused naming file, key and value."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from ieds_controller.errors import ScenarioError
from ieds_controller.scenarios import (
    SCENARIO_DIR,
    builtin_scenarios,
    load_scenario,
    scenario_from_dict,
)

RPM = math.pi / 30


def test_packaged_scenarios() -> None:
    assert builtin_scenarios() == ["load_reversal", "runup", "steady_3000rpm_40Nm"]
    st = load_scenario("steady_3000rpm_40Nm")
    assert st.road_load is False
    assert st.initial_speed_rad_s == pytest.approx(3000 * RPM)
    assert st.initial_load_nm == 40.0 and st.load_torque(2.2) == 40.0
    assert st.window("fluctuation") == (2.0, 2.5) and st.window("thd") == (2.0, 2.05)
    assert st.paper["thd_pct_uncontrolled"] == 8.693
    lr = load_scenario("load_reversal")
    assert lr.duration_s == 6.0 and lr.road_load is False
    assert lr.load_torque(2.999) == 40.0 and lr.load_torque(3.0) == -40.0
    assert lr.events["load_step"] == 3.0
    assert lr.speed_ref(4.0) == pytest.approx(3000 * RPM)
    ru = load_scenario("runup")
    assert ru.road_load is True and ru.initial_speed_rad_s == 0.0
    assert ru.speed_ref(0.5) == 0.0
    assert ru.speed_ref(9.0) == pytest.approx(1600 * RPM)
    assert ru.speed_ref(19.0) == pytest.approx(3200 * RPM)
    t = np.linspace(0, 20, 101)
    np.testing.assert_allclose(ru.speed_ref_array(t), [ru.speed_ref(x) for x in t])
    np.testing.assert_allclose(lr.load_torque_array([0.0, 3.5]), [40.0, -40.0])
    # by path too; immutability of the mappings
    assert load_scenario(SCENARIO_DIR / "runup.yaml").name == "runup"
    with pytest.raises(TypeError):
        st.windows["x"] = (0, 1)      # type: ignore[index]
    assert st.to_dict()["initial"]["load_torque_nm"] == 40.0


def _write(tmp_path: Path, data, name: str = "bad.yaml") -> Path:
    p = tmp_path / name
    p.write_text(data if isinstance(data, str) else yaml.safe_dump(data))
    return p


GOOD = {"name": "t", "duration_s": 2.0, "speed_reference": [{"t_s": 0.0, "speed_rpm": 1000}],
        "load_torque": [{"t_s": 0.0, "torque_nm": 10.0}], "windows": {"w": [0.5, 1.0]}}


def _with(**changes):
    d = yaml.safe_load(yaml.safe_dump(GOOD))
    d.update(changes)
    return d


@pytest.mark.parametrize("data, key, value", [
    (_with(duration_s=-1.0), "duration_s", "-1.0"),
    (_with(duration_s="long"), "duration_s", "long"),
    (_with(road_load="yes"), "road_load", "yes"),
    (_with(speed_reference=[]), "speed_reference", "[]"),
    (_with(speed_reference=[{"t_s": 0.0, "speed_rpm": 1, "speed_rad_s": 2}]),
     "speed_reference[0]", "speed_rpm"),
    (_with(speed_reference=[{"t_s": 1.0, "speed_rpm": 1}, {"t_s": 0.5, "speed_rpm": 2}]),
     "speed_reference", "[1.0, 0.5]"),
    (_with(speed_reference=[{"t_s": 0.0, "speed_rpm": float("nan")}]),
     "speed_reference[0].speed_rpm", "nan"),
    (_with(load_torque=[{"t_s": 0.0}]), "load_torque[0]", "torque_nm"),
    (_with(load_torque=[{"t_s": 0.0, "torque_nm": 1, "ramp": 2}]), "load_torque[0].ramp", ""),
    (_with(windows={"w": [1.5, 1.0]}), "windows.w", "[1.5, 1.0]"),
    (_with(windows={"w": [0.5, 9.0]}), "windows.w", "9.0"),
    (_with(windows={"w": 3}), "windows.w", "3"),
    (_with(events={"e": 7.0}), "events.e", "7.0"),
    (_with(initial={"speed_rpm": 10, "torque": 3}), "initial.torque", ""),
    (_with(paper={"x": "big"}), "paper.x", "big"),
    (_with(colour="red"), "colour", ""),
    ({"duration_s": 1.0, "speed_reference": [{"t_s": 0, "speed_rpm": 0}]}, "name", ""),
])
def test_bad_files_are_refused_with_file_key_value(tmp_path, data, key, value) -> None:
    p = _write(tmp_path, data)
    with pytest.raises(ScenarioError) as exc:
        load_scenario(p)
    msg = str(exc.value)
    assert str(p) in msg
    assert key in msg
    assert value in msg


def test_unreadable_or_invalid_yaml(tmp_path) -> None:
    with pytest.raises(ScenarioError, match="neither a packaged scenario"):
        load_scenario("no_such_scenario")
    p = _write(tmp_path, "name: [unclosed\n")
    with pytest.raises(ScenarioError, match="invalid YAML"):
        load_scenario(p)
    p = _write(tmp_path, "- just\n- a list\n", "list.yaml")
    with pytest.raises(ScenarioError, match="must be a mapping"):
        load_scenario(p)


def test_profile_semantics() -> None:
    sc = scenario_from_dict({"name": "p", "duration_s": 10.0, "initial": {"load_torque_nm": 5},
                             "speed_reference": [{"t_s": 1.0, "speed_rad_s": 10.0},
                                                 {"t_s": 3.0, "speed_rad_s": 30.0}],
                             "load_torque": [{"t_s": 2.0, "torque_nm": -7.0}]})
    assert sc.speed_ref(0.0) == 10.0 and sc.speed_ref(2.0) == pytest.approx(20.0)
    assert sc.speed_ref(99.0) == 30.0
    assert sc.load_torque(1.0) == 5.0 and sc.load_torque(2.0) == -7.0
    assert sc.n_steps == 10000
    with pytest.raises(ScenarioError, match="no window 'thd'"):
        sc.window("thd")
