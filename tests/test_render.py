"""Top-view rendering and the ``uav-companion world`` command line."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from app.cli import main
from fdm.cities import generate_city, sample_mission
from fdm.geojson import load_geojson
from fdm.render import (
    LOW_BUILDING_COLOR,
    OBSTACLE_COLOR,
    new_figure,
    plot_world,
    save_png,
)
from fdm.world import Building, World

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "missions" / "worlds" / "old_town.geojson"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _rgb(hex_color: str) -> np.ndarray:
    return np.array([int(hex_color[i : i + 2], 16) for i in (1, 3, 5)])


def _pixels(fig) -> np.ndarray:  # noqa: ANN001
    fig.canvas.draw()
    return np.asarray(fig.canvas.buffer_rgba())[:, :, :3].astype(int)


def _count(img: np.ndarray, hex_color: str, tol: int = 6) -> int:
    return int(np.sum(np.all(np.abs(img - _rgb(hex_color)) <= tol, axis=2)))


def _pixel_at(fig, ax, north_m: float, east_m: float) -> np.ndarray:  # noqa: ANN001
    img = _pixels(fig)
    x, y = ax.transData.transform((east_m, north_m))
    h = img.shape[0]
    return img[int(round(h - y)), int(round(x))]


def _courtyard_world() -> World:
    ext = np.array([[-100.0, -100.0], [-100.0, 100.0], [100.0, 100.0], [100.0, -100.0]])
    hole = np.array([[-60.0, -60.0], [60.0, -60.0], [60.0, 60.0], [-60.0, 60.0]])
    low = np.array([[150.0, 150.0], [150.0, 190.0], [190.0, 190.0], [190.0, 150.0]])
    return World(
        buildings=(
            Building(rings=(ext, hole), height_m=150.0),
            Building(rings=(low,), height_m=40.0),
        ),
        bounds_m=(-200.0, -200.0, 200.0, 200.0),
    )


def test_plot_world_colours_holes_and_overlays(tmp_path: Path) -> None:
    w = _courtyard_world()
    fig = plot_world(
        w,
        90.0,
        departure=(-150.0, -150.0),
        destination=(0.0, 0.0),
        trajectories=[np.array([[-150.0, -150.0], [-150.0, 0.0], [0.0, 0.0]])],
        labels=["flight"],
        outcome=["crash"],
    )
    ax = fig.axes[0]
    assert ax.get_xlabel() == "east [m]" and ax.get_ylabel() == "north [m]"
    assert ax.get_aspect() == 1.0
    # the ring is dark, the courtyard is a hole (white), the low building light
    assert np.all(np.abs(_pixel_at(fig, ax, 80.0, 0.0) - _rgb(OBSTACLE_COLOR)) <= 6)
    assert np.all(_pixel_at(fig, ax, 30.0, -30.0) >= 250)
    assert np.all(np.abs(_pixel_at(fig, ax, 170.0, 170.0) - _rgb(LOW_BUILDING_COLOR)) <= 6)
    legend = [t.get_text() for t in ax.get_legend().get_texts()]
    assert {"departure", "destination", "flight", "crash"} <= set(legend)
    assert "> 90 m (obstacle)" in legend
    # east on x, north on y: the trajectory's first leg runs along x at y = -150
    line = ax.get_lines()[0]
    assert np.allclose(line.get_xdata(), [-150.0, 0.0, 0.0])
    assert np.allclose(line.get_ydata(), [-150.0, -150.0, 0.0])
    out = save_png(fig, tmp_path / "w.png")
    data = out.read_bytes()
    assert data.startswith(PNG_MAGIC) and len(data) > 10_000
    assert [p.name for p in tmp_path.iterdir()] == ["w.png"]


def test_obstacles_depend_on_altitude_and_low_buildings_optional() -> None:
    w = generate_city("IV", np.random.default_rng(3))
    dark_hi = _count(_pixels(plot_world(w, 150.0)), OBSTACLE_COLOR)
    dark_lo = _count(_pixels(plot_world(w, 50.0)), OBSTACLE_COLOR)
    assert dark_lo > 1.5 * dark_hi > 0
    shown = _count(_pixels(plot_world(w, 90.0)), LOW_BUILDING_COLOR)
    hidden = _count(_pixels(plot_world(w, 90.0, show_low_buildings=False)), LOW_BUILDING_COLOR)
    assert shown > 4 * hidden  # hidden: only anti-aliased edges of dark walls remain


def test_draw_into_given_axes_and_several_missions() -> None:
    fig, axes = new_figure(1, 2, panel_in=4.0)
    w = generate_city("II", np.random.default_rng(0))
    rng = np.random.default_rng(1)
    pairs = [
        sample_mission(w, rng, altitude_m=90, min_distance_m=200, max_distance_m=500)
        for _ in range(3)
    ]
    dep = np.array([p[0] for p in pairs])
    dst = np.array([p[1] for p in pairs])
    got = plot_world(
        w, 90.0, ax=axes[0, 1], departure=dep, destination=dst, title="II", outcome="3 missions"
    )
    assert got is fig
    assert axes[0, 1].get_title() == "II [3 missions]"
    assert not axes[0, 0].has_data()
    marker_lines = [ln for ln in axes[0, 1].get_lines() if len(ln.get_xdata()) == 3]
    assert len(marker_lines) == 2  # departures and destinations as two point sets


def test_bad_trajectory_raises() -> None:
    w = _courtyard_world()
    with pytest.raises(ValueError, match="trajectory 0"):
        plot_world(w, 90.0, trajectories=[np.array([[0.0, np.nan]])])


# ------------------------------------------------------------------------------ CLI


def test_cli_world_show_writes_png(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "city.png"
    rc = main(
        [
            "world",
            "show",
            "--type",
            "IV",
            "--seed",
            "3",
            "--altitude",
            "90",
            "-o",
            str(out),
            "--mission-seed",
            "1",
        ]
    )
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    assert out.read_bytes().startswith(PNG_MAGIC) and out.stat().st_size > 20_000
    lines = captured.out.strip().splitlines()
    assert "kind IV, seed 3, area 1.690 km2" in lines[0] and "obstacles at 90 m" in lines[0]
    assert lines[1].startswith("mission: departure")
    assert lines[-1] == f"wrote {out}"


def test_cli_world_show_geojson_with_points_and_trajectory(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    track = tmp_path / "flight.csv"
    track.write_text("time_s,north_m,east_m\n0,-150,-200\n1,0,-200\n2,150,150\n")
    out = tmp_path / "town.png"
    rc = main(
        [
            "world",
            "show",
            "--geojson",
            str(EXAMPLE),
            "--altitude",
            "50",
            "--departure=-150,-200",
            "--destination",
            "150,150",
            "--trajectory",
            str(track),
            "-o",
            str(out),
        ]
    )
    captured = capsys.readouterr()
    assert rc == 0
    assert out.stat().st_size > 10_000
    assert "kind geojson" in captured.out and "6 obstacles at 50 m" in captured.out
    # the height-less feature is reported as one warning line, not a traceback
    assert captured.err.count("\n") == 1 and "warning:" in captured.err and "Kiosk" in captured.err


def test_cli_world_export_and_info(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "city.geojson"
    assert main(["world", "export", "--type", "III", "--seed", "5", "-o", str(out)]) == 0
    loaded = load_geojson(out)
    assert loaded.same_as(generate_city("III", np.random.default_rng(5)), tol_m=1e-6)
    assert loaded.seed == 5 and loaded.kind == "III"
    assert json.loads(out.read_text())["uav_companion"]["seed"] == 5
    capsys.readouterr()
    assert main(["world", "info", "--geojson", str(out), "--altitude", "120"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    n_obs = len(loaded.obstacles_at(120.0))
    assert len(lines) == 1 and f"{n_obs} obstacles at 120 m" in lines[0]
    assert f"{len(loaded.buildings)} buildings" in lines[0]


def _malformed(tmp_path: Path) -> Path:
    p = tmp_path / "bad.geojson"
    p.write_text(
        json.dumps(
            {"type": "FeatureCollection", "features": [{"type": "Feature", "geometry": None}]}
        )
    )
    return p


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["world", "show", "--type", "V"], "unknown city type 'V'"),
        (["world", "info", "--geojson", "/no/such/world.geojson"], "no such file"),
        (["world", "info", "--geojson", "{malformed}"], "feature 0 has no geometry"),
        (["world", "show", "--type", "I", "--departure", "12;5"], "--departure: expected N,E"),
        (["world", "show", "--type", "I", "--destination", "1,2,3"], "--destination: expected N,E"),
        (["world", "info", "--type", "I", "--geojson", "x.geojson"], "exactly one of --type"),
        (["world", "info"], "exactly one of --type"),
        (["world", "info", "--type", "II", "--altitude", "-5"], "--altitude"),
        (["world", "show", "--type", "II", "--trajectory", "{badcsv}"], "columns north_m,east_m"),
        (["world", "show", "--type", "II", "-o", "/no/such/dir/x.png"], "does not exist"),
        (["world", "export", "--type", "I", "--scale", "0", "-o", "{tmp}/w.geojson"], "--scale"),
        (["world"], "give an action"),
    ],
)
def test_cli_bad_input_exits_2_with_one_line(
    argv: list[str], message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad_csv = tmp_path / "t.csv"
    bad_csv.write_text("x,y\n1,2\n")
    subst = {"{malformed}": str(_malformed(tmp_path)), "{badcsv}": str(bad_csv)}
    argv = [subst.get(a, a).replace("{tmp}", str(tmp_path)) for a in argv]
    if "show" in argv and "-o" not in argv:
        argv += ["-o", str(tmp_path / "out.png")]
    rc = main(argv)
    captured = capsys.readouterr()
    assert rc == 2
    assert captured.err.startswith("uav-companion: error: ")
    assert captured.err.count("\n") == 1
    assert message in captured.err
    assert "Traceback" not in captured.err + captured.out
    assert not (tmp_path / "out.png").exists()
