"""The live view as a process of its own, and its two entry points (ROS-free here):

- :func:`launch_with_live`: ``ieds launch … --live [PORT]`` -- the live node on the run's ROS
  domain for the whole run, the run's state as the status (``running …``, then the verdict:
  ``run valid`` / ``run INVALID: reasons`` / the failure);
- :func:`replay_with_live`: ``ieds replay BAG --live [PORT]`` -- the live node on the
  player's domain, subscribed to every topic, the bag's recorded verdict as the status;
  playback starts when a Foxglove client has subscribed (``--wait-subscribers S`` bounds that
  wait; 0: until one does) and the player's publishers have matched the live node.

The live node (:mod:`ieds_tools.live_node`) never runs in the plant's or the bridge's process:
it is a separate, niced, best-effort subscriber (in a run: only of what a client looks at).
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import IO, Any

from ieds_tools.errors import LiveError
from ieds_tools.live.layout import LAYOUT_PATH

#: Wait for the live node's server [s] (rclpy import and the server's start).
START_TIMEOUT_S = 60.0
#: A replay waits at most this long for its publishers to match the live node's
#: subscriptions before it plays [s] (DDS discovery on localhost; usually well below 1 s).
DISCOVERY_S = 10.0
#: The live view stays up this long after the run, so the last messages and the verdict
#: reach the clients [s].
LINGER_S = 2.0


class LiveProcess:
    """The live node as a child process on ROS domain ``domain_id``.

    Args:
        port: WebSocket port on 127.0.0.1 (0: any free port).
        domain_id: the run's ``ROS_DOMAIN_ID``.
        name: the server's name in Foxglove.
        log: file for the node's stderr (default: inherited).
        subscribe_all: subscribe every topic from the start (``live_node --all``), not on
            demand.
    """

    def __init__(self, port: int, domain_id: int | str, *, name: str = "ieds",
                 log: Path | None = None, env: Mapping[str, str] | None = None,
                 subscribe_all: bool = False) -> None:
        from ieds_common.environment import DOMAIN_ENV, local_ros_env

        e = local_ros_env(env)
        e[DOMAIN_ENV] = str(domain_id)
        for var in ("IEDS_RT_PRIORITY", "IEDS_CPU_AFFINITY"):
            e.pop(var, None)
        self._log: IO[str] | None = open(log, "w") if log is not None else None  # noqa: SIM115
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "ieds_tools.live_node", "--port", str(int(port)),
             "--name", name, *(["--all"] if subscribe_all else [])], env=e,
            stdin=subprocess.PIPE, stdout=subprocess.PIPE,
            stderr=self._log if self._log is not None else None, text=True, bufsize=1)
        self.events: list[dict[str, Any]] = []
        self.summary: dict[str, Any] = {}
        self._cond = threading.Condition()
        self._reader = threading.Thread(target=self._read, name="ieds-live-events",
                                        daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            if line.startswith("IEDS_LIVE "):
                ev = json.loads(line[len("IEDS_LIVE "):])
                with self._cond:
                    self.events.append(ev)
                    self._cond.notify_all()
            elif line.startswith("IEDS_SUMMARY "):
                self.summary = json.loads(line[len("IEDS_SUMMARY "):])
        with self._cond:
            self._cond.notify_all()

    def _wait(self, kind: str, timeout_s: float | None) -> dict[str, Any]:
        end = None if timeout_s is None else time.monotonic() + timeout_s
        with self._cond:
            while True:
                for ev in self.events:
                    if ev.get("event") == kind:
                        return ev
                if self.proc.poll() is not None and not self._reader.is_alive():
                    raise LiveError(f"the live view's process exited (code "
                                    f"{self.proc.returncode}) before '{kind}'"
                                    + (f"; see {self._log.name}" if self._log else ""))
                left = None if end is None else end - time.monotonic()
                if left is not None and left <= 0:
                    raise TimeoutError(f"live view: no '{kind}' within {timeout_s:g} s")
                self._cond.wait(0.2 if left is None else min(0.2, left))

    def wait_listening(self, timeout_s: float = START_TIMEOUT_S) -> int:
        """The port once the server listens.

        Raises:
            LiveError: the process exited first (the port is taken, ...) or timed out.
        """
        try:
            return int(self._wait("listening", timeout_s)["port"])
        except TimeoutError as exc:
            raise LiveError(str(exc)) from None

    def wait_subscribed(self, timeout_s: float | None = None) -> str | None:
        """The first topic a client subscribed to (None after ``timeout_s`` without one)."""
        try:
            return str(self._wait("client_subscribed", timeout_s)["topic"])
        except TimeoutError:
            return None

    def all_matched(self, topics: Iterable[str]) -> bool:
        """Every one of ``topics`` that the live node subscribed has matched a publisher on
        the node's side (its ``matched`` event); topics it does not subscribe do not count."""
        with self._cond:
            subscribed = {ev.get("topic") for ev in self.events if ev.get("event") == "subscribed"}
            matched = {ev.get("topic") for ev in self.events if ev.get("event") == "matched"}
        return all(t in matched for t in topics if t in subscribed)

    def status(self, message: str, level: str = "info") -> None:
        """Show the run's state in Foxglove (``info``, ``warning``, ``error``)."""
        if self.proc.stdin is None or self.proc.poll() is not None:
            return
        try:
            self.proc.stdin.write(json.dumps({"status": message, "level": level}) + "\n")
            self.proc.stdin.flush()
        except (BrokenPipeError, OSError):
            pass

    def stop(self, timeout_s: float = 5.0) -> None:
        """End of input, then SIGINT, then kill."""
        import signal

        if self.proc.stdin is not None:
            try:
                self.proc.stdin.close()
            except OSError:
                pass
        for sig in (None, signal.SIGINT):
            try:
                self.proc.wait(timeout_s)
                break
            except subprocess.TimeoutExpired:
                if sig is not None:
                    self.proc.send_signal(sig)
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        self._reader.join(2.0)
        if self._log is not None:
            self._log.close()

    def __enter__(self) -> LiveProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def _announce(port: int, what: str) -> None:
    print(f"[live] Foxglove live view of the {what}: open ws://127.0.0.1:{port} "
          f"(Foxglove: Open connection > Foxglove WebSocket); layout {LAYOUT_PATH}",
          file=sys.stderr, flush=True)


def launch_with_live(launcher: Any, port: int) -> Any:
    """``ieds launch … --live PORT``: run ``launcher`` with the live view beside it."""
    opts = launcher.opts
    log = Path(launcher.log_dir) / "live_node.log"
    Path(launcher.log_dir).mkdir(parents=True, exist_ok=True)
    with LiveProcess(port, launcher.env["ROS_DOMAIN_ID"], log=log,
                     name=f"ieds launch {launcher.profile.name}") as live:
        _announce(live.wait_listening(), "run")
        live.status(f"running: {launcher.profile.name} {opts.mode} {opts.controller or ''} "
                    f"{opts.scenario or ''}".strip())
        res = launcher.run()
        v = res.verdict
        if v is not None and v.valid:
            live.status("run valid: " + (", ".join(f"{k} {x:.4g}" for k, x in
                                                   v.checked.items()) or "nothing to check"))
        elif v is not None:
            live.status("run INVALID: " + "; ".join(v.reasons), "error")
        else:
            live.status(f"run FAILED (exit {res.returncode}): {res.message}", "error")
        time.sleep(LINGER_S)
    _report(live)
    return res


def recorded_verdict(bag: str) -> tuple[str, str]:
    """``(message, level)`` of a bag's recorded verdict (``ieds.run.valid``)."""
    from ieds_tools.bags.reader import BagReader

    with BagReader(bag, recover=True) as reader:
        custom = reader.custom_data
    valid = custom.get("ieds.run.valid")
    if valid == "true":
        return f"replay of {bag}: recorded run valid", "info"
    if valid == "false":
        return (f"replay of {bag}: recorded run INVALID: "
                f"{custom.get('ieds.run.reasons', '?')}", "error")
    return f"replay of {bag}: no verdict recorded", "warning"


def replay_with_live(args: Any) -> int:
    """``ieds replay BAG --live PORT`` (module docstring); returns the player's exit code."""
    from ieds_common.environment import DOMAIN_ENV, claim_domain_id
    from ieds_tools.replay_node import play_from_args

    if args.domain_id is None:
        env = os.environ.get(DOMAIN_ENV, "")
        args.domain_id = int(env) if env.isdigit() else claim_domain_id()
    message, level = recorded_verdict(args.bag)
    wait = float(args.wait_subscribers or 0.0)
    with LiveProcess(args.live, args.domain_id, name=f"ieds replay {Path(args.bag).name}",
                     subscribe_all=True) as live:
        _announce(live.wait_listening(), "replay")
        live.status(message, level)
        print(f"[live] playback starts when a client subscribes"
              f"{f' (at most {wait:g} s)' if wait > 0 else ' (Ctrl-C to stop)'}",
              file=sys.stderr, flush=True)
        topic = live.wait_subscribed(wait if wait > 0 else None)
        if topic is None:
            print(f"[live] no client after {wait:g} s; playing anyway", file=sys.stderr)
        # the live node subscribes every topic: the player waits until each has matched, on
        # its side and on the live node's (best effort: what comes before that is dropped)
        args.wait_subscribers = DISCOVERY_S
        # the publishers stay while the live node takes the tail (best effort: a sample whose
        # writer is gone is dropped), then the status says it is over
        code = int(play_from_args(args, ready=live.all_matched, linger_s=LINGER_S))
        live.status(message + "; replay done", level)
        time.sleep(LINGER_S)
    _report(live)
    return code


def _report(live: LiveProcess) -> None:
    sent = {t: n for t, n in (live.summary.get("forwarded") or {}).items() if n}
    print(f"[live] forwarded to Foxglove: "
          f"{', '.join(f'{t} {n}' for t, n in sent.items()) or 'nothing'}",
          file=sys.stderr, flush=True)
