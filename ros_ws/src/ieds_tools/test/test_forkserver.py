"""The fork server (``ieds_tools.launch.forkserver``): a forked child runs a module as
``python -m`` would (``__main__``, argv, its own environment, session, signal dispositions and
exit code), forks are refused while threads run, and the server runs commands, reports their
exit codes and kills one at its timeout. The forks run in a Python of their own (pytest's
process may hold threads of other tests)."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from ieds_tools.errors import LaunchError
from ieds_tools.launch.forkserver import ForkServer, module_of

HELPER = textwrap.dedent("""\
    import json, os, sys, time
    if sys.argv[1:2] == ["sleep"]:
        print("sleeping", flush=True)
        time.sleep(60)
    if sys.argv[1:2] == ["interrupt"]:
        raise KeyboardInterrupt
    print(json.dumps({"name": __name__, "argv": sys.argv, "env": dict(os.environ),
                      "own_session": os.getsid(0) == os.getpid(),
                      "comm": open("/proc/self/comm").read().strip()}))
    sys.exit(int(sys.argv[1]) if sys.argv[1:2] and sys.argv[1].isdigit() else 0)
    """)


def _helper(tmp_path: Path) -> Path:
    (tmp_path / "fs_helper.py").write_text(HELPER)
    return tmp_path


def _helper_env(tmp_path: Path) -> dict[str, str]:
    """This environment, with the helper module importable."""
    return dict(os.environ, PYTHONPATH=f"{_helper(tmp_path)}{os.pathsep}"
                f"{os.environ.get('PYTHONPATH', '')}")


def _in_fresh_python(tmp_path: Path, script: str, domain: int | None = None) -> dict:
    """Run ``script`` (it prints one JSON line last) in a new interpreter that can import the
    helper module (on ROS domain ``domain``, LOCALHOST, when given)."""
    env = _helper_env(tmp_path)
    if domain is not None:
        env.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    out = subprocess.run([sys.executable, "-c", textwrap.dedent(script)], env=env,
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_module_of_takes_python_dash_m_commands_only() -> None:
    assert module_of([sys.executable, "-m", "ieds_plant.plant_node", "--ros-args"]) == \
        "ieds_plant.plant_node"
    assert module_of(["/usr/bin/env", "-m", "x"]) is None
    assert module_of([sys.executable, "script.py"]) is None


def test_a_forked_child_runs_the_module_as_python_dash_m_would(tmp_path) -> None:
    res = _in_fresh_python(tmp_path, """
        import io, json, os, signal, sys
        from ieds_tools.launch.forkserver import spawn
        os.environ["LEAKED"] = "1"                      # the parent's, not the child's
        signal.signal(signal.SIGTERM, lambda *a: None)  # a parent handler must not stay
        env = {"PATH": os.environ["PATH"], "ONLY_CHILD": "yes"}
        real, sys.stdout = sys.stdout, io.StringIO()    # as pytest's capture replaces it
        p = spawn([sys.executable, "-m", "fs_helper", "7", "b"], env, "fs_helper")
        sys.stdout = real
        child = json.loads(p.stdout.readline())
        rc = p.wait(30)
        q = spawn([sys.executable, "-m", "fs_helper", "sleep"], env, "sleeper")
        assert q.stdout.readline().strip() == "sleeping"
        q.send_signal(signal.SIGTERM)
        k = spawn([sys.executable, "-m", "fs_helper", "interrupt"], env, "interrupted")
        out = k.stdout.read()
        print(json.dumps({"child": child, "rc": rc, "term_rc": q.wait(30), "kbi_rc": k.wait(30),
                          "kbi_out": out}))
        """)
    child = res["child"]
    assert child["name"] == "__main__"
    assert Path(child["argv"][0]).name == "fs_helper.py" and child["argv"][1:] == ["7", "b"]
    assert child["env"].get("ONLY_CHILD") == "yes" and "LEAKED" not in child["env"]
    assert child["own_session"] is True
    assert child["comm"] == "fs_helper"
    assert res["rc"] == 7
    assert res["term_rc"] == -15          # SIGTERM's default action, not the parent's handler
    assert res["kbi_rc"] == -2            # an uncaught KeyboardInterrupt ends it by SIGINT
    assert "KeyboardInterrupt" in res["kbi_out"]


def test_a_fork_is_refused_while_threads_run_or_for_other_commands(tmp_path) -> None:
    res = _in_fresh_python(tmp_path, """
        import json, sys, threading
        from ieds_tools.errors import LaunchError
        from ieds_tools.launch.forkserver import spawn
        errors = []
        try:
            spawn(["/bin/true"], {}, "x")
        except LaunchError as exc:
            errors.append(str(exc))
        stop = threading.Event()
        t = threading.Thread(target=stop.wait, name="busy-thread")
        t.start()
        try:
            spawn([sys.executable, "-m", "fs_helper"], {}, "x")
        except LaunchError as exc:
            errors.append(str(exc))
        stop.set()
        print(json.dumps(errors))
        """)
    assert len(res) == 2
    assert "python -m commands only" in res[0] and "/bin/true" in res[0]
    assert "busy-thread" in res[1] and "--spawn exec" in res[1]


@pytest.mark.ros
def test_no_fork_once_dds_ran_in_the_process(tmp_path, ros_domain_id) -> None:
    """Fast DDS keeps threads (``dds.shm.wdog``) and shared-memory state for the process's
    life: after one rclpy context came and went, a fork is refused with that reason, and the
    launcher's ``auto`` starts new processes instead."""
    res = _in_fresh_python(tmp_path, """
        import json, sys
        import rclpy
        from ieds_tools.errors import LaunchError
        from ieds_tools.launch import RunOptions, load_profile
        from ieds_tools.launch.forkserver import fork_hazards, spawn
        from ieds_tools.launch.supervisor import Launcher
        before = fork_hazards()
        launcher = Launcher(load_profile("sim"), RunOptions(mode="lockstep"), ".")
        forks_before = launcher.forks()
        ctx = rclpy.Context()
        rclpy.init(context=ctx)
        rclpy.create_node("fork_hazard_probe", context=ctx).destroy_node()
        rclpy.shutdown(context=ctx)
        try:
            spawn([sys.executable, "-m", "fs_helper"], {}, "x")
            err = ""
        except LaunchError as exc:
            err = str(exc)
        print(json.dumps({"before": before, "forks_before": forks_before,
                          "after": fork_hazards(), "forks_after": launcher.forks(),
                          "err": err}))
        """, ros_domain_id)
    assert res["before"] == [] and res["forks_before"] is True
    assert any("DDS started in this process" in h for h in res["after"]), res
    assert res["forks_after"] is False
    assert "DDS started" in res["err"] and "--spawn exec" in res["err"]


def test_spawn_in_this_process_names_the_threads_it_refuses_for() -> None:
    import threading

    import ieds_tools.launch.forkserver as fs

    stop = threading.Event()
    t = threading.Thread(target=stop.wait, name="pytest-side-thread")
    t.start()
    try:
        with pytest.raises(LaunchError, match="pytest-side-thread"):
            fs.spawn([sys.executable, "-m", "fs_helper"], {}, "x")
    finally:
        stop.set()
        t.join()


def test_the_server_runs_commands_reports_exit_codes_and_stops_one_at_its_timeout(
        tmp_path) -> None:
    env = _helper_env(tmp_path)
    server = ForkServer(modules=("ieds_tools.cli", "no_such_module_here"), env=env)
    try:
        assert server.preload_s > 0
        assert server.skipped == ["no_such_module_here"]     # skipped, said, still serving
        log = tmp_path / "a.log"
        assert server.run(["campaign", "--list"], env, log) == 0
        assert "paper" in log.read_text()
        bad = tmp_path / "b.log"
        code = server.run(["campaign", str(tmp_path / "missing.yaml")], env, bad)
        assert code != 0
        assert "missing.yaml" in bad.read_text()
        slow = tmp_path / "c.log"                 # SIGINT at the timeout: 124
        assert server.run(["sleep"], env, slow, timeout_s=1.0, module="fs_helper") == 124
        assert "sleeping" in slow.read_text() and "KeyboardInterrupt" in slow.read_text()
        again = tmp_path / "d.log"                # still serving after the stop
        assert server.run(["3"], env, again, module="fs_helper", timeout_s=60.0) == 3
        assert json.loads(again.read_text())["name"] == "__main__"
        assert server.alive()
        with pytest.raises(LaunchError, match="bad request"):   # a protocol error closes it
            server.run(["campaign", "--list"], env, tmp_path / "no" / "such" / "dir.log")
        assert not server.alive()
    finally:
        server.close()
    assert not server.alive()


def test_an_interrupted_client_stops_the_command_and_the_server(tmp_path) -> None:
    """Ctrl-C (here: any exception) while the client waits: the command gets SIGINT, the server
    is closed -- nothing keeps running behind a campaign that was stopped."""
    import signal
    import time

    env = _helper_env(tmp_path)
    server = ForkServer(modules=("ieds_tools.cli",), env=env)
    log = tmp_path / "slow.log"

    def interrupt(*_: object) -> None:
        raise RuntimeError("interrupted")

    old = signal.signal(signal.SIGALRM, interrupt)
    try:
        signal.setitimer(signal.ITIMER_REAL, 1.0)
        with pytest.raises(RuntimeError, match="interrupted"):
            server.run(["sleep"], env, log, module="fs_helper")
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0.0)
        signal.signal(signal.SIGALRM, old)
        server.close()
    assert not server.alive()
    end = time.monotonic() + 10.0
    while time.monotonic() < end and "KeyboardInterrupt" not in log.read_text():
        time.sleep(0.05)
    assert "sleeping" in log.read_text() and "KeyboardInterrupt" in log.read_text()


def test_two_replies_that_arrive_together_are_both_taken() -> None:
    """A command that ends at once: the server's two replies can reach the pipe together; the
    second must come from what was read, not from a wait for more (which would time out)."""
    r, w = os.pipe()
    try:
        os.write(w, b'{"pid": 12}\n{"returncode": 3}\n{"ret')
        server = ForkServer.__new__(ForkServer)      # the reader alone, without a process
        server._fd, server._buf = r, b""
        server._proc = None  # type: ignore[assignment]
        assert server._read(5.0) == {"pid": 12}
        assert server._read(0.001) == {"returncode": 3}
        assert server._read(0.001) is None             # half a line: not a reply yet
        os.write(w, b'urncode": 0}\n')
        assert server._read(5.0) == {"returncode": 0}
    finally:
        os.close(r)
        os.close(w)


@pytest.mark.ros
def test_the_campaign_runs_a_run_as_a_new_process_when_its_fork_server_fails(
        tmp_path, ros_domain_id) -> None:
    """A fork server that fails (here: it stops answering) costs the run nothing: the runner
    closes it, says so in the run's log and starts the run as a new process."""
    from ieds_tools.campaign import load_campaign
    from ieds_tools.campaign.runner import execute_run

    path = tmp_path / "c.yaml"
    path.write_text(textwrap.dedent("""\
        name: fallback
        defaults: {profile: sim, scenario: steady_3000rpm_40Nm, controller: none}
        cases:
          - id: bad-params
            set: {plant_node: {solver.dt_s: -1.0}}
        """))
    case = load_campaign(path).cases[0]

    class Failing:
        closed = False

        def alive(self) -> bool:
            return not self.closed

        def run(self, *args, **kwargs) -> int:
            self.closed = True
            raise LaunchError("the fork server (pid 1) did not report the end of command 2")

    server = Failing()
    info = execute_run(case, tmp_path / "run", ros_domain_id, "off",
                       server)  # type: ignore[arg-type]
    text = (tmp_path / "run" / "launch.log").read_text()
    assert "did not report the end" in text and "starts again as a new process" in text
    assert info.returncode == 2, text[-2000:]         # the run itself: refused parameters
    assert "dt_s" in text
