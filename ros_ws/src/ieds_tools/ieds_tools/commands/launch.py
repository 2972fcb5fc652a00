"""``ieds launch PROFILE``: start a profile's ROS nodes as processes and run a scenario."""
from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from ieds_controller.controller_config import CONTROLLER_MODES
from ieds_tools.commands import add_live_argument

if TYPE_CHECKING:
    from ieds_tools.launch import Profile, RunOptions

NAME = "launch"
HELP = "start the ROS nodes of a profile (sim) and run a scenario; optionally record a bag"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("profile", help="launch profile: sim, or a profile YAML path")
    p.add_argument("--scenario", default=None,
                   help="scenario name or YAML (steady_3000rpm_40Nm, load_reversal, runup)")
    p.add_argument("--controller", default=None, choices=CONTROLLER_MODES,
                   help="controller mode (default: controller.yaml's, pd-hci)")
    p.add_argument("--mode", default="lockstep", choices=("lockstep", "realtime"),
                   help="lockstep: deterministic, as fast as the loop allows (sim: the "
                        "plant node; sim-can: the bridge ticks its bench emulator); realtime: "
                        "steady-clock paced (default lockstep; hil always runs in real time)")
    p.add_argument("--rate", type=float, default=None, metavar="HZ",
                   help="loop rate [Hz] (default: the parameter files', 1000)")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="plant time to run [s] (default: the scenario's)")
    p.add_argument("--record", default=None, metavar="NAME",
                   help="record every contract topic into BAG_DIR/NAME (rosbag2, MCAP)")
    p.add_argument("--bag-dir", default="bags", help="where --record puts bags (default bags)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace an existing bag of the same name")
    p.add_argument("--bench-profile", default=None, metavar="PROFILE",
                   help="the bench the bridge talks to (and the emulator speaks, sim-can and "
                        "sim-can-2p): a packaged name (bench_vendor_fd.yaml) or a path to a "
                        "bench profile with its DBC and mapping (docs/can.md, Bringing your "
                        "own bench)")
    p.add_argument("--check", action="store_true",
                   help="check the run (the bench profile, its DBC and mapping, the options) "
                        "and exit without starting anything")
    p.add_argument("--parameter-set", default=None,
                   help="plant parameter set for plant and controller (paper, consistent, path)")
    p.add_argument("--rt-priority", type=int, default=None, metavar="N",
                   help="run the nodes under SCHED_FIFO priority N (1-99; needs root or "
                        "CAP_SYS_NICE; 0 = the normal scheduler). Default: in real time 80 "
                        "where the machine permits it (else a note with the remedy), in "
                        "lockstep the normal scheduler")
    p.add_argument("--limit", action="append", default=[], metavar="KEY=VALUE",
                   help="override a run limit of the profile (deadline_miss_pct, "
                        "command_timeouts, command_age_ms_p99, skipped_ticks, "
                        "incomplete_sets, lost_messages, frames_lost); a run beyond its limits "
                        "exits 5 and its bag says ieds.run.valid: false (repeatable)")
    p.add_argument("--pin-cpus", default="auto", choices=("auto", "on", "off"),
                   help="put the plant (or bridge) and the controller on CPUs of their own "
                        "(auto: in lockstep, where it is 1.7x faster on 2 cores)")
    p.add_argument("--spawn", default="auto", choices=("auto", "exec", "fork"),  # SPAWN_MODES
                   help="start each node as a new Python (exec) or fork it from the launcher "
                        "after importing the nodes once (fork: 0.5 s faster, 0.7 s less CPU "
                        "per run); auto: fork in lockstep, exec in real time (docs/ros.md, "
                        "Before the first step)")
    p.add_argument("--set", action="append", default=[], metavar="NODE:PARAM=VALUE",
                   help="extra parameter override, e.g. plant_node:fallback=hold (repeatable)")
    p.add_argument("--log-dir", default=None,
                   help="node logs and generated parameter files (default: BAG/launch or a "
                        "temporary directory)")
    p.add_argument("--timeout", type=float, default=None, metavar="S",
                   help="stop everything after this wall time (exit 124)")
    add_live_argument(p, "the run", " from a process of its own (docs/ros.md, Live view)")
    p.add_argument("--verbose", action="store_true", help="echo all node output")
    p.add_argument("--no-progress", action="store_true", help="no progress line")


def _parse_set(items: list[str]) -> dict[str, dict[str, object]]:
    from ieds_common.paramfile import load_yaml
    from ieds_tools.launch import LaunchError

    out: dict[str, dict[str, object]] = {}
    for item in items:
        node, sep, rest = item.partition(":")
        key, eq, val = rest.partition("=")
        if not sep or not eq or not node or not key:
            raise LaunchError(f"--set {item!r}: expected NODE:PARAM=VALUE")
        out.setdefault(node, {})[key] = load_yaml(val)
    return out


def _parse_limits(items: list[str]) -> dict[str, float]:
    from ieds_common.paramfile import parse_pairs
    from ieds_tools.launch import LaunchError

    return parse_pairs(items, "--limit", LaunchError)


def _check(profile: Profile, opts: RunOptions) -> int:
    """``--check``: the per-node options (which checks the scenario, the modes and the bench
    profile) and the bridge's bench profile with its mapping; nothing starts."""
    import warnings

    from ieds_bench_bridge.can.profile import load_profile
    from ieds_tools.commands.can_map import _print_check, check_report
    from ieds_tools.launch import run_options
    from ieds_tools.launch.options import bridge_bench_profile

    per_node = run_options(opts, profile)
    bridge = per_node.get("bridge_node")
    bench = (bridge or {}).get("profile") or bridge_bench_profile(profile)
    if bench is not None:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            prof = load_profile(bench)
        if bridge and bridge.get("interface"):
            prof = prof.with_changes(interface=bridge["interface"])
        _print_check(check_report(prof))
    print(f"[launch] profile {profile.name}: checked ({', '.join(sorted(per_node))}); nothing "
          f"started", file=sys.stderr)
    return 0


def main(args: argparse.Namespace) -> int:
    import tempfile

    from ieds_tools.launch import Launcher, LaunchError, RunOptions, load_profile

    profile = load_profile(args.profile)
    bag = None
    if args.record:
        if "/" in args.record or args.record in (".", ".."):
            raise LaunchError(f"--record takes a bag name, not a path: {args.record!r} "
                              f"(use --bag-dir)")
        bag = (Path(args.bag_dir) / args.record).resolve()
        if bag.exists():
            if not args.overwrite:
                raise LaunchError(f"bag {bag} exists; choose another --record name or pass "
                                  f"--overwrite")
            if bag.is_dir() and ((bag / "metadata.yaml").exists() or not any(bag.iterdir())
                                 or any(bag.glob("*.mcap"))):
                shutil.rmtree(bag)
            else:
                raise LaunchError(f"{bag} is not a bag directory; not removing it")
    opts = RunOptions(scenario=args.scenario, controller=args.controller, mode=args.mode,
                      rate_hz=args.rate, duration_s=args.duration,
                      record=str(bag) if bag else None, parameter_set=args.parameter_set,
                      rt_priority=args.rt_priority, pin_cpus=args.pin_cpus,
                      extra=_parse_set(args.set), limits=_parse_limits(args.limit),
                      bench_profile=args.bench_profile, spawn=args.spawn)
    if args.check:
        return _check(profile, opts)
    if args.log_dir:
        log_dir = Path(args.log_dir)
    elif bag is not None:
        log_dir = bag.parent / f"{bag.name}.launch"
    else:
        log_dir = Path(tempfile.mkdtemp(prefix=f"ieds-launch-{profile.name}-"))
    launcher = Launcher(profile, opts, log_dir, progress=not args.no_progress,
                        verbose=args.verbose, timeout_s=args.timeout)
    for note in (launcher.mode_note, launcher.rt_note):
        if note:
            print(f"[launch] {note}", file=sys.stderr, flush=True)
    print(f"[launch] profile {profile.name}: "
          f"{', '.join(n.name for n in profile.nodes if n.enabled(opts.conditions()))}; "
          f"ROS_DOMAIN_ID={launcher.env['ROS_DOMAIN_ID']} "
          f"ROS_AUTOMATIC_DISCOVERY_RANGE={launcher.env['ROS_AUTOMATIC_DISCOVERY_RANGE']}; "
          f"logs in {log_dir}", file=sys.stderr, flush=True)
    if args.live is None:
        res = launcher.run()
    else:
        from ieds_tools.live.process import launch_with_live

        res = launch_with_live(launcher, args.live)
    plant = res.summary(profile.primary) or {}
    if plant:
        keys = ("steps", "sim_time_s", "deadline_miss_pct", "late_command_pct",
                "command_age_ms_p99", "command_timeouts",   # the plant node; the bridge node:
                "run_time_s", "mode", "sets_published", "incomplete_sets", "frames_rx_accepted",
                "frames_rx_rejected", "frames_lost", "emulator.skipped_ticks", "state")
        info = ", ".join(f"{k} {plant[k]:.4g}" if isinstance(plant.get(k), float)
                         else f"{k} {plant.get(k)}" for k in keys if k in plant)
        counters = plant.get("counters") or {}
        if "watchdog_trips" in counters:
            info += f", watchdog_trips {counters['watchdog_trips']}"
        print(f"[launch] {profile.primary}: {info}", file=sys.stderr)
    for spec in profile.nodes:          # an emulator process (sim-can-2p): its tick statistics
        emu = res.summary(spec.name) if spec.kind == "command" else None
        if emu:
            emu_keys = ("ticks", "skipped_ticks", "late_ticks", "tick_late_ms_p99",
                        "tick_late_ms_max", "rt_priority", "feedback_sent", "commands_accepted")
            info = ", ".join(f"{k} {emu[f'emulator.{k}']:.4g}" if isinstance(
                emu.get(f"emulator.{k}"), float) else f"{k} {emu.get(f'emulator.{k}')}"
                for k in emu_keys if f"emulator.{k}" in emu)
            print(f"[launch] {spec.name}: {info}", file=sys.stderr)
    rec = res.summary("recorder_node")
    if rec:
        print(f"[launch] bag {rec.get('bag')}: {rec.get('messages')} messages, lost in "
              f"transport {rec.get('lost_in_transport')}, write dropped "
              f"{rec.get('write_dropped')}", file=sys.stderr)
    if res.cpu:
        window = max(c.window_s for c in res.cpu.values())
        parts = "; ".join(f"{name} {c.text()}" for name, c in res.cpu.items())
        print(f"[launch] CPU, % of one core over the last {window:.1f} s (busiest threads): "
              f"{parts}", file=sys.stderr)
    if res.verdict is not None:
        checked = ", ".join(f"{k} {v:.4g}" for k, v in res.verdict.checked.items())
        print(f"[launch] run {'valid' if res.verdict.valid else 'INVALID'} "
              f"(limits: {checked or 'nothing to check'})", file=sys.stderr)
    if res.verdict is not None and not res.verdict.valid:
        from ieds_common.environment import rt_budget_us
        from ieds_tools.run_grade import timing_hints

        for hint in timing_hints({n: r.summary or {} for n, r in res.nodes.items()},
                                 opts.mode, rt_budget_us()):
            print(f"[launch] hint: {hint}", file=sys.stderr)
    status = "ok" if res.returncode == 0 else f"FAILED (exit {res.returncode})"
    print(f"[launch] {status}: {res.message} ({res.wall_s:.1f} s wall)", file=sys.stderr)
    return res.returncode
