"""Top-view figures of a world (paper Fig. 5/6 style) with mission and flight overlays.

East is on x and north on y (north up), axes in metres, equal aspect. Buildings taller
than the flight altitude (the obstacles) are dark, lower ones light; courtyards are drawn
as holes. Departures are solid circles, destinations stars, trajectories lines.

matplotlib is imported inside the functions, and figures are created with the Agg canvas
directly (no pyplot, no global backend switch), so ``import fdm`` stays light and
rendering works headless. The same functions draw single-world previews, flight plots
and evaluation panels: pass ``ax`` to draw into a figure from :func:`new_figure`.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from fdm.atomic import atomic_write
from fdm.world import World

if TYPE_CHECKING:  # pragma: no cover
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

#: Colours (obstacle, low building, map border, departure, destination).
OBSTACLE_COLOR = "#2b2b2b"
LOW_BUILDING_COLOR = "#d4d4d4"
BORDER_COLOR = "#7a7a7a"
DEPARTURE_COLOR = "#1f77b4"
DESTINATION_COLOR = "#d62728"

#: End-of-flight markers for per-trajectory outcomes: (marker, colour).
OUTCOME_STYLE: dict[str, tuple[str, str]] = {
    "success": ("o", "#2ca02c"),
    "crash": ("X", "#d62728"),
    "stray": ("^", "#ff7f0e"),
    "timeout": ("s", "#9467bd"),
}


def new_figure(
    nrows: int = 1,
    ncols: int = 1,
    *,
    panel_in: float = 6.0,
    extra_width_in: float = 0.0,
    dpi: int = 120,
) -> tuple[Figure, np.ndarray]:
    """A figure with an Agg canvas and a (nrows, ncols) array of axes.

    Each panel is ``panel_in`` inches square; ``extra_width_in`` leaves room on the right
    (e.g. for a legend placed outside the axes).
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    size = (panel_in * ncols + extra_width_in, panel_in * nrows)
    fig = Figure(figsize=size, dpi=dpi, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, ncols, squeeze=False)
    return fig, axes


def _compound_path(buildings: Sequence[Any]) -> Any:
    """One matplotlib Path holding every ring (x = east, y = north), holes reversed."""
    from matplotlib.path import Path as MplPath

    from fdm.cities import orient_rings

    verts: list[np.ndarray] = []
    codes: list[np.ndarray] = []
    for b in buildings:
        for ring in orient_rings(b.rings):  # exterior CCW, holes CW: holes stay empty
            xy = ring[:, ::-1]
            verts.append(np.vstack([xy, xy[:1]]))
            c = np.full(len(xy) + 1, MplPath.LINETO, dtype=np.uint8)
            c[0] = MplPath.MOVETO
            c[-1] = MplPath.CLOSEPOLY
            codes.append(c)
    if not verts:
        return None
    return MplPath(np.vstack(verts), np.concatenate(codes))


def _point(p: Any, what: str) -> np.ndarray:
    arr = np.asarray(p, dtype=np.float64).reshape(-1, 2)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{what} must be finite (north_m, east_m) points")
    return arr


def plot_world(
    world: World,
    altitude_m: float,
    *,
    ax: Axes | None = None,
    departure: Any = None,
    destination: Any = None,
    trajectories: Sequence[Any] = (),
    labels: Sequence[str] = (),
    title: str | None = None,
    outcome: str | Sequence[str] | None = None,
    show_low_buildings: bool = True,
    legend: bool = True,
    scale_bar: bool = True,
) -> Figure:
    """Draw the top view of ``world`` at ``altitude_m`` and return the Figure.

    Parameters
    ----------
    world, altitude_m:
        The city; buildings taller than ``altitude_m`` are drawn dark as obstacles.
    ax:
        Axes to draw into (e.g. a panel from :func:`new_figure`); a new figure if None.
    departure, destination:
        (north_m, east_m) of one point, or (k, 2) for several missions.
    trajectories:
        Sequence of (k, 2) north/east arrays, drawn as lines.
    labels:
        Legend label per trajectory (optional, may be shorter than ``trajectories``).
    title:
        Axes title; defaults to a summary of the world and altitude.
    outcome:
        One string for the whole plot (appended to the title), or one per trajectory
        (``success``/``crash``/``stray``/``timeout``, or any text) marking its end point.
    show_low_buildings, legend, scale_bar:
        Draw the buildings lower than the altitude, the legend, the scale bar.

    """
    if ax is None:
        fig, axes = new_figure(extra_width_in=2.0 if legend else 0.0)
        ax = axes[0, 0]
    else:
        fig = ax.figure  # type: ignore[assignment]

    handles, n_obstacles = _draw_buildings(ax, world, altitude_m, show_low_buildings)
    per_traj = None if outcome is None or isinstance(outcome, str) else list(outcome)
    handles += _draw_trajectories(ax, trajectories, labels, per_traj)
    handles += _draw_endpoints(ax, departure, destination)
    if title is None:
        title = (
            (world.name or f"type {world.kind} city")
            + (f", seed {world.seed}" if world.seed is not None else "")
            + f", at {altitude_m:g} m: {n_obstacles}/{len(world.buildings)} obstacles"
        )
    if isinstance(outcome, str):
        title = f"{title} [{outcome}]"
    _frame_axes(ax, world.bounds_m, title)
    if legend and handles:
        ax.legend(
            handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False
        )
    if scale_bar:
        n0, e0, n1, e1 = world.bounds_m
        _add_scale_bar(ax, e1 - e0)
    return fig  # type: ignore[return-value]


def _draw_buildings(
    ax: Axes, world: World, altitude_m: float, show_low_buildings: bool
) -> tuple[list[Any], int]:
    """Draw the map area, the low buildings and the obstacles.

    Returns their legend handles and the number of obstacles.
    """
    from matplotlib.patches import Patch, PathPatch, Rectangle

    n0, e0, n1, e1 = world.bounds_m
    obstacles = [b for b in world.buildings if b.height_m > altitude_m]
    low = [b for b in world.buildings if b.height_m <= altitude_m]
    handles: list[Any] = []
    ax.add_patch(
        Rectangle((e0, n0), e1 - e0, n1 - n0, facecolor="white", edgecolor=BORDER_COLOR, lw=1.0)
    )
    if show_low_buildings and low:
        ax.add_patch(
            PathPatch(
                _compound_path(low), facecolor=LOW_BUILDING_COLOR, edgecolor="#b0b0b0", lw=0.3
            )
        )
        handles.append(Patch(facecolor=LOW_BUILDING_COLOR, label=f"≤ {altitude_m:g} m"))
    if obstacles:
        ax.add_patch(
            PathPatch(_compound_path(obstacles), facecolor=OBSTACLE_COLOR, edgecolor="none")
        )
        handles.append(Patch(facecolor=OBSTACLE_COLOR, label=f"> {altitude_m:g} m (obstacle)"))
    return handles, len(obstacles)


def _draw_trajectories(
    ax: Axes, trajectories: Sequence[Any], labels: Sequence[str], per_traj: list[str] | None
) -> list[Any]:
    """The flown lines, each ending in its outcome's marker; their legend handles."""
    from matplotlib.lines import Line2D

    handles: list[Any] = []
    color_cycle = ["#1f77b4", "#e377c2", "#17becf", "#bcbd22", "#8c564b", "#ff7f0e"]
    for k, traj in enumerate(trajectories):
        xy = _point(traj, f"trajectory {k}")
        label = labels[k] if k < len(labels) else None
        (line,) = ax.plot(
            xy[:, 1], xy[:, 0], lw=1.6, color=color_cycle[k % len(color_cycle)], label=label
        )
        if label:
            handles.append(line)
        if per_traj is not None and k < len(per_traj) and len(xy):
            marker, color = OUTCOME_STYLE.get(per_traj[k], ("D", "#555555"))
            ax.plot(xy[-1, 1], xy[-1, 0], marker=marker, color=color, ms=8, mec="black", mew=0.6)
    if per_traj is not None:
        for name in dict.fromkeys(per_traj):
            marker, color = OUTCOME_STYLE.get(name, ("D", "#555555"))
            handles.append(
                Line2D([], [], ls="none", marker=marker, color=color, mec="black", label=name)
            )
    return handles


def _draw_endpoints(ax: Axes, departure: Any, destination: Any) -> list[Any]:
    """Departure circles and destination stars; their legend handles."""
    from matplotlib.lines import Line2D

    handles: list[Any] = []
    if departure is not None:
        p = _point(departure, "departure")
        ax.plot(p[:, 1], p[:, 0], "o", ms=10, color=DEPARTURE_COLOR, mec="black", zorder=5)
        handles.append(
            Line2D([], [], ls="none", marker="o", ms=9, color=DEPARTURE_COLOR, label="departure")
        )
    if destination is not None:
        p = _point(destination, "destination")
        ax.plot(p[:, 1], p[:, 0], "*", ms=16, color=DESTINATION_COLOR, mec="black", zorder=5)
        handles.append(
            Line2D(
                [], [], ls="none", marker="*", ms=12, color=DESTINATION_COLOR, label="destination"
            )
        )
    return handles


def _frame_axes(ax: Axes, bounds_m: tuple[float, float, float, float], title: str) -> None:
    """Limits with a 2 % margin, equal aspect, axis labels and the title."""
    n0, e0, n1, e1 = bounds_m
    pad = 0.02 * max(n1 - n0, e1 - e0)
    ax.set_xlim(e0 - pad, e1 + pad)
    ax.set_ylim(n0 - pad, n1 + pad)
    ax.set_aspect("equal")
    ax.set_xlabel("east [m]")
    ax.set_ylabel("north [m]")
    ax.set_title(title, fontsize=10)


def _add_scale_bar(ax: Axes, width_m: float) -> None:
    """A round-length scale bar in the lower left corner."""
    from mpl_toolkits.axes_grid1.anchored_artists import AnchoredSizeBar

    target = width_m / 5.0
    exp = 10 ** np.floor(np.log10(target))
    length = max(m * exp for m in (1, 2, 5) if m * exp <= target)
    text = f"{length / 1000:g} km" if length >= 1000 else f"{length:g} m"
    bar = AnchoredSizeBar(
        ax.transData, length, text, "lower left", pad=0.4, frameon=True, size_vertical=width_m / 300
    )
    ax.add_artist(bar)


def save_png(fig: Figure, path: str | os.PathLike[str], *, dpi: int | None = None) -> Path:
    """Write ``fig`` as a PNG atomically (:func:`fdm.atomic.atomic_write`)."""
    return atomic_write(path, lambda fh: fig.savefig(fh, format="png", dpi=dpi))


#: Colours of the onboard map's cells (seen free, occupied) and the planned path.
MAP_FREE_RGBA = (0.55, 0.80, 0.55, 0.35)
MAP_OCCUPIED_RGBA = (0.90, 0.35, 0.10, 0.85)
MAP_PATH_COLOR = "#7b2cbf"


def plot_onboard_map(
    ax: Axes,
    cells: np.ndarray,
    north0_m: float,
    east0_m: float,
    cell_m: float,
    path_ne_m: Any = None,
) -> list[Any]:
    """Draw an onboard map's cell states under the other artists of ``ax``.

    ``cells`` (nx, ny) int8 as :meth:`fdm.mapping.OnboardMap.window` returns them (-1
    unknown, 0 seen free, 1 occupied), cell (0, 0) at (north0_m, east0_m); unknown cells
    stay transparent. ``path_ne_m`` (k, 2): the last planned path, drawn dashed.
    Returns legend handles.
    """
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    rgba = np.zeros(cells.shape + (4,))
    rgba[cells == 0] = MAP_FREE_RGBA
    rgba[cells == 1] = MAP_OCCUPIED_RGBA
    nx, ny = cells.shape
    ax.imshow(
        rgba,
        origin="lower",
        extent=(east0_m, east0_m + ny * cell_m, north0_m, north0_m + nx * cell_m),
        interpolation="nearest",
        zorder=1.5,
    )
    handles: list[Any] = [
        Patch(facecolor=MAP_FREE_RGBA, label="map: seen free"),
        Patch(facecolor=MAP_OCCUPIED_RGBA, label="map: wall"),
    ]
    if path_ne_m is not None and len(path_ne_m):
        p = np.asarray(path_ne_m, dtype=float)
        ax.plot(p[:, 1], p[:, 0], ls="--", lw=1.2, color=MAP_PATH_COLOR, zorder=4)
        handles.append(Line2D([], [], ls="--", color=MAP_PATH_COLOR, label="last planned path"))
    return handles
