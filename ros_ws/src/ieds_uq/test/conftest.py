"""Shared fixtures of the sweep-engine tests: short scenarios, specs, one local cluster."""
from __future__ import annotations

from pathlib import Path

import pytest
import yaml

STEADY = {
    "name": "steady_short", "duration_s": 0.4, "road_load": False,
    "initial": {"speed_rpm": 3000.0, "load_torque_nm": 40.0},
    "speed_reference": [{"t_s": 0.0, "speed_rpm": 3000.0}],
    "load_torque": [{"t_s": 0.0, "torque_nm": 40.0}],
    "windows": {"fluctuation": [0.2, 0.35], "thd": [0.2, 0.25]},
}
REVERSAL = {
    "name": "reversal_short", "duration_s": 0.6, "road_load": False,
    "initial": {"speed_rpm": 3000.0, "load_torque_nm": 40.0},
    "speed_reference": [{"t_s": 0.0, "speed_rpm": 3000.0}],
    "load_torque": [{"t_s": 0.0, "torque_nm": 40.0}, {"t_s": 0.3, "torque_nm": -40.0}],
    "windows": {"fluctuation": [0.1, 0.25], "before_step": [0.1, 0.3],
                "after_step": [0.3, 0.6], "final": [0.5, 0.6]},
    "events": {"load_step": 0.3},
}


@pytest.fixture(scope="session")
def short_scenarios(tmp_path_factory) -> list[Path]:
    """Two short scenario files (the Section 4.1 ones, cut to 0.4 / 0.6 s)."""
    d = tmp_path_factory.mktemp("scenarios")
    out = []
    for sc in (STEADY, REVERSAL):
        p = d / f"{sc['name']}.yaml"
        p.write_text(yaml.safe_dump(sc))
        out.append(p)
    return out


@pytest.fixture
def write_spec():
    """``write_spec(path, data)``: a spec dict as a YAML file (returns the path)."""
    def write(path: Path, data: dict) -> Path:
        path.write_text(yaml.safe_dump(data, sort_keys=False))
        return path

    return write


@pytest.fixture(scope="session")
def client2():
    """One local cluster of two worker processes on 127.0.0.1 for the pipeline tests."""
    from ieds_uq.engine import start_local_cluster

    cluster, client = start_local_cluster(2)
    yield client
    client.close()
    cluster.close()
