"""The live view end to end: ``ieds replay BAG --live`` serves the bag to a WebSocket client
written here from the Foxglove protocol (subprotocol ``foxglove.sdk.v1``: serverInfo,
advertise, subscribe, binary message data; not the SDK's client), which subscribes to
``/ieds/drivetrain/joint_states`` and decodes the CDR payloads with its own reader (the OMG
CDR rules, not our CDR module nor rosbags) into exactly the values in the bag; the bag's
recorded verdict arrives as a status."""
from __future__ import annotations

import asyncio
import json
import os
import re
import struct
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
import websockets
from websockets.exceptions import ConnectionClosed

from ieds_tools.bags import topics as T
from ieds_tools.bags.writer import BagWriter

pytestmark = pytest.mark.ros

N = 300
PERIOD_NS = 1_000_000
SUBPROTOCOL = "foxglove.sdk.v1"


class CdrReader:
    """Little-endian CDR (XCDR1, as ROS 2 sends it): primitives aligned to their size from
    the end of the 4-byte encapsulation header."""

    def __init__(self, data: bytes) -> None:
        assert data[:2] == b"\x00\x01", data[:4]        # CDR_LE
        self.buf, self.pos = data, 4

    def _align(self, n: int) -> None:
        self.pos += (-(self.pos - 4)) % n

    def prim(self, fmt: str):
        size = struct.calcsize(fmt)
        self._align(size)
        (v,) = struct.unpack_from("<" + fmt, self.buf, self.pos)
        self.pos += size
        return v

    def string(self) -> str:
        n = self.prim("I")
        s = self.buf[self.pos:self.pos + n - 1].decode()
        self.pos += n
        return s

    def float64s(self) -> list[float]:
        n = self.prim("I")
        self._align(8)
        v = list(struct.unpack_from(f"<{n}d", self.buf, self.pos))
        self.pos += 8 * n
        return v

    def joint_state(self) -> dict:
        sec, nsec = self.prim("i"), self.prim("I")
        frame = self.string()
        names = [self.string() for _ in range(self.prim("I"))]
        return {"stamp_ns": sec * 1_000_000_000 + nsec, "frame_id": frame, "name": names,
                "position": self.float64s(), "velocity": self.float64s(),
                "effort": self.float64s()}


def _write_bag(path) -> list[dict]:
    """joint_states and diagnostics, the run marked valid; returns the joint states written."""
    rng = np.random.default_rng(7)
    rows = []
    with BagWriter(path, [T.JOINT_STATES, T.DIAGNOSTICS],
                   custom_data={"ieds.run.valid": "true", "ieds.run.reasons": ""}) as w:
        for k in range(N):
            st = (k + 1) * PERIOD_NS
            pos, vel, eff = (rng.normal(size=7) for _ in range(3))
            w.write(T.JOINT_STATES, st, T.joint_state_msg(st, T.JOINT_NAMES, pos, vel, eff))
            rows.append({"stamp_ns": st, "name": list(T.JOINT_NAMES), "position": list(pos),
                         "velocity": list(vel), "effort": list(eff)})
            if k % 100 == 0:
                w.write(T.DIAGNOSTICS, st, T.diagnostic_array(st, [("ieds/test", 0, "ok",
                                                                     {})]))
    return rows


async def _client(port: int, topic: str, n: int, timeout_s: float):
    """Connect, read serverInfo and the advertised channels, subscribe to ``topic``, collect
    ``n`` message payloads (or until ``timeout_s``) and the status messages."""
    async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=[SUBPROTOCOL],
                                  max_size=None) as ws:
        assert ws.subprotocol == SUBPROTOCOL
        info = json.loads(await ws.recv())
        assert info["op"] == "serverInfo"
        channels: dict[int, dict] = {}
        statuses: list[dict] = []
        end = time.monotonic() + timeout_s
        while not any(c["topic"] == topic for c in channels.values()):
            msg = json.loads(await asyncio.wait_for(ws.recv(), end - time.monotonic()))
            if msg["op"] == "advertise":
                channels.update({c["id"]: c for c in msg["channels"]})
            elif msg["op"] == "status":
                statuses.append(msg)
        cid = next(i for i, c in channels.items() if c["topic"] == topic)
        await ws.send(json.dumps({"op": "subscribe",
                                  "subscriptions": [{"id": 42, "channelId": cid}]}))
        payloads = []
        while len(payloads) < n and time.monotonic() < end:
            try:
                msg = await asyncio.wait_for(ws.recv(), 0.5)
            except TimeoutError:
                continue
            except ConnectionClosed:
                break                  # the replay is over: the asserts judge what came
            if isinstance(msg, bytes):
                opcode, sub_id, _recv_ns = struct.unpack_from("<BIQ", msg)
                assert (opcode, sub_id) == (0x01, 42)
                payloads.append(msg[13:])
            else:
                statuses.append(json.loads(msg))
        return channels, payloads, statuses


def test_replay_live_serves_joint_states_a_protocol_client_decodes(tmp_path):
    bag = tmp_path / "bag"
    rows = _write_bag(bag)
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               ROS_DOMAIN_ID=str(1 + (os.getpid() * 13 + int(time.time())) % 99))
    p = subprocess.Popen([sys.executable, "-m", "ieds_tools.cli", "replay", str(bag),
                          "--live", "0", "--rate", "1", "--wait-subscribers", "60"],
                         env=env, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True)
    err: list[str] = []
    port_seen = threading.Event()
    port: list[int] = []

    def read() -> None:
        assert p.stderr is not None
        for line in p.stderr:
            err.append(line)
            m = re.search(r"ws://127\.0\.0\.1:(\d+)", line)
            if m and not port:
                port.append(int(m.group(1)))
                port_seen.set()

    threading.Thread(target=read, daemon=True).start()
    try:
        assert port_seen.wait(60), "".join(err)
        channels, payloads, statuses = asyncio.run(_client(port[0], T.JOINT_STATES, N, 60))
        assert p.wait(60) == 0, "".join(err)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    by_topic = {c["topic"]: c for c in channels.values()}
    js = by_topic[T.JOINT_STATES]
    assert (js["encoding"], js["schemaEncoding"], js["schemaName"]) == (
        "cdr", "ros2msg", "sensor_msgs/msg/JointState")
    assert js["schema"].splitlines()[:2] == ["std_msgs/Header header", "string[] name"]
    assert by_topic[T.DIAGNOSTICS]["schemaName"] == "diagnostic_msgs/msg/DiagnosticArray"
    decoded = [CdrReader(b).joint_state() for b in payloads]
    came = {d["stamp_ns"] for d in decoded}
    missing = [k for k, r in enumerate(rows) if r["stamp_ns"] not in came]
    assert len(decoded) == N, f"{len(decoded)} of {N} came, missing {missing}:\n{''.join(err)}"
    for got, want in zip(decoded, rows):
        assert got["stamp_ns"] == want["stamp_ns"]
        assert got["name"] == want["name"]
        for key in ("position", "velocity", "effort"):
            np.testing.assert_array_equal(got[key], want[key])     # the same float64 bits
    assert any(s["message"].endswith("recorded run valid") and s["level"] == 0
               for s in statuses), statuses
