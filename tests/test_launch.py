"""Launch profiles, parameter files, the ROS launch file's consistency with the profile, and
parameter validation on the running nodes (refusals with a reason)."""
from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
import types
from pathlib import Path

import pytest
import yaml

from ieds_tools.launch import (
    MANAGED_EXECUTABLES,
    LaunchError,
    RunOptions,
    command_options,
    effective_mode,
    load_profile,
    node_command,
    realtime_only,
    resolve_param_file,
    run_options,
)

ROOT = Path(__file__).resolve().parents[1]
BRINGUP = ROOT / "ros_ws" / "src" / "ieds_bringup"


def test_sim_profile_nodes_and_parameter_files() -> None:
    prof = load_profile("sim")
    assert prof.primary == "plant_node"
    assert [n.name for n in prof.nodes] == ["plant_node", "controller_node", "recorder_node"]
    assert prof.node("recorder_node").when == "record"
    for spec in prof.nodes:
        files = [resolve_param_file(r) for r in spec.parameters]
        assert files, spec.name
        for f in files:
            data = yaml.safe_load(f.read_text())
            assert list(data) == [f"/{spec.name}"], f
            assert isinstance(data[f"/{spec.name}"]["ros__parameters"], dict), f
        cmd = node_command(spec, files)
        assert cmd[:2] == [sys.executable, "-m"] and "--ros-args" in cmd
        assert importlib.util.find_spec(cmd[2]) is not None
    with pytest.raises(LaunchError, match="unknown launch profile"):
        load_profile("nope")


#: Profiles that load_profile refuses: (the profile's one node, what the error says).
BAD_NODES = [
    ("{name: a, package: ieds_plant}", "lacks executable"),
    ("{name: a, package: p, executable: e, parameters: [nocolon.yaml]}", "package:path"),
    ("{name: a, package: p, executable: e, kind: shell}",
     "kind 'shell' must be one of ros, command"),
    ("{name: a, package: p, executable: e, args: [--x]}", "only a node of kind command"),
    ("{name: a, package: p, executable: e, kind: command, parameters: ['p:x.yaml']}",
     "takes args, not ROS parameter files"),
]


@pytest.mark.parametrize(("node", "error"), BAD_NODES)
def test_profile_validation(tmp_path, node: str, error: str) -> None:
    bad = tmp_path / "p.yaml"
    bad.write_text(f"profile: x\nnodes:\n  - {node}\n")
    with pytest.raises(LaunchError, match=error):
        load_profile(bad)


def test_two_process_sim_can_profile() -> None:
    """sim-can-2p: the emulator is an `ieds bench-emulator` process (no ROS) on the run's
    ieds_local channel, which the bridge gets too; the emulator gets the scenario's operating
    point and prints its summary; the bridge stays the managed primary, real time only."""
    prof = load_profile("sim-can-2p")
    emu, bridge = prof.node("bench_emulator"), prof.node("bridge_node")
    assert (emu.kind, emu.executable, emu.parameters) == ("command", "bench-emulator", ())
    assert bridge.kind == "ros" and bridge.executable in MANAGED_EXECUTABLES
    assert prof.primary == "bridge_node" and realtime_only(prof)
    opts = RunOptions(scenario="steady_3000rpm_40Nm", controller="pd-hci", mode="lockstep",
                      parameter_set="paper", duration_s=10.0)
    assert effective_mode(opts, prof)[0] == "realtime"
    over = run_options(opts, prof)
    channel = over["bench_emulator"]["channel"]
    assert channel.startswith("ieds-") and over["bridge_node"]["channel"] == channel
    assert "mode" not in over["bridge_node"]                 # no in-process emulator to tick
    assert over["bridge_node"]["duration_s"] == 10.0
    assert "lifecycle.autostart" not in over["bench_emulator"]
    cmd = node_command(emu, [], over["bench_emulator"])
    assert cmd[:4] == [sys.executable, "-m", "ieds_tools.cli", "bench-emulator"]
    assert "--ros-args" not in cmd
    args = cmd[4:]
    assert args[:2] == ["--profile", "bench_local.yaml"]
    for flag, val in (("--channel", channel), ("--scenario", "steady_3000rpm_40Nm"),
                      ("--params", "paper"), ("--status-period", "0")):
        assert args[args.index(flag) + 1] == val
    assert "--summary" in args
    bridge_params: dict[str, object] = {}
    for ref in bridge.parameters:
        bridge_params.update(yaml.safe_load(resolve_param_file(ref).read_text())
                             ["/bridge_node"]["ros__parameters"])
    assert bridge_params["profile"] == "bench_local.yaml"
    assert bridge_params["emulator"] == {"enabled": False}
    assert run_options(opts, prof)["bench_emulator"]["channel"] != channel   # one per run


def test_spawn_choices_are_the_launchers() -> None:
    import argparse

    from ieds_tools.commands.launch import add_arguments
    from ieds_tools.launch.supervisor import SPAWN_MODES

    p = argparse.ArgumentParser()
    add_arguments(p)
    (spawn,) = [a for a in p._actions if "--spawn" in a.option_strings]
    assert tuple(spawn.choices or ()) == SPAWN_MODES and spawn.default == "auto"
    with pytest.raises(LaunchError, match="--spawn must be one of"):
        from ieds_tools.launch.supervisor import Launcher

        Launcher(load_profile("sim"), RunOptions(spawn="vfork"), Path("."))


def test_command_options() -> None:
    assert command_options({"a": 1, "b": True, "c": False, "d": None}) == ["--a", "1", "--b"]


def test_options_become_node_parameters() -> None:
    prof = load_profile("sim")
    over = run_options(RunOptions(scenario="load_reversal", controller="pd", mode="lockstep",
                                  rate_hz=500.0, record="/tmp/x"), prof)
    p, c, r = over["plant_node"], over["controller_node"], over["recorder_node"]
    assert p["mode"] == "lockstep" and p["duration_s"] == 6.0 and p["road_load"] is False
    assert p["initial_speed_rad_s"] == pytest.approx(314.159265, rel=1e-6)
    assert p["initial_load_nm"] == 40.0 and p["wait_for_recorder"] is True
    assert p["solver.loop_period_s"] == c["loop_period_s"] == 0.002
    assert c["use_sim_time"] is True and c["mode"] == "pd" and c["scenario"] == "load_reversal"
    # the first command starts from the plant's operating-point torque (no road load: 40 N·m)
    assert c["start_torque_source"] == "parameter"
    assert c["initial_torque_nm"] == pytest.approx(40.0, abs=1e-9)
    # the launcher sets the bag only: the recorder's own default (every contract topic, /clock
    # included) decides what is recorded
    assert r["bag_path"] == "/tmp/x" and "topics" not in r
    rt = run_options(RunOptions(scenario="steady_3000rpm_40Nm", mode="realtime",
                                duration_s=1.5), prof)
    assert "recorder_node" not in rt and rt["plant_node"]["duration_s"] == 1.5
    assert rt["controller_node"]["use_sim_time"] is False
    assert rt["plant_node"]["wait_for_recorder"] is False
    rtr = run_options(RunOptions(mode="realtime", record="/tmp/y"), prof)
    assert "/clock" not in rtr["recorder_node"]["topics"]
    for bad, match in ((RunOptions(mode="fast"), "--mode"),
                       (RunOptions(controller="pid"), "--controller"),
                       (RunOptions(scenario="nope"), "nope"),
                       (RunOptions(duration_s=-1.0), "--duration"),
                       (RunOptions(rate_hz=0.5), "--rate")):
        with pytest.raises(LaunchError, match=match):
            run_options(bad, prof)


def test_cpu_pins_put_the_loop_ends_on_cpus_of_their_own(tmp_path, monkeypatch) -> None:
    from ieds_tools.launch import Launcher

    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {3, 1, 6})
    prof = load_profile("sim")

    def envs(**kw):
        lau = Launcher(prof, RunOptions(record="/tmp/x", **kw), tmp_path, env={})
        return {n.name: lau.node_env(n).get("IEDS_CPU_AFFINITY") for n in prof.nodes}

    pinned = {"plant_node": "1", "controller_node": "3", "recorder_node": None}
    assert envs(mode="lockstep") == pinned                      # auto: on in lockstep
    assert envs(mode="realtime") == dict.fromkeys(pinned)       # auto: off in real time
    assert envs(mode="realtime", pin_cpus="on") == pinned
    assert envs(mode="lockstep", pin_cpus="off") == dict.fromkeys(pinned)
    simcan = load_profile("sim-can")
    lau = Launcher(simcan, RunOptions(mode="lockstep"), tmp_path, env={})
    assert lau.cpu_pins() == {"bridge_node": 1, "controller_node": 3}
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0})
    assert envs(mode="lockstep") == dict.fromkeys(pinned)       # one CPU: no pins
    with pytest.raises(LaunchError, match="--pin-cpus"):
        Launcher(prof, RunOptions(pin_cpus="yes"), tmp_path, env={}).cpu_pins()


def test_apply_cpu_affinity_pins_or_warns(capsys) -> None:
    from ieds_common.environment import apply_cpu_affinity

    before = os.sched_getaffinity(0)
    try:
        one = min(before)
        assert apply_cpu_affinity(str(one)) == {one} and os.sched_getaffinity(0) == {one}
        assert apply_cpu_affinity("") == set()
        assert apply_cpu_affinity("x,1") == set()
        assert "IEDS_CPU_AFFINITY='x,1' not applied" in capsys.readouterr().err
    finally:
        os.sched_setaffinity(0, before)


# --- the ROS launch file against the profile (launch / launch_ros stubbed) --------------------

class _Action:
    def __init__(self, *args, **kwargs) -> None:
        self.args, self.kwargs = args, kwargs


def _stub_modules(monkeypatch) -> None:
    mods = {
        "launch": {"LaunchDescription": type("LaunchDescription", (_Action,), {})},
        "launch.actions": {n: type(n, (_Action,), {}) for n in (
            "DeclareLaunchArgument", "EmitEvent", "OpaqueFunction", "RegisterEventHandler",
            "SetEnvironmentVariable")},
        "launch.event_handlers": {"OnProcessExit": type("OnProcessExit", (_Action,), {})},
        "launch.events": {"Shutdown": type("Shutdown", (_Action,), {})},
        "launch_ros": {},
        "launch_ros.actions": {"Node": type("Node", (_Action,), {})},
    }
    for name, attrs in mods.items():
        m = types.ModuleType(name)
        for k, v in attrs.items():
            setattr(m, k, v)
        monkeypatch.setitem(sys.modules, name, m)


def _launch_module(monkeypatch):
    _stub_modules(monkeypatch)
    spec = importlib.util.spec_from_file_location("sim_launch", BRINGUP / "launch" /
                                                  "sim.launch.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


# Each case: the launch arguments, the RunOptions `ieds launch` gets for the same request (its
# command line written out, not derived from the launch file), and parameters stated outright.
_B1 = str(Path("/tmp/bags").resolve() / "b1")
LAUNCH_CASES = [
    ({"scenario": "steady_3000rpm_40Nm", "controller": "pd-hci", "mode": "lockstep",
      "record": "b1", "bag_dir": "/tmp/bags"},
     RunOptions(scenario="steady_3000rpm_40Nm", controller="pd-hci", mode="lockstep",
                record=_B1),
     {"plant_node": {"mode": "lockstep", "duration_s": 3.0, "wait_for_recorder": True},
      "controller_node": {"mode": "pd-hci", "use_sim_time": True},
      "recorder_node": {"bag_path": _B1}}),
    ({"scenario": "load_reversal", "controller": "none", "mode": "realtime", "rate": "500",
      "duration": "2.0"},
     RunOptions(scenario="load_reversal", controller="none", mode="realtime", rate_hz=500.0,
                duration_s=2.0),
     {"plant_node": {"mode": "realtime", "duration_s": 2.0, "solver.loop_period_s": 0.002,
                     "wait_for_recorder": False},
      "controller_node": {"mode": "none", "loop_period_s": 0.002, "use_sim_time": False}}),
    ({}, RunOptions(),
     {"plant_node": {"mode": "lockstep", "wait_for_recorder": False},
      "controller_node": {"use_sim_time": True}}),
]


@pytest.mark.parametrize(("cfg", "opts", "stated"), LAUNCH_CASES,
                         ids=["record-lockstep", "realtime-rate", "defaults"])
def test_launch_file_matches_the_profile(monkeypatch, cfg, opts, stated) -> None:
    mod = _launch_module(monkeypatch)
    ld = mod.generate_launch_description()
    acts = ld.args[0]
    declared = {a.args[0] for a in acts if type(a).__name__ == "DeclareLaunchArgument"}
    assert declared == {"scenario", "controller", "mode", "rate", "duration", "record",
                        "bag_dir"}
    opaque = [a for a in acts if type(a).__name__ == "OpaqueFunction"][0]
    ctx = types.SimpleNamespace(launch_configurations=cfg)
    nodes = [a for a in opaque.kwargs["function"](ctx) if type(a).__name__ == "Node"]
    # the launch arguments mean what the same `ieds launch` options mean
    assert mod.options_from(cfg) == opts
    prof = load_profile("sim")
    expect = run_options(opts, prof)               # what `ieds launch` passes each node
    enabled = [n for n in prof.nodes if n.enabled(opts.conditions())]
    assert [n.kwargs["name"] for n in nodes] == [n.name for n in enabled]
    assert {n.name for n in enabled} == set(stated) | ({"recorder_node"} if opts.record
                                                       else set())
    for node, spec in zip(nodes, enabled):
        kw = node.kwargs
        assert (kw["package"], kw["executable"]) == (spec.package, spec.executable)
        files = [p for p in kw["parameters"] if isinstance(p, str)]
        assert files == [str(resolve_param_file(r)) for r in spec.parameters]
        dicts = [p for p in kw["parameters"] if isinstance(p, dict)]
        got = dicts[0] if dicts else {}
        want = dict(expect.get(spec.name, {}))
        if spec.executable in MANAGED_EXECUTABLES:      # no lifecycle manager in ros2 launch
            assert want.pop("lifecycle.autostart") is False    # ieds launch drives them
            assert got["lifecycle.autostart"] is True          # they bring themselves up
            want["lifecycle.autostart"] = True
        assert got == want
        for key, value in stated.get(spec.name, {}).items():
            assert got[key] == pytest.approx(value), (spec.name, key)
        if not cfg:                  # nothing asked: the parameter files' settings stand
            assert not {"duration_s", "scenario", "solver.loop_period_s"} & set(got), got
    handlers = [a for a in opaque.kwargs["function"](ctx)
                if type(a).__name__ == "RegisterEventHandler"]
    assert handlers and handlers[0].args[0].kwargs["target_action"].kwargs["name"] == \
        "plant_node"


def test_bringup_package_is_complete() -> None:
    assert (BRINGUP / "resource" / "ieds_bringup").is_file()
    xml = (BRINGUP / "package.xml").read_text()
    assert "<name>ieds_bringup</name>" in xml and "ament_python" in xml
    for dep in ("launch_ros", "ieds_plant", "ieds_controller", "ieds_bench_bridge",
                "ieds_tools"):
        assert f"<exec_depend>{dep}</exec_depend>" in xml
    setup = (BRINGUP / "setup.py").read_text()
    assert "launch/*.launch.py" in setup and "resource/" in setup
    # every package is registered in the colcon workspace (the base and tools packages live
    # there; the others are linked)
    for pkg in ("ieds_common", "ieds_plant", "ieds_controller", "ieds_bench_bridge",
                "ieds_tools"):
        assert (ROOT / "ros_ws" / "src" / pkg / "package.xml").is_file()
        assert (ROOT / "ros_ws" / "src" / pkg / "resource" / pkg).is_file()


# --- parameters on the running nodes ------------------------------------------------------------

def _ros_env(dom: int) -> dict[str, str]:
    env = dict(os.environ)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["ROS_DOMAIN_ID"] = str(dom)
    return env


NODES_IN_PROCESS = r'''
import json, sys
import rclpy
from rclpy.parameter import Parameter
from ieds_common import node as rn
from ieds_plant.plant_node import PlantNode
from ieds_controller.controller_node import ControllerNode
from ieds_tools.launch import load_profile, resolve_param_file
import yaml

def flat(d, pre=""):
    for k, v in d.items():
        if isinstance(v, dict):
            yield from flat(v, pre + k + ".")
        else:
            yield pre + k
out = {}
prof = load_profile("sim")
for name, cls in (("plant_node", PlantNode), ("controller_node", ControllerNode)):
    files = [resolve_param_file(r) for r in prof.node(name).parameters]
    args = ["x", "--ros-args"] + sum((["--params-file", str(f)] for f in files), [])
    rn.init_ros(args)
    node = cls(rn.StopFlag())
    keys = set()
    for f in files:
        keys |= set(flat(yaml.safe_load(f.read_text())["/" + name]["ros__parameters"]))
    out[name] = {"undeclared": sorted(k for k in keys if not node.has_parameter(k))}
    trials = {
        "plant_node": [Parameter("stage1.rb_p_mm", value=0.0),
                       Parameter("motor.rs_ohm", value=-1.0),
                       Parameter("solver.dt_s", value=1e-5),
                       Parameter("fallback", value="brake"),
                       Parameter("motor.rs_ohm", value=0.04)],
        "controller_node": [Parameter("pd.derivative_on", value="sometimes"),
                            Parameter("pd.zeta", value=-1.0),
                            Parameter("scenario", value="runup"),
                            Parameter("pd.zeta", value=0.9)],
    }[name]
    res = node.set_parameters(trials)
    out[name]["results"] = [[r.successful, r.reason] for r in res]
    desc = node.describe_parameters(["motor.rs_ohm" if name == "plant_node" else "pd.zeta"])[0]
    out[name]["range"] = [desc.floating_point_range[0].from_value,
                          desc.floating_point_range[0].to_value]
    node.destroy_node()
    rclpy.shutdown()
print("RESULT " + json.dumps(out))
'''


@pytest.mark.ros
def test_param_files_are_declared_and_bad_sets_are_refused_with_a_reason(ros_domain_id) -> None:
    res = subprocess.run([sys.executable, "-c", NODES_IN_PROCESS], env=_ros_env(ros_domain_id),
                         capture_output=True, text=True, timeout=120)
    line = [x for x in res.stdout.splitlines() if x.startswith("RESULT ")]
    assert line, res.stderr[-3000:]
    import json

    out = json.loads(line[0][7:])
    p, c = out["plant_node"], out["controller_node"]
    assert p["undeclared"] == [] and c["undeclared"] == []
    (ok1, r1), (ok2, r2), (ok3, r3), (ok4, r4), (ok5, _) = p["results"]
    assert not ok1 and "rb_p_mm and rb_g_mm" in r1          # PlantParams cross-field check
    assert not ok2 and "rs_ohm" in r2                       # the descriptor's range
    assert not ok3 and "read-only" in r3.lower()
    assert not ok4 and "zero_ramp" in r4
    assert ok5
    assert p["range"][0] == 0.0
    (c1, s1), (c2, s2), (c3, s3), (c4, _) = c["results"]
    assert not c1 and "measurement" in s1                   # the choices, from the config
    assert not c2 and "zeta" in s2
    assert not c3 and "read-only" in s3.lower()
    assert c4


@pytest.mark.ros
def test_invalid_parameter_file_exits_2_with_the_reason(tmp_path, ros_domain_id) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("/plant_node:\n  ros__parameters:\n    inverter:\n      v_dc_v: 0.0\n")
    res = subprocess.run([sys.executable, "-m", "ieds_plant.plant_node", "--ros-args",
                          "--params-file", str(bad)], env=_ros_env(ros_domain_id),
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 2, res.stderr[-2000:]
    assert "v_dc_v" in res.stderr and "invalid parameters" in res.stderr
    bad.write_text("/controller_node:\n  ros__parameters:\n    scenario: no_such_scenario\n")
    res = subprocess.run([sys.executable, "-m", "ieds_controller.controller_node",
                          "--ros-args", "--params-file", str(bad)], env=_ros_env(ros_domain_id),
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 2 and "no_such_scenario" in res.stderr, res.stderr[-2000:]


@pytest.mark.ros
def test_runs_are_graded_and_a_run_beyond_its_limits_never_reports_ok(
        tmp_path, ros_domain_id) -> None:
    """A real-time run held to an impossible limit (command age p99 0 ms) exits 5 with the
    violated limit named and its bag marked invalid; a lockstep run is graded valid."""
    def run(name: str, *extra: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            [sys.executable, "-m", "ieds_tools.cli", "launch", "sim", "--scenario",
             "steady_3000rpm_40Nm", "--controller", "pd-hci", "--duration", "0.4", "--record",
             name, "--bag-dir", str(tmp_path), "--no-progress", *extra],
            env=_ros_env(ros_domain_id), capture_output=True, text=True, timeout=240)

    def verdict(name: str) -> dict[str, str]:
        meta = yaml.safe_load((tmp_path / name / "metadata.yaml").read_text())
        return meta["rosbag2_bagfile_information"]["custom_data"]

    bad = run("rt", "--mode", "realtime", "--limit", "command_age_ms_p99=0")
    assert bad.returncode == 5, bad.stderr[-3000:]
    assert "run INVALID" in bad.stderr and "command age p99 [ms]" in bad.stderr
    assert "[launch] ok" not in bad.stderr
    assert verdict("rt")["ieds.run.valid"] == "false"
    assert "command_age_ms_p99" in verdict("rt")["ieds.run.reasons"]
    good = run("ls", "--mode", "lockstep")
    assert good.returncode == 0, good.stderr[-3000:]
    assert "run valid" in good.stderr and verdict("ls")["ieds.run.valid"] == "true"
    # every run ends with each process's CPU (from /proc), the launcher's own included
    import json

    for name, res in (("rt", bad), ("ls", good)):
        assert "[launch] CPU, % of one core" in res.stderr, res.stderr[-2000:]
        cpu = json.loads((tmp_path / f"{name}.launch" / "cpu.json").read_text())
        assert set(cpu) == {"plant_node", "controller_node", "recorder_node", "launcher"}
        assert all(c["pct"] >= 0 and c["window_s"] > 0 for c in cpu.values()), cpu
        assert cpu["plant_node"]["pct"] > cpu["launcher"]["pct"], cpu


def _contract_messages(bag: Path) -> dict[str, list[bytes]]:
    """Every message of a bag by topic, read with the ``mcap`` package (not our reader)."""
    from mcap.reader import make_reader

    out: dict[str, list[bytes]] = {}
    for f in sorted(bag.glob("*.mcap")):
        with open(f, "rb") as fh:
            for _, channel, message in make_reader(fh).iter_messages(log_time_order=False):
                out.setdefault(channel.topic, []).append(message.data)
    return out


@pytest.mark.ros
def test_forked_nodes_run_the_same_lockstep_run_as_new_processes(tmp_path, ros_domain_id) -> None:
    """``--spawn fork`` (nodes forked from the launcher after one import) records the same
    bytes on every topic but /diagnostics (wall-clock figures) as ``--spawn exec``, and a
    forked node's failure still fails the run with its exit code and reason."""
    def run(name: str, *extra: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            [sys.executable, "-m", "ieds_tools.cli", "launch", "sim", "--scenario",
             "load_reversal", "--controller", "pd-hci", "--duration", "0.3", "--record", name,
             "--bag-dir", str(tmp_path), "--no-progress", "--mode", "lockstep", *extra],
            env=_ros_env(ros_domain_id), capture_output=True, text=True, timeout=240)

    runs = {spawn: run(spawn, "--spawn", spawn) for spawn in ("exec", "fork")}
    for spawn, res in runs.items():
        assert res.returncode == 0, (spawn, res.stderr[-3000:])
        assert "run valid" in res.stderr, res.stderr[-2000:]
    a, b = (_contract_messages(tmp_path / s) for s in ("exec", "fork"))
    assert set(a) == set(b) and "/ieds/state" in a and "/ieds/command" in a
    for topic in a:
        if topic != "/diagnostics":
            assert a[topic] == b[topic], topic
    assert len(a["/ieds/state"]) == 301
    cmdline = (tmp_path / "fork.launch" / "plant_node.log").read_text().splitlines()[0]
    assert "ieds_plant.plant_node" in cmdline         # the log says what ran, as with exec
    bad = run("bad", "--spawn", "fork", "--set", "plant_node:solver.dt_s=-1.0")
    assert bad.returncode == 2, bad.stderr[-3000:]
    assert "plant_node" in bad.stderr and "dt_s" in bad.stderr, bad.stderr[-3000:]
