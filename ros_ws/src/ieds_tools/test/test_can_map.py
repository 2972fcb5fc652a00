"""``ieds can-map``: the vendor DBC listed, a skeleton mapping guessed from it (the guesses are
the example bench's own mapping, the checksum algorithms left to fill), ``--check`` of a bench
profile; ``ieds launch --bench-profile`` on each launch profile's bus."""
from __future__ import annotations

import argparse
import copy
import json
import warnings

import pytest
import yaml

from ieds_bench_bridge.can.profile import CONFIG_DIR, profile_from_mapping
from ieds_tools import cli
from ieds_tools.commands import can_map

VENDOR_DBC = CONFIG_DIR / "vendor_example.dbc"
VENDOR_MAP = yaml.safe_load((CONFIG_DIR / "vendor_example_map.yaml").read_text())


def _args(**kw) -> argparse.Namespace:
    base = {"dbc": None, "out": None, "force": False, "check": None, "json": False}
    return argparse.Namespace(**{**base, **kw})


def test_listing_and_a_skeleton_whose_guesses_are_the_example_mapping(tmp_path,
                                                                      capsys) -> None:
    out = tmp_path / "skel.yaml"
    assert can_map.main(_args(dbc=str(VENDOR_DBC), out=str(out))) == 0
    listing = capsys.readouterr().out
    assert "INV_PhaseFD  0x18FF0110x  64 B  CAN FD  1 ms  sender INV" in listing
    assert "Vs_VehSpd" in listing and "float" in listing and "page [1]" in listing
    text = out.read_text()
    assert "# guess" in text and "algorithm: FILL_IN" in text
    skel = yaml.safe_load(text)
    want = VENDOR_MAP["roles"]
    guessed = skel["roles"]
    assert skel["host_node"] == "PC"
    agree = [r for r in guessed if r in want and guessed[r]["signal"] == want[r]["signal"]
             and guessed[r]["message"] == want[r]["message"]]
    assert len(agree) == len(guessed) == 47, set(guessed) - set(agree)
    for role in ("enable_request", "inverter_state", "dyn_mode", "dyn_state"):
        assert guessed[role]["values"] == want[role]["values"], role
    # every counter and checksum signal found; with the algorithms filled in (and the
    # phase-current batch, which it leaves out) the skeleton is the example bench's mapping
    for name, prot in VENDOR_MAP["protection"]["messages"].items():
        assert skel["protection"]["messages"][name]["counter"] == prot["counter"], name
        if "checksum" in prot:
            assert skel["protection"]["messages"][name]["checksum"]["signal"] == \
                prot["checksum"]["signal"]
    skel["protection"] = copy.deepcopy(VENDOR_MAP["protection"])
    skel["roles"]["phase_current_batch"] = VENDOR_MAP["roles"]["phase_current_batch"]
    skel["roles"]["shaft_torque"]["sign"] = -1          # the flange's sign: the vendor's docs
    raw = {**yaml.safe_load((CONFIG_DIR / "bench_vendor_fd.yaml").read_text()), "mapping": skel}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        prof = profile_from_mapping(raw, source=CONFIG_DIR / "bench_vendor_fd.yaml")
    assert set(prof.bench_map.bindings) == set(
        profile_from_mapping({**raw, "mapping": VENDOR_MAP},
                             source=CONFIG_DIR / "bench_vendor_fd.yaml").bench_map.bindings)
    # an existing file is not replaced without --force
    assert can_map.main(_args(dbc=str(VENDOR_DBC), out=str(out))) == 1


def test_check_reports_the_bench_and_refuses_a_bad_mapping(tmp_path, capsys) -> None:
    assert can_map.main(_args(check="bench_vendor_fd.yaml", json=True)) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["bus_load_pct"] == pytest.approx(66.2, abs=0.05)
    assert rep["roles"]["motor_speed"]["unit"] == "rpm"
    assert rep["roles"]["motor_speed"]["si_unit"] == "rad/s"
    assert rep["protection"]["PC_DynoCmd"].endswith("e2e_p01 (data id 0x0B20, mode both)")
    assert any("no wheel angle" in n for n in rep["lacks"])
    bad = copy.deepcopy(VENDOR_MAP)
    bad["roles"]["motor_speed"]["unit"] = "Nm"
    (tmp_path / "map.yaml").write_text(yaml.safe_dump(bad))
    raw = yaml.safe_load((CONFIG_DIR / "bench_vendor_fd.yaml").read_text())
    raw.update(dbc=str(VENDOR_DBC), mapping="map.yaml")
    (tmp_path / "bench.yaml").write_text(yaml.safe_dump(raw))
    assert cli.main(["can-map", "--check", str(tmp_path / "bench.yaml")]) == 1
    err = capsys.readouterr().err
    assert "role motor_speed -> INV_Fast.Fast_MotSpd: unit 'Nm' of Fast_MotSpd does not " \
           "convert to rad/s" in err


@pytest.mark.parametrize("launch, interface", [("sim-can", "virtual"),
                                               ("sim-can-2p", "ieds_local"), ("hil", "")])
def test_bench_profile_option_on_each_launch_profile(launch, interface) -> None:
    from ieds_tools.launch import LaunchError, RunOptions, load_profile, run_options

    prof = load_profile(launch)
    over = run_options(RunOptions(scenario="load_reversal", mode="realtime",
                                  bench_profile="bench_vendor_fd"), prof)
    path = str((CONFIG_DIR / "bench_vendor_fd.yaml").resolve())
    assert over["bridge_node"]["profile"] == path
    assert over["bridge_node"]["interface"] == interface
    if launch == "sim-can-2p":
        assert over["bench_emulator"]["profile"] == path
        assert over["bench_emulator"]["interface"] == "ieds_local"
    with pytest.raises(LaunchError, match=r"--bench-profile bench_vendor_fd.yaml: .* too "
                                          r"narrow|--bench-profile 'nope': no such profile"):
        run_options(RunOptions(bench_profile="nope"), prof)


def test_launch_check_starts_nothing(capsys) -> None:
    assert cli.main(["launch", "sim-can-2p", "--bench-profile", "bench_vendor_classic.yaml",
                     "--scenario", "load_reversal", "--check"]) == 0
    out = capsys.readouterr()
    assert "bench profile vendor-example-classic" in out.out
    assert "bus ieds_local:" in out.out                  # sim-can-2p: between the processes
    assert "nothing started" in out.err
    assert cli.main(["launch", "sim-can", "--scenario", "nope", "--check"]) == 1
