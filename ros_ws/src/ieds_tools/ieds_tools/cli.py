"""The ``ieds`` command line.

Subcommands are discovered: every module in :mod:`ieds_tools.commands` that defines
``NAME``, ``HELP``, ``add_arguments(parser)`` and ``main(args) -> int`` becomes ``ieds NAME``.
Modules are imported only when listed, so a heavy import (rclpy, matplotlib) costs nothing for
the other subcommands.
"""
from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys
from collections.abc import Sequence

from ieds_tools import commands


def _command_modules() -> list:
    mods = []
    for info in sorted(pkgutil.iter_modules(commands.__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue
        mod = importlib.import_module(f"{commands.__name__}.{info.name}")
        if all(hasattr(mod, a) for a in ("NAME", "HELP", "add_arguments", "main")):
            mods.append(mod)
    return mods


def build_parser() -> argparse.ArgumentParser:
    """Return the top-level parser with one subparser per discovered command."""
    parser = argparse.ArgumentParser(
        prog="ieds",
        description="IEDS HIL suite: plant, PD-HCI controller, CAN bench bridge, bags, analysis.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for mod in _command_modules():
        p = sub.add_parser(mod.NAME, help=mod.HELP, description=mod.HELP)
        mod.add_arguments(p)
        p.set_defaults(_main=mod.main)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``ieds`` console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "_main", None):
        parser.print_help()
        return 2
    try:
        return int(args._main(args) or 0)
    except KeyboardInterrupt:
        print("ieds: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # noqa: BLE001 - top level: one clear line, not a traceback
        from ieds_bench_bridge.errors import IedsBridgeError
        from ieds_common.errors import IedsCommonError
        from ieds_controller.errors import IedsControllerError
        from ieds_plant.errors import IedsPlantError
        from ieds_tools.errors import BagTruncatedError, IedsToolsError

        roots = (IedsCommonError, IedsPlantError, IedsControllerError, IedsBridgeError,
                 IedsToolsError)
        if isinstance(exc, roots):
            text = (exc.for_command_line(recover_option=hasattr(args, "recover"))
                    if isinstance(exc, BagTruncatedError) else str(exc))
            print(f"ieds {args.command}: error: {text}", file=sys.stderr)
            return 1
        raise


if __name__ == "__main__":
    sys.exit(main())
