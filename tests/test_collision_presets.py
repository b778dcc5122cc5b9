"""Collision prevention is on in the ``default`` preset, off in ``paper``, and the configs
trained before that change still train what they trained (their collision block pinned off)."""

from __future__ import annotations

from typing import Any

import pytest

from fdm.config import CollisionConfig, make_config
from tests.test_config_files import DIGESTS, ROOT, _resolved

#: the runs that train with the limiter in the loop on purpose
WITH_LIMITER = {
    "configs/experiments/fast-rdpg-city-explore-brake.yaml",
    "configs/experiments/fast-rdpg-city-brake-finetune.yaml",
    "configs/experiments/fast-rdpg-city-explore-brake-finetune.yaml",
}


def test_default_preset_brakes_and_paper_preset_does_not() -> None:
    assert make_config("default").collision == CollisionConfig(enabled=True)
    assert make_config("paper").collision == CollisionConfig()
    assert not make_config("paper").collision.enabled
    assert not make_config("default", **{"collision.enabled": False}).collision.enabled  # type: ignore[arg-type]


def _env_config(env_kwargs: dict[str, Any]) -> Any:
    kw = dict(env_kwargs)
    return make_config(kw.pop("preset", "default"), **kw)


@pytest.mark.parametrize("name", sorted(DIGESTS))
def test_recorded_configs_keep_their_collision_setting(name: str) -> None:
    """Each config's env is what it was before the default preset turned the limiter on.

    The recorded env of a run trained before that (everything but ``WITH_LIMITER``) pins
    ``collision: {enabled: false}``, which resolves to the dataclass default: the whole
    EnvConfig is then the one the preset gave before the change.
    """
    cfg = _env_config(_resolved(ROOT / name)["env"])
    if name in WITH_LIMITER:
        assert cfg.collision == CollisionConfig(enabled=True)
    else:
        assert cfg.collision == CollisionConfig()
