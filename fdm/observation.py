"""The observation the policy reads and the action it returns: one typed contract.

:func:`build_observation` and :func:`heading_command` are the two functions the
environment trains with and the companion flies with. :class:`ObservationContract` holds
every number they need -- and nothing else: the range-finder beams and their directions,
the range maximum, the distance normalisation, the maximum turn per step, the control
period and the cruise speed the policy was trained at, the observation's layout, and what
its goal entries point at. The trainer writes it into every policy file it saves
(``meta["observation"]`` of an exported ``.npz``, ``"observation"`` of a ``.pt``
checkpoint); ``policy.load_policy`` reads it back, and for files saved before it existed
derives it from their stored environment config with :func:`contract_from_env` (one code
path for both).

Observation layout (``3 + beams`` entries, float32, each in [0, 1])::

    [heading, range_0 .. range_{K-1}, distance, bearing (, revisits)]

heading = (yaw_est + pi) / 2pi; range_i = range_i / range_max (beam i at
``beam_angles_rad[i]`` from the nose, negative to the left); distance = distance to the
goal / distance_norm (clipped to 1); bearing = (bearing to the goal relative to the
heading + pi) / 2pi (0.5 = straight ahead). ``revisits`` (an experiment's path memory,
``EnvConfig.obs_revisit_radius_m``) is appended by the environment, never by the
companion. The action rho in [-1, 1] commands the heading wrap(yaw_est + rho * max_turn).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from fdm.geometry import wrap_pi
from uav_errors import UsageError

if TYPE_CHECKING:
    from fdm.config import EnvConfig

#: ``format`` of a serialised contract (:meth:`ObservationContract.to_dict`).
CONTRACT_FORMAT = "uav-companion/observation-contract"
CONTRACT_VERSION = 1
#: What the observation's distance and bearing may refer to (``EnvConfig.obs_goal``).
OBS_GOALS = ("destination", "carrot", "explore", "explore_prior")
#: The optional last entry of the observation (``EnvConfig.obs_revisit_radius_m > 0``).
REVISITS = "revisits"


class ObservationScales(Protocol):
    """The two normalisations :func:`build_observation` reads (an EnvConfig or a contract)."""

    @property
    def range_max_m(self) -> float:
        """Range-finder maximum, m: ranges are divided by it."""
        ...

    @property
    def distance_norm_m(self) -> float:
        """Distances to the goal are divided by it (then clipped to 1)."""
        ...


def heading_command(
    yaw_est_rad: np.ndarray | float, action: np.ndarray | float, max_turn_rad: float
) -> np.ndarray:
    """Heading setpoint for action rho: wrap(yaw_est + clip(rho, -1, 1) * max_turn)."""
    a = np.clip(np.nan_to_num(np.asarray(action, dtype=np.float64), nan=0.0), -1.0, 1.0)
    return np.asarray(wrap_pi(np.asarray(yaw_est_rad, dtype=np.float64) + a * max_turn_rad))


def build_observation(
    yaw_est_rad: np.ndarray,
    ranges_m: np.ndarray,
    north_m: np.ndarray,
    east_m: np.ndarray,
    goal_north_m: np.ndarray,
    goal_east_m: np.ndarray,
    cfg: ObservationScales,
) -> np.ndarray:
    """The paper's observation o = [theta, d0..d8, d9, varpi], normalised to [0, 1].

    Shapes: ``yaw_est_rad``, positions and goals (N,); ``ranges_m`` (N, K), K = 9 for the
    paper's beams. Returns (N, 3 + K) float32. Positions are the estimate; ranges are
    what the range finders read.
    """
    yaw = np.asarray(yaw_est_rad, dtype=np.float64)
    dn = np.asarray(goal_north_m, dtype=np.float64) - north_m
    de = np.asarray(goal_east_m, dtype=np.float64) - east_m
    dist = np.hypot(dn, de)
    bearing = wrap_pi(np.arctan2(de, dn) - yaw)
    ranges = np.asarray(ranges_m)
    k = ranges.shape[-1]
    obs = np.empty((yaw.shape[0], 3 + k), dtype=np.float32)
    obs[:, 0] = (wrap_pi(yaw) + math.pi) / (2.0 * math.pi)
    obs[:, 1 : 1 + k] = np.clip(ranges / cfg.range_max_m, 0.0, 1.0)
    obs[:, 1 + k] = np.clip(dist / cfg.distance_norm_m, 0.0, 1.0)
    obs[:, 2 + k] = (bearing + math.pi) / (2.0 * math.pi)
    return np.clip(obs, 0.0, 1.0)


def observation_layout(num_beams: int, revisits: bool = False) -> tuple[str, ...]:
    """Names of the observation's entries, in order (see the module doc)."""
    beams = tuple(f"range_{i}" for i in range(num_beams))
    return ("heading", *beams, "distance", "bearing") + ((REVISITS,) if revisits else ())


_POSITIVE = ("range_max_m", "distance_norm_m", "max_turn_rad", "control_period_s", "speed_m_s")


@dataclass(frozen=True)
class ObservationContract:
    """What a policy observes and how its action maps to a heading (SI units, radians).

    ``beam_angles_rad``: the range-finder beams' directions from the nose, in observation
    order (negative = left). ``range_max_m`` / ``distance_norm_m``: the normalisations of
    :func:`build_observation`. ``max_turn_rad``: the heading change of action 1.
    ``control_period_s`` / ``speed_m_s``: one decision per period, flying at that speed
    (the policy learned the step length they make). ``obs_goal``: what the distance and
    bearing entries point at (``destination``, or ``carrot`` for map-aided guidance).
    ``layout``: the entry names (:func:`observation_layout`).
    """

    beam_angles_rad: tuple[float, ...]
    range_max_m: float
    distance_norm_m: float
    max_turn_rad: float
    control_period_s: float
    speed_m_s: float
    obs_goal: str
    layout: tuple[str, ...]

    def __post_init__(self) -> None:
        """Reject a contract no observation could follow (ValueError naming the field)."""
        for name in _POSITIVE:
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a positive number, got {v!r}")
        if not self.beam_angles_rad or not all(math.isfinite(a) for a in self.beam_angles_rad):
            raise ValueError(f"beam_angles_rad must be finite angles, got {self.beam_angles_rad}")
        if self.max_turn_rad > math.pi:
            raise ValueError(f"max_turn_rad must be <= pi, got {self.max_turn_rad}")
        if self.obs_goal not in OBS_GOALS:
            raise ValueError(f"obs_goal must be one of {list(OBS_GOALS)}, got {self.obs_goal!r}")
        allowed = [observation_layout(self.num_beams, r) for r in (False, True)]
        if self.layout not in allowed:
            raise ValueError(
                f"layout {list(self.layout)} does not match {self.num_beams} beams "
                f"(expected {list(allowed[0])}, optionally + {REVISITS!r})"
            )

    @property
    def num_beams(self) -> int:
        """Number of range-finder entries."""
        return len(self.beam_angles_rad)

    @property
    def size(self) -> int:
        """Number of observation entries."""
        return len(self.layout)

    @property
    def beam_angles_deg(self) -> tuple[float, ...]:
        """The beam directions in degrees (for messages)."""
        return tuple(round(math.degrees(a), 6) for a in self.beam_angles_rad)

    @classmethod
    def from_env_config(cls, cfg: EnvConfig) -> ObservationContract:
        """The contract of a training environment's config."""
        return cls(
            beam_angles_rad=tuple(float(a) for a in cfg.range_finder_offsets_rad),
            range_max_m=float(cfg.range_max_m),
            distance_norm_m=float(cfg.distance_norm_m),
            max_turn_rad=float(cfg.max_turn_rad),
            control_period_s=float(cfg.control_period_s),
            speed_m_s=float(cfg.speed_m_s),
            obs_goal=str(cfg.obs_goal),
            layout=observation_layout(cfg.range_finder_beams, cfg.obs_revisit_radius_m > 0),
        )

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able values (what a policy file stores)."""
        return {
            "format": CONTRACT_FORMAT,
            "version": CONTRACT_VERSION,
            "beam_angles_rad": list(self.beam_angles_rad),
            "range_max_m": self.range_max_m,
            "distance_norm_m": self.distance_norm_m,
            "max_turn_rad": self.max_turn_rad,
            "control_period_s": self.control_period_s,
            "speed_m_s": self.speed_m_s,
            "obs_goal": self.obs_goal,
            "layout": list(self.layout),
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], source: str) -> ObservationContract:
        """Read :meth:`to_dict`'s output back; UsageError naming ``source`` and the field."""
        if not isinstance(data, Mapping) or data.get("format") != CONTRACT_FORMAT:
            raise UsageError(f"{source}: the observation contract is not a {CONTRACT_FORMAT}")
        if data.get("version") != CONTRACT_VERSION:
            raise UsageError(
                f"{source}: observation contract version {data.get('version')!r}, "
                f"expected {CONTRACT_VERSION}"
            )
        try:
            return cls(
                beam_angles_rad=tuple(float(a) for a in data["beam_angles_rad"]),
                range_max_m=float(data["range_max_m"]),
                distance_norm_m=float(data["distance_norm_m"]),
                max_turn_rad=float(data["max_turn_rad"]),
                control_period_s=float(data["control_period_s"]),
                speed_m_s=float(data["speed_m_s"]),
                obs_goal=str(data["obs_goal"]),
                layout=tuple(str(x) for x in data["layout"]),
            )
        except KeyError as exc:
            raise UsageError(f"{source}: the observation contract has no {exc.args[0]}") from None
        except (TypeError, ValueError) as exc:
            raise UsageError(f"{source}: observation contract: {exc}") from None

    def observe(
        self,
        yaw_est_rad: np.ndarray,
        ranges_m: np.ndarray,
        north_m: np.ndarray,
        east_m: np.ndarray,
        goal_north_m: np.ndarray,
        goal_east_m: np.ndarray,
    ) -> np.ndarray:
        """:func:`build_observation` with this contract's normalisations, (N, 3 + K)."""
        return build_observation(
            yaw_est_rad, ranges_m, north_m, east_m, goal_north_m, goal_east_m, self
        )

    def heading(self, yaw_est_rad: np.ndarray | float, action: np.ndarray | float) -> np.ndarray:
        """:func:`heading_command` with this contract's maximum turn."""
        return heading_command(yaw_est_rad, action, self.max_turn_rad)


def contract_from_env(env: Mapping[str, Any], source: str) -> ObservationContract:
    """The contract of a stored environment config (``preset`` + overrides, as trained).

    What a policy file saved before the contract existed carries (``meta["env"]``); the
    config is rebuilt with :func:`fdm.config.make_config` exactly as the trainer built it.
    Raises :class:`UsageError` naming ``source`` when that config cannot be rebuilt.
    """
    from fdm.config import make_config

    kw = {k: v for k, v in env.items() if k != "preset"}
    try:
        cfg = make_config(str(env.get("preset", "default")), **kw)
    except (UsageError, TypeError, ValueError) as exc:
        raise UsageError(f"{source}: its stored env config cannot be rebuilt ({exc})") from None
    return ObservationContract.from_env_config(cfg)
