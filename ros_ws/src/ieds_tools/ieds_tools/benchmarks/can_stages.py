"""Benchmark: what one CAN frame and one state set cost the bridge, stage by stage, on the
Python path and on the compiled path, side by side in one process (no ROS).

The FD bench of ``sim-can-2p`` (``bench_local.yaml``: the ``ieds_local`` bus, 1 kHz loop frames,
6.3 received and 2.1 sent frames per millisecond). Every figure is CPU time of the measuring
thread (``time.thread_time``) per frame or per set [µs], the fastest of several rounds:

Python path (today's :class:`~ieds_bench_bridge.can.bus.HostLoop`):

- ``can_py_rx_us``: ``LocalBus.recv`` of a frame of a burst (the sockets, one epoll per burst);
- ``can_py_decode_core_us``: :class:`~ieds_bench_bridge.can.bus.FrameListener` -- the E2E
  check, decode, the safety core's ``on_feedback``, the set bookkeeping callback;
- ``can_py_encode_send_us``: a host frame: the core's content, encode with counter and CRC,
  ``LocalBus.send``;
- ``can_py_log_us``: the CAN log (BLF) of one frame.

Compiled path (:mod:`~ieds_bench_bridge.can.native`):

- ``can_native_rx_us``: receive, E2E check, decode and set assembly of a frame by the engine
  (``poll`` in the measuring thread, the interpreter released);
- ``can_native_send_us``: a host frame by the engine (schedule, content, counter, CRC, send),
  called from Python (the event path of a command);
- ``can_native_set_us``: Python's share per state set: the record into the safety core
  (:meth:`NativeHost.take_sets`) and the ``/ieds/state`` bytes (:class:`StateWriter`).

``can_py_us_per_ms`` / ``can_native_us_per_ms``: the bridge's CAN CPU per millisecond of the
bench's traffic (frames weighted by their rates; the compiled path's log thread not included,
the Python path's log is) and ``can_native_speedup`` their ratio.
"""
from __future__ import annotations

import time
import uuid
import warnings
from typing import Any

import can

from ieds_bench_bridge.can import native
from ieds_bench_bridge.can.bridge_core import BridgeCore
from ieds_bench_bridge.can.bus import CanLog, FrameListener
from ieds_bench_bridge.can.localbus import LocalBus
from ieds_bench_bridge.can.native_host import NativeHost
from ieds_bench_bridge.can.profile import BenchProfile, load_profile
from ieds_bench_bridge.emulator import BenchEmulator
from ieds_bench_bridge.state_out import StateWriter

__all__ = ["run"]

PROFILE = "bench_local.yaml"
SET = ("MC_Feedback1", "MC_CurrentDQ", "MC_HarmonicCurrent", "MC_PhaseCurrentFD", "DYN_Feedback",
       "DYN_VehicleSim")


def _profile(tag: str) -> BenchProfile:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return load_profile(PROFILE).with_changes(channel=f"stages-{tag}-{uuid.uuid4().hex[:6]}")


def _feedback_frames(prof: BenchProfile, n_periods: int) -> list[list[can.Message]]:
    """The emulator's feedback of ``n_periods`` ticks (pre-encoded, counters running)."""
    emu = BenchEmulator(prof, initial_speed_rad_s=314.159, initial_load_nm=40.0, port="python")
    out = []
    for k in range(n_periods):
        frames = []
        for name, every in emu.cycles.items():
            if k % every:
                continue
            spec = emu.codec.message(name)
            frames.append(can.Message(arbitration_id=spec.frame_id,
                                      data=emu.encoder.encode(spec, emu.signals(name)),
                                      is_extended_id=False, is_fd=True, bitrate_switch=True))
        out.append(frames)
    return out


def _best(fn: Any, rounds: int) -> float:
    best = float("inf")
    for _ in range(rounds):
        best = min(best, fn())
    return best


def run(quick: bool = False) -> dict[str, float]:
    periods = 200 if quick else 1000
    rounds = 3 if quick else 7
    prof = _profile("py")
    feedback = _feedback_frames(prof, periods)
    n_frames = sum(len(f) for f in feedback)
    tx = LocalBus(channel=str(prof.channel))
    rx = LocalBus(channel=str(prof.channel))
    core = BridgeCore(prof)
    codec = prof.codec()
    listener = FrameListener(codec, core, on_frame=lambda rf: None)
    res: dict[str, float] = {}

    def py_rx() -> float:
        for frames in feedback:
            for m in frames:
                tx.send(m)
        t0 = time.thread_time()
        got = 0
        while got < n_frames:
            if rx.recv(0.5) is None:
                break
            got += 1
        return (time.thread_time() - t0) / max(got, 1) * 1e6

    def py_decode() -> float:
        codec.reset()
        flat = [m for frames in feedback for m in frames]
        t0 = time.thread_time()
        for m in flat:
            listener.on_message_received(m)
        return (time.thread_time() - t0) / len(flat) * 1e6

    host_names = list(core.config.host_cycle_times_s)
    now = [time.monotonic()]

    def py_send() -> float:
        n = 2 * periods
        t0 = time.thread_time()
        for k in range(n):
            name = host_names[k % 2]           # MC_Command, MC_HarmonicVoltage
            frame = codec.encode_frame(name, core.frame_signals(name, now[0]), clamp=True)
            tx.send(can.Message(arbitration_id=frame.arbitration_id, data=frame.data,
                                is_fd=True, bitrate_switch=True, is_extended_id=False))
        while rx.recv(0.0) is not None:
            pass
        return (time.thread_time() - t0) / n * 1e6

    log_path = f"/tmp/ieds-stages-{uuid.uuid4().hex[:6]}.blf"

    def py_log() -> float:
        log = CanLog(log_path)
        flat = [m for frames in feedback for m in frames]
        t0 = time.thread_time()
        for m in flat:
            log.on_message_received(m)
        dt = time.thread_time() - t0
        log.stop()
        return dt / len(flat) * 1e6

    res["can_py_rx_us"] = _best(py_rx, rounds)
    res["can_py_decode_core_us"] = _best(py_decode, rounds)
    res["can_py_encode_send_us"] = _best(py_send, rounds)
    res["can_py_log_us"] = _best(py_log, rounds)
    tx.shutdown()
    rx.shutdown()

    # ---- the compiled path: an engine sends the same frames, the host engine receives ----
    prof2 = _profile("native")
    eng = native.engine()
    send_codec = prof2.codec()
    names = list(send_codec.specs)
    sender = eng.Endpoint(native.plan(send_codec, prof2, names), prof2.max_counter_delta)
    native.attach(sender, prof2)
    core2 = BridgeCore(prof2)
    host = NativeHost(prof2, core2, state_set=SET, set_ref="MC_Feedback1", driven=True)
    writer = StateWriter(core2, 10, "bench:stages")
    fb_payload = []
    for frames in feedback:
        tick = []
        for m in frames:
            spec = send_codec.message_by_id(m.arbitration_id)
            d = send_codec.decode(m.arbitration_id, m.data, is_fd=True)
            send_codec.reset()
            tick.append((names.index(spec.name), [d.signals[s.name] for s in spec.signals]))
        fb_payload.append(tick)

    def send_feedback() -> None:
        """The sender engine sends every feedback frame; back when the host's sockets hold them."""
        t_ns = eng.monotonic_ns()
        for tick in fb_payload:
            for i, values in tick:
                sender.queue_frame(i, values, t_ns, native.QUEUE_NORMAL)
        sender.flush_queue(t_ns + 1)
        time.sleep(0.01)                       # every datagram in the receiver's sockets

    def native_rx() -> float:
        send_feedback()
        t0 = time.thread_time()
        host.ep.poll(-1, 0)
        dt = time.thread_time() - t0
        return dt / n_frames * 1e6

    def native_set() -> float:
        send_feedback()
        host.ep.poll(-1, 0)
        t0 = time.thread_time()
        infos = host.take_sets()
        for _ in infos:
            writer.state(1)
        dt = time.thread_time() - t0
        return dt / max(len(infos), 1) * 1e6

    cmd = host.index["MC_Command"]

    def native_send() -> float:
        n = 2 * periods
        t_ns = eng.monotonic_ns()
        t0 = time.thread_time()
        for k in range(n):
            host.ep.force(cmd, t_ns + k * 1000)
        return (time.thread_time() - t0) / n * 1e6

    res["can_native_rx_us"] = _best(native_rx, rounds)
    res["can_native_set_us"] = _best(native_set, rounds)
    res["can_native_send_us"] = _best(native_send, rounds)
    host.close()
    sender.stop()
    # per millisecond of the FD bench's traffic: received and sent frames, one set
    rx_per_ms = n_frames / periods
    tx_per_ms = sum(1e-3 / c for c in core.config.host_cycle_times_s.values())
    py = (rx_per_ms * (res["can_py_rx_us"] + res["can_py_decode_core_us"] + res["can_py_log_us"])
          + tx_per_ms * (res["can_py_encode_send_us"] + res["can_py_log_us"]))
    nat = (rx_per_ms * res["can_native_rx_us"] + tx_per_ms * res["can_native_send_us"]
           + res["can_native_set_us"])
    res["can_frames_rx_per_ms"] = rx_per_ms
    res["can_frames_tx_per_ms"] = tx_per_ms
    res["can_py_us_per_ms"] = py
    res["can_native_us_per_ms"] = nat
    res["can_native_speedup"] = py / nat if nat > 0 else float("nan")
    return res
