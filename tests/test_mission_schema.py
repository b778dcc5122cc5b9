import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from fdm.errors import UsageError
from mission.plan import load_plan, write_plan
from mission.schema import load_mission, mission_from_dict

GOOD = {
    "name": "t1",
    "world": {"type": "IV", "seed": 3},
    "departure": {"north_m": 100.0, "east_m": 120.0},
    "destinations": [{"north_m": 600.0, "east_m": 700.0}],
    "cruise": {"altitude_m": 90, "speed_m_s": 5},
}


def write(tmp_path: Path, data, name="m.yaml") -> Path:
    p = tmp_path / name
    p.write_text(data if isinstance(data, str) else yaml.safe_dump(data))
    return p


def test_good_mission_and_defaults(tmp_path):
    m = load_mission(write(tmp_path, GOOD))
    assert m.name == "t1"
    assert m.world is not None and m.world.type == "IV" and m.world.seed == 3
    assert m.on_arrival == "land" and m.on_fault.link_loss == "rtl"
    assert m.acceptance_radius_m == 15.0
    assert m.guidance == "direct"  # the paper's goal input unless the mission asks for the map
    assert m.destinations[0].north_m == 600.0
    # derived time limit: 3x route / speed + 120
    assert m.effective_time_limit_s(1000.0) == pytest.approx(3 * 1000 / 5 + 120)


@pytest.mark.parametrize(
    ("guidance", "policy"),
    [(None, "fast-rdpg-city"), ("direct", "fast-rdpg-city"),
     ("explore", "fast-rdpg-city-explore"), ("map", "fast-rdpg-city-explore")],
)  # fmt: skip
def test_a_mission_without_a_policy_flies_the_shipped_actor_for_its_guidance(guidance, policy):
    given = {} if guidance is None else {"guidance": guidance}
    assert mission_from_dict({**GOOD, **given}, "t.yaml").policy == policy
    named = mission_from_dict({**GOOD, **given, "policy": "reactive"}, "t.yaml")
    assert named.policy == "reactive"  # a named one is kept
    with pytest.raises(UsageError, match="guidance: must be one of"):
        mission_from_dict({**GOOD, "guidance": "carrot"}, "t.yaml")  # and still validated


def test_shipped_delivery_mission_is_valid():
    m = load_mission(Path(__file__).parent.parent / "missions" / "delivery.yaml")
    assert m.world is not None and m.world.type == "IV"


def _variant(**changes):
    d = json.loads(json.dumps(GOOD))
    for key, value in changes.items():
        cur = d
        parts = key.split(".")
        for p in parts[:-1]:
            cur = cur[int(p)] if p.isdigit() else cur.setdefault(p, {})
        if value is _DEL:
            del cur[parts[-1]]
        else:
            cur[parts[-1]] = value
    return d


_DEL = object()

BAD = [
    (_variant(name=_DEL), "name: required"),
    (_variant(name="has space"), "name: may contain only"),
    (_variant(destinations=[]), "destinations: "),
    (_variant(**{"cruise.altitude_m": 1}), "cruise.altitude_m: "),
    (_variant(**{"cruise.speed_m_s": -2}), "cruise.speed_m_s: "),
    (_variant(**{"world.type": "V"}), "world.type: must be one of"),
    (_variant(**{"world.seed": _DEL}), "world: type IV needs an integer 'seed'"),
    (_variant(**{"world.geojson": "x.geojson"}), "world: give either"),
    (_variant(on_arrival="crash"), "on_arrival: must be one of"),
    (_variant(guidance="gps"), "guidance: must be one of"),
    (_variant(**{"on_fault.link_loss": "pray"}), "on_fault.link_loss: must be one of"),
    (_variant(colour="red"), "colour: unknown field (allowed here: name, world"),
    (
        _variant(**{"destinations.0.north_m": _DEL}),
        "destinations[0]: needs both north_m and east_m",
    ),
    (
        _variant(**{"destinations.0.lat_deg": 47.0, "destinations.0.lon_deg": 8.0}),
        "destinations[0]: give either lat_deg + lon_deg or north_m + east_m",
    ),
    (
        _variant(
            **{
                "departure.lat_deg": 95.0,
                "departure.north_m": _DEL,
                "departure.east_m": _DEL,
                "departure.lon_deg": 8.0,
            }
        ),
        "departure.lat_deg: ",
    ),
    (_variant(acceptance_radius_m=0), "acceptance_radius_m: "),
    (_variant(**{"cruise.altitude_m": "high"}), "cruise.altitude_m: "),
    ("name: [unclosed\n", "YAML syntax error at line"),
    ("- just\n- a list\n", "a mission must be a mapping"),
    ("", "the mission file is empty"),
]


@pytest.mark.parametrize(("data", "expected"), BAD)
def test_bad_missions_give_one_line_naming_file_and_field(tmp_path, data, expected):
    p = write(tmp_path, data)
    with pytest.raises(UsageError) as ei:
        load_mission(p)
    msg = str(ei.value)
    assert "\n" not in msg
    assert msg.startswith(str(p) + ": ")
    assert expected in msg, msg


def test_missing_file_and_unknown_suffix(tmp_path):
    with pytest.raises(UsageError, match="not found"):
        load_mission(tmp_path / "nope.yaml")
    p = tmp_path / "m.txt"
    p.write_text("x")
    with pytest.raises(UsageError, match="allowed: .yaml, .yml, .plan"):
        load_mission(p)


def test_cli_bad_mission_exit_2_no_traceback(tmp_path):
    p = write(tmp_path, _variant(**{"cruise.altitude_m": 1000}))
    r = subprocess.run(
        [sys.executable, "-m", "app.cli", "fly", "--mission", str(p)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, r.stderr
    assert "cruise.altitude_m" in lines[0] and str(p) in lines[0]


# ---------------------------------------------------------------- .plan import


def test_plan_roundtrip(tmp_path):
    p = tmp_path / "route.plan"
    write_plan(p, 47.0, 8.0, [(47.001, 8.002), (47.003, 8.004)], altitude_m=80.0, speed_m_s=4.0)
    m = load_mission(p)
    assert m.name == "route"
    assert m.world is None
    assert m.departure is not None and m.departure.lat_deg == 47.0
    assert [(d.lat_deg, d.lon_deg) for d in m.destinations] == [(47.001, 8.002), (47.003, 8.004)]
    assert m.cruise.altitude_m == 80.0 and m.cruise.speed_m_s == 4.0
    assert m.on_arrival == "land"


def test_plan_qgc_sample_with_rtl(tmp_path):
    doc = {
        "fileType": "Plan",
        "version": 1,
        "groundStation": "QGroundControl",
        "mission": {
            "version": 2,
            "firmwareType": 12,
            "vehicleType": 2,
            "hoverSpeed": 5,
            "plannedHomePosition": [47.3769, 8.5417, 400],
            "items": [
                {
                    "type": "SimpleItem",
                    "command": 22,
                    "frame": 3,
                    "params": [0, 0, 0, None, 47.3769, 8.5417, 60],
                    "autoContinue": True,
                },
                {
                    "type": "SimpleItem",
                    "command": 178,
                    "frame": 2,
                    "params": [1, 3, -1, 0, 0, 0, 0],
                },
                {
                    "type": "SimpleItem",
                    "command": 16,
                    "frame": 3,
                    "params": [0, 0, 0, None, 47.38, 8.55, 70],
                },
                {"type": "SimpleItem", "command": 20, "frame": 2, "params": [0, 0, 0, 0, 0, 0, 0]},
            ],
        },
    }
    p = tmp_path / "q.plan"
    p.write_text(json.dumps(doc))
    m = load_plan(p, extra={"policy": "reactive"})
    assert m.cruise.altitude_m == 60.0  # from the takeoff item
    assert m.on_arrival == "rtl"
    assert len(m.destinations) == 1 and m.destinations[0].lat_deg == 47.38
    assert m.policy == "reactive"


@pytest.mark.parametrize(
    ("doc", "expected"),
    [
        ("{not json", "JSON error at line 1"),
        ({"fileType": "Fence"}, 'fileType must be "Plan"'),
        ({"fileType": "Plan", "mission": {}}, "mission.items: required"),
        (
            {"fileType": "Plan", "mission": {"items": [{"type": "ComplexItem"}]}},
            "item type 'ComplexItem' not supported",
        ),
        (
            {"fileType": "Plan", "mission": {"items": [{"type": "SimpleItem", "command": 16}]}},
            "mission.items[0]: a SimpleItem needs",
        ),
        (
            {
                "fileType": "Plan",
                "mission": {
                    "items": [{"type": "SimpleItem", "command": 84, "frame": 3, "params": [0] * 7}]
                },
            },
            "unsupported command",
        ),
        (
            {
                "fileType": "Plan",
                "mission": {
                    "items": [{"type": "SimpleItem", "command": 22, "frame": 3, "params": [0] * 7}]
                },
            },
            "no waypoint with a position",
        ),
        (
            {
                "fileType": "Plan",
                "mission": {
                    "items": [
                        {
                            "type": "SimpleItem",
                            "command": 16,
                            "frame": 0,
                            "params": [0, 0, 0, 0, 47, 8, 500],
                        }
                    ]
                },
            },
            "AMSL altitude frame 0 not supported",
        ),
    ],
)
def test_bad_plans(tmp_path, doc, expected):
    p = tmp_path / "bad.plan"
    p.write_text(doc if isinstance(doc, str) else json.dumps(doc))
    with pytest.raises(UsageError) as ei:
        load_mission(p)
    assert expected in str(ei.value) and "\n" not in str(ei.value)


# ---------------------------------------------------------------- route checks and CLI


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "app.cli", "fly", *args], capture_output=True, text=True,
        timeout=60,
    )  # fmt: skip


def test_plan_needs_a_world_on_the_command_line(tmp_path):
    p = tmp_path / "route.plan"
    write_plan(p, 47.3769, 8.5417, [(47.378, 8.542)], altitude_m=90.0)
    r = _cli("--mission", str(p))
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "give --world TYPE --seed N or --geojson FILE" in r.stderr


@pytest.mark.parametrize(
    ("departure", "destination", "expected"),
    [
        ((-404.9, 149.4), (5000.0, 0.0), "destinations[0]: (4595, 149) m is outside the map"),
        ((-404.9, 149.4), (936.0, 159.8), None),  # a free 950 m route in this city
        ((-54.9, -0.8), (100.0, 0.0), "departure: (-55, -1) m is inside or within 1 m"),
        ((-404.9, 149.4), (1001.9, -28.4), "(597, 121) m is in a closed courtyard at 90 m"),
    ],
)
def test_route_checks_against_the_world(departure, destination, expected):
    import numpy as np

    from fdm.geojson import load_world
    from mission.fly import check_route
    from mission.geo import Route

    world = load_world("IV", np.random.default_rng(7))
    goal = (departure[0] + destination[0], departure[1] + destination[1])
    route = Route(departure, (goal,), world.origin_lat_deg, world.origin_lon_deg)
    if expected is None:
        check_route(world, route, 90.0, "m.yaml")
        return
    with pytest.raises(UsageError) as ei:
        check_route(world, route, 90.0, "m.yaml")
    assert expected in str(ei.value), str(ei.value)


@pytest.mark.parametrize(("data", "expected"), BAD)
def test_every_bad_mission_through_the_cli_exits_2_with_one_line(tmp_path, capsys, data, expected):
    from app.cli import main

    p = write(tmp_path, data)
    assert main(["fly", "--mission", str(p)]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert err.count("\n") == 1 and err.startswith("uav-companion: error: ")
    assert expected in err
