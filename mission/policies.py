"""Choosing the policy a mission flies: the shipped/trained one, or the development fallback."""

from __future__ import annotations

from typing import Any

from fdm.errors import UsageError
from mission.companion import PolicyRunner
from mission.fallback import ReactivePolicy

#: Name of the hand-written development policy (never the shipped flight).
REACTIVE = "reactive"


def load_runner(name_or_path: str, max_turn_rad: float) -> PolicyRunner:
    """A policy runner for ``name_or_path`` (``policy.load_policy``; ``reactive`` = fallback).

    Raises :class:`UsageError` when the policy cannot be loaded.
    """
    if name_or_path == REACTIVE:
        return ReactivePolicy(max_turn_rad=max_turn_rad)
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
    return runner  # type: ignore[no-any-return]


def policy_env_config(runner: object) -> object | None:
    """The EnvConfig a loaded policy was trained with, if it carries one."""
    for attr in ("env_config", "env_cfg", "config", "cfg"):
        cfg = getattr(runner, attr, None)
        if cfg is not None and hasattr(cfg, "range_max_m") and hasattr(cfg, "max_turn_rad"):
            return cfg
    return None
