"""Benchmark: ``ieds compare`` of a 10-minute 1 kHz bag with every contract topic.

``run(quick)`` writes two synthetic bags with :class:`~ieds_tools.bags.writer.BagWriter`
(every topic of docs/interfaces.md at its contract rate: in contract v2 the 1 kHz state and
command, the 20 kHz phase-current and torque batches and /clock every 10 periods, load torque on
change, /diagnostics at 1 Hz; :func:`write_synthetic_bag` writes the same run as a v1 bag too):
``A`` and a perturbed copy ``B`` (delayed 0.25 s, half-shaft torque offset +5 N*m, Gaussian
noise on motor speed and torque). Then it times :func:`~ieds_tools.bags.compare.
compare_bags` (alignment on the speed command, torque offset removal, resampling, errors, and the
Section 4.1 metrics with THD) in a fresh subprocess, whose peak resident memory
(``ru_maxrss``) is the bounded-memory evidence; the same subprocess's RSS after the imports is
reported as the baseline. quick=True uses 30 s bags.

Results: ``compare_10min_s`` (wall time of compare_bags, imports excluded),
``compare_10min_peak_mb`` (peak RSS of that process), ``compare_10min_baseline_mb``,
``compare_10min_bag_mb`` (size of one bag), ``compare_10min_messages`` (per bag),
``compare_10min_write_s`` (time to write both bags).
"""
from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from ieds_tools.bags import topics as T
from ieds_tools.bags.writer import BagWriter

__all__ = ["run", "write_synthetic_bag"]

IG = 8.5
POLE_PAIRS = 4
BATCH_N = 20  # 20 kHz samples per 1 ms loop period


def _profile(t: np.ndarray, t_cmd: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Motor speed reference, motor speed [rad/s] and load torque [N*m] of the synthetic run:
    standstill, a speed command at ``t_cmd`` to 3000 rpm answered with tau = 0.4 s, then a slow
    +-10 % modulation (period 60 s) and load steps 40 -> -40 N*m every 30 s."""
    w_target = 3000.0 * 2 * math.pi / 60.0
    s = np.clip(t - t_cmd, 0.0, None)
    on = t >= t_cmd
    mod = 1.0 + 0.1 * np.sin(2 * math.pi * s / 60.0)
    ref = np.where(on, w_target * mod, 0.0)
    w = np.where(on, w_target * mod * (1.0 - np.exp(-s / 0.4)), 0.0)
    load = np.where((s // 30.0) % 2 == 0, 40.0, -40.0) * on
    return ref, w, load


def write_synthetic_bag(
    path: str | os.PathLike[str],
    duration_s: float,
    *,
    delay_s: float = 0.0,
    torque_offset: float = 0.0,
    speed_noise_rpm: float = 0.0,
    torque_noise: float = 0.0,
    seed: int = 0,
    t_cmd: float = 0.5,
    rate_hz: float = 1000.0,
    contract: int = 2,
) -> dict[str, int]:
    """Write a synthetic bag with every topic of contract ``contract`` (2, or 1: the format of
    older bags; the same run either way); returns the message counts.

    Stamps are sim time ``k / rate + delay_s``; the physics seen by the bag is the profile of
    :func:`_profile` evaluated at ``k / rate`` (so ``delay_s`` shifts the whole run in time).
    """
    rng = np.random.default_rng(seed)
    dt_ns = int(round(1e9 / rate_hz))
    sub_ns = dt_ns // BATCH_N
    n_total = int(round(duration_s * rate_hz))
    delay_ns = int(round(delay_s * 1e9))
    lay_js = T.joint_state_layout(T.JOINT_NAMES, 7, 7, 7)
    lay_hc = T.joint_state_layout(T.HARMONIC_NAMES, 4, 1, 0)
    lay_hv = T.joint_state_layout(T.HARMONIC_NAMES, 4, 0, 0)
    lay_ab = T.joint_state_layout(
        T.ABC_BATCH_NAMES, BATCH_N, BATCH_N, BATCH_N, T.batch_frame_id(sub_ns)
    )
    lay_tb = T.joint_state_layout(
        T.TORQUE_BATCH_NAMES, BATCH_N, BATCH_N, BATCH_N, T.batch_frame_id(sub_ns)
    )
    lay_v3 = T.vector3_stamped_layout()
    lay_wr = T.wrench_stamped_layout()
    lay_ck = T.clock_layout()
    nb = T.BATCH_PERIODS
    theta_e = 0.0
    last_load = None
    block = 1000
    topics_of = T.CONTRACT_TOPICS if contract == 2 else T.CONTRACT_TOPICS_V1
    with BagWriter(path, list(topics_of.values()), flush_interval_s=None) as w:
        for k0 in range(0, n_total, block):
            n = min(block, n_total - k0)
            k = np.arange(k0, k0 + n)
            st = k * dt_ns + delay_ns
            # full-rate sub-steps of every loop period
            ts = (k[:, None] * dt_ns + np.arange(BATCH_N)[None, :] * sub_ns) / 1e9
            ref, wm_s, load_s = _profile(ts.reshape(-1), t_cmd)
            wm_s = wm_s.reshape(n, BATCH_N)
            load_s = load_s.reshape(n, BATCH_N)
            we_s = POLE_PAIRS * wm_s
            th = theta_e + np.cumsum(we_s.reshape(-1)) * (sub_ns / 1e9)
            theta_e = float(th[-1])
            th = th.reshape(n, BATCH_N)
            acc_m = np.gradient(wm_s.reshape(-1), sub_ns / 1e9).reshape(n, BATCH_N)
            osc = 15.0 * np.sin(2 * math.pi * 11.28 * ts) * np.exp(-((ts - t_cmd) % 30.0) / 0.6)
            ripple = 5.0 * np.sin(2 * math.pi * 23 * wm_s / (2 * math.pi) * ts)
            half = load_s * IG + 0.06 * acc_m * IG + osc * (ts >= t_cmd) + ripple
            te = half / IG + 0.0031 * acc_m
            i1 = 20.0 + 2.0 * np.abs(load_s)
            ia = i1 * (np.sin(th) + 0.0828 * np.sin(-5 * th) + 0.0168 * np.sin(7 * th))
            ib = i1 * (np.sin(th - 2 * math.pi / 3) + 0.0828 * np.sin(-5 * (th - 2 * math.pi / 3))
                       + 0.0168 * np.sin(7 * (th - 2 * math.pi / 3)))
            ic = -ia - ib
            # loop-rate values: the first sub-step of each period
            wm = wm_s[:, 0] + rng.normal(0.0, speed_noise_rpm * 2 * math.pi / 60.0, n)
            half_l = half[:, 0] + torque_offset + rng.normal(0.0, torque_noise, n)
            half_b = half + torque_offset
            refl = ref.reshape(n, BATCH_N)[:, 0]
            loadl = load_s[:, 0]
            wv = wm_s[:, 0] / IG
            pos = np.column_stack([th[:, 0] / POLE_PAIRS] * 5 + [th[:, 0] / POLE_PAIRS / IG] * 2)
            vel = np.column_stack([wm] + [wm_s[:, 0]] * 2 + [wm_s[:, 0] / 3.0] * 2 + [wv, wv])
            eff = np.column_stack(
                [te[:, 0], te[:, 0], te[:, 0] * 3, te[:, 0] * 3, half_l, half_l, loadl * IG]
            )
            hc = np.tile([0.8, -0.3, 0.2, 0.1], (n, 1))
            hv = np.tile([0.1, 0.2, -0.1, 0.05], (n, 1))
            zero = np.zeros(n)
            if contract == 2:
                rows = _v2_rows(n, st, pos, vel, eff, i1[:, 0], th[:, 0], ia, ib, ic, hc,
                                we_s[:, 0], te, wm_s, half_b, refl, loadl, hv, sub_ns)
                every = {name: nb for name in (T.CLOCK, T.CURRENT_ABC_BATCH, T.TORQUE_BATCH)}
            else:
                every = {}
                rows = {
                    T.CLOCK: lay_ck.encode(n, stamp_ns=st),
                    T.JOINT_STATES: lay_js.encode(n, stamp_ns=st, position=pos, velocity=vel,
                                                  effort=eff),
                    T.CURRENT_DQ: lay_v3.encode(
                        n, stamp_ns=st, vector=np.column_stack([zero, i1[:, 0], th[:, 0]])),
                    T.CURRENT_ABC: lay_v3.encode(
                        n, stamp_ns=st, vector=np.column_stack([ia[:, 0], ib[:, 0], ic[:, 0]])),
                    T.HARMONIC_CURRENT: lay_hc.encode(n, stamp_ns=st, position=hc,
                                                      velocity=we_s[:, :1]),
                    T.CURRENT_ABC_BATCH: lay_ab.encode(n, stamp_ns=st, position=ia,
                                                       velocity=ib, effort=ic),
                    T.TORQUE_BATCH: lay_tb.encode(n, stamp_ns=st, position=te, velocity=wm_s,
                                                  effort=half_b),
                    T.MOTOR_TORQUE: lay_wr.encode(
                        n, stamp_ns=st, force=np.column_stack([te[:, 0], zero, zero]),
                        torque=np.column_stack([zero, zero, te[:, 0]])),
                    T.HARMONIC_VOLTAGE: lay_hv.encode(n, stamp_ns=st, position=hv),
                    T.SPEED_REFERENCE: lay_v3.encode(
                        n, stamp_ns=st, vector=np.column_stack([refl, loadl, zero])),
                }
            views = {name: (memoryview(r.tobytes()), r.shape[1]) for name, r in rows.items()}
            order = list(rows)
            topics, stamps, datas = [], [], []
            for i in range(n):
                s_i = int(st[i])
                for name in order:
                    per = every.get(name, 1)         # v2: batches and /clock every N periods
                    if (i + 1) % per:
                        continue
                    j = i // per
                    mv, size = views[name]
                    topics.append(name)
                    stamps.append(s_i if name == T.CLOCK or per == 1 else int(st[i + 1 - per]))
                    datas.append(mv[j * size:(j + 1) * size])
                if last_load is None or loadl[i] != last_load:
                    last_load = float(loadl[i])
                    topics.append(T.LOAD_TORQUE)
                    stamps.append(s_i)
                    datas.append(T.serialize(T.wrench_stamped(s_i, torque=(0, 0, last_load))))
                if (k0 + i) % int(rate_hz) == 0:
                    topics.append(T.DIAGNOSTICS)
                    stamps.append(s_i)
                    datas.append(T.serialize(T.diagnostic_array(
                        s_i, [("plant", 0, "ok", {"deadline_misses": 0, "k": k0 + i})]
                    )))
            w.write_many_raw(zip(topics, stamps, datas))
    return dict(w.counts)


def _v2_rows(n: int, st: np.ndarray, pos: np.ndarray, vel: np.ndarray, eff: np.ndarray,
             i_q: np.ndarray, th: np.ndarray, ia: np.ndarray, ib: np.ndarray, ic: np.ndarray,
             hc: np.ndarray, we: np.ndarray, te: np.ndarray, wm_s: np.ndarray,
             half_b: np.ndarray, ref: np.ndarray, load: np.ndarray, hv: np.ndarray,
             sub_ns: int) -> dict[str, np.ndarray]:
    """The v2 rows of a block of ``n`` periods (``n`` a multiple of N): a state and a command
    per period, a batch and a /clock per N periods."""
    nb = T.BATCH_PERIODS
    if n % nb:
        raise ValueError(f"a block of {n} periods is not a multiple of {nb}")
    zero = np.zeros(n)
    nan = np.full((n, len(T.STATE_NAMES) - 7), np.nan)
    elec = np.column_stack([zero, i_q, th, ia[:, 0], ib[:, 0], ic[:, 0], hc, we])
    cmd = np.column_stack([te[:, 0], te[:, 0], zero, zero, hv, ref, load])
    m = n // nb
    samples = ia.shape[1] * nb
    lay_ab = T.batch_layout(T.ABC_BATCH_NAMES, samples, sub_ns)
    lay_tb = T.batch_layout(T.TORQUE_BATCH_NAMES, samples, sub_ns)
    first = st[::nb]
    return {
        T.CLOCK: T.clock_layout().encode(m, stamp_ns=st[nb - 1::nb]),
        T.STATE: T.state_layout().encode(n, stamp_ns=st, position=np.column_stack([pos, elec]),
                                         velocity=np.column_stack([vel, nan]),
                                         effort=np.column_stack([eff, nan])),
        T.CURRENT_ABC_BATCH: lay_ab.encode(m, stamp_ns=first, position=ia.reshape(m, -1),
                                           velocity=ib.reshape(m, -1), effort=ic.reshape(m, -1)),
        T.TORQUE_BATCH: lay_tb.encode(m, stamp_ns=first, position=te.reshape(m, -1),
                                      velocity=wm_s.reshape(m, -1),
                                      effort=half_b.reshape(m, -1)),
        T.COMMAND: T.command_layout().encode(n, stamp_ns=st, position=cmd),
    }


_CHILD = r"""
import json, resource, sys, time
from ieds_tools.bags.compare import CompareOptions, compare_bags
base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
t = time.perf_counter()
res, _, _ = compare_bags(sys.argv[1], sys.argv[2], CompareOptions(remove_offset=("torque",)))
dt = time.perf_counter() - t
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
print(json.dumps({"s": dt, "peak_kb": peak, "base_kb": base,
                  "delay": res.align["delay_s"], "r2": res.signals["motor_speed"]["r2"],
                  "offset": res.offsets["half_shaft_torque"]["offset"], "n": res.n_points}))
"""


def run(quick: bool = False) -> dict[str, float]:
    duration = 30.0 if quick else 600.0
    with tempfile.TemporaryDirectory(prefix="ieds_bench_compare_") as tmp:
        a, b = Path(tmp) / "a", Path(tmp) / "b"
        t0 = time.perf_counter()
        counts = write_synthetic_bag(a, duration, seed=1)
        write_synthetic_bag(
            b, duration, delay_s=0.25, torque_offset=5.0, speed_noise_rpm=0.5, torque_noise=2.0,
            seed=2,
        )
        write_s = time.perf_counter() - t0
        size_mb = sum(f.stat().st_size for f in a.iterdir()) / 2**20
        env = dict(os.environ, MPLBACKEND="Agg")
        out = subprocess.run(
            [sys.executable, "-c", _CHILD, str(a), str(b)],
            capture_output=True, text=True, check=True, env=env,
        )
        r = json.loads(out.stdout.strip().splitlines()[-1])
    return {
        "compare_10min_s": float(r["s"]),
        "compare_10min_peak_mb": r["peak_kb"] / 1024.0,
        "compare_10min_baseline_mb": r["base_kb"] / 1024.0,
        "compare_10min_bag_mb": size_mb,
        "compare_10min_messages": float(sum(counts.values())),
        "compare_10min_write_s": write_s,
        "compare_10min_duration_s": duration,
        "compare_10min_delay_found_s": float(r["delay"]),
    }
