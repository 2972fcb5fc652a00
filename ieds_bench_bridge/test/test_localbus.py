"""The ``ieds_local`` bus: CAN semantics between processes (broadcast to the others, no
self-reception, per-sender order, vanished members, overload drops) and the bench frames through
it. Other processes are real ones (``python -c`` children), each with its own bus."""
from __future__ import annotations

import json
import os
import select
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import can
import pytest

from ieds_bench_bridge.can.codec import BenchCodec, DecodedFrame
from ieds_bench_bridge.can.dbc import DEFAULT_DBC_PATH
from ieds_bench_bridge.can.localbus import (
    HEADER,
    INTERFACE,
    LocalBus,
    channel_directory,
    decode_frame,
    encode_frame,
)
from ieds_bench_bridge.can.profile import load_profile

END_ID = 0x7FF  # "this sender is done"

# A child process with a bus of its own: argv = directory channel role. It prints "ready" once its
# bus exists, then plays its role and prints one JSON line with what it saw.
CHILD = r"""
import json, os, sys, time
import can
directory, channel, role = sys.argv[1:4]
bus = can.Bus(interface="ieds_local", channel=channel, directory=directory)
print("ready", flush=True)
if role == "crash":          # leave the socket file behind, as a killed process does
    os._exit(0)
got = []
if role in ("echo", "sink", "sink_drain"):
    while True:
        m = bus.recv(10.0)
        if m is None:
            break
        got.append([m.arbitration_id, m.data.hex(), m.is_fd, m.bitrate_switch,
                    m.is_extended_id, m.is_rx, m.channel])
        if role == "echo":   # the frame back with id + 1 (0x7FE comes back as the end mark)
            bus.send(can.Message(arbitration_id=m.arbitration_id + 1, data=m.data,
                                 is_fd=m.is_fd, bitrate_switch=m.bitrate_switch,
                                 is_extended_id=m.is_extended_id))
        if not m.is_extended_id and m.arbitration_id == (0x7FE if role == "echo" else 0x7FF):
            break
    # order holds per sender only (one connection each): another sender's frame sent before
    # the end mark may still be on its way
    while role == "sink_drain" and (m := bus.recv(0.3)) is not None:
        got.append([m.arbitration_id, m.data.hex(), m.is_fd, m.bitrate_switch,
                    m.is_extended_id, m.is_rx, m.channel])
    if role == "echo":       # and one frame of its own
        bus.send(can.Message(arbitration_id=0x555, data=b"own", is_extended_id=False))
elif role == "stream":       # the bench frames, then 2000 numbered frames, then the end mark
    sys.stdin.readline()
    from ieds_bench_bridge.can.codec import BenchCodec
    from ieds_bench_bridge.can.dbc import DEFAULT_DBC_PATH
    codec = BenchCodec(DEFAULT_DBC_PATH)
    for name, sig in json.loads(sys.argv[4]):
        f = codec.encode_frame(name, sig)
        bus.send(can.Message(arbitration_id=f.arbitration_id, data=f.data, is_fd=f.is_fd,
                             bitrate_switch=f.is_fd, is_extended_id=False))
    for i in range(2000):
        bus.send(can.Message(arbitration_id=0x100, data=i.to_bytes(4, "little"),
                             is_extended_id=False))
    bus.send(can.Message(arbitration_id=0x7FF, data=b"", is_extended_id=False))
print(json.dumps({"got": got, "stats": bus.stats()}), flush=True)
bus.shutdown()
"""


class Child:
    """A child process with a bus on ``channel``; ready when constructed."""

    def __init__(self, directory: Path, channel: str, role: str, *extra: str) -> None:
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(sys.path)
        self.proc = subprocess.Popen(
            [sys.executable, "-c", CHILD, str(directory), channel, role, *extra],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env)
        assert self.proc.stdout is not None
        line = self.proc.stdout.readline()
        assert line.strip() == "ready", f"child {role} did not start: {line!r}"

    def go(self) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.write("go\n")
        self.proc.stdin.flush()

    def result(self, timeout_s: float = 30.0) -> dict[str, object]:
        out, _ = self.proc.communicate(timeout=timeout_s)
        assert self.proc.returncode == 0, out
        data: dict[str, object] = json.loads(out.strip().splitlines()[-1])
        return data


@pytest.fixture
def directory(tmp_path: Path) -> Path:
    return tmp_path / "can"


@pytest.fixture
def bus(directory: Path) -> Iterator[LocalBus]:
    b = can.Bus(interface=INTERFACE, channel="ch", directory=directory)
    yield b
    b.shutdown()


def recv_all(bus: can.BusABC, until_id: int = END_ID, timeout_s: float = 10.0
             ) -> list[can.Message]:
    out = []
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        m = bus.recv(0.5)
        if m is None:
            continue
        out.append(m)
        if m.arbitration_id == until_id:
            break
    return out


def test_plugin_interface_and_profile(directory: Path) -> None:
    assert INTERFACE in can.VALID_INTERFACES          # found through the entry point
    b = can.Bus(interface=INTERFACE, channel="x", directory=directory)
    try:
        assert isinstance(b, LocalBus)
        assert b.path.exists() and b.path.parent == directory / "x"
        assert b.state is can.BusState.ACTIVE
    finally:
        b.shutdown()
    assert not (directory / "x").exists()              # the last member removes the channel
    prof = load_profile("bench_local.yaml")
    assert prof.interface == INTERFACE and prof.fd and not prof.warnings


def test_wire_format_round_trip() -> None:
    cases = [
        can.Message(arbitration_id=0x123, data=b"\x01\x02\x03", is_extended_id=False),
        can.Message(arbitration_id=0x1ABCDEF0, data=bytes(8), is_extended_id=True),
        can.Message(arbitration_id=0x321, data=bytes(range(64)), is_fd=True,
                    bitrate_switch=True, error_state_indicator=True, is_extended_id=False),
        can.Message(arbitration_id=0x10, is_remote_frame=True, dlc=4, is_extended_id=False),
        can.Message(arbitration_id=0x040, is_error_frame=True, data=bytes(8),
                    is_extended_id=False),
    ]
    for msg in cases:
        raw = encode_frame(msg, 0xDEADBEEF, 12.5)
        assert len(raw) == HEADER.size + len(msg.data)
        back, sender, stamp = decode_frame(raw)
        assert (sender, stamp) == (0xDEADBEEF, 12.5)
        assert back.equals(msg, timestamp_delta=None, check_channel=False, check_direction=False)
    with pytest.raises(ValueError, match="not a valid FD length"):
        encode_frame(can.Message(arbitration_id=1, data=bytes(9), is_fd=True), 0, 0.0)
    with pytest.raises(ValueError, match="at most 8"):
        encode_frame(can.Message(arbitration_id=1, data=bytes(12), check=False), 0, 0.0)
    with pytest.raises(ValueError, match="out of range"):
        encode_frame(can.Message(arbitration_id=0x800, is_extended_id=False), 0, 0.0)
    with pytest.raises(ValueError, match="wire version"):
        decode_frame(b"\x09" + encode_frame(cases[0], 0, 0.0)[1:])
    with pytest.raises(ValueError, match="shorter"):
        decode_frame(b"\x01\x00")


def test_bad_channel_name(directory: Path) -> None:
    with pytest.raises(can.CanInitializationError, match="channel '../x'"):
        can.Bus(interface=INTERFACE, channel="../x", directory=directory)
    with pytest.raises(ValueError):
        channel_directory("a" * 65)


def test_two_processes_classic_and_fd_both_ways(directory: Path, bus: LocalBus) -> None:
    child = Child(directory, "ch", "echo")
    sent = [
        can.Message(arbitration_id=0x100, data=b"\x11\x22", is_extended_id=False),
        can.Message(arbitration_id=0x1000, data=bytes(range(8)), is_extended_id=True),
        can.Message(arbitration_id=0x200, data=bytes(range(64)), is_fd=True,
                    bitrate_switch=True, is_extended_id=False),
        can.Message(arbitration_id=0x300, data=bytes(12), is_fd=True, bitrate_switch=False,
                    is_extended_id=False),
    ]
    for m in sent:
        bus.send(m)
    bus.send(can.Message(arbitration_id=END_ID - 1, is_extended_id=False))  # echoed as END_ID
    back = recv_all(bus)
    own = bus.recv(10.0)
    res = child.result()
    got = res["got"]
    assert isinstance(got, list)
    assert [g[0] for g in got] == [m.arbitration_id for m in sent] + [END_ID - 1]
    for g, m in zip(got, sent, strict=False):
        assert (bytes.fromhex(g[1]), g[2], g[3], g[4], g[5], g[6]) == (
            bytes(m.data), m.is_fd, m.bitrate_switch, m.is_extended_id, True, "ch")
    # the echoes (id + 1) in order, then the child's own frame
    assert [m.arbitration_id for m in back] == [m.arbitration_id + 1 for m in sent] + [END_ID]
    assert own is not None and own.arbitration_id == 0x555 and bytes(own.data) == b"own"
    for b, m in zip(back, sent, strict=False):
        assert bytes(b.data) == bytes(m.data) and b.is_fd == m.is_fd
        assert b.bitrate_switch == m.bitrate_switch and b.is_rx and b.channel == "ch"
        assert abs(b.timestamp - time.time()) < 30.0       # a receive time, epoch seconds


def test_broadcast_to_three_members_without_self_reception(directory: Path,
                                                           bus: LocalBus) -> None:
    sinks = [Child(directory, "ch", "sink_drain") for _ in range(2)]
    other_channel = Child(directory, "other", "sink")     # another bus: hears nothing of ch
    local = can.Bus(interface=INTERFACE, channel="ch", directory=directory)
    try:
        assert len(bus.members()) == 3                    # two children + local, not itself
        for i in range(5):
            bus.send(can.Message(arbitration_id=0x10 + i, data=bytes([i]), is_extended_id=False))
        local.send(can.Message(arbitration_id=0x20, data=b"L", is_extended_id=False))
        bus.send(can.Message(arbitration_id=END_ID, is_extended_id=False))
        results = [s.result()["got"] for s in sinks]
        expected = [0x10, 0x11, 0x12, 0x13, 0x14, END_ID]
        for got in results:
            assert isinstance(got, list)
            ids = [g[0] for g in got]
            assert 0x20 in ids                            # the local bus's frame, too
            assert [i for i in ids if i != 0x20] == expected
        # the local bus got the five frames and the end mark, but not its own 0x20
        assert [m.arbitration_id for m in recv_all(local)] == expected
        heard = recv_all(bus, until_id=0x20)              # the sender hears the local bus's
        assert [m.arbitration_id for m in heard] == [0x20]   # frame, none of its own
        assert bus.recv(0.2) is None
        other_channel.proc.kill()
        other_channel.proc.wait()
    finally:
        local.shutdown()


def test_receive_own_messages(directory: Path) -> None:
    a = can.Bus(interface=INTERFACE, channel="own", directory=directory,
                receive_own_messages=True)
    b = can.Bus(interface=INTERFACE, channel="own", directory=directory)
    try:
        a.send(can.Message(arbitration_id=0x42, data=b"\x01", is_extended_id=False))
        own, other = a.recv(2.0), b.recv(2.0)
        assert own is not None and other is not None
        assert own.arbitration_id == other.arbitration_id == 0x42
        assert own.is_rx is False and other.is_rx is True
    finally:
        a.shutdown()
        b.shutdown()


def test_vanished_member_does_not_break_senders(directory: Path, bus: LocalBus) -> None:
    crashed = Child(directory, "ch", "crash")
    crashed.proc.wait(10)
    left = [p.name for p in (directory / "ch").iterdir() if p.name != bus.path.name]
    assert len(left) == 1                                 # its socket file stayed behind
    sink = Child(directory, "ch", "sink")
    for i in range(3):
        bus.send(can.Message(arbitration_id=0x50 + i, is_extended_id=False))
    bus.send(can.Message(arbitration_id=END_ID, is_extended_id=False))
    got = sink.result()["got"]
    assert isinstance(got, list)
    assert [g[0] for g in got] == [0x50, 0x51, 0x52, END_ID]
    assert not (directory / "ch" / left[0]).exists()      # the dead file was removed
    # the sink shut down in between: sending on goes on without it, silently
    bus.send(can.Message(arbitration_id=0x60, is_extended_id=False))
    assert bus.members() == []


def test_bench_frames_decode_and_order_per_sender(directory: Path, bus: LocalBus) -> None:
    frames = [
        ["MC_Command", {"torque_ref_nm": 12.5, "enable": 1, "estop": 0}],
        ["MC_PhaseCurrentFD", {f"i_{ph}_{k}_a": 0.5 * k - (ph == "b") * 3.0
                               for k in range(10) for ph in "abc"} | {"sample_period_us": 100}],
    ]
    codec = BenchCodec(DEFAULT_DBC_PATH)
    sender = Child(directory, "ch", "stream", json.dumps(frames))
    sender.go()
    msgs = recv_all(bus, timeout_s=30.0)
    sender.result()
    assert len(msgs) == len(frames) + 2001
    decoded = [codec.decode(m.arbitration_id, m.data, is_fd=m.is_fd) for m in msgs[:2]]
    for d, (name, sig) in zip(decoded, frames, strict=True):
        assert isinstance(d, DecodedFrame), d
        assert d.name == name
        for key, val in sig.items():
            assert d.signals[key] == pytest.approx(val, abs=0.05)
    assert msgs[1].is_fd and len(msgs[1].data) > 8 and not msgs[0].is_fd
    seq = [int.from_bytes(m.data, "little") for m in msgs[2:-1]]
    assert seq == list(range(2000))                          # no loss, no reordering


def test_full_receiver_loses_frames_others_do_not(directory: Path) -> None:
    tx = can.Bus(interface=INTERFACE, channel="load", directory=directory)
    stuck = can.Bus(interface=INTERFACE, channel="load", directory=directory)
    reader = can.Bus(interface=INTERFACE, channel="load", directory=directory)
    n = 8000                       # more than the send buffer holds (about 2 700 frames)
    got: list[int] = []

    def read() -> None:
        while len(got) < n:
            m = reader.recv(5.0)
            if m is None:
                return
            got.append(int.from_bytes(m.data, "little"))

    t = threading.Thread(target=read)
    t.start()
    try:
        t0 = time.monotonic()
        for i in range(n):
            tx.send(can.Message(arbitration_id=0x1, data=i.to_bytes(2, "little"),
                                is_extended_id=False))
            if i % 50 == 0:
                time.sleep(0.001)                            # let the reader keep up
        send_s = time.monotonic() - t0
        t.join(30.0)
        stuck_n = 0
        while stuck.recv(0) is not None:
            stuck_n += 1
        assert got == list(range(n))                         # the reading member lost nothing
        assert 0 < stuck_n < n and tx.tx_dropped == n - stuck_n   # the stuck one lost, counted
        assert send_s < 20.0                                  # and the sender never waited
    finally:
        for b in (tx, stuck, reader):
            b.shutdown()


def test_classic_bus_and_fileno(directory: Path) -> None:
    classic = can.Bus(interface=INTERFACE, channel="c", directory=directory, fd=False)
    fd = can.Bus(interface=INTERFACE, channel="c", directory=directory)
    try:
        with pytest.raises(can.CanOperationError, match="fd=False"):
            classic.send(can.Message(arbitration_id=1, data=bytes(16), is_fd=True))
        assert select.select([classic.fileno()], [], [], 0.0)[0] == []
        fd.send(can.Message(arbitration_id=2, data=bytes(16), is_fd=True))
        fd.send(can.Message(arbitration_id=3, data=b"\x07", is_extended_id=False))
        assert select.select([classic.fileno()], [], [], 2.0)[0] == [classic.fileno()]
        m = classic.recv(2.0)
        assert m is not None and m.arbitration_id == 3        # the FD frame was dropped
        assert classic.rx_fd_dropped == 1
    finally:
        classic.shutdown()
        fd.shutdown()
    with pytest.raises(can.CanOperationError, match="shut down"):
        classic.send(can.Message(arbitration_id=1))


def test_a_burst_is_read_at_once_and_fileno_stays_readable_until_taken(directory: Path) -> None:
    """One receive reads the waiting frames of every sender in one go (one epoll per burst);
    the rest wait in the receive queue, each sender's order kept, and ``fileno()`` stays
    readable until the last one is taken (asyncio readers call ``recv(0)`` once per wake)."""
    rx = can.Bus(interface=INTERFACE, channel="b", directory=directory)
    a = can.Bus(interface=INTERFACE, channel="b", directory=directory)
    b = can.Bus(interface=INTERFACE, channel="b", directory=directory)
    try:
        for k in range(20):
            a.send(can.Message(arbitration_id=0x100, data=bytes([k])))
            b.send(can.Message(arbitration_id=0x200, data=bytes([k])))
        assert select.select([rx.fileno()], [], [], 2.0)[0] == [rx.fileno()]
        got = [rx.recv(1.0)]
        assert rx.stats()["rx_frames"] == 40                 # all read by the first receive
        while len(got) < 40:
            assert select.select([rx.fileno()], [], [], 0.0)[0] == [rx.fileno()]
            got.append(rx.recv(0.0))
        assert select.select([rx.fileno()], [], [], 0.0)[0] == []   # queue empty: not readable
        assert rx.recv(0.0) is None
        for fid in (0x100, 0x200):
            assert [m.data[0] for m in got if m is not None and m.arbitration_id == fid] == \
                list(range(20))
    finally:
        for bus_ in (rx, a, b):
            bus_.shutdown()
