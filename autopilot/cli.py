"""``uav-companion sim``: serve the simulated vehicle as a PX4-compatible MAVLink endpoint.

The parser needs the standard library only; the simulation (:mod:`autopilot.sitl`, with
numba, JSBSim and the world) is imported when the command runs.
"""

from __future__ import annotations

import argparse
import signal
import sys
from pathlib import Path

from autopilot import FDM_CHOICES
from uav_errors import UsageError


def _home(text: str) -> tuple[float, float]:
    parts = text.split(",")
    try:
        if len(parts) != 2:
            raise ValueError
        return float(parts[0]), float(parts[1])
    except ValueError:
        raise UsageError(f"--home {text!r}: expected LAT,LON in degrees") from None


def _param(text: str) -> tuple[str, float]:
    """``NAME=VALUE`` of ``--param`` (the value is checked against the table by SitlConfig)."""
    name, sep, value = text.partition("=")
    try:
        if not sep or not name.strip():
            raise ValueError
        return name.strip().upper(), float(value)
    except ValueError:
        raise UsageError(f"--param {text!r}: expected NAME=VALUE, e.g. SIM_RNG_RATE=5") from None


def _key(path: str) -> bytes:
    """A signing key file: 32 raw bytes, or 64 hex characters."""
    try:
        raw = Path(path).read_bytes()
    except OSError as exc:
        raise UsageError(f"--signing-key {path}: cannot read ({exc.strerror})") from exc
    text = raw.strip()
    if len(text) == 64:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            pass
    if len(raw) == 32:
        return raw
    raise UsageError(f"--signing-key {path}: need 32 raw bytes or 64 hex characters")


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register ``sim`` and its options; sets ``func``."""
    p = subparsers.add_parser(
        "sim",
        help="serve the simulated vehicle as a PX4-compatible MAVLink endpoint",
        description="Run the vehicle in a city and serve it over MAVLink 2 like PX4 SITL. "
        "Prints READY once the links are up, then one status line per second.",
    )
    p.add_argument("--world", default="IV", help="city type I..IV or mixed (default IV)")
    p.add_argument("--seed", type=int, default=7, help="seed of the world, home and noise")
    p.add_argument("--geojson", default=None, help="load the world from this GeoJSON file")
    p.add_argument("--home", default=None, help="LAT,LON of home (inside the world, free)")
    p.add_argument("--fdm", default="jsbsim", choices=FDM_CHOICES, help="flight model")
    p.add_argument("--speedup", type=float, default=1.0, help="sim time / wall time (0=max)")
    p.add_argument("--gcs", default="udpout:127.0.0.1:14550", help="ground-station link")
    p.add_argument("--companion", default="udpout:127.0.0.1:14540", help="offboard link")
    p.add_argument("--link", action="append", default=[], help="extra link (repeatable)")
    p.add_argument("--tlog", default=None, help="telemetry log file (default sim-SEED.tlog)")
    p.add_argument("--no-tlog", action="store_true", help="do not write a telemetry log")
    p.add_argument("--signing-key", default=None, help="MAVLink 2 signing key file")
    p.add_argument("--duration", type=float, default=None, help="stop after this sim time (s)")
    p.add_argument(
        "--param",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="set a parameter at start (repeatable), e.g. --param SIM_RNG_RATE=5",
    )
    p.set_defaults(func=run)
    return p


class _SignalStop:
    """The stop request a signal handler sets: a plain flag, no lock.

    ``threading.Event.set`` takes a lock; a second signal arriving while the first handler
    is inside it runs the handler again in the same thread, which then waits for that lock
    for ever (a burst of SIGTERMs, or the parent-death SIGTERM of a killed ``fly``, hung the
    simulator). The loop reads the flag after every step.
    """

    def __init__(self) -> None:
        self._set = False

    def set(self) -> None:
        self._set = True

    def is_set(self) -> bool:
        return self._set


def run(args: argparse.Namespace) -> int:
    """Run the simulator until interrupted (or ``--duration``)."""
    from autopilot.sitl import SitlConfig, run_sitl

    links = tuple(x for x in (args.gcs, args.companion, *args.link) if x and x != "none")
    tlog = None if args.no_tlog else (args.tlog or f"sim-{args.seed}.tlog")
    config = SitlConfig(
        world=args.world,
        geojson=args.geojson,
        seed=args.seed,
        home_lat_lon_deg=_home(args.home) if args.home else None,
        fdm=args.fdm,
        speedup=args.speedup,
        links=links,
        tlog=tlog,
        signing_key=_key(args.signing_key) if args.signing_key else None,
        duration_s=args.duration,
        params=tuple(_param(text) for text in args.param),
    )
    stop = _SignalStop()

    def on_signal(signum: int, _frame: object) -> None:
        stop.set()

    # SIGINT and SIGTERM end the run cleanly (links closed, tlog flushed), also when the
    # parent started us with SIGINT ignored (background jobs of a non-interactive shell).
    previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        run_sitl(config, stop_event=stop, out=sys.stdout)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return 0
