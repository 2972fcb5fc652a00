"""Process supervision of ``ieds launch``: start a profile's nodes, bring the managed ones up,
watch them, grade the run, stop them (:class:`Launcher`; the package docstring says what a run
does).
"""
from __future__ import annotations

import collections
import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import yaml

from ieds_tools.cpu_usage import CpuMeter, ProcessCpu
from ieds_tools.errors import LaunchError
from ieds_tools.launch.forkserver import (
    ForkedProcess,
    die_with_parent,
    fork_hazards,
    module_of,
    preload,
    spawn,
)
from ieds_tools.launch.options import RunOptions, effective_mode, node_command, run_options
from ieds_tools.launch.profiles import (
    EMULATOR_COMMAND,
    MANAGED_EXECUTABLES,
    NodeSpec,
    Profile,
    load_profile,
    resolve_param_file,
)
from ieds_tools.run_grade import EXIT_INVALID_RUN, RunLimits, RunVerdict, grade_run

#: SIGINT -> SIGTERM -> SIGKILL grace periods when stopping nodes [s].
STOP_GRACE_S = (10.0, 5.0)
#: Exit code of a run whose managed node refused a transition (as invalid parameters).
EXIT_TRANSITION = 2
#: Wait for a managed node's services / for its configure (the plant's warm-up) [s].
LIFECYCLE_WAIT_S, CONFIGURE_TIMEOUT_S = 60.0, 120.0
#: The launcher's own entry in :attr:`LaunchResult.cpu`.
LAUNCHER = "launcher"
#: CPU sampling period of the processes [s] (a sample costs well under a millisecond).
CPU_SAMPLE_S = 0.5
#: The run's CPU per process, written into the log directory (benchmarks read it).
CPU_FILE = "cpu.json"
#: How nodes are started (``--spawn``; :meth:`Launcher.forks`).
SPAWN_MODES = ("auto", "exec", "fork")


def _exited(pid: int) -> bool:
    """Whether child ``pid`` has exited, without reaping it (its ``/proc`` entry, CPU times
    included, stays until it is)."""
    try:
        return os.waitid(os.P_PID, pid, os.WEXITED | os.WNOHANG | os.WNOWAIT) is not None
    except ChildProcessError:
        return False


def _write_cpu(path: Path, cpu: Mapping[str, ProcessCpu]) -> None:
    """``{process: {"pct", "window_s", "threads": {name: pct}}}`` as JSON (best effort)."""
    import json

    data = {name: {"pct": c.pct, "window_s": c.window_s, "threads": dict(c.threads)}
            for name, c in cpu.items()}
    try:
        path.write_text(json.dumps(data, indent=1))
    except OSError:
        pass


@dataclass
class NodeResult:
    name: str
    returncode: int | None
    log: Path
    summary: dict[str, Any] | None = None
    last_error: str = ""


@dataclass
class LaunchResult:
    """Outcome of a run."""

    returncode: int
    message: str
    nodes: dict[str, NodeResult]
    log_dir: Path
    wall_s: float
    domain_id: str
    bag: Path | None = None
    verdict: RunVerdict | None = None    # None: the run did not complete
    #: CPU of each process (and of the launcher itself) from the managed nodes' activation
    #: to the end of the run
    cpu: dict[str, ProcessCpu] = field(default_factory=dict)

    def summary(self, node: str) -> dict[str, Any] | None:
        r = self.nodes.get(node)
        return r.summary if r else None


class _Proc:
    """A running node: process, output pump, last summary/progress."""

    def __init__(self, spec: NodeSpec, cmd: list[str], env: dict[str, str], log: Path,
                 echo: Callable[[str, str], None], fork: bool = False) -> None:
        self.spec = spec
        self.log_path = log
        self.summary: dict[str, Any] | None = None
        self.progress: dict[str, str] = {}
        self.last_error = ""
        self.tail: collections.deque[str] = collections.deque(maxlen=8)
        self._echo = echo
        self._log = open(log, "w", buffering=1)  # noqa: SIM115 - closed in join()
        self._log.write("$ " + " ".join(cmd) + "\n")
        self.proc: subprocess.Popen[str] | ForkedProcess
        if fork and module_of(cmd) is not None:
            self.proc = spawn(cmd, env, spec.name)
        else:
            self.proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE,
                                         stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                         text=True, bufsize=1, start_new_session=True,
                                         preexec_fn=die_with_parent)
        self._thread = threading.Thread(target=self._pump, daemon=True)

    def start_pump(self) -> None:
        """Start copying the node's output (after every node is forked: no thread may run
        while the launcher forks)."""
        self._thread.start()

    def _pump(self) -> None:
        import json

        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self._log.write(line)
            line = line.rstrip("\n")
            if not line.startswith("IEDS_"):
                self.tail.append(line)
            if line.startswith("IEDS_PROGRESS "):
                self.progress = dict(kv.split("=", 1) for kv in line.split()[1:] if "=" in kv)
                continue
            if line.startswith("IEDS_SUMMARY "):
                try:
                    self.summary = json.loads(line[len("IEDS_SUMMARY "):])
                except ValueError:
                    pass
                continue
            low = line.lower()
            if "error" in low or "traceback" in low or "[warn]" in low:
                if "error" in low:
                    self.last_error = line
                self._echo(self.spec.name, line)

    def poll(self) -> int | None:
        return self.proc.poll()

    def why(self) -> str:
        """The node's last error line, or its last output line."""
        if self.last_error:
            return self.last_error
        return self.tail[-1] if self.tail else ""

    def signal(self, sig: int) -> None:
        if self.proc.poll() is None:
            try:
                self.proc.send_signal(sig)
            except ProcessLookupError:
                pass

    def join(self, timeout: float | None = None) -> None:
        if self._thread.ident is not None:
            self._thread.join(timeout)
        self._log.close()


class Launcher:
    """Start a profile's nodes, watch them, stop them (module docstring).

    Args:
        profile: the profile.
        opts: run options (:class:`RunOptions`).
        log_dir: where node logs and the generated parameter files go.
        env: base environment (default ``os.environ``); LOCALHOST and a domain id are added
            unless set.
        progress: draw the progress line on ``stream``.
        verbose: echo every node output line, not only warnings and errors.
        timeout_s: stop everything (exit 124) after this wall time; None: no limit.
    """

    def __init__(self, profile: Profile, opts: RunOptions, log_dir: Path,
                 env: Mapping[str, str] | None = None, progress: bool = True,
                 verbose: bool = False, stream: TextIO | None = None,
                 timeout_s: float | None = None) -> None:
        from ieds_common.environment import local_ros_env

        self.profile = profile
        self.opts = opts
        self.log_dir = Path(log_dir)
        self.env = local_ros_env(env)
        self.env.setdefault("PYTHONUNBUFFERED", "1")
        self.progress = progress
        self.verbose = verbose
        self.stream = stream or sys.stderr
        self.timeout_s = timeout_s
        mode, self.mode_note = effective_mode(opts, profile)
        if mode != opts.mode:
            import dataclasses

            opts = self.opts = dataclasses.replace(opts, mode=mode)
        if opts.spawn not in SPAWN_MODES:
            raise LaunchError(f"--spawn must be one of {', '.join(SPAWN_MODES)}, got "
                              f"{opts.spawn!r}")
        self.overrides = run_options(opts, profile)
        self.rt_priority, self.rt_note = self._resolve_rt_priority()
        try:
            base = dict(profile.limits.values)
            base.update(opts.limits)
            self.limits = RunLimits.from_mapping(base, "--limit")
        except ValueError as exc:
            raise LaunchError(str(exc)) from None
        self._signal: int | None = None
        self._lock = threading.Lock()
        self._progress_shown = False
        self._tty = hasattr(self.stream, "isatty") and self.stream.isatty()

    def _resolve_rt_priority(self) -> tuple[int, str]:
        """The SCHED_FIFO priority of the run and a note for the user (or "").

        ``--rt-priority N`` is taken as given (0: the normal scheduler). Without it a real-time
        run uses :data:`DEFAULT_RT_PRIORITY` where this machine permits SCHED_FIFO, and else
        says so with the remedy and runs on the normal scheduler (pinned, the recorder niced);
        lockstep needs no real-time scheduling.
        """
        from ieds_common.environment import DEFAULT_RT_PRIORITY, RT_REMEDY, sched_fifo_permitted

        if self.opts.rt_priority is not None:
            return int(self.opts.rt_priority), ""
        if self.opts.mode != "realtime":
            return 0, ""
        ok, why = sched_fifo_permitted(DEFAULT_RT_PRIORITY)
        if ok:
            return DEFAULT_RT_PRIORITY, (f"real time under SCHED_FIFO priority "
                                         f"{DEFAULT_RT_PRIORITY} (--rt-priority 0: the normal "
                                         f"scheduler)")
        return 0, (f"SCHED_FIFO is not permitted here ({why}): running on the normal "
                   f"scheduler, where deadlines are missed (the run is graded against its "
                   f"limits); {RT_REMEDY}")

    # -- output --
    def _echo(self, node: str, line: str) -> None:
        with self._lock:
            if self._progress_shown and self._tty:
                self.stream.write("\r\033[K")
            self.stream.write(f"[{node}] {line}\n")
            self.stream.flush()

    def _draw_progress(self, procs: Mapping[str, _Proc], t_wall: float) -> None:
        prim = procs.get(self.profile.primary)
        p = prim.progress if prim else {}
        try:
            t, dur, rate = float(p.get("t", 0)), float(p.get("duration", 0)), float(
                p.get("rate", 0))
        except ValueError:
            return
        total = f" / {dur:.2f}" if dur > 0 else ""
        pct = f" {100 * t / dur:5.1f} %" if dur > 0 else ""
        text = (f"[launch] {self.profile.name} {self.opts.mode} "
                f"{self.opts.controller or ''} {self.opts.scenario or ''}: t = {t:.2f}{total} s"
                f"{pct}, {rate:.0f} steps/s, wall {t_wall:.1f} s")
        with self._lock:
            if self._tty:
                self.stream.write("\r\033[K" + text)
            else:
                self.stream.write(text + "\n")
            self.stream.flush()
            self._progress_shown = True

    # -- files --
    def param_files(self, spec: NodeSpec) -> list[Path]:
        if spec.kind == "command":      # its options go on its command line
            return []
        files = [resolve_param_file(ref) for ref in spec.parameters]
        over = self.overrides.get(spec.name)
        if over:
            path = self.log_dir / f"{spec.name}.params.yaml"
            path.write_text(yaml.dump({f"/{spec.name}": {"ros__parameters": _nest(over)}},
                                      Dumper=_NoAliasDumper, sort_keys=False))
            files.append(path)
        return files

    def cpu_pins(self) -> dict[str, int]:
        """Node name -> CPU: the loop's two ends on CPUs of their own.

        ``--pin-cpus on`` (``auto``: in lockstep) puts the primary (plant or bridge) on the
        first CPU this process may use and the controller on the second; the others (the
        recorder) stay free. Measured on this 2-core machine, lockstep 1 730-1 960 -> 3 180-
        3 250 steps/s: unpinned, the scheduler kept moving the two threads that hand the
        loop to each other (and stacking them on one core). In real time the effect was
        within the noise (deadline misses 0.45 / 0.85 % pinned, 0.90 / 0.34 % not), so
        ``auto`` leaves it off there. No pins with fewer than two CPUs."""
        pin = self.opts.pin_cpus
        if pin not in ("auto", "on", "off"):
            raise LaunchError(f"--pin-cpus must be auto, on or off, got {pin!r}")
        if pin == "off" or (pin == "auto" and self.opts.mode != "lockstep"):
            return {}
        cpus = sorted(os.sched_getaffinity(0))
        if len(cpus) < 2:
            return {}
        out = {self.profile.primary: cpus[0]}
        for n in self.profile.nodes:
            if n.executable == "controller_node":
                out[n.name] = cpus[1]
        return out

    def node_env(self, spec: NodeSpec) -> dict[str, str]:
        """The node's environment: with ``--rt-priority N`` the primary runs at N, a bench
        emulator process too (its tick thread one above, at N + 1: the emulated hardware
        preempts the host, as the in-process emulator's thread does), the recorder (buffered,
        not on the loop's path) at N - 10, the others at N - 1; CPU pins from
        :meth:`cpu_pins` (``IEDS_CPU_AFFINITY``)."""
        env = dict(self.env)
        n = self.rt_priority
        if n > 0:
            off = 0 if spec.name == self.profile.primary or (
                spec.kind == "command" and spec.executable == EMULATOR_COMMAND) else (
                10 if spec.executable == "recorder_node" else 1)
            env["IEDS_RT_PRIORITY"] = str(max(1, n - off))
        cpu = self.cpu_pins().get(spec.name)
        if cpu is not None:
            env["IEDS_CPU_AFFINITY"] = str(cpu)
        else:
            env.pop("IEDS_CPU_AFFINITY", None)
        return env

    def forks(self) -> bool:
        """Whether the nodes are forked from this process (``--spawn``: ``fork``; ``auto``:
        in lockstep, unless :func:`~ieds_tools.launch.forkserver.fork_hazards` says this process
        may not fork: threads, or DDS started in it by an earlier run) rather
        than started as new Pythons. Real-time runs start new processes by default: on a bench
        each node is then what ``ps`` shows, and no page is shared copy-on-write."""
        if self.opts.spawn == "auto":
            return self.opts.mode == "lockstep" and not fork_hazards()
        return self.opts.spawn == "fork"

    def _preload(self, cmds: Iterable[Sequence[str]]) -> bool:
        """Import the modules of the nodes' commands ``cmds`` for forking them; False (new
        processes) where that is not possible under ``--spawn auto``.

        Raises:
            LaunchError: under ``--spawn fork``, a module cannot be imported or the imports
                left this process unable to fork.
        """
        mods = [m for m in map(module_of, cmds) if m is not None]
        try:
            preload(mods)
        except Exception as exc:  # noqa: BLE001 - the node would fail the same way
            if self.opts.spawn == "fork":
                raise LaunchError(f"--spawn fork: cannot import the nodes' modules "
                                  f"({type(exc).__name__}: {exc})") from None
            return False
        hazards = fork_hazards()
        if hazards and self.opts.spawn == "fork":
            raise LaunchError(f"--spawn fork: after importing the nodes' modules this process "
                              f"cannot fork ({'; '.join(hazards)}); use --spawn exec")
        return not hazards

    # -- run --
    def _on_signal(self, signum: int, frame: object) -> None:
        self._signal = signum

    def run(self) -> LaunchResult:
        self.log_dir.mkdir(parents=True, exist_ok=True)
        specs = [n for n in self.profile.nodes if n.enabled(self.opts.conditions())]
        cmds = {s.name: node_command(s, self.param_files(s), self.overrides.get(s.name))
                for s in specs}
        old = {}
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                old[sig] = signal.signal(sig, self._on_signal)
        procs: dict[str, _Proc] = {}
        t0 = time.monotonic()
        code, message = 0, ""
        cpu: dict[str, ProcessCpu] = {}
        try:
            fork = self._preload(cmds.values()) if self.forks() else False
            # the primary last: it waits for the others anyway
            for s in sorted(specs, key=lambda s: s.name == self.profile.primary):
                procs[s.name] = _Proc(s, cmds[s.name], self.node_env(s),
                                      self.log_dir / f"{s.name}.log", self._echo, fork)
            for p in procs.values():
                p.start_pump()
            managed = [s.name for s in specs
                       if s.kind == "ros" and s.executable in MANAGED_EXECUTABLES]
            bringup = _BringUp(int(self.env["ROS_DOMAIN_ID"]), managed, self._echo)
            bringup.start()
            meter = CpuMeter({name: p.proc.pid for name, p in procs.items()})
            meter.add(LAUNCHER, os.getpid())
            marked = False
            next_draw = next_cpu = 0.0
            while True:
                time.sleep(0.05)
                now = time.monotonic()
                if not marked and not bringup.is_alive() and bringup.error is None:
                    meter.mark()         # the run starts: every managed node is active
                    marked, next_cpu = True, now + CPU_SAMPLE_S
                elif marked and now >= next_cpu:
                    meter.sample()
                    next_cpu = now + CPU_SAMPLE_S
                if bringup.error is not None:
                    name, why = bringup.error
                    node_why = ""
                    if name in procs:
                        time.sleep(0.2)          # the node's log line with the reason
                        # the node's own line, without the logger's level/stamp/name prefix
                        node_why = re.sub(r"^\[\w+\] \[[\d.]+\] \[[\w/]+\]: ", "",
                                          procs[name].why())
                    code = EXIT_TRANSITION
                    message = f"{name}: {why}" + (f"; {node_why}" if node_why else "")
                    break
                if self._signal is not None:
                    code = 128 + self._signal
                    message = f"interrupted by {signal.Signals(self._signal).name}"
                    break
                if self.timeout_s is not None and now - t0 > self.timeout_s:
                    code, message = 124, f"timed out after {self.timeout_s:.0f} s"
                    break
                if marked and any(_exited(p.proc.pid) for p in procs.values()):
                    meter.sample()       # an exited child, before it is reaped: its last times
                prim = procs[self.profile.primary]
                rc_prim = prim.poll()
                dead = [(n, p.poll()) for n, p in procs.items()
                        if n != self.profile.primary and p.poll() is not None]
                if rc_prim is not None:
                    if rc_prim == 0:
                        message = "scenario complete"
                    else:
                        code = rc_prim if rc_prim > 0 else 128 - rc_prim
                        self._thread_settle(prim)
                        message = (f"{self.profile.primary} exited with code {rc_prim}"
                                   + (f": {prim.why()}" if prim.why() else ""))
                    break
                if dead:
                    name, rcode = dead[0]
                    code = 1
                    self._thread_settle(procs[name])
                    why = procs[name].why()
                    message = (f"{name} died (exit code {rcode}) before the run ended"
                               + (f": {why}" if why else ""))
                    break
                if self.progress and now >= next_draw:
                    next_draw = now + (0.25 if self._tty else 5.0)
                    self._draw_progress(procs, now - t0)
            if marked:
                meter.sample()           # the nodes still running, at the end of the run
                cpu = meter.report()
                _write_cpu(self.log_dir / CPU_FILE, cpu)
            if self.progress:
                self._draw_progress(procs, time.monotonic() - t0)
                with self._lock:
                    if self._tty:
                        self.stream.write("\n")
            bringup.cancel()
            self._stop_all(procs)
            bringup.join(5.0)
        finally:
            for p in procs.values():
                if p.poll() is None:
                    p.proc.kill()
                    p.proc.wait()
                p.join(2.0)
            for sig, h in old.items():
                signal.signal(sig, h)
        results = {}
        for name, p in procs.items():
            results[name] = NodeResult(name, p.poll(), p.log_path, p.summary, p.last_error)
        if code == 0:
            bad = [r for r in results.values() if r.returncode not in (0,)]
            if bad:
                code = 1
                message = "; ".join(f"{r.name} exited with code {r.returncode}"
                                    + (f": {r.last_error}" if r.last_error else "")
                                    for r in bad)
        verdict = None
        if code == 0:
            # a run that broke its timing or integrity limits never reports success
            verdict = grade_run({n: r.summary or {} for n, r in results.items()},
                                self.opts.mode, self.limits)
            if not verdict.valid:
                code = EXIT_INVALID_RUN
                message = "run INVALID: " + "; ".join(verdict.reasons)
        bag = Path(self.opts.record) if self.opts.record else None
        if verdict is not None and bag is not None and (bag / "metadata.yaml").is_file():
            from ieds_tools.bags.writer import update_custom_data

            update_custom_data(bag, verdict.metadata())
        return LaunchResult(code, message, results, self.log_dir, time.monotonic() - t0,
                            self.env["ROS_DOMAIN_ID"], bag, verdict, cpu)

    @staticmethod
    def _thread_settle(p: _Proc) -> None:
        """Let the output pump read the last lines of an exited node."""
        p._thread.join(1.0)

    def _stop_all(self, procs: Mapping[str, _Proc]) -> None:
        """SIGINT everyone still running; escalate after the grace periods."""
        for sig, grace in ((signal.SIGINT, STOP_GRACE_S[0]), (signal.SIGTERM, STOP_GRACE_S[1])):
            alive = [p for p in procs.values() if p.poll() is None]
            if not alive:
                return
            for p in alive:
                p.signal(sig)
            end = time.monotonic() + grace
            while time.monotonic() < end and any(p.poll() is None for p in alive):
                time.sleep(0.05)
        for p in procs.values():
            if p.poll() is None:
                self._echo("launch", f"{p.spec.name} ignored SIGINT/SIGTERM: killed")
                p.proc.kill()


class _BringUp(threading.Thread):
    """Configure, then activate the managed nodes over their lifecycle services.

    ``error`` becomes ``(node, reason)`` when a node's services never appear or it refuses a
    transition; ``states`` holds the state each node reached. Cancelled, it stops between
    calls (a node that has exited cannot answer anyway).
    """

    def __init__(self, domain_id: int, nodes: Sequence[str],
                 echo: Callable[[str, str], None]) -> None:
        super().__init__(name="ieds-lifecycle", daemon=True)
        self.domain_id = domain_id
        self.nodes = list(nodes)
        self.echo = echo
        self.error: tuple[str, str] | None = None
        self.states: dict[str, str] = {}
        self._cancel = threading.Event()

    def cancel(self) -> None:
        self._cancel.set()

    def run(self) -> None:
        if not self.nodes:
            return
        from ieds_tools.errors import LifecycleError
        from ieds_tools.lifecycle_client_node import LifecycleClient

        node = self.nodes[0]
        try:
            with LifecycleClient(self.domain_id, "ieds_launch_lifecycle") as lc:
                for node in self.nodes:
                    end = time.monotonic() + LIFECYCLE_WAIT_S
                    while not self._cancel.is_set():     # short waits: cancellable
                        try:
                            lc.wait_for(node, 0.5)
                            break
                        except LifecycleError:
                            if time.monotonic() >= end:
                                raise
                    for transition in ("configure", "activate"):
                        if self._cancel.is_set():
                            return
                        self.states[node] = lc.change_state(node, transition,
                                                            CONFIGURE_TIMEOUT_S)
        except LifecycleError as exc:
            if not self._cancel.is_set():
                self.error = (node, str(exc).removeprefix(f"{node}: "))
        except Exception as exc:  # noqa: BLE001 - reported as the run's failure
            if not self._cancel.is_set():
                self.error = (node, f"lifecycle client: {exc}")


class _NoAliasDumper(yaml.SafeDumper):
    """rcl's parameter-file parser does not support YAML anchors/aliases."""

    def ignore_aliases(self, data: Any) -> bool:
        return True


def _nest(flat: Mapping[str, Any]) -> dict[str, Any]:
    """``{"a.b": 1}`` -> ``{"a": {"b": 1}}`` (ROS parameter files nest dotted names)."""
    out: dict[str, Any] = {}
    for key, val in flat.items():
        cur = out
        parts = key.split(".")
        for p in parts[:-1]:
            cur = cur.setdefault(p, {})
        cur[parts[-1]] = val
    return out


def launch(profile: str | Profile, opts: RunOptions, log_dir: Path | None = None,
           **kw: Any) -> LaunchResult:
    """Load ``profile`` and run it (see :class:`Launcher`); a convenience for scripts and
    benchmarks."""
    prof = profile if isinstance(profile, Profile) else load_profile(profile)
    if log_dir is None:
        import tempfile

        log_dir = Path(tempfile.mkdtemp(prefix=f"ieds-launch-{prof.name}-"))
    return Launcher(prof, opts, log_dir, **kw).run()


