"""A fixed-seed rollout of the fused kinematic step, to compare two versions exactly.

Flies ``CityNavVecEnv`` (fused step) for ``--steps`` steps in four settings (default
preset, the paper preset, noisy ranges with GPS dropouts, the collision limiter on), 6
lanes each (and 40 lanes, the parallel kernel, for the default preset), and saves every
observation, reward, end flag and state array of the core (``tests.test_env``)::

    PYTHONPATH=/work/main python bench/navstep_trace.py --out before.npz
    PYTHONPATH=$PWD      python bench/navstep_trace.py --out after.npz --compare before.npz

``--compare`` exits 1 unless every array is identical (``rtol = 0``, NaN equal to NaN).
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

import numpy as np
from trace_compare import save_and_compare

from fdm.env import CityNavVecEnv

SETTINGS: dict[str, tuple[int, dict[str, Any]]] = {
    "default": (6, {}),
    "paper": (6, {"preset": "paper"}),
    "noisy": (6, {"gps_dropout_rate_per_s": 0.05, "range_noise_sigma_m": 0.5}),
    "collision": (6, {"collision.enabled": True}),
    "parallel": (512, {"collision.enabled": True}),
}


def rollout(lanes: int, options: dict[str, Any], steps: int, seed: int) -> dict[str, np.ndarray]:
    """Per-step arrays of one fused rollout, stacked over the steps."""
    from tests.test_env import _state_arrays

    env = CityNavVecEnv(lanes, world="IV", max_steps=80, **options)
    assert env.core.fused_ok()
    env.core.fused = True
    obs, _ = env.reset(seed=seed)
    act = np.random.default_rng(seed).uniform(-1.5, 1.5, (steps, lanes, 1))
    act[::7, 0] = np.nan
    rows: list[list[np.ndarray]] = []
    for t in range(steps):
        obs, rew, term, trunc, _ = env.step(act[t].astype(np.float32))
        core: Any = env.core
        extra = [core.backend.ground_speed_m_s.copy(), core.limiter_active.copy(),
                 core.limiter_steps.copy()]  # fmt: skip
        rows.append([obs, rew, term, trunc, *_state_arrays(core), *extra])
    env.close()
    return {f"{k:02d}": np.stack([r[k] for r in rows]) for k in range(len(rows[0]))}


def main(argv: list[str] | None = None) -> int:
    """Write the trace; with ``--compare`` check it against an earlier one."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--compare", default=None)
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--seed", type=int, default=3)
    args = ap.parse_args(argv)
    arrays: dict[str, np.ndarray] = {}
    for name, (lanes, options) in SETTINGS.items():
        for key, arr in rollout(lanes, options, args.steps, args.seed).items():
            arrays[f"{name}/{key}"] = arr
    print(f"{len(arrays)} arrays, {sum(a.size for a in arrays.values())} values")
    return save_and_compare(arrays, args.out, args.compare)


if __name__ == "__main__":
    sys.exit(main())
