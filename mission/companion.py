"""The companion's decision core: telemetry snapshot in, setpoint or verdict out.

This is pure logic on plain values: no MAVSDK, no sockets, no clock. The async driver
(:mod:`mission.driver`) fills a :class:`Telemetry` snapshot from MAVLink every control
period, calls :meth:`Companion.step`, and carries out the returned :class:`Decision`
(stream the velocity + yaw setpoint, or perform the safe action and end).

The observation is built by :func:`fdm.observation.build_observation` and the action
mapped to a heading by :func:`fdm.observation.heading_command` -- the same two functions
the policy was trained with -- with the numbers of the policy's
:class:`~fdm.observation.ObservationContract`, from the vehicle's *estimated* state
(GLOBAL_POSITION_INT: the Kalman estimate) and its nine DISTANCE_SENSOR beams.

Frames and units: ``north_m``/``east_m`` in the world frame, headings radians clockwise
from north in [-pi, pi), velocities NED m/s, times in seconds of vehicle (simulated) time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal, Protocol

import numpy as np

from fdm.geometry import wrap_pi
from fdm.observation import ObservationContract
from mission.geo import Route
from mission.schema import Mission

#: Number of horizontal range finders (DISTANCE_SENSOR ids 0..8, -90..+90 deg).
NUM_BEAMS = 9
#: Their directions from the nose, radians (negative = left), in DISTANCE_SENSOR id order.
BEAM_ANGLES_RAD = tuple(float(a) for a in np.deg2rad(np.linspace(-90.0, 90.0, NUM_BEAMS)))

Verdict = Literal["fly", "hold", "leg", "done", "fault"]
Outcome = Literal["", "success", "crash", "stray", "aborted"]


class Guide(Protocol):
    """Where the policy's goal input points (mission ``guidance: map | explore``).

    :class:`fdm.mapping.ExploreGuide` is one: each fresh range-finder scan goes into its
    onboard map (:meth:`observe`), and :meth:`aim` returns the carrot on the path planned
    through it.
    """

    def observe(
        self, north_m: float, east_m: float, yaw_rad: float, ranges_m: np.ndarray,
        offsets_rad: np.ndarray, range_max_m: float,
    ) -> int:  # fmt: skip
        """One scan (NaN readings: no data) from the estimated pose."""
        ...

    def aim(self, leg: int, north_m: float, east_m: float) -> tuple[float, float]:
        """The point the goal input refers to on leg ``leg``."""
        ...

    def seen_ranges(
        self, north_m: float, east_m: float, yaw_rad: float, ranges_m: np.ndarray,
        offsets_rad: np.ndarray, range_max_m: float,
    ) -> np.ndarray:  # fmt: skip
        """The beams the policy reads, from the range finders' ``ranges_m`` (B,)."""
        ...


class SteeringPolicy(Protocol):
    """What the companion needs from a policy: carried state, one action per step.

    ``policy.PolicyRunner`` (a trained actor) and the fallbacks of :mod:`mission.fallback`
    are ones.
    """

    def reset(self) -> None:
        """Forget the carried (recurrent) state: a new navigation leg starts."""

    def act(self, obs: np.ndarray) -> float:
        """One action in [-1, 1] for a (12,) float32 observation in [0, 1]."""
        ...


@dataclass(frozen=True)
class Telemetry:
    """One snapshot of what the vehicle reported, as the driver assembled it.

    ``time_s`` is the vehicle's clock (GLOBAL_POSITION_INT ``time_boot_ms``);
    ``position_age_s`` / ``ranges_age_s`` how old the newest position / range-finder
    messages are on that clock (wall-clock age times the speed-up for a simulator).
    ``ranges_m`` is (9,) metres for beams -90..+90 deg, NaN where never received.
    ``flight_mode`` is the PX4 mode name as MAVSDK reports it (``"OFFBOARD"``, ``"HOLD"``,
    ...), ``mode_age_s`` how old the HEARTBEAT that said it is (vehicle seconds; heartbeats
    come at 1 Hz of wall time, so after a link gap the first fresh positions arrive with the
    mode from before the gap for up to a second of wall time: 20 s of vehicle time at
    ``--speedup 20``). ``crashed`` is set when the vehicle reported a crash (status
    EMERGENCY or a crash STATUSTEXT, or it disarmed in the air). ``speedup`` is vehicle
    seconds per wall second (a simulator's speed-up; 1 for a real vehicle): messages give a
    person wall seconds.
    """

    time_s: float
    north_m: float
    east_m: float
    altitude_m: float
    yaw_rad: float
    ranges_m: np.ndarray
    position_age_s: float = 0.0
    ranges_age_s: float = 0.0
    flight_mode: str = "OFFBOARD"
    mode_age_s: float = 0.0
    armed: bool = True
    in_air: bool = True
    connected: bool = True
    crashed: bool = False
    speedup: float = 1.0


def span_text(vehicle_s: float, speedup: float) -> str:
    """A duration for a person: wall seconds, and the vehicle's when they differ."""
    if not math.isfinite(speedup) or speedup <= 0 or abs(speedup - 1.0) < 1e-9:
        return f"{vehicle_s:.1f} s"
    return f"{vehicle_s / speedup:.1f} s ({vehicle_s:.1f} s of vehicle time)"


@dataclass(frozen=True)
class Decision:
    """What the driver must do now.

    ``verdict``: ``fly`` (send the setpoint), ``hold`` (send a zero-velocity setpoint at
    the current heading: telemetry is stale), ``leg`` (a destination was reached; the
    setpoint is already for the next one), ``done`` (mission over: perform
    ``safe_action``), ``fault`` (mission aborted: perform ``safe_action``; ``"none"``
    means leave the vehicle to whoever took it). ``outcome`` is set with ``done``/``fault``.
    """

    verdict: Verdict
    leg: int
    yaw_cmd_rad: float = 0.0
    velocity_north_m_s: float = 0.0
    velocity_east_m_s: float = 0.0
    velocity_down_m_s: float = 0.0
    distance_to_goal_m: float = math.nan
    nearest_obstacle_m: float = math.nan
    action: float = math.nan
    outcome: Outcome = ""
    safe_action: str = ""
    message: str = ""


@dataclass(frozen=True)
class CoreLimits:
    """Thresholds of the core (seconds of vehicle time, metres).

    Telemetry older than ``stale_s`` makes the core hold; older than ``link_lost_s`` it
    gives up with a link-loss fault. Range finders silent for ``sensor_loss_s`` longer than
    the position (which still arrives) end the mission with the ``sensor_loss`` action.
    Leaving the map by more than ``bounds_margin_m`` is a stray.
    """

    stale_s: float = 2.0
    link_lost_s: float = 10.0
    sensor_loss_s: float = 5.0
    bounds_margin_m: float = 0.0
    altitude_gain_1_s: float = 0.5
    max_climb_m_s: float = 1.5


@dataclass
class Companion:
    """The stateful-but-pure decision core for one mission.

    ``route`` is in the world frame; ``contract`` the policy's
    :class:`~fdm.observation.ObservationContract` (range and distance normalisation,
    maximum turn, control period; nine beams);
    ``bounds_m`` the flyable map (north_min, east_min, north_max, east_max) or None.
    ``guide`` (:class:`Guide`; ``Mission.guidance`` ``map`` or ``explore``) is fed every
    fresh scan and says the point the observation's distance and bearing refer to; None:
    the destination itself (the paper's observation).
    The vertical setpoint holds the cruise altitude: ``v_down = clip(gain * (alt - cruise))``.
    Call :meth:`start` when navigation begins (vehicle at cruise altitude, offboard), then
    :meth:`step` once per control period.
    """

    mission: Mission
    route: Route
    policy: SteeringPolicy
    contract: ObservationContract
    bounds_m: tuple[float, float, float, float] | None = None
    guide: Guide | None = None
    limits: CoreLimits = field(default_factory=CoreLimits)
    time_limit_s: float = 0.0
    leg: int = 0
    start_time_s: float = math.nan
    finished: bool = False
    nose_first: bool = True

    def __post_init__(self) -> None:
        if self.time_limit_s <= 0:
            self.time_limit_s = self.mission.effective_time_limit_s(self.route.length_m)
        if self.contract.num_beams != NUM_BEAMS:
            raise ValueError(
                f"the companion flies {NUM_BEAMS} range finders; the contract has "
                f"{self.contract.num_beams}"
            )
        self._range_max_m = float(self.contract.range_max_m)
        self._beam_angles_rad = np.asarray(self.contract.beam_angles_rad, dtype=np.float64)
        self._collision = self.mission.collision.params(self._range_max_m)
        #: decisions taken, and those whose setpoint collision prevention limited
        self.decisions = 0
        self.limited_decisions = 0
        self._last_ranges = np.full(NUM_BEAMS, self._range_max_m)
        self._stale_since_s: float | None = None
        self._pos_fresh_since_s: float | None = None
        self._last_step_s = math.nan
        #: (start, end) vehicle time of the last telemetry gap whose flight mode no heartbeat
        #: from after the gap has confirmed yet (None: none pending)
        self._last_gap_s: tuple[float, float] | None = None

    def prime(self) -> None:
        """Run the decision's numba kernels once (limiter, onboard map, planner).

        They compile on their first call, which takes seconds (minutes on a loaded machine)
        when the on-disk cache is cold; :func:`mission.fly.fly` calls this before take-off
        so that the first decision in the air does not stall the setpoint stream.
        """
        self._limited(0.0, 0.0, None)
        prime = getattr(self.guide, "prime", None)
        if prime is not None:
            prime(self._beam_angles_rad, self._range_max_m)

    @property
    def goal_m(self) -> tuple[float, float]:
        """Current destination (north_m, east_m)."""
        return self.route.goals_m[min(self.leg, len(self.route.goals_m) - 1)]

    def start(self, time_s: float, leg: int = 0) -> None:
        """Begin navigation at vehicle time ``time_s`` with destination ``leg``."""
        self.leg = int(leg)
        self.start_time_s = float(time_s)
        self.finished = False
        self.policy.reset()

    def _end(
        self, verdict: Verdict, outcome: Outcome, safe: str, msg: str, **kw: float
    ) -> Decision:
        self.finished = True
        return Decision(verdict, self.leg, outcome=outcome, safe_action=safe, message=msg, **kw)

    def _gap_to_explain(self, tel: Telemetry) -> tuple[float, float] | None:
        """The telemetry gap (start, end) a mode change now would be the failsafe's doing.

        During a gap, that gap. After one, the gap until the first HEARTBEAT sent after it
        has been read: if that one still says OFFBOARD the failsafe did not act (the gap is
        forgotten); if it says another mode, the failsafe switched it. A heartbeat is from
        after the gap when it arrived later than ``stale_s`` past the gap's start (no
        message arrives inside a gap), whatever the heartbeat rate.
        """
        if self._stale_since_s is not None:
            return (self._stale_since_s, tel.time_s)  # in a gap now
        gap = self._last_gap_s
        if gap is not None and self._offboard_after(gap, tel):
            self._last_gap_s = gap = None  # a heartbeat after the gap: the failsafe did not act
        return gap

    def _offboard_after(self, gap: tuple[float, float], tel: Telemetry) -> bool:
        """A HEARTBEAT sent after ``gap`` says OFFBOARD."""
        mode_report_s = tel.time_s - tel.mode_age_s
        return tel.flight_mode == "OFFBOARD" and mode_report_s > gap[0] + self.limits.stale_s

    def cruise_velocity(
        self, yaw_now_rad: float, yaw_cmd_rad: float, ranges_m: np.ndarray | None = None
    ) -> tuple[float, float]:
        """Horizontal velocity (north, east) m/s of the cruise setpoint.

        ``nose_first`` (the default, as the policy was trained: the env's vehicles fly
        nose-first and turn toward the commanded heading, see
        ``fdm.multirotor.set_cruise``) moves along the *current* heading; the driver calls
        this again on every position message so the velocity follows the nose as it turns.
        Otherwise the vehicle moves along the commanded heading at once (sideways while
        its nose and range finders still turn). The result is limited by collision
        prevention (``Mission.collision``) from ``ranges_m`` (9,) (NaN: no data), or from
        the last decision's readings when None.
        """
        return self._limited(yaw_now_rad, yaw_cmd_rad, ranges_m)[:2]

    def _limited(
        self, yaw_now_rad: float, yaw_cmd_rad: float, ranges_m: np.ndarray | None
    ) -> tuple[float, float, bool]:
        speed = self.mission.cruise.speed_m_s
        yaw = yaw_now_rad if self.nose_first else yaw_cmd_rad
        vn, ve = speed * math.cos(yaw), speed * math.sin(yaw)
        if not self._collision.enabled:
            return vn, ve, False
        from fdm.collision import limit_velocity

        ranges = self._last_ranges if ranges_m is None else np.asarray(ranges_m, np.float64)
        lim = limit_velocity(
            ranges.reshape(1, -1), self._beam_angles_rad, float(yaw_now_rad),
            np.array([[vn, ve]]), self._collision,
        )  # fmt: skip
        out = lim.velocity_ne_m_s[0]
        return float(out[0]), float(out[1]), bool(lim.active[0])

    def altitude_rate(self, altitude_m: float) -> float:
        """Down velocity (m/s) that holds the cruise altitude."""
        lim = self.limits
        v_down = lim.altitude_gain_1_s * (altitude_m - self.mission.cruise.altitude_m)
        return float(np.clip(v_down, -lim.max_climb_m_s, lim.max_climb_m_s))

    def step(self, tel: Telemetry) -> Decision:
        """One decision from one telemetry snapshot (see :class:`Decision`).

        The steps: the vehicle's own state (crash, link, mode, flying, range finders) may
        end the mission; stale telemetry holds; a reached destination advances the leg or
        ends the mission; the time limit and the map's bounds end a stray; the policy
        steers, and collision prevention limits the setpoint.
        """
        if self.finished:
            raise RuntimeError("the mission is over; start() a new one")
        if math.isnan(self.start_time_s):
            self.start(tel.time_s)
        if tel.crashed:
            return self._end("fault", "crash", "none", "the vehicle reported a crash")
        age_s = self._track_freshness(tel)
        fault = self._vehicle_fault(tel, age_s)
        if fault is not None:
            return fault
        fresh_beams, nearest = self._update_ranges(tel)
        v_down = self.altitude_rate(tel.altitude_m)
        if age_s > self.limits.stale_s:
            return self._hold(tel, age_s, v_down, nearest)
        self._close_gap(tel)
        dist, verdict, message = self._advance_leg(tel)
        if verdict == "done":
            return self._end("done", "success", self.mission.on_arrival, message,
                             distance_to_goal_m=dist, nearest_obstacle_m=nearest)  # fmt: skip
        stray = self._stray(tel, dist, nearest)
        if stray is not None:
            return stray
        try:
            action = self._act(tel, fresh_beams)
        except Exception as exc:  # noqa: BLE001 - any policy error is a defined fault
            return self._end(
                "fault",
                "aborted",
                self.mission.on_fault.policy_failure,
                f"policy failure: {exc.__class__.__name__}: {exc}",
                distance_to_goal_m=dist,
                nearest_obstacle_m=nearest,
            )
        yaw_cmd = float(np.asarray(self.contract.heading(tel.yaw_rad, action)).reshape(-1)[0])
        vn, ve, limited = self._limited(tel.yaw_rad, yaw_cmd, None)
        self.decisions += 1
        self.limited_decisions += int(limited)
        return Decision(
            verdict,
            self.leg,
            yaw_cmd_rad=yaw_cmd,
            velocity_north_m_s=vn,
            velocity_east_m_s=ve,
            velocity_down_m_s=v_down,
            distance_to_goal_m=dist,
            nearest_obstacle_m=nearest,
            action=action,
            message=message,
        )

    # ------------------------------------------------------------------ steps of step()
    def _track_freshness(self, tel: Telemetry) -> float:
        """Update when positions became fresh and when a gap began; the telemetry's age.

        Positions fresh since when (vehicle time): range finders that fell silent while
        positions kept arriving are a sensor loss, not a link loss (a gap between two
        decisions, or stale positions, restart the count). A gap between two decisions means
        no telemetry reached us in between (the link was out even if no decision saw it
        stale): remember when it started.
        """
        gap_limit_s = self.limits.stale_s + float(self.contract.control_period_s)
        skipped = math.isfinite(self._last_step_s) and tel.time_s - self._last_step_s > gap_limit_s
        if skipped or tel.position_age_s > self.limits.stale_s or not tel.connected:
            self._pos_fresh_since_s = None
        if self._pos_fresh_since_s is None and tel.position_age_s <= self.limits.stale_s:
            self._pos_fresh_since_s = tel.time_s - tel.position_age_s
        prev_s, self._last_step_s = self._last_step_s, tel.time_s
        if self._stale_since_s is None and tel.time_s - prev_s > gap_limit_s:
            self._stale_since_s = prev_s
        return max(tel.position_age_s, tel.ranges_age_s)

    def _vehicle_fault(self, tel: Telemetry, age_s: float) -> Decision | None:
        """The end of the mission the vehicle's state demands: link, mode, flying, beams."""
        faults = self.mission.on_fault
        if not tel.connected or age_s > self.limits.link_lost_s:
            return self._end(
                "fault",
                "aborted",
                "none",
                f"link lost: no telemetry for {span_text(age_s, tel.speedup)}; the vehicle's "
                f"failsafe ({faults.link_loss}) is in charge",
            )
        gap = self._gap_to_explain(tel)
        if tel.flight_mode != "OFFBOARD" and gap is not None:
            return self._end(
                "fault",
                "aborted",
                "none",
                f"link lost: telemetry gap of {span_text(gap[1] - gap[0], tel.speedup)}; the "
                f"vehicle's offboard-loss failsafe switched it to {tel.flight_mode}",
            )
        if tel.flight_mode != "OFFBOARD":
            return self._end(
                "fault",
                "aborted",
                "none",
                f"flight mode changed to {tel.flight_mode} by the vehicle or a ground station; "
                "the companion stops and leaves it in that mode",
            )
        if not tel.armed or not tel.in_air:
            return self._end("fault", "crash", "none", "the vehicle is no longer flying")
        since = self._pos_fresh_since_s
        silent_s = tel.ranges_age_s - tel.position_age_s  # beams older than positions
        if (
            silent_s > self.limits.sensor_loss_s
            and since is not None
            and tel.time_s - since >= tel.ranges_age_s
        ):
            return self._end(
                "fault",
                "aborted",
                faults.sensor_loss,
                f"range finders silent for {span_text(tel.ranges_age_s, tel.speedup)} while the "
                f"position still arrives: {faults.sensor_loss} rather than fly on blind",
            )
        return None

    def _update_ranges(self, tel: Telemetry) -> tuple[np.ndarray, float]:
        """Keep the last reading of each beam; (the beams that arrived (9,) bool, nearest m)."""
        ranges = np.asarray(tel.ranges_m, dtype=np.float64).reshape(NUM_BEAMS)
        ok = np.isfinite(ranges)
        self._last_ranges = np.where(ok, np.clip(ranges, 0.0, self._range_max_m), self._last_ranges)
        return ok, float(self._last_ranges.min())

    def _hold(self, tel: Telemetry, age_s: float, v_down: float, nearest: float) -> Decision:
        """Stale telemetry: hover at the current heading (a gap has begun)."""
        if self._stale_since_s is None:
            self._stale_since_s = tel.time_s - age_s
        goal_n, goal_e = self.goal_m
        return Decision(
            "hold",
            self.leg,
            yaw_cmd_rad=float(wrap_pi(tel.yaw_rad)),
            velocity_down_m_s=v_down,
            distance_to_goal_m=math.hypot(goal_n - tel.north_m, goal_e - tel.east_m),
            nearest_obstacle_m=nearest,
            message=f"telemetry stale ({span_text(age_s, tel.speedup)}): holding",
        )

    def _close_gap(self, tel: Telemetry) -> None:
        """Fresh telemetry again: the gap (if any) waits for a heartbeat to explain it."""
        if self._stale_since_s is not None:
            gap = (self._stale_since_s, tel.time_s)
            self._last_gap_s = None if self._offboard_after(gap, tel) else gap
        self._stale_since_s = None

    def _advance_leg(self, tel: Telemetry) -> tuple[float, Verdict, str]:
        """(distance to the destination m, verdict, message): on to the next leg, or done."""
        goal_n, goal_e = self.goal_m
        dist = math.hypot(goal_n - tel.north_m, goal_e - tel.east_m)
        if dist > self.mission.acceptance_radius_m:
            return dist, "fly", ""
        if self.leg + 1 >= len(self.route.goals_m):
            return dist, "done", f"destination {self.leg + 1} reached"
        self.leg += 1
        self.policy.reset()
        goal_n, goal_e = self.goal_m
        dist = math.hypot(goal_n - tel.north_m, goal_e - tel.east_m)
        return dist, "leg", f"destination {self.leg} reached"

    def _stray(self, tel: Telemetry, dist: float, nearest: float) -> Decision | None:
        """The time limit exceeded or the map left: the ``stray`` action."""
        stray = self.mission.on_fault.stray
        if tel.time_s - self.start_time_s > self.time_limit_s:
            return self._end(
                "fault",
                "stray",
                stray,
                f"time limit {self.time_limit_s:.0f} s (vehicle time) exceeded, {dist:.0f} m "
                "from the destination",
                distance_to_goal_m=dist,
                nearest_obstacle_m=nearest,
            )
        if self.bounds_m is not None:
            n0, e0, n1, e1 = self.bounds_m
            m = self.limits.bounds_margin_m
            if not (n0 - m <= tel.north_m <= n1 + m and e0 - m <= tel.east_m <= e1 + m):
                return self._end("fault", "stray", stray, "left the map",
                                 distance_to_goal_m=dist, nearest_obstacle_m=nearest)  # fmt: skip
        return None

    def _act(self, tel: Telemetry, fresh_beams: np.ndarray) -> float:
        """The policy's action in [-1, 1] (the guide fed first); raises on a policy error."""
        aim_n, aim_e = self.goal_m
        seen = self._last_ranges
        if self.guide is not None:
            scan = np.where(fresh_beams, self._last_ranges, np.nan)  # what arrived since the last
            self.guide.observe(tel.north_m, tel.east_m, tel.yaw_rad, scan,
                               self._beam_angles_rad, self._range_max_m)  # fmt: skip
            aim_n, aim_e = self.guide.aim(self.leg, tel.north_m, tel.east_m)
            seen = self.guide.seen_ranges(tel.north_m, tel.east_m, tel.yaw_rad, seen,
                                          self._beam_angles_rad, self._range_max_m)  # fmt: skip
        obs = self.contract.observe(
            np.array([tel.yaw_rad]),
            seen[None, :],
            np.array([tel.north_m]),
            np.array([tel.east_m]),
            np.array([aim_n]),
            np.array([aim_e]),
        )[0]
        action = float(np.clip(float(self.policy.act(obs)), -1.0, 1.0))
        if not math.isfinite(action):
            raise ValueError("the policy returned a non-finite action")
        return action


@dataclass
class DecisionClock:
    """When to decide, on the vehicle's clock.

    Decisions are due every ``period_s`` of vehicle time, each at the position message
    closest to its slot (messages arrive at a fixed wall rate, so under a simulator's
    speed-up they are coarse in vehicle time). ``due(t_s)`` is called once per message.
    """

    period_s: float
    next_s: float = math.nan
    interval_s: float = 0.0
    last_s: float = math.nan

    def due(self, t_s: float) -> bool:
        """True if the message stamped ``t_s`` (vehicle seconds) should trigger a decision."""
        if math.isfinite(self.last_s) and self.last_s < t_s < self.last_s + self.period_s:
            dt = t_s - self.last_s
            self.interval_s = dt if self.interval_s == 0.0 else 0.8 * self.interval_s + 0.2 * dt
        self.last_s = t_s
        if math.isnan(self.next_s):
            self.next_s = t_s
        if t_s + 0.5 * self.interval_s < self.next_s - 1e-9:
            return False
        if t_s - self.next_s < self.period_s:
            self.next_s += self.period_s
        else:  # far behind (a gap in telemetry): restart the grid here
            self.next_s = t_s + self.period_s
        return True
