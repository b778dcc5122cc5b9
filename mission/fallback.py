"""A hand-written reactive policy behind the policy-runner interface (development only).

It steers toward the destination and away from close obstacles seen by the nine beams,
reading only the observation the learned policy reads (see :mod:`fdm.env`): ``obs[1:10]``
are beam ranges / range_max for beams at -90 + 22.5 i degrees, ``obs[11]`` the bearing to
the destination relative to the heading, (bearing + pi) / 2pi. It has no memory, so it is
easily trapped by courtyards and dead ends: it exists to exercise the companion when no
trained policy is at hand (``policy: reactive`` in a mission), never as the shipped one.
"""

from __future__ import annotations

import math

import numpy as np

_BEAM_OFFSETS_RAD = np.radians(np.arange(-90.0, 90.1, 22.5))


class ReactivePolicy:
    """Goal seeking plus obstacle repulsion on the paper's observation.

    ``max_turn_rad`` converts the desired heading change into an action in [-1, 1];
    ``safe_range`` (normalised, 0..1) is where a beam starts to repel.
    """

    def __init__(self, max_turn_rad: float = math.radians(45.0), safe_range: float = 0.35) -> None:
        self.max_turn_rad = float(max_turn_rad)
        self.safe_range = float(safe_range)

    def reset(self) -> None:
        """Nothing to forget: the policy is memoryless."""

    def act(self, obs: np.ndarray) -> float:
        """Action in [-1, 1] for one (12,) observation."""
        obs = np.asarray(obs, dtype=np.float64).reshape(-1)
        ranges = obs[1:10]
        bearing = obs[11] * 2.0 * math.pi - math.pi
        # Score candidate beams: clear, and close to the goal direction.
        clear = np.clip(ranges / self.safe_range, 0.0, 1.0)
        goal_term = np.cos(_BEAM_OFFSETS_RAD - bearing)
        score = 2.0 * clear + goal_term - 3.0 * (ranges < 0.12)
        if ranges.min() >= self.safe_range and abs(bearing) < math.pi / 2 + 0.01:
            turn = bearing  # nothing close: head for the goal
        elif ranges.max() < 0.12:
            turn = math.pi  # boxed in: turn around
        else:
            turn = float(_BEAM_OFFSETS_RAD[int(np.argmax(score))])
        return float(np.clip(turn / self.max_turn_rad, -1.0, 1.0))


class DirectPolicy:
    """Turns straight toward the destination and ignores obstacles (tests and baselines).

    The behaviour of a plain waypoint mission; in a city it usually ends in a wall, which
    is what the crash-handling tests need. Name ``direct`` in a mission.
    """

    def __init__(self, max_turn_rad: float = math.radians(45.0)) -> None:
        self.max_turn_rad = float(max_turn_rad)

    def reset(self) -> None:
        """Nothing to forget."""

    def act(self, obs: np.ndarray) -> float:
        """Action in [-1, 1]: the bearing to the destination, clipped to one step's turn."""
        bearing = float(np.asarray(obs).reshape(-1)[11]) * 2.0 * math.pi - math.pi
        return float(np.clip(bearing / self.max_turn_rad, -1.0, 1.0))
