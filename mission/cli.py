"""The ``uav-companion`` command line: one dispatcher, subcommands owned by each package.

Every subcommand lives next to the code it drives and contributes an ``add_parser(sub)``
function that registers its arguments and sets ``func``; this module only collects them.
Bad input raises :class:`fdm.errors.UsageError`, printed here as a one-line error with
exit code 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from fdm.errors import UsageError

#: (subcommand, module providing ``add_parser``, one-line help). A module that does not
#: exist yet leaves a placeholder that says so and exits non-zero.
SUBCOMMANDS: tuple[tuple[str, str, str], ...] = (
    ("world", "fdm.cli", "generate, load, convert and render city worlds"),
    ("sim", "autopilot.cli", "serve the simulated vehicle as a PX4-compatible MAVLink endpoint"),
    ("fly", "mission.fly", "fly a mission with the companion computer through MAVSDK"),
    ("train", "policy.cli_train", "train Fast-RDPG / RDPG / DDPG"),
    ("eval", "policy.cli_eval", "evaluate a policy: Table II, altitude and scale sweeps, figures"),
    ("export", "policy.onnx_export", "export a policy's actor for a companion board (ONNX)"),
)


def _placeholder(name: str, help_text: str, sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(name, help=f"{help_text} (not available yet)")
    p.add_argument("rest", nargs=argparse.REMAINDER)

    def run(_args: argparse.Namespace) -> int:
        print(f"uav-companion {name}: not available yet in this version", file=sys.stderr)
        return 3

    p.set_defaults(func=run)


def build_parser() -> argparse.ArgumentParser:
    """The full argument parser."""
    parser = argparse.ArgumentParser(
        prog="uav-companion",
        description="Fly a UAV through a dense city with a learned Fast-RDPG policy.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, module_name, help_text in SUBCOMMANDS:
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as exc:
            if exc.name != module_name:
                raise
            _placeholder(name, help_text, sub)
            continue
        module.add_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the console script; returns the exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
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
