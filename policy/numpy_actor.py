"""Network sizes and the actor evaluated in plain numpy (no torch import).

The companion computer flies with :class:`NumpyActor` through :class:`policy.PolicyRunner`;
it must not need torch. The torch networks of the learner are in :mod:`policy.networks`.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from uav_errors import UsageError


@dataclass(frozen=True)
class NetConfig:
    """Sizes of the actor and critic.

    Attributes:
        obs_dim: observation size (12 for the city env).
        act_dim: action size (1: normalised steering).
        fc1: first fully connected layer width (paper 400).
        fc2: second fully connected layer width (paper 300).
        rnn: LSTM width, or the third FC width when not recurrent (paper 300).
        recurrent: LSTM networks (Fast-RDPG, RDPG) or feed-forward (DDPG).

    """

    obs_dim: int = 12
    act_dim: int = 1
    fc1: int = 400
    fc2: int = 300
    rnn: int = 300
    recurrent: bool = True

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (for checkpoints and exported policies)."""
        return asdict(self)

    @staticmethod
    def from_dict(data: dict[str, Any]) -> NetConfig:
        """Inverse of :meth:`to_dict`; unknown or missing keys are a UsageError."""
        try:
            return NetConfig(**data)
        except TypeError as exc:
            raise UsageError(f"network config {data!r} is not valid: {exc}") from None


class NumpyActor:
    """The actor evaluated in plain numpy for one vehicle (acting < 0.1 ms).

    Built from an :class:`Actor`'s ``state_dict`` converted to float64 arrays; it matches
    the torch actor to ~1e-7.
    """

    def __init__(self, cfg: NetConfig, weights: dict[str, np.ndarray]) -> None:
        """Take the sizes and a ``{name: array}`` copy of ``Actor.state_dict()``."""
        self.cfg = cfg
        try:
            w = {k: np.asarray(v, dtype=np.float64) for k, v in weights.items()}
            self.w1, self.b1 = w["body.fc1.weight"], w["body.fc1.bias"]
            self.w2, self.b2 = w["body.fc2.weight"], w["body.fc2.bias"]
            if cfg.recurrent:
                self.w_ih = w["body.cell.weight_ih"]
                self.w_hh = w["body.cell.weight_hh"]
                self.b_cell = w["body.cell.bias_ih"] + w["body.cell.bias_hh"]
            else:
                self.w3, self.b3 = w["body.fc3.weight"], w["body.fc3.bias"]
            self.wo, self.bo = w["out.weight"], w["out.bias"]
        except KeyError as exc:
            raise UsageError(f"policy weights lack {exc.args[0]!r}") from None
        in_dim = cfg.obs_dim + (cfg.act_dim if cfg.recurrent else 0)
        if self.w1.shape != (cfg.fc1, in_dim) or self.wo.shape != (cfg.act_dim, cfg.rnn):
            raise UsageError(
                f"policy weights do not match the network config (fc1 {self.w1.shape}, "
                f"expected {(cfg.fc1, in_dim)})"
            )

    def step(
        self, obs: np.ndarray, prev_act: np.ndarray, h: np.ndarray, c: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One step: ``(action, h, c)`` from obs and the carried state.

        Shapes: obs (..., obs_dim), prev_act (..., act_dim), h and c (..., rnn); a single
        vehicle uses 1-D arrays, a batch of N vehicles (N, ...).
        """
        x = np.concatenate([obs, prev_act], axis=-1) if self.cfg.recurrent else obs
        z = np.maximum(x @ self.w1.T + self.b1, 0.0)
        z = np.maximum(z @ self.w2.T + self.b2, 0.0)
        if self.cfg.recurrent:
            gates = z @ self.w_ih.T + h @ self.w_hh.T + self.b_cell
            i, f, g, o = np.split(gates, 4, axis=-1)
            c = _sigmoid(f) * c + _sigmoid(i) * np.tanh(g)
            h = _sigmoid(o) * np.tanh(c)
            z = h
        else:
            z = np.maximum(z @ self.w3.T + self.b3, 0.0)
        return np.tanh(z @ self.wo.T + self.bo), h, c


def _sigmoid(x: np.ndarray) -> np.ndarray:
    return 0.5 * (np.tanh(0.5 * x) + 1.0)
