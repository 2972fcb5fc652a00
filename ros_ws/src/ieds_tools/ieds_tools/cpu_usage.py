"""CPU use of processes and of their threads, from ``/proc`` (Linux), ROS-free.

:class:`CpuMeter` samples named processes (``/proc/<pid>/stat`` and
``/proc/<pid>/task/<tid>/stat``: user + system time) and reports, between a start mark and the
last sample, each process's CPU in % of one core and its busiest threads (by kernel thread
name, ``/proc/<pid>/task/<tid>/comm``). A sample of a few processes costs well under a
millisecond, so the launcher samples twice a second; a process that has exited keeps its last
sample. Where ``/proc`` is missing (not Linux) nothing is reported.
"""
from __future__ import annotations

import os
import time
from collections.abc import Mapping
from dataclasses import dataclass, field

CLK_TCK = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100


@dataclass(frozen=True)
class Snapshot:
    """CPU times of one process at one moment: ``ticks`` of the whole process (threads that
    have ended included), per live thread ``{tid: (name, ticks)}`` [clock ticks]."""

    t_s: float
    ticks: int
    threads: dict[int, tuple[str, int]]


@dataclass(frozen=True)
class ProcessCpu:
    """One process over the window: CPU [% of one core], window [s], the busiest threads
    ``[(name, % of one core)]``, busiest first."""

    pct: float
    window_s: float
    threads: tuple[tuple[str, float], ...] = field(default=())

    def text(self, top: int = 3) -> str:
        """``"45.2 % (python 38.0, dds.rcv 4.1)"``."""
        busy = ", ".join(f"{n} {p:.1f}" for n, p in self.threads[:top] if p >= 0.05)
        return f"{self.pct:.1f} %" + (f" ({busy})" if busy else "")


def _stat_ticks(path: str) -> tuple[str, int] | None:
    """(comm, utime + stime) of a ``/proc/.../stat`` file; None if it is gone."""
    try:
        with open(path, "rb") as f:
            raw = f.read().decode(errors="replace")
    except OSError:
        return None
    lp, rp = raw.find("("), raw.rfind(")")
    if lp < 0 or rp < 0:
        return None
    rest = raw[rp + 2:].split()
    try:       # fields 14 and 15 of stat(5); rest[0] is field 3 (state)
        return raw[lp + 1:rp], int(rest[11]) + int(rest[12])
    except (IndexError, ValueError):
        return None


def snapshot(pid: int) -> Snapshot | None:
    """The CPU times of ``pid`` and its threads now (None: no such process, or no /proc)."""
    now = time.monotonic()
    proc = _stat_ticks(f"/proc/{pid}/stat")
    if proc is None:
        return None
    threads: dict[int, tuple[str, int]] = {}
    try:
        tids = os.listdir(f"/proc/{pid}/task")
    except OSError:
        tids = []
    for tid in tids:
        st = _stat_ticks(f"/proc/{pid}/task/{tid}/stat")
        if st is not None:
            threads[int(tid)] = st
    return Snapshot(now, proc[1], threads)


def usage(first: Snapshot, last: Snapshot) -> ProcessCpu:
    """CPU between two snapshots of one process (a thread born in between counts from 0)."""
    dt = last.t_s - first.t_s
    if dt <= 0:
        return ProcessCpu(0.0, 0.0)
    scale = 100.0 / (CLK_TCK * dt)
    per: dict[str, float] = {}
    for tid, (name, ticks) in last.threads.items():
        base = first.threads.get(tid, (name, 0))[1]
        per[name] = per.get(name, 0.0) + (ticks - base) * scale
    threads = tuple(sorted(per.items(), key=lambda kv: -kv[1]))
    return ProcessCpu((last.ticks - first.ticks) * scale, dt, threads)


class CpuMeter:
    """CPU of named processes between :meth:`mark` and the last :meth:`sample`.

    Args:
        pids: name -> process id (more can be added with :meth:`add`).
    """

    def __init__(self, pids: Mapping[str, int] | None = None) -> None:
        self._pids: dict[str, int] = {}
        self._first: dict[str, Snapshot] = {}
        self._last: dict[str, Snapshot] = {}
        for name, pid in (pids or {}).items():
            self.add(name, pid)

    def add(self, name: str, pid: int) -> None:
        self._pids[name] = int(pid)

    def mark(self) -> None:
        """Start the window now (the samples before it are forgotten)."""
        self._first.clear()
        self._last.clear()
        self.sample()

    def sample(self) -> None:
        """Take a snapshot of every process still running."""
        for name, pid in self._pids.items():
            snap = snapshot(pid)
            if snap is None:
                continue
            self._first.setdefault(name, snap)
            self._last[name] = snap

    def report(self) -> dict[str, ProcessCpu]:
        """Per process: CPU over its window (first to last snapshot)."""
        return {name: usage(self._first[name], self._last[name])
                for name in self._pids if name in self._first and name in self._last}
