"""The compiled CAN path against the Python reference and independent readers.

- the engine's codec encodes the very bytes of :class:`BenchCodec` and rejects what it rejects,
  for the same reason, over random values, ties, out-of-range values and corrupted bytes;
- its schedule takes the decisions of :class:`TxSchedule` over random event sequences;
- an endpoint on ``ieds_local`` talks to python-can's view of the same channel
  (:class:`LocalBus`), its frames decode with cantools, its BLF and ASC logs read back with
  python-can's readers;
- the live window: torque only while armed, before the command deadline and while guarded
  feedback is fresh; shut until a new epoch once it expired, and the owner hears of it.
"""
from __future__ import annotations

import math
import random
import time
import warnings

import can
import pytest

from ieds_bench_bridge.can import native
from ieds_bench_bridge.can.codec import BenchCodec, DecodedFrame
from ieds_bench_bridge.can.dbc import load_dbc
from ieds_bench_bridge.can.localbus import LocalBus
from ieds_bench_bridge.can.profile import load_profile
from ieds_bench_bridge.can.schedule import TxSchedule

_canio = native.engine()   # a hard requirement where the package was built by `make setup`

HOST = ("MC_Command", "MC_HarmonicVoltage", "DYN_Command", "HOST_Heartbeat")


@pytest.fixture(scope="module")
def fd_bench():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        prof = load_profile("bench_local.yaml")
    codec = BenchCodec(prof.dbc_path)
    return prof, codec, list(codec.specs)


def _random_signals(rng: random.Random, spec) -> dict[str, float]:
    out = {}
    for s in spec.signals:
        lo, hi = s.minimum, s.maximum
        span = hi - lo
        r = rng.random()
        if r < 0.2:         # outside the range: clamped (or wrapped)
            v = rng.choice((lo - rng.uniform(0, span), hi + rng.uniform(0, span)))
        elif r < 0.3:       # exactly half a step between two raws: ties go to even
            v = (rng.randint(s.raw_min, s.raw_max) + 0.5) * s.scale + s.offset
        else:
            v = rng.uniform(lo, hi)
        out[s.name] = v
    return out


def test_engine_encodes_the_python_codecs_bytes_and_rejects_alike(fd_bench) -> None:
    prof, codec, names = fd_bench
    nc = _canio.Codec(native.plan(codec, prof, names))
    rng = random.Random(20261222)
    reasons = set()
    for _ in range(4000):
        i = rng.randrange(len(names))
        spec = codec.message(names[i])
        sig = _random_signals(rng, spec)
        counter = rng.randrange(16)
        want = codec.encode_frame(spec.name, sig, clamp=True, counter=counter)
        data, clamps, _ = nc.encode(i, [sig[s.name] for s in spec.signals], counter)
        assert data == want.data, (spec.name, sig, counter)
        assert clamps == len(want.clamped)
        raw = bytearray(data)
        if rng.random() < 0.6:                    # a flipped bit: CRC, reserved or range
            k = rng.randrange(len(raw))
            raw[k] ^= 1 << rng.randrange(8)
        if rng.random() < 0.05:
            raw = raw[:-1]                        # wrong length
        is_fd = rng.random() > 0.05               # now and then an FD message in a classic frame
        codec.reset()
        ref = codec.decode(spec.frame_id, bytes(raw), is_fd=is_fd)
        rej, values, ctr = nc.check(i, bytes(raw), is_fd)
        if isinstance(ref, DecodedFrame):
            assert rej == -1 and ctr == ref.counter
            assert [ref.signals[s.name] for s in spec.signals] == values
        else:
            assert rej >= 0 and _canio.REJECT_NAMES[rej] == ref.reason.value, (ref, rej)
            reasons.add(ref.reason.value)
    # the corruptions reached every check the engine has before the counter
    assert {"bad_crc", "wrong_length", "wrong_format"} <= reasons


def test_engine_schedule_takes_the_python_schedules_decisions() -> None:
    rng = random.Random(7)
    cycles = {"MC_Command": 0.001, "MC_HarmonicVoltage": 0.001, "DYN_Command": 0.01,
              "HOST_Heartbeat": 0.1}
    names = list(cycles)
    ref, eng = TxSchedule(cycles), _canio.Schedule(list(cycles.values()))
    t, kinds = 0.0, set()
    for _ in range(20000):
        t += rng.choice((0.0, 0.0001, 0.0003, 0.0009, 0.001, 0.0011, 0.002, 0.005))
        k = rng.randrange(len(names))
        op = rng.random()
        if op < 0.4:
            a, b = ref.due(t, (names[k],)) == [names[k]], eng.due(k, t)
        elif op < 0.9:
            force = rng.random() < 0.05
            a, b = ref.event(names[k], t, force=force), eng.event(k, t, force)
        else:
            a, b = ref.next_due_s((names[k],)), eng.next_due_s(k)
            b = None if math.isnan(b) else b
        assert a == b, (t, names[k], op)
        kinds.add((op < 0.4, a))
    assert {(True, True), (True, False), (False, True), (False, False)} <= kinds
    for k, n in enumerate(names):
        assert (eng.event_sent(k), eng.event_deferred(k), eng.cyclic_sent(k)) == (
            ref.event_sent[n], ref.event_deferred[n], ref.cyclic_sent[n])


def _host_endpoint(prof, codec, names, channel, directory, log_path=None):
    idx = {n: i for i, n in enumerate(names)}
    ep = _canio.Endpoint(native.plan(codec, prof, names), prof.max_counter_delta)
    ep.attach_local(channel, str(directory), True, 1 << 20)
    ep.set_cyclic([idx[n] for n in HOST], [prof.cycle_times_s[n] for n in HOST])
    ep.set_rx([idx[n] for n in prof.received_by_host])
    for n in HOST:
        zeros = [0.0] * len(codec.message(n).signals)
        ep.set_content(idx[n], zeros, zeros)
    if log_path is not None:
        ep.open_log(str(log_path))
    return ep, idx


def test_endpoint_talks_to_localbus_and_its_logs_read_back(fd_bench, tmp_path) -> None:
    prof, codec, names = fd_bench
    db = load_dbc(prof.dbc_path)
    for suffix in ("blf", "asc"):
        channel = f"native-{suffix}"
        peer = LocalBus(channel=channel, directory=tmp_path)
        ep, idx = _host_endpoint(prof, codec, names, channel, tmp_path, tmp_path / f"c.{suffix}")
        ep.set_state_set([idx["MC_Feedback1"], idx["MC_CurrentDQ"]], idx["MC_Feedback1"])
        ep.set_content(idx["MC_Command"], [12.5, 1.0, 0.0], [0.0, 0.0, 0.0])
        ep.set_window(1, True, _canio.monotonic_ns() + 10**9)
        ep.start(0, 20_000_000)
        seen: dict[str, list[dict]] = {}
        end = time.monotonic() + 0.3
        while time.monotonic() < end:
            m = peer.recv(0.01)
            if m is not None:
                msg = db.get_message_by_frame_id(m.arbitration_id)    # cantools: independent
                seen.setdefault(msg.name, []).append(msg.decode(m.data))
                assert m.is_fd and m.bitrate_switch
        assert set(seen) >= {"MC_Command", "MC_HarmonicVoltage", "DYN_Command"}
        assert all(d["torque_ref_nm"] == 12.5 and d["enable"] == 1 for d in seen["MC_Command"])
        counters = [d["counter"] for d in seen["MC_Command"]]
        assert all((b - a) % 16 == 1 for a, b in zip(counters, counters[1:]))
        # 0.3 s at 1 ms cycles: the nominal rate give or take the start and the reader's stalls
        assert 150 <= len(seen["MC_Command"]) <= 320
        for name, values in (("MC_Feedback1", {"motor_speed_radps": 314.0, "te_nm": 40.0,
                                               "motor_angle_rad": 1.0}),
                             ("MC_CurrentDQ", {"i_d_a": -10.0, "i_q_a": 100.0,
                                               "theta_e_rad": 0.5})):
            enc = codec.encode_frame(name, values, clamp=True)
            peer.send(can.Message(arbitration_id=enc.arbitration_id, data=enc.data,
                                  is_fd=True, is_extended_id=False))
        rec = ep.wait_set(1.0)
        assert rec is not None and rec["complete"] and rec["seen_mask"] == 0b11
        off = ep.value_offsets[idx["MC_Feedback1"]]
        assert list(rec["values"][off:off + 2]) == [314.0, 40.0]
        ep.stop()
        sent = sum(m["sent"] for m in ep.stats()["messages"])
        del ep                                   # closes the log
        peer.shutdown()
        frames = list(can.LogReader(str(tmp_path / f"c.{suffix}")))
        assert len(frames) == sent + 2           # every frame sent, and the two received
        tx = [f for f in frames if not f.is_rx and f.arbitration_id == 0x0A0]
        assert tx and db.decode_message(0x0A0, tx[0].data)["torque_ref_nm"] == 12.5
        assert sum(f.is_rx for f in frames) == 2


def test_live_window_shuts_on_the_deadline_and_on_stale_feedback(fd_bench, tmp_path) -> None:
    prof, codec, names = fd_bench
    db = load_dbc(prof.dbc_path)
    peer = LocalBus(channel="native-window", directory=tmp_path)
    ep, idx = _host_endpoint(prof, codec, names, "native-window", tmp_path)
    cmd = idx["MC_Command"]
    ep.set_content(cmd, [20.0, 1.0, 0.0], [0.0, 0.0, 0.0])
    now = _canio.monotonic_ns()
    ep.set_window(1, True, now + 50_000_000)          # the watchdog: 50 ms

    def torque(t_ns: int) -> tuple[float, int]:
        ep.force(cmd, t_ns)
        m = peer.recv(1.0)
        d = db.decode_message(m.arbitration_id, m.data)
        return d["torque_ref_nm"], d["enable"]

    # driven (no thread): every call is a decision at a given time
    assert torque(now + 10_000_000) == (20.0, 1)
    assert ep.take_events() == []
    assert torque(now + 50_000_000) == (0.0, 0)       # at the deadline: safe content
    (ev,) = ep.take_events()
    assert ev[0] == native.EVENT_EXPIRED and ev[2].startswith("watchdog")
    assert ev[6] == 1                                 # the arming whose window shut
    ep.set_window(1, True, now + 10**10)              # same epoch: stays shut
    assert torque(now + 60_000_000) == (0.0, 0)
    ep.set_window(2, True, now + 10**10)              # a new arming
    assert torque(now + 70_000_000) == (20.0, 1)
    # guarded feedback: never received -> shut
    ep.set_guard([idx["MC_Feedback1"]], [20_000_000])
    assert torque(now + 80_000_000) == (0.0, 0)
    (ev,) = ep.take_events()
    assert "feedback lost: MC_Feedback1" in ev[2]
    ep.stop()
    peer.shutdown()


def test_choose_path_by_profile_and_interface(fd_bench) -> None:
    from dataclasses import replace

    prof = fd_bench[0]
    assert prof.periodic == "auto" and native.choose_path(prof)[0] == "native"   # ieds_local
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert native.choose_path(replace(prof, periodic="loop"))[0] == "python"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        pcan = replace(prof, interface="pcan", channel="PCAN_USBBUS1", periodic="auto")
        virt = replace(prof, interface="virtual", periodic="auto")
    path, why = native.choose_path(pcan)
    assert path == "python" and "python-can" in why
    assert native.choose_path(virt)[0] == "python"
    assert native.choose_path(virt, in_process_emulator=True)[0] == "native"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        forced = replace(pcan, periodic="native")
    with pytest.raises(Exception, match="does not reach interface 'pcan'"):
        native.choose_path(forced)
