"""``uav-companion fly``: fly a mission with the companion computer through MAVSDK.

::

    uav-companion fly --mission missions/delivery.yaml [--connect URL] [--speedup N]
                      [--out DIR] [--from-vehicle] [--world IV --seed 7 | --geojson FILE]

Without ``--connect`` it starts ``uav-companion sim`` for the mission's world as a child
process on free local ports (:mod:`app.child_sim`), waits for its ``READY`` line and
stops it at the end; with ``--connect`` (``udpin://0.0.0.0:14540``,
``udpout://HOST:PORT``, ``tcpout://...``, ``serial://...``) it flies whatever vehicle
answers, through the same code (:func:`mission.fly.fly`). Outputs and exit codes are
those of :mod:`mission.fly`.

The parser is built from the standard library alone; the flight's modules (MAVSDK,
numpy, the policy) are imported when the command runs.
"""

from __future__ import annotations

import argparse

from uav_errors import UsageError


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register ``fly`` with the ``uav-companion`` dispatcher."""
    p = subparsers.add_parser(
        "fly",
        help="fly a mission with the companion computer through MAVSDK",
        description=__doc__.split("\n\n")[0] if __doc__ else None,
    )
    p.add_argument("--mission", help="mission file (.yaml, or a QGroundControl .plan)")
    p.add_argument("--connect", help="vehicle address (default: start `uav-companion sim`)")
    p.add_argument("--speedup", type=float, default=1.0, help="simulated-time factor (default 1)")
    p.add_argument("--out", help="output folder (default runs/<mission>-<time>/)")
    p.add_argument(
        "--from-vehicle",
        action="store_true",
        help="wait for a ground station to upload a mission to the vehicle, then fly it",
    )
    p.add_argument("--world", help="world type I|II|III|IV|mixed (for .plan / --from-vehicle)")
    p.add_argument("--seed", type=int, help="world seed (with --world)")
    p.add_argument("--geojson", help="world from a GeoJSON file (for .plan / --from-vehicle)")
    p.add_argument("--policy", help="override the mission's policy (shipped name or checkpoint)")
    p.add_argument(
        "--prior-map",
        help="onboard map to start from (onboard_map.npz of an earlier flight; map/explore)",
    )
    p.add_argument("--fdm", choices=("jsbsim", "kinematic"), help="flight model of the child sim")
    p.add_argument(
        "--gcs-port", type=int, help="UDP port the child sim sends ground-station data to"
    )
    p.add_argument("--home", help="LAT,LON of the vehicle for --from-vehicle with a child sim")
    p.add_argument("--timeout", type=float, default=0.0, help="wall-clock limit of the run (s)")
    p.add_argument("--quiet", action="store_true", help="only the summary on the terminal")
    p.add_argument("--inject-blackout", help=argparse.SUPPRESS)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Entry point of ``uav-companion fly``; returns the exit code."""
    from mission.fly import fly, prepare, printer

    setup = prepare(args)
    if args.connect:
        return fly(setup, args, args.connect)

    from app.child_sim import ChildSim, sim_argv
    from mission.link import free_udp_port

    port = free_udp_port()
    gcs = args.gcs_port or free_udp_port()
    mission = setup.mission
    if setup.route is not None and mission is not None and mission.departure is not None:
        lat, lon = setup.route.departure_geodetic
        home = f"{lat:.8f},{lon:.8f}"
    elif args.home:
        home = args.home
    else:
        raise UsageError("--from-vehicle with a child simulator needs --home LAT,LON")
    spec = setup.spec
    geojson = None
    if spec.geojson:  # the map flown (its area may have grown to hold the route)
        from fdm.geojson import save_geojson

        geojson = str(save_geojson(setup.world, setup.out / "world.geojson"))
    argv = sim_argv(
        spec.type,
        spec.seed,
        geojson,
        home,
        args.speedup,
        port,
        gcs,
        setup.out / "vehicle.tlog",
        args.fdm,
    )
    printer(args.quiet)(f"starting the simulator: {' '.join(argv[2:])}")
    extra = {"simulator": " ".join(argv[3:]), "gcs_link": f"udpin://0.0.0.0:{gcs}"}
    return fly(
        setup,
        args,
        f"udpin://127.0.0.1:{port}",
        vehicle=ChildSim(argv, setup.out / "sim.log"),
        extra=extra,
        ready_message=f"simulator READY; ground station link: {extra['gcs_link']}",
    )
