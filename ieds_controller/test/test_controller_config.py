"""controller.yaml and the ControllerConfig loader."""
from __future__ import annotations

import pytest
import yaml

from ieds_controller.controller_config import (
    DEFAULT_CONFIG_PATH,
    ControllerConfig,
    PdConfig,
    config_from_dict,
    load_controller_config,
)
from ieds_controller.errors import ControllerConfigError


def test_packaged_defaults_equal_the_dataclass_defaults() -> None:
    cfg = load_controller_config()
    assert cfg == ControllerConfig()
    assert cfg.mode == "pd-hci" and cfg.pd.gain == 1.5 and cfg.pd.zeta == 1.0
    assert cfg.pd.omega_rad_s == 0.0 and cfg.speed.feedback == "rigid_body"
    assert cfg.hci.mode == "suppress" and cfg.loop_period_s == 1e-3
    raw = yaml.safe_load(DEFAULT_CONFIG_PATH.read_text())
    assert set(raw) == {"/controller_node"}
    assert "ros__parameters" in raw["/controller_node"]


def test_round_trips() -> None:
    cfg = load_controller_config(overrides={"pd.gain": 2.0, "hci.mode": "ripple",
                                            "mode": "pd"})
    assert cfg.pd.gain == 2.0 and cfg.hci.mode == "ripple" and cfg.mode == "pd"
    assert ControllerConfig.from_flat(cfg.to_flat()) == cfg
    data = yaml.safe_load(cfg.to_yaml())["/controller_node"]["ros__parameters"]
    assert config_from_dict(data) == cfg
    flat = cfg.to_flat()
    assert "pd.gain" in flat and "speed.bandwidth_hz" in flat and "mode" in flat
    # ROS parameters arrive as ints sometimes: accepted as floats
    assert ControllerConfig.from_flat({"pd.gain": 2}).pd.gain == 2.0


def test_plain_mapping_file_and_partial_file(tmp_path) -> None:
    p = tmp_path / "c.yaml"
    p.write_text("pd:\n  gain: 3.0\nmode: none\n")
    cfg = load_controller_config(p)
    assert cfg.pd.gain == 3.0 and cfg.mode == "none" and cfg.pd.zeta == 1.0


@pytest.mark.parametrize("text, key, value", [
    ("/controller_node:\n  ros__parameters:\n    mode: turbo\n", "mode", "turbo"),
    ("/controller_node:\n  ros__parameters:\n    pd:\n      gain: -1.0\n", "gain", "-1.0"),
    ("/controller_node:\n  ros__parameters:\n    pd:\n      gain: fast\n", "gain", "fast"),
    ("/controller_node:\n  ros__parameters:\n    pd:\n      kp: 1.0\n", "pd.kp", ""),
    ("/controller_node:\n  ros__parameters:\n    colour: red\n", "colour", ""),
    ("/controller_node:\n  ros__parameters:\n    hci:\n      emf_feedforward: 1\n",
     "emf_feedforward", "1"),
    ("/controller_node:\n  ros__parameters:\n    speed:\n      feedback: gps\n", "feedback",
     "gps"),
    ("/controller_node:\n  ros__parameters:\n    loop_period_s: 0.0\n", "loop_period_s", "0.0"),
    ("/controller_node:\n  ros__parameters:\n    pd: 3\n", "pd", "3"),
    ("/controller_node:\n  params: {}\n", "ros__parameters", ""),
])
def test_bad_values_are_refused_with_file_key_value(tmp_path, text, key, value) -> None:
    p = tmp_path / "bad.yaml"
    p.write_text(text)
    with pytest.raises(ControllerConfigError) as exc:
        load_controller_config(p)
    msg = str(exc.value)
    assert str(p) in msg and key in msg and value in msg


def test_other_errors(tmp_path) -> None:
    with pytest.raises(ControllerConfigError, match="cannot read"):
        load_controller_config(tmp_path / "missing.yaml")
    p = tmp_path / "x.yaml"
    p.write_text("a: [\n")
    with pytest.raises(ControllerConfigError, match="invalid YAML"):
        load_controller_config(p)
    with pytest.raises(ControllerConfigError, match="unknown parameter 'pd.nope'"):
        ControllerConfig().with_overrides({"pd.nope": 1})
    with pytest.raises(ControllerConfigError, match="PdConfig.zeta"):
        PdConfig(zeta=0.0)
    with pytest.raises(ControllerConfigError, match="ControllerConfig.pd"):
        ControllerConfig(pd={"gain": 1.0})       # type: ignore[arg-type]
