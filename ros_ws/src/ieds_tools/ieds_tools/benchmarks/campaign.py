"""Benchmarks of ``ieds campaign`` and of the live view.

**Campaign scaling** (``campaign_*``): the same campaign of four lockstep ``sim`` runs (the
steady scenario with each controller mode, to 2.55 s) with one worker (one run at a time, in
the campaign's process) and with two (a local Dask cluster of two workers), taking turns in
each round (2 rounds, 1 with ``quick``) on this shared machine, the best of each kept. The
wall time is the whole :func:`~ieds_tools.campaign.run_campaign` call, the cluster's start
included (``campaign_wall_s_*``); ``campaign_scaling_2_workers`` compares the time from the
first run to the last verdict (the wall time less the cluster's start, which is
``campaign_cluster_startup_s``, as the sweep's benchmark counts it; target >= 1.6 on 2 cores),
``campaign_scaling_2_workers_wall`` the whole calls.

**Live view cost** (``live_*``): a real-time ``sim`` run (PD-HCI, steady, 5 s; 3 s with
``quick``; SCHED_FIFO where permitted, as every real-time run) without and with ``--live``
and a client subscribed to every channel, taking turns; the plant's deadline misses and
command age p99 of each, each run's exit code (0: valid, 5: a run limit broken) and the
messages the live view forwarded. The run limits must hold with the live view as without it.
"""
from __future__ import annotations

import asyncio
import json
import os
import re
import subprocess
import sys
import tempfile
import textwrap
import threading
import time
from pathlib import Path
from typing import Any

from ieds_tools.benchmarks.simcan import _summary

MODES = ("none", "pd", "hci", "pd-hci")
SCENARIO = "steady_3000rpm_40Nm"


def _campaign_file(d: Path) -> Path:
    cases = "\n".join(f"  - {{id: {m}, controller: {m}, expect: {{metrics: "
                      f"{{torque_fluctuation_pct: {{max: 10.0}}}}}}}}" for m in MODES)
    path = d / "bench.yaml"
    path.write_text(textwrap.dedent(f"""\
        name: bench
        defaults: {{profile: sim, scenario: {SCENARIO}, duration_s: 2.55}}
        cases:
        """) + cases + "\n")
    return path


def campaign_scaling(rounds: int) -> dict[str, float]:
    from ieds_tools.campaign import load_campaign, run_campaign

    wall: dict[int, list[float]] = {1: [], 2: []}
    compute: dict[int, list[float]] = {1: [], 2: []}
    startup: list[float] = []
    with tempfile.TemporaryDirectory(prefix="ieds-bench-campaign-") as tmp:
        camp = load_campaign(_campaign_file(Path(tmp)))
        for r in range(rounds):
            for n in (1, 2):
                t0 = time.perf_counter()
                res = run_campaign(camp, Path(tmp) / f"w{n}_{r}", workers=n, progress=False)
                wall[n].append(time.perf_counter() - t0)
                compute[n].append(wall[n][-1] - res.startup_s)
                if n == 2:
                    startup.append(res.startup_s)
                if not res.ok:
                    raise RuntimeError(f"benchmark campaign with {n} worker(s): "
                                       f"{res.summary_line()}")
    best = {n: min(v) for n, v in wall.items()}
    comp = {n: min(v) for n, v in compute.items()}
    return {"campaign_runs": float(len(MODES)),
            "campaign_wall_s_1_worker": best[1], "campaign_wall_s_2_workers": best[2],
            "campaign_cluster_startup_s": min(startup),
            "campaign_scaling_2_workers": comp[1] / comp[2],
            "campaign_scaling_2_workers_wall": best[1] / best[2]}


async def _subscribe_all(port: int, stop: threading.Event) -> int:
    """A Foxglove client subscribed to every advertised channel; returns messages received."""
    import websockets

    n = 0
    proto: Any = "foxglove.sdk.v1"
    async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=[proto],
                                  max_size=None) as ws:
        subs = 0
        while not stop.is_set():
            try:
                msg = await asyncio.wait_for(ws.recv(), 0.5)
            except TimeoutError:
                continue
            except websockets.exceptions.ConnectionClosed:
                break
            if isinstance(msg, bytes):
                n += 1
                continue
            m = json.loads(msg)
            if m.get("op") == "advertise":
                await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                    {"id": subs + i, "channelId": c["id"]}
                    for i, c in enumerate(m["channels"])]}))
                subs += len(m["channels"])
    return n


def _realtime_run(duration_s: float, live: bool, domain: int) -> dict[str, float]:
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               ROS_DOMAIN_ID=str(domain))
    with tempfile.TemporaryDirectory(prefix="ieds-bench-live-") as tmp:
        cmd = [sys.executable, "-m", "ieds_tools.cli", "launch", "sim", "--mode", "realtime",
               "--scenario", SCENARIO, "--controller", "pd-hci", "--duration", str(duration_s),
               "--no-progress", "--log-dir", tmp]
        if live:
            cmd += ["--live", "0"]
        p = subprocess.Popen(cmd, env=env, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL,
                             text=True)
        received, stop, lines = [0], threading.Event(), []

        def read() -> None:
            assert p.stderr is not None
            for line in p.stderr:
                lines.append(line)
                m = re.search(r"live view of the run: open ws://127\.0\.0\.1:(\d+)", line)
                if m:
                    threading.Thread(target=_client, args=(int(m.group(1)),),
                                     daemon=True).start()

        def _client(port: int) -> None:
            received[0] = asyncio.run(_subscribe_all(port, stop))

        reader = threading.Thread(target=read, daemon=True)
        reader.start()
        code = p.wait(duration_s + 180)
        stop.set()
        reader.join(5)
        time.sleep(1.0)
        if code not in (0, 5):
            raise RuntimeError(f"real-time run (live={live}) exit {code}: "
                               f"{''.join(lines)[-2000:]}")
        s = _summary(Path(tmp) / "plant_node.log")
    return {"deadline_miss_pct": float(s.get("deadline_miss_pct", 0.0) or 0.0),
            "command_age_ms_p99": float(s.get("command_age_ms_p99", 0.0) or 0.0),
            "received": float(received[0]), "exit": float(code)}


def live_cost(duration_s: float, rounds: int) -> dict[str, float]:
    from ieds_common.environment import claim_domain_id

    out: dict[str, list[dict[str, float]]] = {"without": [], "with": []}
    for _ in range(rounds):
        for key in ("without", "with"):
            out[key].append(_realtime_run(duration_s, key == "with", claim_domain_id()))
    res: dict[str, float] = {}
    for key, runs in out.items():
        res[f"live_rt_deadline_miss_pct_{key}"] = min(x["deadline_miss_pct"] for x in runs)
        res[f"live_rt_command_age_ms_p99_{key}"] = min(x["command_age_ms_p99"] for x in runs)
    res["live_rt_messages_forwarded"] = max(x["received"] for x in out["with"])
    res["live_rt_exit_code_with"] = max(x["exit"] for x in out["with"])
    res["live_rt_exit_code_without"] = max(x["exit"] for x in out["without"])
    return res


def run(quick: bool = False) -> dict[str, Any]:
    out = campaign_scaling(1 if quick else 2)
    out.update(live_cost(3.0 if quick else 5.0, 1 if quick else 2))
    return out
