"""The bridge latency benchmark's processes: the bridge node under test and a stand-in
controller (:func:`bench_publisher_main`), both rclpy, kept out of the bridge node module.

:func:`measure_latency` runs the bridge node on python-can's virtual bus with pre-encoded
feedback (:class:`FeedbackReplayer`) or the in-process bench emulator, and measures each
command's publication stamp -> the send time of the first MC_Command frame that carries it.
:mod:`ieds_tools.benchmarks.bridge` starts it in a fresh process (``main``).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import rclpy
from rclpy.utilities import try_shutdown

from ieds_bench_bridge.bridge_node import BridgeNode
from ieds_bench_bridge.can.bus import open_bus
from ieds_bench_bridge.can.profile import BenchProfile
from ieds_bench_bridge.emulator import BenchEmulator
from ieds_common import cdr
from ieds_common import contract as C
from ieds_common import environment as env
from ieds_common import node as rn

#: Distinct torque values of the benchmark's stand-in controller (0.01 .. 50 N·m).
BENCH_KEYS = 5000


def bench_publisher_main(argv: Sequence[str] | None = None) -> int:
    """A stand-in controller for the benchmark: torque commands at a rate, stamped with the
    publish time (ROS system clock), torque = (-1)^k x 0.01 N·m x (k mod 5000 + 1), so that
    every command within 5 s is distinct on the bus (0.01 N·m resolution), within the
    emulated bench's arming window (60 N·m) and about 0 on average.

    Runs in its own process (own GIL), as the controller does.

    Args:
        argv: ``--rate HZ --duration S``.
    """
    ap = argparse.ArgumentParser(prog="bench_publisher")
    ap.add_argument("--rate", type=float, required=True, help="commands per second")
    ap.add_argument("--duration", type=float, required=True, help="[s]")
    a = ap.parse_args(argv)
    rate, duration = a.rate, a.duration
    rn.init_ros([])
    from sensor_msgs.msg import JointState

    node = rclpy.create_node("bridge_bench_publisher")
    pub = node.create_publisher(JointState, C.COMMAND, rn.PERIOD_COMMAND_QOS)
    m = cdr.command_layout().buffer()
    t_ref = C.COMMAND_INDEX["t_ref"]
    end = time.monotonic() + 20.0
    while pub.get_subscription_count() < 1 and time.monotonic() < end:
        time.sleep(0.01)
    time.sleep(0.2)
    period = 1.0 / rate
    t_next = time.monotonic()
    t_end = t_next + duration
    k = 0
    while time.monotonic() < t_end:
        m.set_stamp(time.time_ns())
        m["position"][t_ref] = (-1) ** k * 0.01 * (k % BENCH_KEYS + 1)
        pub.publish(m.tobytes())
        k += 1
        t_next += period
        d = t_next - time.monotonic()
        if d > 0:
            time.sleep(d)
    print(f"published {k}", flush=True)
    node.destroy_node()
    try_shutdown()
    return 0


def _unwrap(keys: Sequence[int], modulo: int = BENCH_KEYS) -> np.ndarray:
    """Command indices from their keys (|key| - 1 = index mod ``modulo``), in arrival order."""
    out = np.empty(len(keys), dtype=np.int64)
    wraps, prev = 0, -1
    for i, key in enumerate(keys):
        k = abs(key) - 1
        if prev >= 0 and k < prev - modulo // 2:
            wraps += 1
        prev = k
        out[i] = k + wraps * modulo
    return out


def _first_frames(can_log: Path) -> list[tuple[int, float]]:
    """``(command key, send time [s])`` of the first MC_Command frame of every new command,
    from the bridge's CAN log (the frames it sent, stamped when sent, on either CAN path)."""
    import can

    from ieds_bench_bridge.can.codec import BenchCodec, DecodedFrame

    codec = BenchCodec()
    seen: list[tuple[int, float]] = []
    last = 0
    for msg in can.LogReader(str(can_log)):
        if msg.is_rx or msg.arbitration_id != 0x0A0:
            continue
        codec.reset()
        d = codec.decode(msg.arbitration_id, msg.data, is_fd=msg.is_fd)
        key = int(round(d.signals["torque_ref_nm"] * 100)) if isinstance(d, DecodedFrame) else 0
        if key and key != last:
            seen.append((key, msg.timestamp))
        last = key
    return seen


def _command_latencies_ms(stamps: Sequence[tuple[int, int]],
                          seen: Sequence[tuple[int, float]]) -> np.ndarray:
    """Per command: publication -> the first frame carrying it or a newer command [ms].

    A command superseded before the next frame is on the bus with the newer one's frame, so
    every command counts (not only those a frame happened to carry).
    """
    if not stamps or not seen:
        return np.zeros(0)
    c_idx = _unwrap([k for k, _ in stamps])
    c_t = np.array([s for _, s in stamps], dtype=np.float64) / 1e9
    f_idx = _unwrap([k for k, _ in seen])
    f_t = np.array([t for _, t in seen])
    f_idx = np.maximum.accumulate(f_idx)
    pos = np.searchsorted(f_idx, c_idx, side="left")
    ok = pos < f_idx.size
    return (f_t[pos[ok]] - c_t[ok]) * 1e3


class FeedbackReplayer:
    """Pre-encoded feedback frames at the profile's rates on a bus, from one thread (benchmark).

    A stand-in for the motor controller and the dynamometer that costs almost nothing: 16
    frames per message (one per alive counter) are encoded once from the bench emulator's
    operating point, then sent in turn. So a benchmark measures the bridge, not the plant.
    """

    def __init__(self, profile: BenchProfile, bus: Any) -> None:
        import can

        emu = BenchEmulator(profile, initial_speed_rad_s=100.0, port="python")   # its encoder
        self.bus = bus
        self.period_s = emu.period_s
        self.frames: dict[str, list[Any]] = {}
        for name in emu.cycles:
            spec = emu.codec.message(name)
            is_fd = profile.fd or spec.is_fd
            self.frames[name] = [
                can.Message(arbitration_id=spec.frame_id,
                            data=emu.encoder.encode(spec, emu.signals(name)),
                            is_extended_id=False, is_fd=is_fd,
                            bitrate_switch=is_fd and profile.brs)
                for _ in range(16)]
        self.every = dict(emu.cycles)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="ieds-replayer", daemon=True)

    def start(self) -> FeedbackReplayer:
        self._thread.start()
        return self

    def _run(self) -> None:
        k = 0
        t_next = time.monotonic()
        while not self._stop.is_set():
            for name, every in self.every.items():
                if k % every == 0:
                    self.bus.send(self.frames[name][(k // every) % 16])
            k += 1
            t_next += self.period_s
            delay = t_next - time.monotonic()
            if delay > 0:
                self._stop.wait(delay)
            elif delay < -10 * self.period_s:
                t_next = time.monotonic()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(1.0)


def replayer_main(argv: Sequence[str] | None = None) -> int:
    """The motor controller and dynamometer of the hardware-path benchmark as a process of its
    own: :class:`FeedbackReplayer` on ``--channel`` of ``--profile`` (an ``ieds_local`` profile:
    the bus crosses processes) for ``--duration`` seconds. A real bench's ECUs do not share
    the bridge's GIL; neither does this stand-in."""
    ap = argparse.ArgumentParser(prog="bench_replayer")
    ap.add_argument("--profile", required=True)
    ap.add_argument("--channel", required=True)
    ap.add_argument("--duration", type=float, required=True, help="[s]")
    a = ap.parse_args(argv)
    env.apply_rt_priority()            # the bench's RT_PRIORITY_ENV, as the bridge's
    from ieds_bench_bridge.can.profile import load_profile

    profile = load_profile(a.profile).with_changes(channel=a.channel)
    replayer = FeedbackReplayer(profile, open_bus(profile)).start()
    try:
        time.sleep(a.duration)
    finally:
        replayer.stop()
        replayer.bus.shutdown()
    return 0


def measure_latency(duration_s: float = 10.0, rate_hz: float = 1000.0, *,
                    profile: str | None = None, bus_thread: str = "separate",
                    feedback: str = "replay", rt_priority: int = 0,
                    domain_id: int | None = None) -> dict[str, float]:
    """Benchmark of the bridge on the virtual bus.

    A stand-in controller in another process (:func:`bench_publisher_main`) publishes torque
    commands at ``rate_hz``, each stamped with its publication time and carrying a distinct
    value. Every frame the bridge sends is recorded at send time (the sender's ``on_sent``
    hook: after encoding, just before ``bus.send``). ``bridge_latency_ms`` = wall time of the
    first MC_Command frame carrying a command - its publication stamp (both the system clock of
    this machine): DDS transport + the bridge + the wait for the next periodic frame (uniform
    0..1 ms at a 1 ms cycle). ``bridge_frames_per_s`` = frames the bridge sent and accepted per
    second meanwhile (the profile's rates: 7310/s nominal on the 1 kHz FD bench).

    ``feedback``: ``replay`` (:class:`FeedbackReplayer`: pre-encoded frames, what the bridge
    sees from a real bench, almost free) in a process of its own (:func:`replayer_main`) on the
    ``ieds_local`` bus (``bench_local.yaml``: a bus that crosses processes, read through its
    socket, as SocketCAN's), with the hardware path (the profile's host side: ``HostLoop``);
    ``emulator``: the bench emulator in this process on the virtual bus
    (``bench_sim_can.yaml``; ``bus_thread`` ``separate`` or ``shared``, the sim-can path).
    ``rt_priority`` > 0: this process, the replayer and the stand-in controller under
    SCHED_FIFO at that priority (as ``ieds launch --mode realtime`` runs a bench; 0 or not
    permitted: the normal scheduler). Runs rclpy in this process: call
    it in a fresh process (benchmarks/bridge.py does).

    ``bridge_frames_per_s`` counts the frames the bridge sent (cyclic + on event) against
    ``bridge_frames_nominal_per_s`` (the host-sent messages' cycle times: the bus load budget
    of the bridge's side; 2110/s on the 1 kHz FD bench); ``bridge_frames_all_per_s`` every
    frame it handled (sent + accepted feedback, nominal ``bridge_frames_all_nominal_per_s``,
    8310/s).
    """
    from rclpy.parameter import Parameter

    env_domain = domain_id if domain_id is not None else env.process_domain_id()
    os.environ["ROS_DOMAIN_ID"] = str(env_domain)
    os.environ.setdefault(env.DISCOVERY_ENV, "LOCALHOST")
    os.environ[env.RT_PRIORITY_ENV] = str(rt_priority)   # rn.init_ros applies it (and the
    rn.init_ros([])                                     # publisher's process inherits it)

    class _Flag:
        value = False

        def __bool__(self) -> bool:
            return self.value

    flag = _Flag()
    emulated = feedback == "emulator"
    if profile is None:
        profile = "bench_sim_can.yaml" if emulated else "bench_local.yaml"
    log_dir = tempfile.mkdtemp(prefix="ieds-latency-")
    can_log = Path(log_dir) / "bridge.blf"
    overrides = [Parameter("profile", value=profile), Parameter("channel", value="unique"),
                 Parameter("can_log_path", value=str(can_log)),
                 Parameter("emulator.enabled", value=emulated),
                 Parameter("bus_thread", value=bus_thread if emulated else "separate"),
                 Parameter("auto_arm", value="always"), Parameter("switch_interval_s",
                                                                  value=0.001),
                 Parameter("emulator.initial_speed_rad_s", value=100.0),
                 Parameter("progress_period_s", value=0.0)]
    node = BridgeNode(flag, parameter_overrides=overrides)
    rt_priority = (os.sched_getparam(0).sched_priority
                   if os.sched_getscheduler(0) == os.SCHED_FIFO else 0)   # what was applied
    node.start()
    bench = node.bench
    if bench is None:                     # configure (in start) makes it
        raise RuntimeError("bridge node started without its bench side")
    penv = env.local_ros_env(domain_id=env_domain)
    penv["ROS_DOMAIN_ID"] = str(env_domain)
    replayer = None
    if not emulated:
        replayer = subprocess.Popen(
            [sys.executable, "-c", "import sys; from ieds_tools.benchmarks.latency_node import "
             "replayer_main; sys.exit(replayer_main(sys.argv[1:]))", "--profile", profile,
             "--channel", str(node.profile.channel), "--duration", str(duration_s + 30)],
            env=penv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    stamps: list[tuple[int, int]] = []   # (key, publication stamp [ns]) of armed commands
    node.command_stamps = stamps
    proc = subprocess.Popen(
        [sys.executable, "-c", "import sys; from ieds_tools.benchmarks.latency_node import "
         "bench_publisher_main; "
         "sys.exit(bench_publisher_main(sys.argv[1:]))",
         "--rate", str(rate_hz), "--duration", str(duration_s)], env=penv, stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT, text=True)
    runner = threading.Thread(target=node.run, daemon=True)
    runner.start()
    stats0 = bench.stats()
    t0 = time.monotonic()
    out, _ = proc.communicate(timeout=duration_s + 60)
    wall = time.monotonic() - t0
    stats1 = bench.stats()
    frames = (stats1["codec"]["total_accepted"] - stats0["codec"]["total_accepted"]
              + sum(stats1["sent"].values()) - sum(stats0["sent"].values()))
    flag.value = True
    runner.join(5.0)
    if replayer is not None:
        replayer.terminate()
        replayer.communicate(timeout=10)
    sched_stats = bench.stats().get("schedule")
    node.shutdown()                       # closes the CAN log: every frame sent, with its stamp
    seen = _first_frames(can_log)
    shutil.rmtree(log_dir, ignore_errors=True)
    lat = _command_latencies_ms(stamps, seen)
    st = node._stats(time.monotonic())
    cycles = node.profile.cycle_times_s
    host_sent = node.core.config.host_cycle_times_s
    tx_frames = sum(stats1["sent"].values()) - sum(stats0["sent"].values())
    if sched_stats is not None:           # the compiled path's schedule
        event_sent = sum(v["event_sent"] for v in sched_stats.values())
        event_deferred = sum(v["event_deferred"] for v in sched_stats.values())
    else:
        host = bench.host
        sched = getattr(getattr(host, "sender", None), "schedule", None) or node.core.schedule
        event_sent = sum(sched.event_sent.values())
        event_deferred = sum(sched.event_deferred.values())
    nominal = float(sum(1.0 / c for c in host_sent.values()))
    res = {
        "bridge_latency_p99_ms": float(np.percentile(lat, 99)) if lat.size else math.nan,
        "bridge_latency_p50_ms": float(np.percentile(lat, 50)) if lat.size else math.nan,
        "bridge_latency_max_ms": float(lat.max()) if lat.size else math.nan,
        "bridge_internal_latency_p99_ms": float(st["latency_cmd_to_frame_ms_p99"]),
        # the frames the bridge sends (cyclic + on event) against the host-sent messages' cycle
        # times: at the nominal rate, and not above it (the bus load budget of its side)
        "bridge_frames_per_s": tx_frames / wall,
        "bridge_frames_nominal_per_s": nominal,
        **{f"bridge_frames_per_s.{n}": (stats1["sent"].get(n, 0) - stats0["sent"].get(n, 0))
           / wall for n in host_sent},
        "bridge_frames_pct_of_nominal": 100.0 * tx_frames / wall / nominal,
        "bridge_frames_over_budget_pct": max(0.0, 100.0 * tx_frames / wall / nominal - 100.0),
        # every frame the bridge handled: sent + accepted feedback (all the profile's cycles)
        "bridge_frames_all_per_s": frames / wall,
        "bridge_frames_all_nominal_per_s": float(sum(1.0 / c for c in cycles.values())),
        "bridge_event_frames": float(event_sent),
        "bridge_event_deferred": float(event_deferred),
        "bridge_can_path_native": float(bench.path == "native"),
        "bridge_commands_armed": float(len(stamps)),
        "bridge_commands_on_bus": float(len(seen)),
        "bridge_frames_lost": float(sum(stats1["codec"]["lost_frames"].values())),
        "bridge_watchdog_trips": float(node.core.counters["watchdog_trips"]),
        "bridge_rt_priority": float(rt_priority),
    }
    node.loop.destroy()
    node.destroy_node()
    try_shutdown()
    if proc.returncode != 0:
        raise RuntimeError(f"benchmark publisher failed: {out}")
    return res


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m ieds_tools.benchmarks.latency_node --duration S --bus-thread T --feedback F``:
    prints ``IEDS_BENCH <json>``."""
    ap = argparse.ArgumentParser(prog="latency_node", description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=10.0, help="[s]")
    ap.add_argument("--bus-thread", choices=("separate", "shared"), default="separate")
    ap.add_argument("--feedback", choices=("replay", "emulator"), default="replay")
    ap.add_argument("--rt-priority", type=int, default=0,
                    help="SCHED_FIFO priority of the bridge and the stand-in controller (0: the "
                         "normal scheduler)")
    a = ap.parse_args(argv)
    r = measure_latency(a.duration, bus_thread=a.bus_thread, feedback=a.feedback,
                        rt_priority=a.rt_priority)
    print("IEDS_BENCH " + json.dumps(r), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
