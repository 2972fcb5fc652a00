"""Starting nodes without starting Python again: forked from a process that has imported them.

A node started as ``python -m ieds_plant.plant_node`` spends 0.4-0.6 s of CPU importing
rclpy, numpy and its own modules, and the plant another ~0.8 s loading numba and its compiled
core -- about 2.4 s of CPU for the three nodes of a ``sim`` run, more than its 6 s lockstep
run's stepping costs. Where many short runs follow each other (a campaign), that start-up is
what keeps two side-by-side runs from sharing two cores. Here the imports are done once:

- :func:`spawn` forks a child of this process that runs a module as ``python -m MODULE ARGS``
  would (``__main__``, ``sys.argv``, its exit code; its own session, stdout and stderr into a
  pipe, ``SIGTERM`` when the parent dies) -- ``ieds launch --spawn fork`` starts its nodes so
  after :func:`preload`.
- :class:`ForkServer` is a process of its own that has imported every node module of the
  lockstep profiles and loaded the plant's compiled core; each :meth:`ForkServer.run` forks a
  child of it that runs ``ieds launch ... --spawn fork``, whose nodes are forked in turn. The
  campaign's runs go through one server per worker.

The fork happens before any thread, DDS participant or rclpy context exists in the forking
process (the launcher forks all its nodes before it starts their output pumps and its
lifecycle client); :func:`spawn` refuses otherwise (:func:`fork_hazards`). A forked node
differs from an exec'd one in what ``ps`` shows (the parent's command line; the process name
is the node's) and nothing else the suite relies on: the lockstep runs give the same bag
either way (tested).
"""
from __future__ import annotations

import json
import os
import select
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import IO, Any

from ieds_tools.errors import LaunchError

#: The modules of the nodes a lockstep run starts (profiles sim, sim-can), which the server
#: imports before it forks (``ieds_tools.cli``: the launcher itself and ``kind: command`` nodes).
SERVER_MODULES = ("ieds_tools.cli", "ieds_tools.commands.launch", "ieds_tools.launch",
                  "ieds_tools.lifecycle_client_node", "ieds_plant.plant_node",
                  "ieds_controller.controller_node", "ieds_tools.recorder_node",
                  "ieds_bench_bridge.bridge_node")
#: What the server runs unless a request names another module (``python -m`` semantics).
CLI_MODULE = "ieds_tools.cli"
#: How long the server may take to import and load them [s].
SERVER_START_TIMEOUT_S = 120.0
#: The plant's module: its compiled core is loaded too when it is preloaded.
PLANT_MODULE = "ieds_plant.plant_node"


def module_of(cmd: Sequence[str]) -> str | None:
    """``MODULE`` of a ``[sys.executable, "-m", MODULE, ...]`` command, else None."""
    if len(cmd) >= 3 and cmd[0] == sys.executable and cmd[1] == "-m":
        return cmd[2]
    return None


def preload(modules: Iterable[str]) -> float:
    """Import ``modules`` (and load the plant's compiled core when the plant is one of
    them) in this process; returns the seconds it took."""
    import importlib

    t0 = time.monotonic()
    for mod in dict.fromkeys(modules):
        importlib.import_module(mod)
        if mod == PLANT_MODULE:
            from ieds_plant.params import load_params
            from ieds_plant.preload import preload_core

            preload_core(load_params("paper", warn=False)).join()
    return time.monotonic() - t0


def _other_threads() -> list[str]:
    return [t.name for t in threading.enumerate() if t is not threading.current_thread()]


def _os_thread_names() -> list[str]:
    """The names of this process's threads as the kernel has them (C++ threads included)."""
    out = []
    try:
        for tid in os.listdir("/proc/self/task"):
            try:
                with open(f"/proc/self/task/{tid}/comm") as fh:
                    out.append(fh.read().strip())
            except OSError:
                pass
    except OSError:
        pass
    return out


def fork_hazards() -> list[str]:
    """Why this process may not fork nodes (empty: it may): Python threads other than this
    one (a fork copies the locks they hold), or DDS started in it before (Fast DDS keeps
    threads and shared-memory state for the process's life, e.g. ``dds.shm.wdog``, which a
    child would inherit half-alive). numpy's and numba's worker pools are fork-safe."""
    out = [f"thread {name}" for name in _other_threads()]
    dds = sorted({n for n in _os_thread_names() if n.startswith("dds.")})
    if dds:
        out.append(f"DDS started in this process ({', '.join(dds)})")
    return out


def _die_with_parent() -> None:
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)   # 1 = PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def _set_process_name(name: str) -> None:
    """The process's name in ``ps``/``top``/``/proc/PID/comm`` (Linux, 15 characters)."""
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(15, name.encode()[:15], 0, 0, 0)  # PR_SET_NAME
    except (OSError, AttributeError):
        pass


def _exit_code(code: object) -> int:
    """The exit status ``SystemExit(code)`` gives a Python process."""
    if code is None:
        return 0
    if isinstance(code, int):
        return code & 0xFF
    print(code, file=sys.stderr)
    return 1


def _become(env: Mapping[str, str], name: str) -> None:
    """In a fresh child: the environment, signal dispositions and output of a new Python
    process (the parent's handlers, at-exit functions and buffers are not ours)."""
    import atexit

    os.environ.clear()
    os.environ.update(env)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    for sig in (signal.SIGTERM, signal.SIGCHLD, signal.SIGHUP, signal.SIGUSR1, signal.SIGUSR2):
        signal.signal(sig, signal.SIG_DFL)
    signal.signal(signal.SIGPIPE, signal.SIG_IGN)       # as the interpreter starts
    atexit._clear()
    # streams of our own on fds 0-2: the parent's objects may be anything (pytest's capture)
    sys.stdin = sys.__stdin__ = open(0, closefd=False)  # noqa: SIM115
    sys.stdout = sys.__stdout__ = open(1, "w", buffering=1, closefd=False)  # noqa: SIM115
    sys.stderr = sys.__stderr__ = open(2, "w", buffering=1, closefd=False)  # noqa: SIM115
    _set_process_name(name)


def _finish(code: int) -> None:
    """End a child as the interpreter ends: non-daemon threads joined, at-exit functions,
    buffers flushed; never returns (``os._exit``: none of the parent's clean-up runs)."""
    import atexit

    try:
        me = threading.current_thread()
        for t in threading.enumerate():
            if t is not me and not t.daemon:
                t.join()
        atexit._run_exitfuncs()
    finally:
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except (OSError, ValueError):
                pass
        os._exit(code)


def _run_main(module: str, args: Sequence[str]) -> int:
    """``python -m module args`` in this process: the module run as ``__main__``."""
    import runpy
    import traceback

    sys.argv = [module, *args]
    sys.modules.pop(module, None)       # imported by the preload: run afresh as __main__
    try:
        runpy.run_module(module, run_name="__main__", alter_sys=True)
        return 0
    except SystemExit as exc:
        return _exit_code(exc.code)
    except KeyboardInterrupt:
        traceback.print_exc()
        return 130
    except BaseException:  # noqa: BLE001 - the interpreter prints it and exits 1
        traceback.print_exc()
        return 1


class ForkedProcess:
    """A child forked by :func:`spawn`: the part of :class:`subprocess.Popen` the launcher
    uses (``pid``, ``stdout``, ``returncode``, ``poll``, ``wait``, ``send_signal``,
    ``kill``)."""

    def __init__(self, pid: int, stdout: IO[str]) -> None:
        self.pid = pid
        self.stdout: IO[str] | None = stdout
        self.returncode: int | None = None

    def _reap(self, flags: int) -> int | None:
        if self.returncode is None:
            try:
                pid, status = os.waitpid(self.pid, flags)
            except ChildProcessError:
                return self.returncode
            if pid == self.pid:
                self.returncode = os.waitstatus_to_exitcode(status)
        return self.returncode

    def poll(self) -> int | None:
        return self._reap(os.WNOHANG)

    def wait(self, timeout: float | None = None) -> int:
        end = None if timeout is None else time.monotonic() + timeout
        while self.poll() is None:
            if end is not None and time.monotonic() >= end:
                raise subprocess.TimeoutExpired(f"forked {self.pid}", timeout or 0.0)
            time.sleep(0.01)
        assert self.returncode is not None
        return self.returncode

    def send_signal(self, sig: int) -> None:
        if self.poll() is None:
            os.kill(self.pid, sig)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)


def spawn(cmd: Sequence[str], env: Mapping[str, str], name: str) -> ForkedProcess:
    """Fork a child that runs ``cmd`` (``[sys.executable, "-m", MODULE, *ARGS]``) as that
    command would, in a session of its own, with stdout and stderr into a pipe.

    Raises:
        LaunchError: ``cmd`` is not such a command, or :func:`fork_hazards` says this process
            may not fork.
    """
    module = module_of(cmd)
    if module is None:
        raise LaunchError(f"--spawn fork starts python -m commands only, not {list(cmd)!r}")
    hazards = fork_hazards()
    if hazards:
        raise LaunchError(f"--spawn fork: this process cannot fork its nodes safely "
                          f"({'; '.join(hazards)}); use --spawn exec")
    for stream in (sys.stdout, sys.stderr):
        stream.flush()
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:                                        # the child: never returns
        code = 1
        try:
            os.close(r)
            os.setsid()
            _die_with_parent()
            null = os.open(os.devnull, os.O_RDONLY)
            os.dup2(null, 0)
            os.dup2(w, 1)
            os.dup2(w, 2)
            os.close(null)
            os.close(w)
            _become(env, name)
            code = _run_main(module, cmd[3:])
        finally:
            _finish(code)
    os.close(w)
    return ForkedProcess(pid, os.fdopen(r, "r", buffering=1, errors="replace"))


# --- the server -----------------------------------------------------------------------------


class ForkServer:
    """A process that has imported the node modules and forks one ``ieds`` command per
    :meth:`run` (module docstring). One command at a time; :meth:`close` (or the end of this
    process: the server reads EOF) stops it."""

    def __init__(self, modules: Sequence[str] = SERVER_MODULES,
                 env: Mapping[str, str] | None = None) -> None:
        self._lock = threading.Lock()
        self._proc = subprocess.Popen(
            [sys.executable, "-c", "import sys; from ieds_tools.launch.forkserver import serve; "
             "sys.exit(serve(sys.argv[1:]))", *modules],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, bufsize=1,
            env=dict(os.environ if env is None else env))
        ready = self._read(SERVER_START_TIMEOUT_S)
        if ready is None or "ready" not in ready:
            self.close()
            raise LaunchError(f"the fork server did not start: {ready!r}")
        self.preload_s = float(ready["ready"])

    def _read(self, timeout_s: float | None) -> dict[str, Any] | None:
        out = self._proc.stdout
        assert out is not None
        if timeout_s is not None:
            ready, _, _ = select.select([out], [], [], timeout_s)
            if not ready:
                return None
        line = out.readline()
        if not line:
            raise LaunchError(f"the fork server exited (code {self._proc.poll()})")
        data: dict[str, Any] = json.loads(line)
        return data

    def alive(self) -> bool:
        return self._proc.poll() is None

    def run(self, argv: Sequence[str], env: Mapping[str, str], log: Path,
            timeout_s: float | None = None, module: str = CLI_MODULE) -> int:
        """Run ``python -m MODULE ARGV`` (default ``ieds ARGV``) in a fork of the server with
        ``env``, its output appended to ``log``; returns its exit code (124 after
        ``timeout_s``: the command is killed)."""
        with self._lock:
            stdin = self._proc.stdin
            assert stdin is not None
            stdin.write(json.dumps({"module": module, "argv": list(argv), "env": dict(env),
                                    "log": str(log)}) + "\n")
            stdin.flush()
            started = self._read(30.0)
            if started is None or "pid" not in started:
                raise LaunchError(f"the fork server did not start the command: {started!r}")
            done = self._read(timeout_s)
            if done is None:                    # timed out: kill it, then take its status
                try:
                    os.kill(int(started["pid"]), signal.SIGKILL)
                except ProcessLookupError:
                    pass
                self._read(30.0)
                return 124
            return int(done["returncode"])

    def close(self) -> None:
        if self._proc.poll() is None:
            try:
                assert self._proc.stdin is not None
                self._proc.stdin.close()
                self._proc.wait(5.0)
            except (OSError, subprocess.TimeoutExpired):
                self._proc.kill()
                self._proc.wait()
        if self._proc.stdout is not None:
            self._proc.stdout.close()


def _serve_one(req: Mapping[str, Any], reply: IO[str]) -> None:
    try:
        log = open(req["log"], "a")   # noqa: SIM115 - the child's stdout and stderr
    except (OSError, KeyError, TypeError) as exc:
        reply.write(json.dumps({"error": f"cannot open the log {req.get('log')!r}: {exc}"})
                    + "\n")
        reply.flush()
        return
    pid = os.fork()
    if pid == 0:
        code = 1
        try:
            null = os.open(os.devnull, os.O_RDONLY)
            os.dup2(null, 0)
            os.dup2(log.fileno(), 1)
            os.dup2(log.fileno(), 2)
            os.close(null)
            os.setsid()
            _become(req["env"], "ieds")
            code = _run_main(req.get("module") or CLI_MODULE, req["argv"])
        finally:
            _finish(code)
    log.close()
    reply.write(json.dumps({"pid": pid}) + "\n")
    reply.flush()
    _, status = os.waitpid(pid, 0)
    reply.write(json.dumps({"returncode": os.waitstatus_to_exitcode(status)}) + "\n")
    reply.flush()


def serve(modules: Sequence[str]) -> int:
    """The server: preload, then one request per line on stdin (``{"module", "argv", "env",
    "log"}``), answered ``{"pid"}`` and ``{"returncode"}`` (or ``{"error"}``) on stdout; ends
    at EOF."""
    reply = sys.stdout
    sys.stdout = sys.stderr         # nothing the imports print may go into the replies
    t = preload(modules)
    if fork_hazards():
        reply.write(json.dumps({"error": f"cannot fork after the imports: {fork_hazards()}"})
                    + "\n")
        return 1
    reply.write(json.dumps({"ready": t}) + "\n")
    reply.flush()
    for line in sys.stdin:
        if line.strip():
            _serve_one(json.loads(line), reply)
    return 0

