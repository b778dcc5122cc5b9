"""A flight's record on disk, written so that it survives however the run ends.

- ``trajectory.csv`` is streamed as the flight goes (:class:`TrajectoryStream`: one line
  per record, flushed at once), and rewritten atomically in time order at the end;
- ``summary.json`` is written atomically when the run starts, at every flight event
  (take-off, each leg, ...) while it flies (:class:`SummaryCheckpoints`, on a thread of its
  own so the decision loop never waits for the disk), and on every exit path. A summary
  written before the end says ``"partial": true`` and why (``partial_reason``);
- after a SIGKILL the streamed CSV and the last checkpoint remain;
- :func:`previous_partial_run` finds the interrupted run a restart continues, so the
  restart's summary can name it (``interrupted_run``).

``flight.png`` and ``onboard_map.npz`` are written by :func:`write_outputs` at the end
(also after SIGTERM / Ctrl-C: the companion catches them and ends through it).
"""

from __future__ import annotations

import csv
import io
import json
import math
import threading
from pathlib import Path
from typing import IO, Any

import numpy as np

from fdm.atomic import atomic_write, atomic_write_text
from mission.driver import FlightResult, summarize_latency
from mission.geo import Route
from mission.schema import Mission

#: Columns of trajectory.csv (one row per record of :meth:`mission.driver.Flight._record`).
TRAJECTORY_FIELDS = (
    "time_s", "phase", "north_m", "east_m", "altitude_m", "yaw_deg", "mode", "leg",
    "distance_to_goal_m", "nearest_obstacle_m", "action", "yaw_cmd_deg",
)  # fmt: skip


class TrajectoryStream:
    """``trajectory.csv`` written row by row as the flight goes (flushed each row).

    A flush is one ``write`` into the page cache (no ``fsync``): it survives the
    process being killed, which is what it is for, at a few microseconds per row.
    """

    def __init__(self, path: Path) -> None:
        """Remember the path; :meth:`open` creates the file."""
        self.path = Path(path)
        self.rows = 0
        self._fh: IO[str] | None = None
        self._writer: Any = None

    def open(self) -> TrajectoryStream:
        """Create the file with its header line."""
        self._fh = self.path.open("w", encoding="utf-8", newline="")
        self._writer = csv.DictWriter(self._fh, fieldnames=TRAJECTORY_FIELDS)
        self._writer.writeheader()
        self._fh.flush()
        return self

    def write(self, row: dict[str, Any]) -> None:
        """Append one row and flush it (ignored once closed)."""
        if self._fh is None or self._fh.closed:
            return
        self._writer.writerow(row)
        self._fh.flush()
        self.rows += 1

    def close(self) -> None:
        """Close the file (idempotent)."""
        if self._fh is not None and not self._fh.closed:
            self._fh.close()


class SummaryCheckpoints:
    """Writes the latest partial ``summary.json`` on a background thread.

    :meth:`submit` hands over a summary dict and returns at once; the thread writes the
    newest one atomically (older ones not yet written are skipped). :meth:`close` writes
    what is pending and stops the thread.
    """

    def __init__(self, path: Path) -> None:
        """Start the writer thread for ``path``."""
        self.path = Path(path)
        self.written = 0
        self._pending: dict[str, Any] | None = None
        self._cond = threading.Condition()
        self._closed = False
        self._thread = threading.Thread(target=self._run, name="summary-checkpoints", daemon=True)
        self._thread.start()

    def submit(self, summary: dict[str, Any]) -> None:
        """Queue ``summary`` to be written (replaces one not yet written)."""
        with self._cond:
            if self._closed:
                return
            self._pending = summary
            self._cond.notify()

    def close(self) -> None:
        """Write the pending summary, then stop the thread (idempotent)."""
        with self._cond:
            self._closed = True
            self._cond.notify()
        self._thread.join(timeout=10.0)

    def _run(self) -> None:
        while True:
            with self._cond:
                while self._pending is None and not self._closed:
                    self._cond.wait()
                summary, self._pending = self._pending, None
                done = self._closed
            if summary is not None:
                write_summary(self.path, summary)
                self.written += 1
            if done:
                return


def write_summary(path: Path, summary: dict[str, Any]) -> None:
    """``summary.json`` (strict JSON: NaN and inf become null), atomically."""
    atomic_write_text(path, json.dumps(_finite(summary), indent=2, default=_json_default))


def write_csv(path: Path, rows: list[dict[str, Any]]) -> None:
    """All of ``rows`` as trajectory.csv in time order, atomically."""
    text = io.StringIO(newline="")
    w = csv.DictWriter(text, fieldnames=TRAJECTORY_FIELDS)
    w.writeheader()
    for r in sorted(rows, key=_time_key):
        w.writerow(r)
    atomic_write_text(path, text.getvalue())


def previous_partial_run(out: Path, mission_name: str) -> Path | None:
    """The folder of the previous run of ``mission_name`` next to (or in) ``out``, if partial.

    The previous run is the newest ``summary.json`` of that mission among ``out`` and its
    sibling folders; it is returned only when it says ``"partial": true`` (the run was
    killed or interrupted: the vehicle may still fly the mission a restart resumes).
    """
    out = Path(out)
    candidates = [out, *(p for p in _sibling_dirs(out) if p != out)]
    found: list[tuple[float, Path, dict[str, Any]]] = []
    for folder in candidates:
        path = folder / "summary.json"
        try:
            mtime = path.stat().st_mtime
            summary = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            continue
        if isinstance(summary, dict) and summary.get("mission") == mission_name:
            found.append((mtime, folder, summary))
    if not found:
        return None
    _, folder, summary = max(found, key=lambda f: f[0])
    return folder if summary.get("partial") is True else None


def set_aside(out: Path) -> Path:
    """Move an interrupted run's summary and CSV in ``out`` to ``out/interrupted/``.

    Used when a restart writes into the same folder as the run it continues; returns the
    folder the files went to.
    """
    dest = Path(out) / "interrupted"
    dest.mkdir(exist_ok=True)
    for name in ("summary.json", "trajectory.csv"):
        if (Path(out) / name).is_file():
            (Path(out) / name).replace(dest / name)
    return dest


def build_summary(
    mission: Mission,
    world: Any,
    route: Route,
    result: FlightResult,
    extra: dict[str, Any],
    *,
    partial_reason: str = "",
    clearance: bool = True,
) -> dict[str, Any]:
    """The summary dict of a flight (or of the flight so far, with ``partial_reason``).

    ``clearance`` computes ``min_clearance_m`` against the world (a few ms per hundred
    points; in-flight checkpoints skip it).
    """
    nav = _track(result.trajectory, ("navigating",))
    dist = float(np.sum(np.hypot(*np.diff(nav, axis=0).T))) if len(nav) > 1 else 0.0
    summary: dict[str, Any] = {
        "mission": mission.name,
        "source": mission.source,
        "outcome": result.outcome,
        "success": result.outcome == "success",
        "message": result.message,
        "partial": bool(partial_reason),
        "partial_reason": partial_reason or None,
        "destinations": len(route.goals_m),
        "destinations_reached": result.legs_reached,
        "distance_flown_m": round(dist, 1),
        "straight_route_m": round(route.length_m, 1),
        "navigation_time_s": result.nav_time_s,
        "flight_time_s": result.flight_time_s,
        "min_clearance_m": _min_clearance(world, mission.cruise.altitude_m, nav)
        if clearance
        else None,
        "min_range_finder_m": result.min_range_m if math.isfinite(result.min_range_m) else None,
        "landed": result.landed,
        "resumed": result.resumed,
        "final_mode": result.final_mode,
        "decision_latency": summarize_latency(result.latencies_s),
        "decision_compute": summarize_latency(result.compute_s),
        "telemetry_to_event_loop": summarize_latency(result.hop_s),
        "events": list(result.events),
    }
    summary.update(extra)
    return summary


def write_outputs(
    out: Path,
    mission: Mission,
    world: Any,
    route: Route,
    result: FlightResult,
    extra: dict[str, Any],
    guide: Any = None,
    *,
    partial_reason: str = "",
) -> dict[str, Any]:
    """trajectory.csv, flight.png, summary.json (and onboard_map.npz); returns the summary.

    ``guide`` (an ``ExploreGuide``, for ``map`` / ``explore`` guidance): its onboard map is
    saved (a later flight can start from it: ``--prior-map``) and drawn under the flight.
    ``partial_reason`` (the run was interrupted) marks the summary partial.
    """
    write_csv(out / "trajectory.csv", result.trajectory)
    if guide is not None:
        guide.map.save(out / "onboard_map.npz")
    summary = build_summary(
        mission, world, route, result, extra, partial_reason=partial_reason
    )
    try:
        _plot(out / "flight.png", mission, world, route, result, guide)
    except Exception as exc:  # noqa: BLE001 - a plot failure must not hide the flight
        summary["plot_error"] = f"{exc.__class__.__name__}: {exc}"
    summary["files"] = sorted({p.name for p in out.iterdir() if p.is_file()} | {"summary.json"})
    write_summary(out / "summary.json", summary)
    return summary


def _plot(
    path: Path, mission: Mission, world: Any, route: Route, result: FlightResult, guide: Any
) -> None:
    """flight.png: the world, the route and the flown track (and the onboard map)."""
    from fdm.render import plot_world

    full = _track(result.trajectory)
    nav = _track(result.trajectory, ("navigating",))
    dist = float(np.sum(np.hypot(*np.diff(nav, axis=0).T))) if len(nav) > 1 else 0.0
    fig = plot_world(
        world,
        mission.cruise.altitude_m,
        departure=route.departure_m,
        destination=np.asarray(route.goals_m),
        trajectories=[full] if len(full) else [],
        labels=[mission.name],
        outcome=[result.outcome] if len(full) else None,
        title=f"{mission.name}: {result.outcome}, {dist:.0f} m flown",
    )
    try:
        if guide is not None:
            from fdm.render import plot_onboard_map

            plot_onboard_map(fig.axes[0], **guide.snapshot(world.bounds_m))
        atomic_write(path, lambda fh: fig.savefig(fh, format="png", dpi=110, bbox_inches="tight"))
    finally:
        import matplotlib.pyplot as plt

        plt.close(fig)


def _sibling_dirs(out: Path) -> list[Path]:
    parent = out.parent if str(out.parent) else Path(".")
    try:
        return [p for p in parent.iterdir() if p.is_dir()]
    except OSError:
        return []


def _time_key(r: dict[str, Any]) -> float:
    t = r.get("time_s", math.nan)
    return float(t) if isinstance(t, int | float) and math.isfinite(t) else 0.0


def _track(rows: list[dict[str, Any]], phases: tuple[str, ...] | None = None) -> np.ndarray:
    pts = [
        (r["north_m"], r["east_m"])
        for r in sorted(rows, key=_time_key)
        if math.isfinite(r["north_m"]) and (phases is None or r["phase"] in phases)
    ]
    return np.asarray(pts, dtype=float).reshape(-1, 2)


def _min_clearance(world: Any, altitude_m: float, track: np.ndarray) -> float:
    from fdm.cities import clearance_at

    if not len(track):
        return math.nan
    return float(min(clearance_at(world, altitude_m, float(n), float(e)) for n, e in track))


def _finite(x: Any) -> Any:
    """NaN/inf -> None, recursively (strict JSON)."""
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_finite(v) for v in x]
    if isinstance(x, float | np.floating):
        return float(x) if math.isfinite(float(x)) else None
    return x


def _json_default(x: Any) -> Any:
    if isinstance(x, float | np.floating):
        return None if not math.isfinite(float(x)) else float(x)
    if isinstance(x, np.integer):
        return int(x)
    return str(x)
