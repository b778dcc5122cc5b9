"""``uav-companion world``: generate, load, export and render city worlds.

Examples::

    uav-companion world show --type IV --seed 3 --altitude 90 -o city.png --mission-seed 1
    uav-companion world show --geojson missions/worlds/old_town.geojson -o town.png \
        --departure=-120,40 --destination 200,-80 --trajectory flight.csv
    uav-companion world export --type IV --seed 3 -o city.geojson
    uav-companion world info --geojson city.geojson --altitude 60

Bad input raises :class:`fdm.errors.UsageError`; the dispatcher prints it on one line and
exits 2.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import math
import sys
import warnings
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from uav_errors import UsageError

if TYPE_CHECKING:  # numba is imported when the command runs, not to build its parser
    from fdm.world import World


def _add_world_source(p: argparse.ArgumentParser) -> None:
    p.add_argument("--type", dest="kind", metavar="KIND", help="city type: I, II, III, IV, mixed")
    p.add_argument("--geojson", metavar="FILE", help="a GeoJSON FeatureCollection of buildings")
    p.add_argument("--seed", type=int, default=0, help="generator seed for --type (default 0)")
    p.add_argument(
        "--scale", type=float, default=1.0, help="map area multiplier for --type (default 1)"
    )


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``world`` and its ``show``/``export``/``info`` subcommands."""
    world = sub.add_parser("world", help="generate, load, convert and render city worlds")
    wsub = world.add_subparsers(dest="world_command", metavar="ACTION")

    show = wsub.add_parser("show", help="render a top view of a world to a PNG")
    _add_world_source(show)
    show.add_argument(
        "--altitude", type=float, default=90.0, metavar="M", help="flight altitude, m (90)"
    )
    show.add_argument("-o", "--output", default="world.png", help="PNG path (world.png)")
    show.add_argument(
        "--departure", metavar="N,E", help="departure north,east in m (negative: --departure=-5,9)"
    )
    show.add_argument("--destination", metavar="N,E", help="destination north,east in m")
    show.add_argument(
        "--mission-seed", type=int, metavar="S", help="draw a random free mission with this seed"
    )
    show.add_argument(
        "--min-distance", type=float, default=300.0, metavar="M", help="sampled mission, m (300)"
    )
    show.add_argument(
        "--max-distance", type=float, default=800.0, metavar="M", help="sampled mission, m (800)"
    )
    show.add_argument(
        "--trajectory",
        action="append",
        default=[],
        metavar="CSV",
        help="overlay a flight: CSV with columns north_m,east_m (repeatable)",
    )
    show.add_argument("--hide-low", action="store_true", help="omit buildings below the altitude")
    show.set_defaults(func=_cmd_show)

    export = wsub.add_parser("export", help="save a world as GeoJSON")
    _add_world_source(export)
    export.add_argument("-o", "--output", required=True, help="GeoJSON path")
    export.set_defaults(func=_cmd_export)

    info = wsub.add_parser("info", help="print a one-line summary of a world")
    _add_world_source(info)
    info.add_argument(
        "--altitude", type=float, default=90.0, metavar="M", help="flight altitude, m (90)"
    )
    info.set_defaults(func=_cmd_info)

    def _no_action(_args: argparse.Namespace) -> int:
        raise UsageError("world: give an action: show, export or info")

    world.set_defaults(func=_no_action)


def _world_from_args(args: argparse.Namespace) -> World:
    from fdm.cities import CITY_KINDS, generate_city
    from fdm.geojson import load_geojson

    if (args.kind is None) == (args.geojson is None):
        raise UsageError("world: give exactly one of --type KIND or --geojson FILE")
    if args.geojson is not None:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            world = load_geojson(args.geojson)
        for warning in caught:
            print(f"uav-companion: warning: {warning.message}", file=sys.stderr)
        return world
    if args.kind not in (*CITY_KINDS, "mixed"):
        raise UsageError(
            f"--type: unknown city type {args.kind!r}; allowed: {', '.join(CITY_KINDS)}, mixed"
        )
    if not (math.isfinite(args.scale) and args.scale > 0):
        raise UsageError(f"--scale: must be a positive number, got {args.scale}")
    w = generate_city(args.kind, np.random.default_rng(args.seed), scale=args.scale)
    return dataclasses.replace(w, seed=args.seed)


def _altitude(args: argparse.Namespace) -> float:
    if not (math.isfinite(args.altitude) and args.altitude > 0):
        raise UsageError(f"--altitude: must be a positive number of metres, got {args.altitude}")
    return float(args.altitude)


def _summary(world: World, altitude_m: float) -> str:
    n_obs = len(world.obstacles_at(altitude_m))
    seed = "-" if world.seed is None else str(world.seed)
    return (
        f"{world.name or 'city'}: kind {world.kind}, seed {seed}, "
        f"area {world.area_km2:.3f} km2, {len(world.buildings)} buildings, "
        f"{n_obs} obstacles at {altitude_m:g} m"
    )


def parse_ne(text: str, option: str) -> np.ndarray:
    """Parse ``"N,E"`` (metres) into a (2,) array; UsageError naming ``option`` if bad."""
    parts = text.split(",")
    try:
        if len(parts) != 2:
            raise ValueError
        value = np.array([float(parts[0]), float(parts[1])])
    except ValueError:
        raise UsageError(
            f"{option}: expected N,E in metres (e.g. 120,-35.5), got {text!r}"
        ) from None
    if not np.all(np.isfinite(value)):
        raise UsageError(f"{option}: N,E must be finite numbers, got {text!r}")
    return value


def read_trajectory_csv(path: str | Path) -> np.ndarray:
    """Read a flight track: a CSV with a header holding ``north_m`` and ``east_m``; (k, 2)."""
    path = Path(path)
    try:
        with path.open(newline="", encoding="utf-8") as fh:
            reader = csv.DictReader(fh)
            fields = reader.fieldnames or []
            if "north_m" not in fields or "east_m" not in fields:
                raise UsageError(
                    f"{path}: needs a header with columns north_m,east_m, got {','.join(fields)!r}"
                )
            rows = []
            for row in reader:
                try:
                    rows.append((float(row["north_m"]), float(row["east_m"])))
                except (TypeError, ValueError):
                    raise UsageError(
                        f"{path}: line {reader.line_num}: north_m/east_m are not numbers"
                    ) from None
    except FileNotFoundError:
        raise UsageError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise UsageError(f"{path}: cannot read CSV: {exc}") from None
    if not rows:
        raise UsageError(f"{path}: no trajectory rows")
    arr = np.array(rows, dtype=np.float64)
    if not np.all(np.isfinite(arr)):
        raise UsageError(f"{path}: north_m/east_m must be finite")
    return arr


def _check_output_dir(path: Path, option: str = "-o") -> None:
    if not path.parent.is_dir():
        raise UsageError(f"{option}: directory {path.parent} does not exist")


def _cmd_show(args: argparse.Namespace) -> int:
    from fdm.cities import sample_mission
    from fdm.render import plot_world, save_png

    altitude_m = _altitude(args)
    out = Path(args.output)
    _check_output_dir(out)
    world = _world_from_args(args)
    departure = parse_ne(args.departure, "--departure") if args.departure else None
    destination = parse_ne(args.destination, "--destination") if args.destination else None
    if args.mission_seed is not None:
        if departure is not None or destination is not None:
            raise UsageError("--mission-seed: cannot be combined with --departure/--destination")
        try:
            departure, destination = sample_mission(
                world,
                np.random.default_rng(args.mission_seed),
                altitude_m=altitude_m,
                min_distance_m=args.min_distance,
                max_distance_m=args.max_distance,
            )
        except ValueError as exc:
            raise UsageError(f"--mission-seed: {exc}") from None
    trajectories = [read_trajectory_csv(p) for p in args.trajectory]
    labels = [Path(p).stem for p in args.trajectory]
    fig = plot_world(
        world,
        altitude_m,
        departure=departure,
        destination=destination,
        trajectories=trajectories,
        labels=labels,
        show_low_buildings=not args.hide_low,
    )
    save_png(fig, out)
    print(_summary(world, altitude_m))
    if departure is not None and destination is not None:
        dist = float(np.hypot(*(destination - departure)))
        print(
            f"mission: departure {departure[0]:.1f},{departure[1]:.1f} -> destination "
            f"{destination[0]:.1f},{destination[1]:.1f} ({dist:.0f} m)"
        )
    print(f"wrote {out}")
    return 0


def _cmd_export(args: argparse.Namespace) -> int:
    from fdm.geojson import save_geojson

    out = Path(args.output)
    _check_output_dir(out)
    world = _world_from_args(args)
    save_geojson(world, out)
    print(_summary(world, 90.0))
    print(f"wrote {out}")
    return 0


def _cmd_info(args: argparse.Namespace) -> int:
    altitude_m = _altitude(args)
    world = _world_from_args(args)
    print(_summary(world, altitude_m))
    return 0
