"""``ieds bench-emulator``: the bench emulator as its own process on a real bus (vcan, can0...),
or (``--reference-bag DIR``) the reference "bench" data set recorded through it.

Without SocketCAN, the ``ieds_local`` bus (``bench_local.yaml``; Unix-domain sockets between the
processes of this machine) does the same: ``ieds launch sim-can-2p`` runs this command beside the
bridge on a channel of its own. With ``--summary`` the final statistics also go to stdout as one
``IEDS_SUMMARY {json}`` line (flat ``emulator.<key>`` names, graded by the launcher: skipped
ticks). ``$IEDS_RT_PRIORITY`` (set by ``ieds launch``) puts the process under SCHED_FIFO, and the
tick thread one above it.

On a machine with SocketCAN, ``ip link add dev vcan0 type vcan && ip link set up vcan0`` gives
a virtual CAN bus that connects processes; run ``ieds bench-emulator --profile my_vcan.yaml``
here and the bridge (``ieds launch hil`` with the same bench profile) against it. python-can's
``virtual`` interface connects buses of one process only, so on it the emulator runs inside the
bridge instead (``ieds launch sim-can``); this command accepts it only for a smoke run.

``--reference-bag DIR`` needs no bus: the controller core runs against the emulated bench
through the whole CAN path in deterministic lockstep
(:func:`ieds_bench_bridge.emulator.run_closed_loop`) and what the bridge would publish goes into
a rosbag2 bag -- a "bench" that is not the model (docs/bags.md, *Reference bench data set*).
Without ``--config``/``--scale`` it uses the reference bench: ``emulator_reference_bench.yaml``
and :data:`REFERENCE_SCALES`.
"""
from __future__ import annotations

import argparse
import json
import math
import signal
import sys
import time
from typing import Any

from ieds_controller.controller_config import CONTROLLER_MODES
from ieds_tools.commands import add_params_argument

NAME = "bench-emulator"
#: Plant perturbations of the reference bench: +3 % inertia, -5 % half-shaft stiffness.
REFERENCE_SCALES = {"drivetrain.i_m": 1.03, "drivetrain.i_w": 1.03, "drivetrain.i_v": 1.03,
                    "drivetrain.k_a": 0.95}
REFERENCE_CONFIG = "emulator_reference_bench.yaml"
HELP = ("run the bench emulator (plant behind the bench DBC as motor controller + dynamometer) "
        "on a CAN bus, e.g. vcan0")


def _pairs(items: list[str], what: str) -> dict[str, float]:
    from ieds_bench_bridge.errors import EmulatorError
    from ieds_common.paramfile import parse_pairs

    return parse_pairs(items, what, EmulatorError, percent_as_factor=what == "--scale")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--profile", "--bench-profile", dest="profile", default=None,
                   help="bench profile YAML (bus, DBC, cycle times), e.g. bench_socketcan.yaml "
                        "(required on a bus; --reference-bag: bench_sim_can.yaml)")
    p.add_argument("--channel", default=None, help="override the profile's channel (vcan0)")
    p.add_argument("--interface", default=None,
                   help="override the profile's interface (e.g. ieds_local for a bench "
                        "profile written for socketcan or the in-process virtual bus)")
    add_params_argument(p, "plant parameters of the emulated bench")
    p.add_argument("--scale", action="append", default=[], metavar="KEY=FACTOR",
                   help="perturb a plant parameter, e.g. drivetrain.i_m=1.03 or "
                        "drivetrain.k_a=-5%% (repeatable)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="set a plant parameter, e.g. inverter.dead_time_s=2e-6 (repeatable)")
    p.add_argument("--config", default=None, metavar="YAML",
                   help="emulator configuration (latency, jitter, drops, noise, bias, faults), "
                        "e.g. emulator_reference_bench.yaml")
    p.add_argument("--latency-ms", type=float, default=None, help="feedback latency [ms]")
    p.add_argument("--jitter-ms", type=float, default=None,
                   help="extra feedback delay, uniform 0..J [ms]")
    p.add_argument("--command-latency-ms", type=float, default=None,
                   help="command frame received -> applied [ms]")
    p.add_argument("--drop", type=float, default=None, metavar="P",
                   help="feedback frame drop probability")
    p.add_argument("--noise", action="append", default=[], metavar="SIGNAL=STD",
                   help="Gaussian sensor noise, e.g. dyn_shaft_torque_nm=1.0 (repeatable)")
    p.add_argument("--bias", action="append", default=[], metavar="SIGNAL=OFFSET",
                   help="sensor offset, e.g. dyn_shaft_torque_nm=5 (repeatable)")
    p.add_argument("--fault", action="append", default=[], metavar="FAULT",
                   help="fault active from the start: bus_off, frozen_feedback, mc_silent, "
                        "dyn_silent, bad_crc, mc_overtemp, dyn_drive, mc_estop (repeatable)")
    p.add_argument("--seed", type=int, default=None, help="random seed")
    p.add_argument("--scenario", default=None,
                   help="initial operating point and road load from a scenario "
                        "(steady_3000rpm_40Nm, load_reversal, runup)")
    p.add_argument("--initial-speed-rpm", type=float, default=None)
    p.add_argument("--initial-load-nm", type=float, default=None, help="motor side [N·m]")
    p.add_argument("--road-load", action=argparse.BooleanOptionalAction, default=None,
                   help="the plant's road load (default: the scenario's, else on)")
    p.add_argument("--duration", type=float, default=0.0, metavar="S",
                   help="stop after this wall time [s] (0: until SIGINT/SIGTERM)")
    p.add_argument("--log", default=None, metavar="FILE",
                   help="CAN log of the emulator's side (.asc or .blf)")
    p.add_argument("--status-period", type=float, default=2.0, metavar="S",
                   help="status line period on stderr [s] (0: none)")
    p.add_argument("--json", action="store_true", help="print the final statistics as JSON")
    p.add_argument("--summary", action="store_true",
                   help="print the final statistics as one IEDS_SUMMARY line (for ieds launch)")
    g = p.add_argument_group("reference data set (no bus)")
    g.add_argument("--reference-bag", default=None, metavar="DIR",
                   help="record the reference 'bench' bag here instead of running on a bus")
    g.add_argument("--controller", default="none", choices=CONTROLLER_MODES,
                   help="controller mode of the recorded run (default none)")
    g.add_argument("--all-topics", action="store_true",
                   help="also current_dq, current_abc, harmonic_voltage and the batch over the "
                        "whole run (a larger bag)")
    g.add_argument("--overwrite", action="store_true", help="replace an existing bag")


def build(args: argparse.Namespace):  # noqa: ANN201 - returns a BenchEmulator
    """The emulator the arguments describe (not started)."""
    from ieds_bench_bridge.can.profile import load_profile
    from ieds_bench_bridge.emulator import (
        BenchEmulator,
        EmulatorConfig,
        load_emulator_config,
        perturbed_params,
    )
    from ieds_bench_bridge.errors import EmulatorError

    profile = load_profile(args.profile)
    if args.interface:
        profile = profile.with_changes(interface=args.interface)
    if args.channel:
        profile = profile.with_changes(channel=args.channel)
    params = perturbed_params(args.params, overrides=_pairs(args.set, "--set"),
                              scales=_pairs(args.scale, "--scale"))
    if args.config:
        from pathlib import Path

        from ieds_bench_bridge.can.profile import CONFIG_DIR

        path = Path(args.config)
        if not path.is_file() and (CONFIG_DIR / path).is_file():
            path = CONFIG_DIR / path
        cfg = load_emulator_config(path)
    else:
        cfg = EmulatorConfig()
    changes: dict[str, object] = {}
    for key, val in (("latency_s", args.latency_ms), ("jitter_s", args.jitter_ms),
                     ("command_latency_s", args.command_latency_ms)):
        if val is not None:
            changes[key] = val / 1000.0
    if args.drop is not None:
        changes["drop_rate"] = args.drop
    if args.seed is not None:
        changes["seed"] = args.seed
    if args.noise:
        changes["noise"] = {**cfg.noise, **_pairs(args.noise, "--noise")}
    if args.bias:
        changes["bias"] = {**cfg.bias, **_pairs(args.bias, "--bias")}
    if args.fault:
        changes["faults"] = tuple(cfg.faults) + tuple(args.fault)
    cfg = cfg.replace(**changes) if changes else cfg
    speed, load, road = 0.0, 0.0, True
    if args.scenario:
        from ieds_controller.errors import ScenarioError
        from ieds_controller.scenarios import load_scenario

        try:
            sc = load_scenario(args.scenario)
        except ScenarioError as exc:
            raise EmulatorError(str(exc)) from None
        speed, load, road = sc.initial_speed_rad_s, sc.initial_load_nm, sc.road_load
    if args.initial_speed_rpm is not None:
        speed = args.initial_speed_rpm * 2 * math.pi / 60
    if args.initial_load_nm is not None:
        load = args.initial_load_nm
    if args.road_load is not None:
        road = args.road_load
    return BenchEmulator(profile, params, cfg, initial_speed_rad_s=speed, initial_load_nm=load,
                         road_load=road, log_path=args.log)


def record_reference(args: argparse.Namespace) -> int:
    """``--reference-bag``: the reference bench data set (module docstring)."""
    import shutil
    from pathlib import Path

    from ieds_bench_bridge.emulator import run_closed_loop
    from ieds_bench_bridge.errors import EmulatorError
    from ieds_tools.bags import topics as T
    from ieds_tools.bags.reference import ReferenceBagWriter

    out = Path(args.reference_bag)
    if out.exists():
        if not args.overwrite:
            raise EmulatorError(f"{out} exists (--overwrite replaces it)")
        shutil.rmtree(out)
    args.profile = args.profile or "bench_sim_can.yaml"
    args.scenario = args.scenario or "load_reversal"
    if not args.config and not any((args.latency_ms, args.jitter_ms, args.noise, args.bias)):
        args.config = REFERENCE_CONFIG
    if not args.scale and not args.set:
        args.scale = [f"{k}={v}" for k, v in REFERENCE_SCALES.items()]
    emu = build(args)
    from ieds_controller.scenarios import load_scenario

    sc = load_scenario(args.scenario)
    topics = None if args.all_topics else [
        T.JOINT_STATES, T.HARMONIC_CURRENT, T.CURRENT_ABC_BATCH, T.MOTOR_TORQUE,
        T.SPEED_REFERENCE, T.LOAD_TORQUE, T.DIAGNOSTICS]
    win = None
    if not args.all_topics:
        name = "thd" if "thd" in sc.windows else "fluctuation" if "fluctuation" in sc.windows \
            else None
        win = sc.window(name) if name else None
    t0 = time.monotonic()
    meta = {"ieds.reference": "bench emulator reference data set"}

    def recorder(scenario: Any, mode: str, emulator: Any) -> ReferenceBagWriter:
        return ReferenceBagWriter(out, scenario, mode, emulator, meta, topics, win)

    res = run_closed_loop(args.scenario, args.controller, params=emu.model_params,
                          config=emu.config, profile=args.profile,
                          duration_s=args.duration or None, recorder=recorder)
    m = res["metrics"]
    size = sum(f.stat().st_size for f in out.iterdir()) / 1e6
    print(f"[bench-emulator] reference bag {out}: {args.scenario}, controller "
          f"{args.controller}, {size:.1f} MB in {time.monotonic() - t0:.1f} s; "
          f"{', '.join(f'{k} {v:.4g}' for k, v in m.items() if isinstance(v, float))}",
          file=sys.stderr)
    if args.json:
        print(json.dumps(m, indent=2, default=str))
    return 0


def main(args: argparse.Namespace) -> int:
    if args.reference_bag:
        return record_reference(args)
    if not args.profile:
        from ieds_bench_bridge.errors import EmulatorError

        raise EmulatorError("--profile is required to run on a bus")
    from ieds_common.environment import apply_cpu_affinity, apply_rt_priority

    emu = build(args)
    prof = emu.profile
    apply_cpu_affinity()
    rt = apply_rt_priority()           # $IEDS_RT_PRIORITY; the tick thread runs one above
    if prof.interface == "virtual":
        print("[bench-emulator] warning: interface 'virtual' connects buses of this process "
              "only; no bridge in another process can hear it (use vcan/can0, or "
              "`ieds launch sim-can`, which runs the emulator inside the bridge)",
              file=sys.stderr)
    stopping: list[int] = []

    def on_signal(signum: int, frame: object) -> None:
        stopping.append(signum)

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    t0 = time.monotonic()
    emu.start()
    print(f"[bench-emulator] {prof.name}: {prof.interface}:{prof.channel}, frames: "
          f"{emu.port_description}, plant {emu.params.name}, faults "
          f"{sorted(emu.faults) or 'none'}, SCHED_FIFO {rt or 'off'}; Ctrl-C stops",
          file=sys.stderr, flush=True)
    try:
        next_status = t0 + (args.status_period or 1e12)
        while not stopping:
            now = time.monotonic()
            if args.duration and now - t0 >= args.duration:
                break
            if now >= next_status:
                next_status = now + args.status_period
                st, ss = emu.status(), emu.stats()
                print(f"[bench-emulator] t={now - t0:.1f} s MC {st['mc_state']} DYN "
                      f"{st['dyn_state']} plant t={st['plant_time_s']:.3f} s "
                      f"speed={st['motor_speed_radps']:.2f} rad/s torque="
                      f"{st['applied_torque_nm']:.2f} N·m; frames sent {ss['feedback_sent']}, "
                      f"commands {ss['commands_accepted']} accepted / "
                      f"{ss['commands_rejected']} rejected, late ticks {ss['late_ticks']}",
                      file=sys.stderr, flush=True)
            time.sleep(0.05)
    finally:
        bus_counts = emu.port.bus_stats()      # ieds_local: frames dropped at receivers
        emu.stop()
        for s, h in old.items():
            signal.signal(s, h)
    stats = {"status": emu.status(), "stats": emu.stats(), "wall_s": time.monotonic() - t0}
    if args.summary:
        flat: dict[str, Any] = {"wall_s": stats["wall_s"]}
        for part in ("status", "stats"):
            for k, v in stats[part].items():
                if isinstance(v, (int, float, str, bool)):
                    flat[f"emulator.{k}"] = v
        flat.update({f"emulator.bus.{k}": v for k, v in bus_counts.items()})
        print("IEDS_SUMMARY " + json.dumps(flat, default=str), flush=True)
    if args.json:
        print(json.dumps(stats, indent=2, default=str))
    else:
        ss = stats["stats"]
        print(f"[bench-emulator] stopped after {stats['wall_s']:.1f} s: {ss['ticks']} ticks, "
              f"{ss['plant_steps']} plant steps, {ss['feedback_sent']} frames sent, "
              f"{ss['commands_accepted']} commands accepted, {ss['commands_rejected']} "
              f"rejected", file=sys.stderr)
    return 0
