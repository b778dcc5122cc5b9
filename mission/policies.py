"""Choosing the policy a mission flies: the shipped/trained one, or the development fallback."""

from __future__ import annotations

from typing import Any

from fdm.config import EnvConfig
from mission.companion import PolicyRunner
from mission.fallback import DirectPolicy, ReactivePolicy
from uav_errors import UsageError

#: Name of the hand-written development policy (never the shipped flight).
REACTIVE = "reactive"
#: Straight to the destination, no avoidance (crash tests, baselines).
DIRECT = "direct"


def load_runner(name_or_path: str, max_turn_rad: float) -> PolicyRunner:
    """A policy runner for ``name_or_path`` (``policy.load_policy``; ``reactive`` = fallback).

    Raises :class:`UsageError` when the policy cannot be loaded.
    """
    if name_or_path == REACTIVE:
        return ReactivePolicy(max_turn_rad=max_turn_rad)
    if name_or_path == DIRECT:
        return DirectPolicy(max_turn_rad=max_turn_rad)
    try:
        from policy import load_policy  # type: ignore[attr-defined]
    except ImportError:
        raise UsageError(
            f"policy {name_or_path!r}: no trained policy loader in this version "
            f"(policy.load_policy); use policy: {REACTIVE} for a development flight"
        ) from None
    try:
        runner: Any = load_policy(name_or_path)
    except UsageError:
        raise
    except (OSError, ValueError, KeyError, RuntimeError) as exc:
        raise UsageError(f"policy {name_or_path!r}: cannot load ({exc})") from None
    from fdm.env import OBS_DIM

    size = getattr(runner, "obs_dim", OBS_DIM)
    if size != OBS_DIM:
        raise UsageError(
            f"policy {name_or_path!r} reads {size} observation values; the companion flies the "
            f"paper's nine range finders ({OBS_DIM} values)"
        )
    return runner  # type: ignore[no-any-return]


def policy_env_config(runner: object) -> EnvConfig | None:
    """The EnvConfig a loaded policy was trained with, if it carries one.

    Exported policies carry the training environment's keyword arguments in
    ``runner.meta["env"]`` (preset + overrides); the observation normalisation and the
    maximum turn per step must be the trained ones, so the companion rebuilds that config.
    """
    meta = getattr(runner, "meta", None)
    env = meta.get("env") if isinstance(meta, dict) else None
    if isinstance(env, dict):
        from fdm.config import make_config

        kw = {k: v for k, v in env.items() if k != "preset"}
        try:
            return make_config(str(env.get("preset", "default")), **kw)
        except (UsageError, TypeError, ValueError):
            return None
    return None
