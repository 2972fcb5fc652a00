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

import gc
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
#: How long the server may take to answer a request with the command's pid [s].
REPLY_TIMEOUT_S = 30.0
#: A command that outlived its timeout: SIGINT (the launcher stops its nodes), then SIGKILL
#: after this grace [s] (the launcher's own SIGINT -> SIGKILL grace is 15 s).
KILL_GRACE_S = 20.0
#: The plant's module: its compiled core is loaded too when it is preloaded.
PLANT_MODULE = "ieds_plant.plant_node"


def module_of(cmd: Sequence[str]) -> str | None:
    """``MODULE`` of a ``[sys.executable, "-m", MODULE, ...]`` command, else None."""
    if len(cmd) >= 3 and cmd[0] == sys.executable and cmd[1] == "-m":
        return cmd[2]
    return None


def preload(modules: Iterable[str]) -> None:
    """Import ``modules`` (and load the plant's compiled core when the plant is one of them)
    in this process.

    Raises:
        ImportError: a module cannot be imported (as ``python -m`` would fail).
    """
    import importlib

    for mod in dict.fromkeys(modules):
        importlib.import_module(mod)
        if mod == PLANT_MODULE:
            from ieds_plant.params import load_params
            from ieds_plant.preload import preload_core

            preload_core(load_params("paper", warn=False)).join()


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


def die_with_parent() -> None:
    """In a child: SIGTERM when the parent's forking thread ends (Linux
    ``PR_SET_PDEATHSIG``), so a killed launcher leaves no node behind -- a managed node would
    otherwise wait for its configure forever."""
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)   # 1 = PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass                      # not Linux: Ctrl-C still stops the nodes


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


def _fork() -> int:
    """``os.fork`` with the interpreter's objects frozen first: a child's garbage collection
    then leaves the parent's pages shared instead of copying the heap."""
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    gc.freeze()
    pid = os.fork()
    if pid != 0:
        gc.unfreeze()
    return pid


def _stdio_to(out_fd: int) -> None:
    """In a fresh child: stdin from /dev/null, stdout and stderr into ``out_fd``."""
    null = os.open(os.devnull, os.O_RDONLY)
    os.dup2(null, 0)
    os.dup2(out_fd, 1)
    os.dup2(out_fd, 2)
    os.close(null)


def _become(env: Mapping[str, str], name: str) -> None:
    """In a fresh child: the environment, signal dispositions, trace hooks, at-exit functions
    and standard streams of a new Python process (the parent's are not ours)."""
    import atexit
    import logging
    import weakref

    os.environ.clear()
    os.environ.update({str(k): str(v) for k, v in env.items()})
    for sig in signal.valid_signals():
        try:
            if callable(signal.getsignal(sig)):
                signal.signal(sig, signal.SIG_DFL)
        except (OSError, ValueError, TypeError):
            pass
    signal.signal(signal.SIGINT, signal.default_int_handler)
    for sig in (signal.SIGPIPE, signal.SIGXFSZ):        # as the interpreter starts
        signal.signal(sig, signal.SIG_IGN)
    signal.set_wakeup_fd(-1)
    sys.settrace(None)
    sys.setprofile(None)
    atexit._clear()
    atexit.register(logging.shutdown)                   # what logging registers at import
    weakref.finalize._registered_with_atexit = False    # type: ignore[attr-defined]
    # streams of our own on fds 0-2: the parent's objects may be anything (pytest's capture)
    sys.stdin = sys.__stdin__ = open(0, closefd=False)  # noqa: SIM115
    sys.stdout = sys.__stdout__ = open(1, "w", buffering=1, closefd=False)  # noqa: SIM115
    sys.stderr = sys.__stderr__ = open(2, "w", buffering=1, errors="backslashreplace",  # noqa: SIM115
                                       closefd=False)
    _set_process_name(name)


def _finish(code: int) -> None:
    """End a child as the interpreter ends: non-daemon threads joined (``threading``'s own
    shut-down), at-exit functions, Python and C buffers flushed; never returns (``os._exit``:
    none of the parent's clean-up runs). A negative ``code`` is a signal: the child ends by
    it, as an interpreter killed by an uncaught KeyboardInterrupt does."""
    import atexit

    try:
        shutdown = getattr(threading, "_shutdown", None)
        if shutdown is not None:
            shutdown()
        atexit._run_exitfuncs()
    except BaseException:  # noqa: BLE001 - printed; the exit code stands
        import traceback

        traceback.print_exc()
    finally:
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except (OSError, ValueError):
                pass
        try:
            import ctypes

            ctypes.CDLL(None).fflush(None)               # C stdio (e.g. std::cout of DDS)
        except (OSError, AttributeError):
            pass
        if code < 0:
            signal.signal(-code, signal.SIG_DFL)
            os.kill(os.getpid(), -code)
        os._exit(code & 0xFF)


def _run_main(module: str, args: Sequence[str]) -> int:
    """``python -m module args`` in this process: the module run as ``__main__``; its exit
    status (``-SIGINT`` for an uncaught KeyboardInterrupt, as the interpreter ends)."""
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
        return -signal.SIGINT
    except BaseException:  # noqa: BLE001 - the interpreter prints it and exits 1
        traceback.print_exc()
        return 1


def _child(env: Mapping[str, str], name: str, module: str, args: Sequence[str]) -> None:
    """The rest of a forked child's life (never returns); anything that fails before the
    module runs is printed, and the child exits 1."""
    code = 1
    try:
        _become(env, name)
        code = _run_main(module, args)
    except BaseException:  # noqa: BLE001 - into the child's output, then exit 1
        import traceback

        traceback.print_exc()
    finally:
        _finish(code)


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
            except ChildProcessError:       # reaped elsewhere (SIGCHLD ignored): as Popen
                self.returncode = 0
                return self.returncode
            if pid == self.pid:
                self.returncode = os.waitstatus_to_exitcode(status)
        return self.returncode

    def poll(self) -> int | None:
        """The exit code if the child has ended (a signal: its negative number), else None."""
        return self._reap(os.WNOHANG)

    def wait(self, timeout: float | None = None) -> int:
        """Wait ``timeout`` seconds at most (None: no limit) for the child; its exit code.

        Raises:
            subprocess.TimeoutExpired: it still runs after ``timeout``.
        """
        end = None if timeout is None else time.monotonic() + timeout
        while self.poll() is None:
            if end is not None and time.monotonic() >= end:
                raise subprocess.TimeoutExpired(f"forked process {self.pid}", timeout or 0.0)
            time.sleep(0.01)
        assert self.returncode is not None
        return self.returncode

    def send_signal(self, sig: int) -> None:
        """Signal the child unless it has ended."""
        if self.poll() is None:
            try:
                os.kill(self.pid, sig)
            except ProcessLookupError:
                pass

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)


def spawn(cmd: Sequence[str], env: Mapping[str, str], name: str) -> ForkedProcess:
    """Fork a child that runs ``cmd`` (``[sys.executable, "-m", MODULE, *ARGS]``) as that
    command would, in a session of its own, with stdout and stderr into a pipe.

    Args:
        cmd: the command (what ``subprocess.Popen`` would start).
        env: the child's whole environment.
        name: the child's process name (``ps``, ``top``; 15 characters).

    Returns:
        The child, its output in ``stdout``.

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
    r, w = os.pipe()
    pid = _fork()
    if pid == 0:                                        # the child: never returns
        try:
            os.close(r)
            os.setsid()
            die_with_parent()
            _stdio_to(w)
            os.close(w)
        except BaseException:  # noqa: BLE001 - nothing to report to yet
            os._exit(1)
        _child(env, name, module, cmd[3:])
    os.close(w)
    return ForkedProcess(pid, os.fdopen(r, "r", buffering=1, errors="replace"))


# --- the server -----------------------------------------------------------------------------


class ForkServer:
    """A process that has imported the node modules and forks one ``ieds`` command per
    :meth:`run` (module docstring). One command at a time; :meth:`close` (or the end of this
    process: the server reads EOF) stops it. A reply that does not come, or a protocol error,
    closes the server (:meth:`alive` is then False): the caller starts another one.

    Args:
        modules: what the server imports before it serves.
        env: the server's environment (default ``os.environ``); each command gets its own.

    Raises:
        LaunchError: the server did not start within :data:`SERVER_START_TIMEOUT_S`.
    """

    def __init__(self, modules: Sequence[str] = SERVER_MODULES,
                 env: Mapping[str, str] | None = None) -> None:
        self._lock = threading.Lock()
        self._buf = b""                 # the replies read but not yet taken (whole lines)
        self._proc = subprocess.Popen(
            [sys.executable, "-c", "import sys; from ieds_tools.launch.forkserver import serve; "
             "sys.exit(serve(sys.argv[1:]))", *modules],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, bufsize=1,
            env=dict(os.environ if env is None else env))
        assert self._proc.stdout is not None
        self._fd = self._proc.stdout.fileno()   # read unbuffered: select sees every byte
        try:
            ready = self._read(SERVER_START_TIMEOUT_S)
        except (LaunchError, ValueError) as exc:
            self.close()
            raise LaunchError(f"the fork server (pid {self._proc.pid}) did not start: "
                              f"{exc}") from None
        if ready is None or "ready" not in ready:
            self.close()
            raise LaunchError(f"the fork server (pid {self._proc.pid}) did not start within "
                              f"{SERVER_START_TIMEOUT_S:.0f} s: {ready!r}")
        self.preload_s = float(ready["ready"])
        self.skipped: list[str] = list(ready.get("skipped") or [])

    def _read(self, timeout_s: float | None) -> dict[str, Any] | None:
        """The server's next reply, or None after ``timeout_s`` (None: no limit). Lines are
        cut from raw reads of the pipe: a buffered reader could hold the second of two
        replies that arrived together while ``select`` waits for more.

        Raises:
            LaunchError: the server has exited.
            ValueError: a reply is not JSON.
        """
        end = None if timeout_s is None else time.monotonic() + timeout_s
        while b"\n" not in self._buf:
            wait = None if end is None else end - time.monotonic()
            if wait is not None and wait <= 0:
                return None
            ready, _, _ = select.select([self._fd], [], [], wait)
            if not ready:
                return None
            chunk = os.read(self._fd, 65536)
            if not chunk:
                code = self._proc.poll() if self._proc is not None else None
                raise LaunchError(f"the fork server exited (exit code {code})")
            self._buf += chunk
        line, _, self._buf = self._buf.partition(b"\n")
        data: dict[str, Any] = json.loads(line)
        return data

    def alive(self) -> bool:
        """Whether the server still serves."""
        return self._proc.poll() is None

    def run(self, argv: Sequence[str], env: Mapping[str, str], log: Path,
            timeout_s: float | None = None, module: str = CLI_MODULE) -> int:
        """Run ``python -m MODULE ARGV`` (default ``ieds ARGV``) in a fork of the server.

        The command runs in the server's process group (Ctrl-C reaches it as it reaches a
        child of this process), its output appended to ``log``. At ``timeout_s`` the server
        sends it SIGINT and, :data:`KILL_GRACE_S` later, SIGKILL. Interrupted here (Ctrl-C,
        any exception), the command gets SIGINT and the server is closed.

        Args:
            argv: the command's arguments.
            env: its whole environment.
            log: the file its stdout and stderr are appended to.
            timeout_s: its time limit [s] (None: none).
            module: the module run as ``__main__``.

        Returns:
            Its exit code; 124 when it was stopped at ``timeout_s``.

        Raises:
            LaunchError: the server did not start the command or stopped answering (it is
                closed then).
        """
        with self._lock:
            stdin = self._proc.stdin
            assert stdin is not None
            pid = None
            try:
                stdin.write(json.dumps({"module": module, "argv": list(argv),
                                        "env": dict(env), "log": str(log),
                                        "timeout_s": timeout_s}) + "\n")
                stdin.flush()
                started = self._read(REPLY_TIMEOUT_S)
                if started is None or "pid" not in started:
                    raise LaunchError(f"the fork server (pid {self._proc.pid}) did not start "
                                      f"the command within {REPLY_TIMEOUT_S:.0f} s: "
                                      f"{started!r}")
                pid = int(started["pid"])
                limit = None if timeout_s is None else timeout_s + KILL_GRACE_S + REPLY_TIMEOUT_S
                done = self._read(limit)
                if done is None or "returncode" not in done:
                    raise LaunchError(f"the fork server (pid {self._proc.pid}) did not report "
                                      f"the end of command {pid} within {limit} s: {done!r}")
                return 124 if done.get("timed_out") else int(done["returncode"])
            except BaseException as exc:
                if pid is not None:
                    try:
                        os.kill(pid, signal.SIGINT)     # not reaped: the server waits for it
                    except ProcessLookupError:
                        pass
                self.close()
                if isinstance(exc, (OSError, ValueError)):
                    raise LaunchError(f"the fork server (pid {self._proc.pid}) failed: "
                                      f"{type(exc).__name__}: {exc}") from None
                raise

    def close(self) -> None:
        """Stop the server (EOF on its requests; killed if it does not end in 5 s)."""
        if self._proc.poll() is None:
            try:
                assert self._proc.stdin is not None
                self._proc.stdin.close()
                self._proc.wait(5.0)
            except (OSError, ValueError, subprocess.TimeoutExpired):
                self._proc.kill()
                self._proc.wait()
        if self._proc.stdout is not None:
            self._proc.stdout.close()


def _wait_child(pid: int, timeout_s: float | None) -> tuple[int, bool]:
    """Wait for child ``pid`` at most ``timeout_s`` (None: no limit), then SIGINT it and,
    :data:`KILL_GRACE_S` later, SIGKILL; returns (its exit code, whether it was stopped)."""
    deadline = None if timeout_s is None else time.monotonic() + float(timeout_s)
    stopped = False
    stage = 0
    while True:
        done, status = os.waitpid(pid, os.WNOHANG)
        if done == pid:
            return os.waitstatus_to_exitcode(status), stopped
        if deadline is not None and time.monotonic() >= deadline:
            stopped = True
            sig = signal.SIGINT if stage == 0 else signal.SIGKILL
            try:
                os.kill(pid, sig)
            except ProcessLookupError:
                pass
            stage += 1
            deadline = None if stage > 1 else time.monotonic() + KILL_GRACE_S
        time.sleep(0.01)


def _serve_one(req: Any, reply: IO[str]) -> None:
    """One request: fork its command, reply its pid, wait, reply its exit code."""
    try:
        if not isinstance(req, dict):
            raise TypeError(f"a request is a JSON object, got {type(req).__name__}")
        module = str(req.get("module") or CLI_MODULE)
        argv = [str(a) for a in req["argv"]]
        env = {str(k): str(v) for k, v in dict(req["env"]).items()}
        log = open(req["log"], "a")   # noqa: SIM115 - the child's stdout and stderr
    except (OSError, KeyError, TypeError, ValueError) as exc:
        reply.write(json.dumps({"error": f"bad request ({type(exc).__name__}: {exc})"}) + "\n")
        reply.flush()
        return
    pid = _fork()
    if pid == 0:                                        # the child: never returns
        try:
            die_with_parent()
            _stdio_to(log.fileno())
        except BaseException:  # noqa: BLE001 - nothing to report to yet
            os._exit(1)
        _child(env, "ieds", module, argv)
    log.close()
    reply.write(json.dumps({"pid": pid}) + "\n")
    reply.flush()
    code, stopped = _wait_child(pid, req.get("timeout_s"))
    reply.write(json.dumps({"returncode": code, "timed_out": stopped}) + "\n")
    reply.flush()


def serve(modules: Sequence[str]) -> int:
    """The server: preload, then one request per line on stdin (``{"module", "argv", "env",
    "log", "timeout_s"}``), answered ``{"pid"}`` and ``{"returncode", "timed_out"}`` (or
    ``{"error"}``) on stdout; ends at EOF. SIGINT is left to the commands (Ctrl-C reaches
    them through the process group; the launcher stops its nodes); a module that cannot be
    imported is skipped (its nodes would import it themselves, and fail as they would)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    reply = os.fdopen(os.dup(1), "w", buffering=1)
    os.dup2(2, 1)                   # nothing the imports print may go into the replies
    skipped = []
    t0 = time.monotonic()
    for mod in modules:
        try:
            preload([mod])
        except Exception as exc:  # noqa: BLE001 - said in the ready reply and on stderr
            print(f"fork server: not preloading {mod}: {type(exc).__name__}: {exc}",
                  file=sys.stderr)
            skipped.append(mod)
    hazards = fork_hazards()
    if hazards:
        reply.write(json.dumps({"error": f"cannot fork after the imports: {hazards}"}) + "\n")
        reply.flush()
        return 1
    reply.write(json.dumps({"ready": time.monotonic() - t0, "skipped": skipped}) + "\n")
    reply.flush()
    for line in sys.stdin:
        if not line.strip():
            continue
        try:
            req = json.loads(line)
        except ValueError as exc:
            reply.write(json.dumps({"error": f"bad request (not JSON: {exc})"}) + "\n")
            reply.flush()
            continue
        _serve_one(req, reply)
    return 0
