"""Subcommands of ``ieds``: one module each (see :mod:`ieds_tools.cli`)."""
from __future__ import annotations

import argparse
import sys


def add_doc_arguments(p: argparse.ArgumentParser, example: str) -> None:
    """``--write FILE`` / ``--check FILE`` of a command that generates tables of a doc."""
    p.add_argument("--write", metavar="FILE", default=None,
                   help=f"replace the generated block of FILE (e.g. {example})")
    p.add_argument("--check", metavar="FILE", default=None,
                   help="exit 1 if FILE's generated block differs from a fresh computation")


def add_params_argument(p: argparse.ArgumentParser, what: str = "parameter set") -> None:
    """``--params SET`` of a command that loads a plant parameter set
    (:func:`ieds_plant.params.load_params`: a packaged set by name, or a YAML path).

    Args:
        p: the command's parser.
        what: what the set is to this command (``"starting parameter set"``), for the help.
    """
    from ieds_plant.params import BUILTIN_SETS

    p.add_argument("--params", default="paper", metavar="SET",
                   help=f"{what}: {', '.join(BUILTIN_SETS)} or a YAML path (default: paper)")


def add_live_argument(p: argparse.ArgumentParser, what: str, more: str) -> None:
    """``--live [PORT]`` of a command whose ROS traffic the live view can serve to Foxglove.

    Args:
        p: the command's parser.
        what: what is served (``"the run"``), for the help.
        more: the end of the help: how this command serves it.
    """
    from ieds_tools.live.server import DEFAULT_PORT

    p.add_argument("--live", type=int, nargs="?", const=DEFAULT_PORT, default=None,
                   metavar="PORT",
                   help=f"serve {what} to Foxglove on ws://127.0.0.1:PORT (default "
                        f"{DEFAULT_PORT}; 0: any free port){more}")


def print_or_sync_doc(args: argparse.Namespace, block: str, begin: str, end: str,
                      command: str) -> int:
    """Print ``block``, or write it into / check it against ``--write`` / ``--check`` FILE.

    Returns:
        The exit status: 1 when the checked file is out of date, else 0.
    """
    from ieds_common.docblock import sync_doc

    target = args.write or args.check
    if target is None:
        print(block)
        return 0
    ok, message = sync_doc(target, block, begin, end, check=bool(args.check), command=command)
    print(f"{command}: {message}", file=sys.stdout if ok else sys.stderr)
    return 0 if ok else 1
