"""JSBSim multirotor acceptance bench (issue 3): prints the figures, writes plots.

    python bench/bench_jsbsim.py [--out runs/bench-jsbsim] [--minutes 5] [--seed 0]

Sections (all on simulated time; wall-clock only for the overhead figures):

1. cruise hold: ``--minutes`` of random heading commands at 90 m / 5 m/s, the env's way
   (1 s control period, at most 45 deg heading change per step, a new goal heading every
   10 s): max altitude error, ground-speed error in steady flight (>= 6 s after a goal
   change), also with wind + moderate turbulence;
2. a 90 deg heading step: time to settle within 5 deg (and 1 deg), overshoot, peak yaw
   rate (plot ``heading_step.png``);
3. take-off from the ground to 90 m, hold, land: durations and the landed flag
   (plot ``takeoff_landing.png``);
4. overhead: the env-style step (``set_cruise`` + ``step(1.0)``) against the bare
   ``fdm.run()`` loop of the same JSBSim instance for the same simulated seconds, timed
   in adjacent pairs of 1 s on this thread's CPU clock (``time.thread_time``: preemption
   on a busy machine is not counted; the median of the pair ratios is the figure), and the
   reset time (wall clock);
5. kinematic alignment: fits ``turn_time_constant_s`` and ``max_yaw_rate_rad_s`` of
   ``fdm.vehicle.KinematicParams`` to the JSBSim vehicle (grid search, minimising the mean
   position error plus speed x period x mean heading error over 25-step episodes on shared
   heading-command sequences of at most 45 deg per 1 s step), then reports
   the divergence of the fitted model and of the paper's eq. 8 (no lag) on fresh sequences
   (plot ``alignment.png``). Compare the fit with ``fdm.multirotor.JSBSIM_ALIGNED_KINEMATICS``;
6. speed alignment (collision prevention brakes): the same kind of heading sequences with
   speed commands as the limiter gives them (held for a few steps, cruise or a slower
   speed down to a stop), fits the kinematic speed state's ``accel_max_m_s2`` and
   ``lateral_accel_max_m_s2`` (turn constants fixed at the aligned ones) and reports the
   divergence of the fit, of the env's defaults (``EnvConfig.kinematic_*_m_s2``) and of a
   model that changes speed at once, on fresh sequences (plot ``speed_alignment.png``).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from fdm.config import EnvConfig  # noqa: E402
from fdm.geometry import wrap_pi  # noqa: E402
from fdm.jsbsim_backend import JSBSimMultirotor  # noqa: E402
from fdm.multirotor import JSBSIM_ALIGNED_KINEMATICS, FlightPhase  # noqa: E402
from fdm.vehicle import KinematicFleet, KinematicParams  # noqa: E402

ALIGNED = KinematicParams(
    turn_time_constant_s=JSBSIM_ALIGNED_KINEMATICS["turn_time_constant_s"],
    max_yaw_rate_rad_s=JSBSIM_ALIGNED_KINEMATICS["max_yaw_rate_rad_s"],
)
ALT_M = 90.0
SPEED_M_S = 5.0
PERIOD_S = 1.0
MAX_TURN_RAD = math.radians(45.0)


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def cruise_hold(minutes: float, command_seed: int, **vehicle_kw) -> dict[str, float]:
    v = JSBSimMultirotor(**vehicle_kw)
    v.reset(0.0, 0.0, 0.0, altitude_m=ALT_M, speed_m_s=SPEED_M_S)
    rng = np.random.default_rng(command_seed)
    goal = 0.0
    alt_err, speed_err, alts = [], [], []
    for k in range(int(minutes * 60 / PERIOD_S)):
        if k % 10 == 0:
            goal = wrap_pi(goal + rng.uniform(-math.pi, math.pi))
        yaw = v.state.yaw_rad
        cmd = yaw + float(np.clip(wrap_pi(goal - yaw), -MAX_TURN_RAD, MAX_TURN_RAD))
        v.set_cruise(cmd, SPEED_M_S, ALT_M)
        for _ in range(10):
            s = v.step(PERIOD_S / 10)
            alt_err.append(abs(s.altitude_m - ALT_M))
            alts.append(s.altitude_m)
        if k % 10 >= 6:
            speed_err.append(abs(s.ground_speed_m_s - SPEED_M_S) / SPEED_M_S)
    return {
        "max_alt_err_m": max(alt_err),
        "rms_alt_err_m": float(np.sqrt(np.mean(np.square(alt_err)))),
        "max_speed_err_pct": 100 * max(speed_err),
        "mean_speed_err_pct": 100 * float(np.mean(speed_err)),
    }


def heading_step(out: Path) -> dict[str, float]:
    v = JSBSimMultirotor()
    v.reset(0.0, 0.0, 0.0, altitude_m=ALT_M, speed_m_s=SPEED_M_S)
    v.step(2.0)
    target = math.pi / 2
    v.set_cruise(target, SPEED_M_S, ALT_M)
    t, yaw, course, speed, roll = [], [], [], [], []
    for _ in range(500):
        s = v.step(0.02)
        t.append(s.time_s - 2.0)
        yaw.append(s.yaw_rad)
        course.append(math.atan2(s.velocity_east_m_s, s.velocity_north_m_s))
        speed.append(s.ground_speed_m_s)
        roll.append(s.roll_rad)
    t_a, yaw_a = np.array(t), np.unwrap(np.array(yaw))
    err = np.abs(yaw_a - target)

    def settle(tol: float) -> float:
        outside = np.flatnonzero(err > tol)
        return float(t_a[outside[-1] + 1]) if len(outside) else 0.0

    # The aligned kinematic model on the same step, for the plot.
    kin = KinematicFleet(1, ALIGNED)
    kin.reset(np.array([True]), np.zeros(1), np.zeros(1), np.zeros(1))
    kin_yaw = [float(kin.step(np.array([target]), 0.02).yaw_rad[0]) for _ in t]
    plt = _plt()
    fig, ax = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    ax[0].plot(t_a, np.degrees(yaw_a), label="JSBSim F450 yaw")
    ax[0].plot(t_a, np.degrees(np.unwrap(course)), ":", label="JSBSim course over ground")
    ax[0].plot(t_a, np.degrees(kin_yaw), "--", label="aligned kinematic model")
    ax[0].axhline(90, color="k", lw=0.5)
    ax[0].axhspan(85, 95, color="g", alpha=0.1, label="±5°")
    ax[0].set_ylabel("heading (deg)")
    ax[0].legend()
    ax[0].set_title("90° heading step at 5 m/s, 90 m")
    ax[1].plot(t_a, speed, label="ground speed (m/s)")
    ax[1].plot(t_a, np.degrees(roll), label="roll (deg)")
    ax[1].set_xlabel("time after the step (s)")
    ax[1].legend()
    fig.tight_layout()
    fig.savefig(out / "heading_step.png", dpi=110)
    plt.close(fig)
    course_a = np.unwrap(np.array(course))
    outside = np.flatnonzero(np.abs(course_a - target) > math.radians(5))
    return {
        "settle_5deg_s": settle(math.radians(5)),
        "course_settle_5deg_s": float(t_a[outside[-1] + 1]) if len(outside) else 0.0,
        "settle_1deg_s": settle(math.radians(1)),
        "overshoot_pct": 100 * max(0.0, float(yaw_a.max() - target)) / target,
        "peak_yaw_rate_deg_s": float(np.degrees(np.max(np.abs(np.diff(yaw_a)) / 0.02))),
        "min_speed_in_turn_m_s": float(min(speed)),
    }


def takeoff_landing(out: Path) -> dict[str, float]:
    v = JSBSimMultirotor()
    v.reset(0.0, 0.0, 0.0)
    v.takeoff(ALT_M)
    t: list[float] = []
    alt: list[float] = []
    phase_changes: dict[str, float] = {}
    prev = FlightPhase.LANDED
    for _ in range(4000):
        s = v.step(0.1)
        t.append(s.time_s)
        alt.append(s.altitude_m)
        if s.phase is not prev:
            phase_changes.setdefault(s.phase.value, s.time_s)
            prev = s.phase
        if s.phase is FlightPhase.HOLD and s.time_s > phase_changes["hold"] + 5.0:
            break
    v.land()
    land_start = v.state.time_s
    for _ in range(4000):
        s = v.step(0.1)
        t.append(s.time_s)
        alt.append(s.altitude_m)
        if s.landed:
            break
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 3.5))
    ax.plot(t, alt)
    ax.axvline(land_start, color="k", lw=0.5)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("altitude above ground (m)")
    ax.set_title("take-off to 90 m, hold, land (JSBSim F450)")
    fig.tight_layout()
    fig.savefig(out / "takeoff_landing.png", dpi=110)
    plt.close(fig)
    return {
        "takeoff_to_hold_s": phase_changes["hold"],
        "hold_alt_m": alt[int(round((phase_changes["hold"] + 4.0) / 0.1))],
        "land_duration_s": s.time_s - land_start,
        "landed": float(s.landed),
        "final_alt_m": s.altitude_m,
        "battery_remaining": s.battery_remaining,
    }


def overhead(repeats: int) -> dict[str, float]:
    v = JSBSimMultirotor()
    v.reset(0.0, 0.0, 0.0, altitude_m=ALT_M, speed_m_s=SPEED_M_S)
    fdm = v._fdm
    assert fdm is not None
    steps = int(round(PERIOD_S / v.dt_s))
    rng = np.random.default_rng(0)
    env_s, bare_s = [], []
    for _ in range(repeats):  # adjacent pairs see the same machine load
        t0 = time.thread_time()
        v.set_cruise(v.state.yaw_rad + rng.uniform(-1, 1) * MAX_TURN_RAD, SPEED_M_S, ALT_M)
        v.step(PERIOD_S)
        env_s.append(time.thread_time() - t0)
        t0 = time.thread_time()
        for _ in range(steps):
            fdm.run()
        bare_s.append(time.thread_time() - t0)
    resets = []
    for _ in range(500):
        t0 = time.perf_counter()
        v.reset(0.0, 0.0, 0.0, altitude_m=ALT_M, speed_m_s=SPEED_M_S)
        resets.append(time.perf_counter() - t0)
    me, mb = statistics.median(env_s), statistics.median(bare_s)
    return {
        "env_step_cpu_ms_median": 1e3 * me,
        "bare_run_cpu_ms_median": 1e3 * mb,
        "ratio_of_medians": me / mb,
        "median_pair_ratio": statistics.median(e / b for e, b in zip(env_s, bare_s, strict=True)),
        "env_steps_per_cpu_s": 1.0 / me,
        "reset_ms_median": 1e3 * statistics.median(resets),
        "reset_ms_p95": 1e3 * float(np.percentile(resets, 95)),
    }


def command_sequences(n_seq: int, n_steps: int, seed: int) -> np.ndarray:
    """(n_seq, n_steps) absolute heading commands, each at most 45 deg from the last."""
    rng = np.random.default_rng(seed)
    start = rng.uniform(-math.pi, math.pi, size=(n_seq, 1))
    turns = rng.uniform(-MAX_TURN_RAD, MAX_TURN_RAD, size=(n_seq, n_steps))
    return np.asarray(wrap_pi(start + np.cumsum(turns, axis=1)))


def speed_sequences(n_seq: int, n_steps: int, seed: int) -> np.ndarray:
    """(n_seq, n_steps) ground-speed commands as collision prevention gives them.

    Each command is held for 2-6 steps; a new one is the cruise speed or, as often, a
    braked speed uniform in [0, cruise] (a stop included).
    """
    rng = np.random.default_rng(seed)
    out = np.empty((n_seq, n_steps))
    for i in range(n_seq):
        k = 0
        while k < n_steps:
            v = SPEED_M_S if rng.random() < 0.5 else float(rng.uniform(0.0, SPEED_M_S))
            hold = int(rng.integers(2, 7))
            out[i, k : k + hold] = v
            k += hold
    return out


def fly_jsbsim(cmds: np.ndarray, speeds: np.ndarray | None = None) -> tuple[np.ndarray, ...]:
    """North, east, yaw, ground speed (n_seq, n_steps + 1) of JSBSim flights from cmd[0].

    ``speeds`` (n_seq, n_steps) are the ground-speed commands (the cruise speed if None).
    """
    n_seq, n_steps = cmds.shape
    north, east, yaw, speed = (np.zeros((n_seq, n_steps + 1)) for _ in range(4))
    v = JSBSimMultirotor()
    for i in range(n_seq):
        s = v.reset(0.0, 0.0, float(cmds[i, 0]), altitude_m=ALT_M, speed_m_s=SPEED_M_S)
        north[i, 0], east[i, 0], yaw[i, 0], speed[i, 0] = (
            s.north_m, s.east_m, s.yaw_rad, s.ground_speed_m_s)  # fmt: skip
        for k in range(n_steps):
            v_cmd = SPEED_M_S if speeds is None else float(speeds[i, k])
            v.set_cruise(float(cmds[i, k]), v_cmd, ALT_M)
            s = v.step(PERIOD_S)
            north[i, k + 1], east[i, k + 1], yaw[i, k + 1] = s.north_m, s.east_m, s.yaw_rad
            speed[i, k + 1] = s.ground_speed_m_s
    return north, east, yaw, speed


def fly_kinematic(cmds: np.ndarray, params: KinematicParams, speeds: np.ndarray | None = None):
    """The kinematic model on the same commands as :func:`fly_jsbsim`."""
    n_seq, n_steps = cmds.shape
    kin = KinematicFleet(n_seq, params)
    s = kin.reset(np.ones(n_seq, bool), np.zeros(n_seq), np.zeros(n_seq), cmds[:, 0].copy())
    north, east, yaw, speed = (np.zeros((n_seq, n_steps + 1)) for _ in range(4))
    north[:, 0], east[:, 0], yaw[:, 0] = s.north_m, s.east_m, s.yaw_rad
    speed[:, 0] = kin.ground_speed_m_s
    for k in range(n_steps):
        s = kin.step(cmds[:, k], PERIOD_S, None if speeds is None else speeds[:, k])
        north[:, k + 1], east[:, k + 1], yaw[:, k + 1] = s.north_m, s.east_m, s.yaw_rad
        speed[:, k + 1] = kin.ground_speed_m_s
    return north, east, yaw, speed


def divergence(ref, other) -> tuple[np.ndarray, np.ndarray]:
    """Mean position error (m) and mean |heading error| (deg) per step, over sequences."""
    pos = np.hypot(ref[0] - other[0], ref[1] - other[1]).mean(axis=0)
    head = np.degrees(np.abs(wrap_pi(ref[2] - other[2]))).mean(axis=0)
    return pos, head


def _divergence_figures(key: str, pos: np.ndarray, head: np.ndarray) -> dict[str, float]:
    """A model's position error after 10 and 25 steps and its mean heading error."""
    return {
        f"{key}_pos_err_m_at_10": float(pos[10]),
        f"{key}_pos_err_m_at_25": float(pos[25]),
        f"{key}_mean_heading_err_deg": float(head[1:].mean()),
    }


def _plot_divergence(
    path: Path,
    curves: dict[str, tuple[np.ndarray, ...]],
    ylabels: tuple[str, ...],
    title: str,
    width_in: float,
) -> None:
    """One panel per error (``ylabels``), one line per model, over the control steps."""
    plt = _plt()
    fig, ax = plt.subplots(1, len(ylabels), figsize=(width_in, 3.8))
    for name, ys in curves.items():
        for a, y in zip(ax, ys, strict=True):
            a.plot(y, label=name)
    for a, ylabel in zip(ax, ylabels, strict=True):
        a.set_xlabel("control step (1 s)")
        a.set_ylabel(ylabel)
    ax[0].legend()
    ax[0].set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def alignment(out: Path, seed: int) -> dict[str, float]:
    fit_cmds = command_sequences(24, 25, seed)
    ref = fly_jsbsim(fit_cmds)
    best = (math.inf, 0.0, 0.0)
    for tau in np.arange(0.05, 1.501, 0.05):
        for rate in np.arange(0.40, 1.201, 0.02):
            p = KinematicParams(turn_time_constant_s=float(tau), max_yaw_rate_rad_s=float(rate))
            pos, head = divergence(ref, fly_kinematic(fit_cmds, p))
            # 1 rad of heading error moves the next step's position by speed * period.
            cost = float(pos.mean() + SPEED_M_S * PERIOD_S * np.radians(head).mean())
            if cost < best[0]:
                best = (cost, float(tau), float(rate))
    _, tau, rate = best
    # Validate on fresh sequences: fitted, shipped constant, and the paper's eq. 8.
    val_cmds = command_sequences(24, 25, seed + 1)
    ref = fly_jsbsim(val_cmds)
    models = {
        "fitted": KinematicParams(turn_time_constant_s=tau, max_yaw_rate_rad_s=rate),
        "shipped": ALIGNED,
        "eq8": KinematicParams(),
    }
    res: dict[str, float] = {"fit_turn_time_constant_s": tau, "fit_max_yaw_rate_rad_s": rate}
    curves: dict[str, tuple[np.ndarray, ...]] = {}
    for name, p in models.items():
        pos, head = divergence(ref, fly_kinematic(val_cmds, p))
        res.update(_divergence_figures(name, pos, head))
        curves[name] = (pos, head)
    _plot_divergence(
        out / "alignment.png",
        curves,
        ("mean position error vs JSBSim (m)", "mean |heading error| (deg)"),
        "kinematic model vs JSBSim, same commands",
        width_in=10,
    )
    return res


def speed_alignment(out: Path, seed: int) -> dict[str, float]:
    """Fit the kinematic speed state to JSBSim under braking; validate on fresh sequences."""

    def params(accel: float, lateral: float) -> KinematicParams:
        return dataclasses.replace(ALIGNED, accel_max_m_s2=accel, lateral_accel_max_m_s2=lateral)

    def cost(ref, other) -> float:
        pos, head = divergence(ref, other)
        speed = np.abs(ref[3] - other[3]).mean()
        return float(pos.mean() + SPEED_M_S * PERIOD_S * np.radians(head).mean()
                     + PERIOD_S * speed)  # fmt: skip

    fit = (command_sequences(24, 25, seed + 10), speed_sequences(24, 25, seed + 10))
    ref = fly_jsbsim(*fit)
    best = (math.inf, 0.0, 0.0)
    for accel in np.arange(1.0, 6.01, 0.25):
        for lateral in np.arange(1.0, 8.01, 0.25):
            c = cost(ref, fly_kinematic(fit[0], params(float(accel), float(lateral)), fit[1]))
            if c < best[0]:
                best = (c, float(accel), float(lateral))
    _, accel, lateral = best
    env = EnvConfig()
    models = {
        "fitted": params(accel, lateral),
        "env default": params(env.kinematic_accel_max_m_s2, env.kinematic_lateral_accel_max_m_s2),
        "instant speed": params(math.inf, math.inf),
    }
    val = (command_sequences(24, 25, seed + 11), speed_sequences(24, 25, seed + 11))
    ref = fly_jsbsim(*val)
    res: dict[str, float] = {"fit_accel_max_m_s2": accel, "fit_lateral_accel_max_m_s2": lateral}
    curves: dict[str, tuple[np.ndarray, ...]] = {}
    for name, p in models.items():
        other = fly_kinematic(val[0], p, val[1])
        pos, head = divergence(ref, other)
        speed = np.abs(ref[3] - other[3]).mean(axis=0)
        key = name.replace(" ", "_")
        res.update(_divergence_figures(key, pos, head))
        res[f"{key}_mean_speed_err_m_s"] = float(speed[1:].mean())
        curves[name] = (pos, head, speed)
    whats = ("position error (m)", "|heading error| (deg)", "|ground-speed error| (m/s)")
    _plot_divergence(
        out / "speed_alignment.png",
        curves,
        tuple(f"mean {what} vs JSBSim" for what in whats),
        "kinematic speed state vs JSBSim, braking commands",
        width_in=14,
    )
    return res


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="runs/bench-jsbsim", help="directory for the PNG plots")
    ap.add_argument("--minutes", type=float, default=5.0, help="simulated cruise minutes")
    ap.add_argument("--repeats", type=int, default=200, help="overhead timing pairs (1 s each)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    cpu = platform.processor() or platform.machine()
    print(f"# JSBSim bench on {cpu}, python {sys.version.split()[0]}")

    def show(title: str, d: dict[str, float]) -> None:
        print(f"## {title}")
        for k, v in d.items():
            print(f"  {k:32s} {v:10.4g}")

    show(f"cruise hold, {args.minutes:g} min, calm", cruise_hold(args.minutes, args.seed))
    show(
        f"cruise hold, {args.minutes:g} min, wind (-4, 3, 0) m/s + moderate turbulence",
        cruise_hold(
            args.minutes, args.seed, wind_ned_m_s=(-4.0, 3.0, 0.0), turbulence="moderate", seed=1
        ),
    )
    show("90 deg heading step", heading_step(out))
    show("take-off / hold / land", takeoff_landing(out))
    show("overhead (env-style step vs bare fdm.run loop, same simulated seconds)",
         overhead(args.repeats))  # fmt: skip
    show(
        "kinematic alignment (fit on 24 x 25 steps, validated on 24 fresh)",
        alignment(out, args.seed),
    )
    show(
        "speed alignment, braking (fit on 24 x 25 steps, validated on 24 fresh)",
        speed_alignment(out, args.seed),
    )
    print(f"plots in {out}/")


if __name__ == "__main__":
    main()
