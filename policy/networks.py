"""Actor and critic networks (paper Fig. 4) in torch, for the learner.

Both networks have the same shape: ``FC(fc1) -> ReLU -> FC(fc2) -> ReLU -> LSTM(rnn) -> out``.

* Actor ``mu_theta(h_t)``: the input at step ``t`` is ``[o_t, a_{t-1}]`` with ``a_{-1} = 0``
  (Fig. 4), output ``tanh`` in ``[-1, 1]``.
* Critic ``Q_omega(h_t, a_t)``: the input at step ``t`` is ``[o_t, a_t]``; the LSTM output
  after step ``t`` is ``Q(h_t, a_t)`` because ``h_t = (o_0, a_0, ..., o_t)``.
* Feed-forward variant (DDPG): the LSTM is replaced by ``FC(rnn) -> ReLU`` and the actor
  sees ``o_t`` only.

The LSTM is unrolled by hand (input projection for all steps in one matmul, then one
``h @ W_hh`` per step) so that the learner gets the cell state after *every* step: the
targets ``Q'(h_{t+1}, mu'(h_{t+1}))`` and the actor objective ``Q(h_t, mu(h_t))`` are then
one extra batched cell step from those states (see :mod:`policy.algos`).
"""

from __future__ import annotations

import torch
from torch import nn

from policy.numpy_actor import NetConfig

__all__ = ["Actor", "Body", "Critic", "NetConfig", "State"]

#: (h, c) of an LSTM, each (..., rnn); ``None`` for the feed-forward variant.
State = tuple[torch.Tensor, torch.Tensor] | None


class Body(nn.Module):
    """``FC -> ReLU -> FC -> ReLU -> (LSTM | FC -> ReLU)`` shared by actor and critic."""

    def __init__(self, in_dim: int, cfg: NetConfig) -> None:
        """Build the layers for inputs of size ``in_dim``."""
        super().__init__()
        self.recurrent = cfg.recurrent
        self.fc1 = nn.Linear(in_dim, cfg.fc1)
        self.fc2 = nn.Linear(cfg.fc1, cfg.fc2)
        if cfg.recurrent:
            self.cell = nn.LSTMCell(cfg.fc2, cfg.rnn)
        else:
            self.fc3 = nn.Linear(cfg.fc2, cfg.rnn)
        self.rnn = cfg.rnn

    def features(self, x: torch.Tensor) -> torch.Tensor:
        """The two FC layers, applied to the last axis of ``x`` (any leading shape)."""
        return torch.relu(self.fc2(torch.relu(self.fc1(x))))

    def unroll(self, feat: torch.Tensor, cell_states: bool = False) -> tuple[torch.Tensor, State]:
        """Run over a sequence ``feat`` (B, T, fc2) from a zero state.

        Returns ``(h, state)``: ``h`` (B, T, rnn) is the output after each step. With
        ``cell_states`` the LSTM is unrolled step by step and ``state = (h, c)`` holds the
        cell state after every step too (needed by the Fig. 4 critic's extra steps);
        otherwise the fused ``torch.lstm`` kernel runs (about 2x faster) and ``state`` is
        None. Feed-forward: ``(relu(fc3(feat)), None)``.
        """
        if not self.recurrent:
            return torch.relu(self.fc3(feat)), None
        cell = self.cell
        batch, steps, _ = feat.shape
        if not cell_states:
            zero = feat.new_zeros(1, batch, self.rnn)
            weights = [cell.weight_ih, cell.weight_hh, cell.bias_ih, cell.bias_hh]
            out, _, _ = torch.lstm(
                feat, (zero, zero), weights, True, 1, 0.0, self.training, False, True
            )
            return out, None
        gates_x = torch.nn.functional.linear(feat, cell.weight_ih, cell.bias_ih + cell.bias_hh)
        h = feat.new_zeros(batch, self.rnn)
        c = feat.new_zeros(batch, self.rnn)
        hs, cs = [], []
        w_hh_t = cell.weight_hh.t()
        for t in range(steps):
            gates = gates_x[:, t] + h @ w_hh_t
            i, f, g, o = gates.chunk(4, dim=-1)
            c = torch.sigmoid(f) * c + torch.sigmoid(i) * torch.tanh(g)
            h = torch.sigmoid(o) * torch.tanh(c)
            hs.append(h)
            cs.append(c)
        h_all = torch.stack(hs, dim=1)
        return h_all, (h_all, torch.stack(cs, dim=1))

    def step(self, feat: torch.Tensor, state: State) -> tuple[torch.Tensor, State]:
        """One step from ``state`` (any leading shape, matching ``feat``'s leading shape).

        ``state=None`` for a recurrent body means the zero state.
        """
        if not self.recurrent:
            return torch.relu(self.fc3(feat)), None
        lead = feat.shape[:-1]
        flat = feat.reshape(-1, feat.shape[-1])
        if state is None:
            hc = None
        else:
            hc = (state[0].reshape(-1, self.rnn), state[1].reshape(-1, self.rnn))
        h, c = self.cell(flat, hc)
        h = h.reshape(*lead, self.rnn)
        c = c.reshape(*lead, self.rnn)
        return h, (h, c)


def _small_init(layer: nn.Linear, bound: float = 3e-3) -> None:
    nn.init.uniform_(layer.weight, -bound, bound)
    nn.init.uniform_(layer.bias, -bound, bound)


class Actor(nn.Module):
    """Deterministic policy ``mu_theta``; per-step input ``[o_t, a_{t-1}]`` (or ``o_t``)."""

    def __init__(self, cfg: NetConfig) -> None:
        """Build an actor of the given sizes."""
        super().__init__()
        self.cfg = cfg
        in_dim = cfg.obs_dim + (cfg.act_dim if cfg.recurrent else 0)
        self.body = Body(in_dim, cfg)
        self.out = nn.Linear(cfg.rnn, cfg.act_dim)
        _small_init(self.out)

    def inputs(self, obs: torch.Tensor, prev_act: torch.Tensor) -> torch.Tensor:
        """The per-step input vector from an observation and the previous action.

        Entries of ``obs`` beyond ``obs_dim`` (a privileged critic's extra inputs, stored
        with the observation in the replay) are not the actor's and are dropped.
        """
        obs = obs[..., : self.cfg.obs_dim]
        return torch.cat([obs, prev_act], dim=-1) if self.cfg.recurrent else obs

    def head(self, h: torch.Tensor) -> torch.Tensor:
        """Output layer: action in [-1, 1]."""
        return torch.tanh(self.out(h))

    def unroll(
        self, obs: torch.Tensor, prev_act: torch.Tensor, cell_states: bool = False
    ) -> tuple[torch.Tensor, State]:
        """Actions ``mu(h_t)`` (B, T, act_dim) for every step of a window, and the states."""
        h, state = self.body.unroll(self.body.features(self.inputs(obs, prev_act)), cell_states)
        return self.head(h), state

    def step(
        self, obs: torch.Tensor, prev_act: torch.Tensor, state: State
    ) -> tuple[torch.Tensor, State]:
        """One acting step from ``state`` (None = start of an episode)."""
        h, state = self.body.step(self.body.features(self.inputs(obs, prev_act)), state)
        return self.head(h), state


class Critic(nn.Module):
    """Action value ``Q_omega(h_t, a_t)``, in one of two layouts.

    * ``"fig4"`` (paper Fig. 4): per-step input ``[o_t, a_t]`` through FC, FC, LSTM, out;
      ``Q(h_t, a_t)`` is the output after step t. Other actions at t need one extra LSTM
      step from the state after t-1 (:meth:`step`).
    * ``"late-action"``: the LSTM reads ``[o_t, a_{t-1}]`` exactly like the actor (so its
      output summarises ``h_t``) and the action joins after it:
      ``Q = out(relu(FC([z_t, a_t])))``. Any action at any step is then one small head
      evaluation, and every unroll uses the fused kernel: ~2x cheaper updates.
    """

    def __init__(self, cfg: NetConfig, layout: str = "fig4", extra_obs: int = 0) -> None:
        """Build a critic of the given sizes and layout.

        ``extra_obs`` privileged entries follow the observation in its input (an
        asymmetric critic that knows what the actor cannot; 0 in the paper).
        """
        super().__init__()
        if layout not in ("fig4", "late-action"):
            raise ValueError(f"critic layout must be 'fig4' or 'late-action', not {layout!r}")
        self.cfg = cfg
        self.layout = layout
        self.body = Body(cfg.obs_dim + extra_obs + cfg.act_dim, cfg)
        if layout == "late-action":
            self.mix = nn.Linear(cfg.rnn + cfg.act_dim, cfg.fc2)
            self.out = nn.Linear(cfg.fc2, 1)
        else:
            self.out = nn.Linear(cfg.rnn, 1)
        _small_init(self.out)

    # -- "fig4" ---------------------------------------------------------------------------

    def unroll(
        self, obs: torch.Tensor, act: torch.Tensor, cell_states: bool = True
    ) -> tuple[torch.Tensor, State]:
        """Fig. 4: ``Q(h_t, a_t)`` (B, T) for every step, and the states after each step."""
        h, state = self.body.unroll(self.body.features(torch.cat([obs, act], dim=-1)), cell_states)
        return self.out(h).squeeze(-1), state

    def step(self, obs: torch.Tensor, act: torch.Tensor, state: State) -> torch.Tensor:
        """Fig. 4: ``Q`` after one more step from ``state`` (any leading shape)."""
        h, _ = self.body.step(self.body.features(torch.cat([obs, act], dim=-1)), state)
        return self.out(h).squeeze(-1)

    # -- "late-action" --------------------------------------------------------------------

    def history(self, obs: torch.Tensor, prev_act: torch.Tensor) -> torch.Tensor:
        """Late-action: ``z_t`` (B, T, rnn) summarising ``h_t`` from ``[o_t, a_{t-1}]``."""
        z, _ = self.body.unroll(self.body.features(torch.cat([obs, prev_act], dim=-1)))
        return z

    def value(self, z: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """Late-action: ``Q(h_t, a)`` (B, T) from the history summary and an action."""
        return self.out(torch.relu(self.mix(torch.cat([z, act], dim=-1)))).squeeze(-1)
