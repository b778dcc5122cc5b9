"""Gymnasium registration of the city navigation environment."""

from __future__ import annotations

ENV_ID = "uav_companion/CityNav-v0"


def register_envs() -> None:
    """Register ``uav_companion/CityNav-v0`` (idempotent)."""
    import gymnasium

    if ENV_ID in gymnasium.registry:
        return
    gymnasium.register(
        id=ENV_ID,
        entry_point="fdm.gym_env:CityNavEnv",
        vector_entry_point="fdm.gym_env:CityNavVecEnv",
        disable_env_checker=False,
    )
