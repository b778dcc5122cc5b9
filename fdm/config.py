"""Environment configuration: one frozen dataclass, two documented presets.

``paper`` is the paper's setting as closely as it can be read (Sec. IV, VI-A): 2 m per
step, steering up to ±pi per step (a = rho in [-pi, pi]), ideal sensors, reward
constants of Sec. VI-A with the transition reward on metres. The paper gives the episode
length as "25", which cannot reach a destination hundreds of metres away at 2 m per
step; we read it as a typo and use 1,000 steps (2 km of flight).

``default`` is the physical setting the rest of the project flies: a multirotor at 90 m
and 5 m/s (a delivery quadrotor's economical cruise; the JSBSim F450 holds it with
margin), a 1.0 s control period (the companion's decision rate; within PX4's >= 2 Hz
setpoint rule since MAVSDK re-sends the setpoint at 20 Hz), at most 45 deg of heading
change per step, the kinematic model aligned to the JSBSim vehicle (heading lag and
yaw-rate limit fitted by ``bench/bench_jsbsim.py``, so a policy trained on the fast
kinematic model flies the JSBSim vehicle the same way), noisy GPS
(sigma 1.5 m at 5 Hz), compass and gyro fused by the Kalman estimate, and the paper's
reward constants with the transition reward scaled so that its per-step magnitude
matches the paper's (sigma * 2 m at full progress: ``transition_scale_m = 2.5`` for 5 m
steps). Goal radius 15 m (three steps; a delivery lowers the parcel from there),
collision distance 1.5 m (rotor tip to wall), 400 steps (2 km, more than twice the
longest mission), and collision prevention in the loop (``CollisionConfig``: the vehicle
brakes short of what its beams see, PX4's ``CP_DIST`` 4 m); ``paper`` flies without it.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from fdm.errors import UsageError
from fdm.multirotor import JSBSIM_ALIGNED_KINEMATICS
from fdm.observation import OBS_GOALS

if TYPE_CHECKING:
    from fdm.collision import CollisionParams

PROGRESS_METRICS = ("euclidean", "geodesic")


@dataclass(frozen=True)
class CollisionConfig:
    """Collision prevention in the loop (``fdm.collision``, PX4's ``CP_*`` semantics).

    When ``enabled``, the speed command of every control step is the cruise speed along the
    commanded heading, limited from the current range readings so that the vehicle can stop
    ``distance_m`` (``CP_DIST``) short of what its beams see, braking at
    ``brake_accel_m_s2``; ``delay_s`` (``CP_DELAY``) is the sensor and tracking delay, to
    which the env adds one control period (a command holds that long); the direction may be
    bent by up to ``guide_angle_deg`` (``CP_GUIDE_ANG``) towards a freer beam;
    ``go_no_data`` (``CP_GO_NO_DATA``) allows motion where no beam looks (behind). On in
    the ``default`` preset (the product flies with it, issue 14), off in ``paper`` (the
    paper's constant-speed vehicle) and off when not given (the dataclass default); in YAML
    a ``collision:`` block, on the command line ``--set collision.enabled=false``. The
    kinematic env runs it inside its fused step (``fdm.navstep``).
    """

    enabled: bool = False
    distance_m: float = 4.0
    delay_s: float = 0.4
    guide_angle_deg: float = 30.0
    brake_accel_m_s2: float = 3.0
    go_no_data: bool = False

    def params(self, range_max_m: float, control_period_s: float) -> CollisionParams:
        """The limiter's parameters for beams of ``range_max_m`` and this control period."""
        from fdm.collision import CollisionParams

        return CollisionParams(
            distance_m=self.distance_m if self.enabled else -1.0,
            delay_s=self.delay_s + control_period_s,
            guide_angle_rad=math.radians(self.guide_angle_deg),
            go_no_data=self.go_no_data,
            brake_accel_m_s2=self.brake_accel_m_s2,
            range_max_m=range_max_m,
        )


_COLLISION_FIELDS = {f.name for f in dataclasses.fields(CollisionConfig)}


def _collision_config(base: CollisionConfig, given: Any, dotted: dict[str, Any]) -> CollisionConfig:
    """``base`` with a ``collision`` block (dict or CollisionConfig) and ``collision.*`` keys."""
    values: dict[str, Any] = {}
    if isinstance(given, CollisionConfig):
        values = dataclasses.asdict(given)
    elif isinstance(given, dict):
        values = dict(given)
    elif given is not None:
        raise UsageError(
            f"collision must be a mapping of {sorted(_COLLISION_FIELDS)}, got {given!r}"
        )
    values.update(dotted)
    unknown = sorted(set(values) - _COLLISION_FIELDS)
    if unknown:
        raise UsageError(
            f"unknown collision option(s) {unknown}; allowed: {sorted(_COLLISION_FIELDS)}"
        )
    cc = dataclasses.replace(base, **values)
    for name in ("enabled", "go_no_data"):
        if not isinstance(getattr(cc, name), bool):
            raise UsageError(f"collision.{name} must be true or false, got {getattr(cc, name)!r}")
    checks = (
        ("distance_m", lambda v: v >= 0, ">= 0"),
        ("delay_s", lambda v: v >= 0, ">= 0"),
        ("guide_angle_deg", lambda v: 0 <= v <= 90, "in [0, 90]"),
        ("brake_accel_m_s2", lambda v: v > 0, "> 0"),
    )
    for name, ok, allowed in checks:
        v = getattr(cc, name)
        if (
            isinstance(v, bool)
            or not isinstance(v, int | float)
            or not math.isfinite(v)
            or not ok(v)
        ):
            raise UsageError(f"collision.{name} must be a number {allowed}, got {v!r}")
    return cc


@dataclass(frozen=True)
class RewardParams:
    """Reward eq. 9-11 and terminal bonuses.

    r = sigma * (d_prev - d_now) / transition_scale_m            (eq. 9)
        - alpha * exp(-beta * d_min / obstacle_scale_m)           (eq. 10, d_min normalised)
        + r_free  if the straight-ahead beam sees no obstacle     (free-space reward)
        + r_step                                                  (step penalty)
        + r_success on arrival, + r_crash on collision (not in the paper: 0 there)
        + r_leave on leaving the city's area (a stray that ends the mission for good).

    Leaving the area is a *terminal* failure (gymnasium ``terminated``), so a learner does
    not bootstrap past it; running out of steps is ``truncated``. Both count as stray.
    A trapped agent's return is about ``(r_step - alpha * ...) / (1 - gamma)``, about -60 to
    -100 at gamma = 0.99: ``r_crash`` and ``r_leave`` must be below that, or ending the
    mission in a wall (or off the map) pays better than circling in a courtyard.
    ``obstacle_scale_m`` defaults to the range-finder range (the observation's
    normalisation), so beta = 25 acts on normalised distance as in the paper.

    ``progress_metric`` is the distance d of eq. 9: ``"euclidean"`` (the paper's straight
    line) or ``"geodesic"``, the shortest flyable path around the buildings taller than the
    flight altitude (``fdm.geodesic``; a training signal only: the observation keeps the
    straight-line distance and bearing). With it, flying out of a courtyard towards its
    gap is progress, and circling inside one is not.
    """

    sigma: float = 2.0
    alpha: float = 8.0
    beta: float = 25.0
    r_free: float = 0.1
    r_step: float = -0.6
    r_success: float = 0.0
    r_crash: float = 0.0
    r_leave: float = 0.0
    transition_scale_m: float = 1.0
    obstacle_scale_m: float = 100.0
    progress_metric: str = "euclidean"


@dataclass(frozen=True)
class EnvConfig:
    """Everything that defines a navigation task. SI units; angles in radians.

    Outcomes (``info["outcome"]`` at episode end):
      * ``success``: true distance to the destination <= ``goal_radius_m``;
      * ``crash``: the true position came within ``collision_distance_m`` of a wall of a
        building taller than the flight altitude, or the move crossed a wall;
      * ``stray``: ``max_steps`` control steps without arrival, or the map left.

    ``range_finder_beams`` beams spread evenly over ``range_finder_fov_deg`` centred on the
    nose (the paper's 9 over 180 deg; 360 deg places them around the vehicle, one straight
    ahead); the observation then has ``3 + range_finder_beams`` entries. Only the paper's
    nine beams fly through the MAVLink endpoint and the companion.

    ``obs_revisit_radius_m > 0`` appends one entry, a memory of the flight's own path: the
    number of earlier steps (all but the last 10) whose *estimated* position lies within
    that radius of the current estimate, / 30, clipped to 1. It rises when the vehicle
    circles back over its track (an experiment; off in the paper's observation).

    ``privileged_obs`` makes the env also report, in ``info["privileged"]`` (N, 3) at
    every step and reset (``info["final_privileged"]`` for the ended agents), what the
    vehicle cannot know: the geodesic distance to the goal / ``distance_norm_m`` (capped at
    2) and the sine and cosine of the direction the shortest path leads (towards the
    lowest cell of the geodesic field within 15 m) relative to the true heading. It is
    for a privileged ("asymmetric") critic in training; the observation is unchanged.

    ``obs_goal`` is what the observation's distance and bearing refer to: ``destination``
    (the paper); ``carrot``, a point ~80 m ahead of the estimated position on the exact
    shortest path around the buildings (``fdm.geodesic.carrot_point``, 6 m wall margin: an
    oracle, ``eval --guidance oracle``); ``explore``, the same kind of carrot on the path
    planned through the onboard map the vehicle builds from its own range finders and
    estimate (``fdm.mapping``; ``guidance: explore``); or ``explore_prior``, that onboard map
    started from the city's buildings as a prior, which the range finders correct (the
    mission's ``guidance: map``).

    ``mission_enclosed_fraction`` is a training curriculum: that share of the randomly
    drawn missions departs from an *enclosed* free point (at least 12 of 16 horizontal
    beams around it meet a wall within ``range_max_m``: inside a courtyard, a U-shape or a
    dead-end alley), where a policy must find its way out. 0 (default) draws departures
    uniformly over free space; fixed mission lists (evaluation) are not affected.
    """

    preset: str = "default"
    world: str = "mixed"
    fdm: str = "kinematic"
    altitude_m: float = 90.0
    speed_m_s: float = 5.0
    control_period_s: float = 1.0
    max_turn_rad: float = math.radians(45.0)
    max_steps: int = 400
    goal_radius_m: float = 15.0
    collision_distance_m: float = 1.5
    range_max_m: float = 100.0
    range_finder_beams: int = 9
    range_finder_fov_deg: float = 180.0
    obs_revisit_radius_m: float = 0.0
    range_noise_sigma_m: float = 0.0
    distance_norm_m: float = 1500.0
    mission_min_distance_m: float = 300.0
    mission_max_distance_m: float = 1000.0
    mission_clearance_m: float = 15.0
    mission_enclosed_fraction: float = 0.0
    privileged_obs: bool = False
    obs_goal: str = "destination"
    world_scale: float = 1.0
    world_pool_size: int = 16
    world_refresh_resets: int = 16
    gps_sigma_m: float = 1.5
    gps_velocity_sigma_m_s: float = 0.1
    gps_rate_hz: float = 5.0
    gps_dropout_rate_per_s: float = 0.0
    compass_sigma_rad: float = math.radians(2.0)
    gyro_sigma_rad_s: float = math.radians(0.5)
    kinematic_turn_time_constant_s: float = 0.0
    kinematic_max_yaw_rate_rad_s: float = math.inf
    kinematic_accel_max_m_s2: float = 3.0
    kinematic_lateral_accel_max_m_s2: float = 3.0
    collision: CollisionConfig = field(default_factory=CollisionConfig)
    reward: RewardParams = field(default_factory=RewardParams)
    fdm_options: tuple[tuple[str, Any], ...] = ()

    @property
    def step_length_m(self) -> float:
        """Distance flown in one control step."""
        return self.speed_m_s * self.control_period_s

    @property
    def range_finder_offsets_rad(self) -> np.ndarray:
        """Beam directions relative to the nose (negative = left), (beams,) radians."""
        n, fov = self.range_finder_beams, self.range_finder_fov_deg
        if fov >= 360.0:
            deg = (np.arange(n) - n // 2) * 360.0 / n
        elif n == 1:
            deg = np.zeros(1)
        else:
            deg = np.linspace(-fov / 2.0, fov / 2.0, n)
        return np.deg2rad(deg)

    @property
    def observation_size(self) -> int:
        """Entries of the observation: heading, the beams, distance, bearing (, revisits)."""
        return 3 + self.range_finder_beams + (1 if self.obs_revisit_radius_m > 0 else 0)

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (for logs and checkpoints)."""
        return dataclasses.asdict(self)


PRESETS: dict[str, dict[str, Any]] = {
    "default": {
        # heading lag and yaw-rate limit fitted to the JSBSim multirotor (bench_jsbsim.py)
        "kinematic_turn_time_constant_s": JSBSIM_ALIGNED_KINEMATICS["turn_time_constant_s"],
        "kinematic_max_yaw_rate_rad_s": JSBSIM_ALIGNED_KINEMATICS["max_yaw_rate_rad_s"],
        "reward": RewardParams(transition_scale_m=2.5),
        # collision prevention in the loop (PX4 CP_* defaults of CollisionConfig)
        "collision": CollisionConfig(enabled=True),
    },
    "paper": {
        "speed_m_s": 2.0,
        "control_period_s": 1.0,
        "max_turn_rad": math.pi,
        "max_steps": 1000,
        "goal_radius_m": 5.0,
        "collision_distance_m": 1.0,
        "gps_sigma_m": 0.0,
        "gps_velocity_sigma_m_s": 0.0,
        "compass_sigma_rad": 0.0,
        "gyro_sigma_rad_s": 0.0,
        "reward": RewardParams(transition_scale_m=1.0),
    },
}

_REWARD_FIELDS = {f.name for f in dataclasses.fields(RewardParams)}
_CONFIG_FIELDS = {f.name for f in dataclasses.fields(EnvConfig)}


def make_config(preset: str = "default", **overrides: Any) -> EnvConfig:
    """Build a config from a preset plus overrides.

    Reward terms may be given directly (``sigma=3.0``) or as ``reward=RewardParams(...)``;
    unknown options and nonsense values raise :class:`UsageError` naming the option.
    """
    if preset not in PRESETS:
        raise UsageError(f"unknown preset {preset!r}; choose one of {sorted(PRESETS)}")
    values: dict[str, Any] = dict(PRESETS[preset])
    reward = values.pop("reward")
    reward_over = {k: overrides.pop(k) for k in list(overrides) if k in _REWARD_FIELDS}
    if "reward" in overrides:
        reward = overrides.pop("reward")
        if isinstance(reward, dict):
            reward = RewardParams(**reward)
    reward = dataclasses.replace(reward, **reward_over)
    dotted = {
        k.split(".", 1)[1]: overrides.pop(k) for k in list(overrides) if k.startswith("collision.")
    }
    collision = _collision_config(
        values.pop("collision", CollisionConfig()), overrides.pop("collision", None), dotted
    )
    unknown = set(overrides) - _CONFIG_FIELDS
    if unknown:
        raise UsageError(
            f"unknown environment option(s) {sorted(unknown)}; allowed: "
            f"{sorted((_CONFIG_FIELDS | _REWARD_FIELDS) - {'preset', 'reward'})}"
        )
    values.update(overrides)
    values["collision"] = collision
    if isinstance(values.get("fdm_options"), dict):
        values["fdm_options"] = tuple(sorted(values["fdm_options"].items()))
    if "world" in values:
        values["world"] = str(values["world"])
    cfg = EnvConfig(preset=preset, reward=reward, **values)
    validate_config(cfg)
    return cfg


def validate_config(cfg: EnvConfig) -> None:
    """Raise :class:`UsageError` on a value no flight could use."""
    positive = (
        "altitude_m",
        "speed_m_s",
        "control_period_s",
        "max_turn_rad",
        "goal_radius_m",
        "range_max_m",
        "distance_norm_m",
        "world_scale",
    )
    for name in positive:
        v = getattr(cfg, name)
        if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
            raise UsageError(f"environment option {name} must be a positive number, got {v!r}")
    for name in ("max_steps", "world_pool_size", "world_refresh_resets"):
        v = getattr(cfg, name)
        if not isinstance(v, int) or v < 1:
            raise UsageError(f"environment option {name} must be an integer >= 1, got {v!r}")
    b = cfg.range_finder_beams
    if not isinstance(b, int) or b < 1:
        raise UsageError(f"range_finder_beams must be an integer >= 1, got {b!r}")
    fov = cfg.range_finder_fov_deg
    if not (isinstance(fov, int | float) and 0.0 < fov <= 360.0):
        raise UsageError(f"range_finder_fov_deg must be in (0, 360], got {fov!r}")
    rv = cfg.obs_revisit_radius_m
    if not (isinstance(rv, int | float) and math.isfinite(rv) and rv >= 0):
        raise UsageError(f"obs_revisit_radius_m must be a number >= 0, got {rv!r}")
    f = cfg.mission_enclosed_fraction
    if not (isinstance(f, int | float) and 0.0 <= f <= 1.0):
        raise UsageError(f"mission_enclosed_fraction must be in [0, 1], got {f!r}")
    if cfg.obs_goal not in OBS_GOALS:
        raise UsageError(f"obs_goal must be one of {', '.join(OBS_GOALS)}; got {cfg.obs_goal!r}")
    if cfg.reward.progress_metric not in PROGRESS_METRICS:
        raise UsageError(
            f"progress_metric must be one of {list(PROGRESS_METRICS)}, "
            f"got {cfg.reward.progress_metric!r}"
        )
    if cfg.max_turn_rad > math.pi:
        raise UsageError(f"max_turn_rad must be <= pi, got {cfg.max_turn_rad}")
    if not 0 < cfg.mission_min_distance_m <= cfg.mission_max_distance_m:
        raise UsageError(
            "mission distances need 0 < mission_min_distance_m <= mission_max_distance_m, got "
            f"{cfg.mission_min_distance_m}, {cfg.mission_max_distance_m}"
        )
    for name in (
        "collision_distance_m",
        "range_noise_sigma_m",
        "gps_sigma_m",
        "gps_velocity_sigma_m_s",
        "gps_dropout_rate_per_s",
        "compass_sigma_rad",
        "gyro_sigma_rad_s",
        "kinematic_turn_time_constant_s",
        "mission_clearance_m",
    ):
        v = getattr(cfg, name)
        if not (math.isfinite(v) and v >= 0):
            raise UsageError(f"environment option {name} must be >= 0, got {v!r}")
    for name in ("kinematic_accel_max_m_s2", "kinematic_lateral_accel_max_m_s2"):
        v = getattr(cfg, name)
        if not (isinstance(v, int | float) and v > 0):  # inf: no limit
            raise UsageError(f"environment option {name} must be > 0 (inf: no limit), got {v!r}")
    if cfg.gps_rate_hz <= 0:
        raise UsageError(f"gps_rate_hz must be > 0, got {cfg.gps_rate_hz}")
