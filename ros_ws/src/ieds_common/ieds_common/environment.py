"""The process environment of every ROS process of the suite (ROS-free).

Every ROS process stays on this machine (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``) and on
a domain of its own, claimed so that parallel runs on one machine never share one (the user's
``ROS_DOMAIN_ID`` wins when set); a node may be pinned to CPUs and run under SCHED_FIFO before
rclpy creates its threads (so the DDS threads inherit both).
"""
from __future__ import annotations

import os
import sys
import tempfile
from collections.abc import Mapping, MutableMapping
from pathlib import Path

from ieds_common.errors import DomainIdError

DISCOVERY_ENV = "ROS_AUTOMATIC_DISCOVERY_RANGE"
DOMAIN_ENV = "ROS_DOMAIN_ID"
#: Domain ids picked when the user set none. The ROS 2 docs keep ids <= 101 on Linux (from 102
#: on, a participant's ports fall into the ephemeral port range); 0 is the default every other
#: ROS process on the machine shares.
DOMAIN_RANGE = (1, 101)
#: Where the claims live: one lock file per domain id, ``ieds-ros-domain-<id>.lock``.
DOMAIN_LOCK_DIR = Path("/tmp") if Path("/tmp").is_dir() else Path(tempfile.gettempdir())
#: Fast DDS's profiles file (its 2.x name; 3.x reads ``FASTDDS_DEFAULT_PROFILES_FILE``).
PROFILES_ENV = "FASTRTPS_DEFAULT_PROFILES_FILE"
#: The suite's participant defaults: discovery announced every 0.25 s instead of 3 s.
DISCOVERY_PROFILES = Path(__file__).resolve().parent / "config" / "fastdds_discovery.xml"
RT_PRIORITY_ENV = "IEDS_RT_PRIORITY"
CPU_AFFINITY_ENV = "IEDS_CPU_AFFINITY"

_HELD: dict[int, int] = {}          # domain id -> descriptor of its locked file
_CURSOR: list[int] = []             # where this process's next search starts
_PROCESS_DOMAIN: list[int] = []     # process_domain_id()'s claim


def claim_domain_id(lo: int = DOMAIN_RANGE[0], hi: int = DOMAIN_RANGE[1]) -> int:
    """A domain id in ``[lo, hi]`` that no other process on this machine holds, held by this one
    until :func:`release_domain_id` or its end.

    A claim is an exclusive ``flock`` on ``DOMAIN_LOCK_DIR/ieds-ros-domain-<id>.lock``; the
    kernel drops it when the process ends, so a killed process leaves no claim behind. The
    search starts at an id derived from the process id (parallel processes start apart) and,
    for every later claim of this process, after the id it claimed last (consecutive claims
    differ even when one was released in between).

    Raises:
        DomainIdError: every id in the range is held.
    """
    if not 0 <= lo <= hi:
        raise DomainIdError(f"domain id range {lo}..{hi} is empty or negative")
    n = hi - lo + 1
    if not _CURSOR:
        _CURSOR.append((os.getpid() * 37) % n)
    for k in range(n):
        dom = lo + (_CURSOR[0] + k) % n
        if dom in _HELD or not _lock(dom):
            continue
        _CURSOR[0] = (dom - lo + 1) % n
        return dom
    raise DomainIdError(f"no free ROS domain id in {lo}..{hi}: all {n} are held by processes "
                        f"on this machine (lock files {DOMAIN_LOCK_DIR}/ieds-ros-domain-*.lock); "
                        f"set {DOMAIN_ENV} to choose one")


def _lock(dom: int) -> bool:
    """Take the lock of ``dom``; False when another process holds it (or it cannot be read)."""
    import fcntl

    try:
        fd = os.open(DOMAIN_LOCK_DIR / f"ieds-ros-domain-{dom}.lock", os.O_RDONLY | os.O_CREAT,
                     0o666)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        return False
    _HELD[dom] = fd
    return True


def release_domain_id(domain_id: int) -> None:
    """Give back a claim of :func:`claim_domain_id` (an id this process does not hold: no-op)."""
    fd = _HELD.pop(int(domain_id), None)
    if fd is not None:
        os.close(fd)
        if _PROCESS_DOMAIN and _PROCESS_DOMAIN[0] == int(domain_id):
            _PROCESS_DOMAIN.clear()


def process_domain_id() -> int:
    """This process's own domain id: claimed on the first call (:func:`claim_domain_id`), the
    same on every later one."""
    if not _PROCESS_DOMAIN:
        _PROCESS_DOMAIN.append(claim_domain_id())
    return _PROCESS_DOMAIN[0]


def local_ros_env(env: Mapping[str, str] | None = None, domain_id: int | None = None
                  ) -> dict[str, str]:
    """A copy of ``env`` (default ``os.environ``) that keeps ROS on this machine.

    ``ROS_AUTOMATIC_DISCOVERY_RANGE`` defaults to ``LOCALHOST``, ``ROS_DOMAIN_ID`` to
    ``domain_id`` (or this process's own, :func:`process_domain_id`) and the Fast DDS profiles
    file to the suite's (:data:`DISCOVERY_PROFILES`); values the user set are kept.
    """
    out = dict(os.environ if env is None else env)
    out.setdefault(DISCOVERY_ENV, "LOCALHOST")
    _default_profiles(out)
    if not out.get(DOMAIN_ENV):
        out[DOMAIN_ENV] = str(process_domain_id() if domain_id is None else int(domain_id))
    return out


def _default_profiles(env: MutableMapping[str, str]) -> None:
    """Point Fast DDS at the suite's participant defaults unless a profiles file is set.

    Why: on LOCALHOST discovery a participant that starts after another is found only at the
    other's next periodic announcement (Fast DDS: every 3 s), so the launcher found a node's
    lifecycle services 0.5-2.9 s after the node was up; announcing every 0.25 s bounds it.
    """
    if not (env.get(PROFILES_ENV) or env.get("FASTDDS_DEFAULT_PROFILES_FILE")) \
            and DISCOVERY_PROFILES.is_file():
        env[PROFILES_ENV] = str(DISCOVERY_PROFILES)


def ensure_local_discovery() -> None:
    """Before ``rclpy.init``: default ``ROS_AUTOMATIC_DISCOVERY_RANGE`` to ``LOCALHOST`` and
    the Fast DDS profiles file to the suite's (:func:`local_ros_env`)."""
    os.environ.setdefault(DISCOVERY_ENV, "LOCALHOST")
    _default_profiles(os.environ)


def apply_cpu_affinity(cpus: str | None = None) -> set[int]:
    """Pin this process to ``cpus`` (``"0"``, ``"1,3"``; default: ``$IEDS_CPU_AFFINITY``).

    Empty = leave the affinity. Returns the CPUs applied (empty if none or refused: a warning
    on stderr).
    """
    spec = os.environ.get(CPU_AFFINITY_ENV, "") if cpus is None else cpus
    if not spec.strip():
        return set()
    try:
        want = {int(c) for c in spec.split(",") if c.strip()}
        os.sched_setaffinity(0, want)
    except (ValueError, OSError) as exc:
        print(f"[WARN] {CPU_AFFINITY_ENV}={spec!r} not applied ({exc}); not pinned",
              file=sys.stderr)
        return set()
    return want


def rt_budget_us() -> tuple[int, int] | None:
    """The kernel's budget of SCHED_FIFO threads: ``(sched_rt_runtime_us, sched_rt_period_us)``
    (runtime -1: unlimited), or None where it cannot be read."""
    try:
        runtime = int(Path("/proc/sys/kernel/sched_rt_runtime_us").read_text())
        period = int(Path("/proc/sys/kernel/sched_rt_period_us").read_text())
    except (OSError, ValueError):
        return None
    return runtime, period


def apply_rt_priority(priority: int | None = None) -> int:
    """Run this process under SCHED_FIFO at ``priority`` (default: ``$IEDS_RT_PRIORITY``).

    0 = leave the normal scheduler. Returns the priority applied (0 if none or not permitted:
    a warning on stderr says why).
    """
    if priority is None:
        try:
            priority = int(os.environ.get(RT_PRIORITY_ENV, "0") or 0)
        except ValueError:
            print(f"ignoring {RT_PRIORITY_ENV}={os.environ.get(RT_PRIORITY_ENV)!r}: not an "
                  f"integer", file=sys.stderr)
            return 0
    if priority <= 0:
        return 0
    try:
        lo = os.sched_get_priority_min(os.SCHED_FIFO)
        hi = os.sched_get_priority_max(os.SCHED_FIFO)
        priority = max(lo, min(hi, priority))
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, AttributeError) as exc:
        print(f"[WARN] SCHED_FIFO priority {priority} not applied ({exc}); running with the "
              f"normal scheduler", file=sys.stderr)
        return 0
    return priority


def current_fifo_priority() -> int:
    """The calling thread's SCHED_FIFO priority (0: another scheduling policy)."""
    try:
        if os.sched_getscheduler(0) != os.SCHED_FIFO:
            return 0
        return int(os.sched_getparam(0).sched_priority)
    except (OSError, AttributeError):
        return 0


def apply_thread_rt_priority(priority: int) -> int:
    """Run the *calling thread* (Linux: pid 0 is the thread) under SCHED_FIFO at ``priority``
    (clamped to the valid range); the process's other threads keep theirs.

    Returns:
        The priority applied; 0 if ``priority`` <= 0 or SCHED_FIFO is not permitted here (no
        warning: the caller reports it; the thread keeps the normal scheduler).
    """
    if priority <= 0:
        return 0
    try:
        lo = os.sched_get_priority_min(os.SCHED_FIFO)
        hi = os.sched_get_priority_max(os.SCHED_FIFO)
        priority = max(lo, min(hi, int(priority)))
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, AttributeError):
        return 0
    return priority


#: SCHED_FIFO priority of a real-time run when none is given (the primary node; the others
#: run just below it, the recorder 10 below): above kernel threads' default 50, below the
#: watchdog's 99.
DEFAULT_RT_PRIORITY = 80

#: What to do where SCHED_FIFO is refused (printed by ``ieds launch``).
RT_REMEDY = ("grant it with `sudo setcap cap_sys_nice+ep $(readlink -f .venv/bin/python)` or an "
             "rtprio limit (/etc/security/limits.d/99-ieds.conf: `<user> - rtprio 90`, then log "
             "in again), or run as root")


def sched_fifo_permitted(priority: int = DEFAULT_RT_PRIORITY) -> tuple[bool, str]:
    """Whether a process started from this one may run under SCHED_FIFO at ``priority``.

    Probed in a short child process (so this one keeps its scheduler): root without
    CAP_SYS_NICE (a container) is refused as well as a user without an rtprio limit.

    Returns:
        (permitted, the refusal's text or "").
    """
    import subprocess

    code = ("import os, sys\n"
            "try:\n"
            f"    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param({int(priority)}))\n"
            "except (OSError, AttributeError) as e:\n"
            "    print(e); sys.exit(1)\n")
    try:
        p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                           timeout=10)
    except (OSError, subprocess.SubprocessError) as exc:
        return False, str(exc)
    return p.returncode == 0, p.stdout.strip() or p.stderr.strip()
