"""The ``uav-companion`` command line: one dispatcher, subcommands owned by each package.

Every subcommand lives next to the code it drives and contributes an ``add_parser(sub)``
function that registers its arguments and sets ``func``; this module only collects them.
Only the module of the subcommand being run is imported (``uav-companion --help`` imports
none), and those modules import their heavy dependencies (torch, numba, matplotlib) when
the subcommand runs, so the command line starts fast. Bad input raises
:class:`uav_errors.UsageError`, printed here as a one-line error with exit code 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from uav_errors import UsageError

#: (subcommand, module providing ``add_parser``, one-line help).
SUBCOMMANDS: tuple[tuple[str, str, str], ...] = (
    ("world", "fdm.cli", "generate, load, convert and render city worlds"),
    ("sim", "autopilot.cli", "serve the simulated vehicle as a PX4-compatible MAVLink endpoint"),
    ("fly", "app.fly", "fly a mission with the companion computer through MAVSDK"),
    ("train", "policy.cli_train", "train Fast-RDPG / RDPG / DDPG"),
    ("eval", "policy.cli_eval", "evaluate a policy: Table II, altitude and scale sweeps, figures"),
)


def build_parser(command: str | None = "*") -> argparse.ArgumentParser:
    """The argument parser; ``command`` names the one subcommand to build in full.

    ``"*"`` (the default) builds every subcommand; any other value builds only that one
    (importing only its module) and lists the others by name and help.
    """
    parser = argparse.ArgumentParser(
        prog="uav-companion",
        description="Fly a UAV through a dense city with a learned Fast-RDPG policy.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, module_name, help_text in SUBCOMMANDS:
        if command in ("*", name):
            importlib.import_module(module_name).add_parser(sub)
        else:
            sub.add_parser(name, help=help_text)
    return parser


def _command_of(argv: Sequence[str]) -> str | None:
    """The subcommand named on the command line (the first word that is not an option)."""
    names = {name for name, _, _ in SUBCOMMANDS}
    for word in argv:
        if not word.startswith("-"):
            return word if word in names else None
    return None


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the console script; returns the exit code."""
    words = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(_command_of(words))
    args = parser.parse_args(words)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except UsageError as exc:
        print(f"uav-companion: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("uav-companion: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
