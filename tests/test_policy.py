"""Tests of the learner, replay, checkpoints and the shipped-policy runner (toy POMDP)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from fdm.errors import UsageError
from policy import load_policy
from policy.algos import FIELD_BOUNDS, AlgoConfig, RecurrentDPG, preset
from policy.checkpoint import (
    check_compatible,
    export_policy,
    load_checkpoint,
    save_checkpoint,
)
from policy.evaluation import summarize, wilson_interval
from policy.networks import Actor
from policy.numpy_actor import NetConfig, NumpyActor
from policy.replay import EpisodeReplay
from policy.toy import CueCorridorVecEnv
from policy.trainer import TrainConfig, Trainer

torch.set_num_threads(1)


def toy_config(algo: str, episodes: int, seed: int = 1) -> TrainConfig:
    a = preset(algo, obs_dim=2)
    a = replace(
        a,
        net=replace(a.net, fc1=32, fc2=32, rnn=32),
        window_steps=8,
        burn_in_steps=0,
        batch_size=32,
        tau=0.01,
        lr_actor=1e-3,
        critic_weight_decay=0.0,
        learning_starts=200,
        replay_size=20_000,
        noise=0.3,
    )
    return TrainConfig(algo=a, num_envs=8, episodes=episodes, seed=seed, eval_every_episodes=0)


def toy_trainer(cfg: TrainConfig) -> Trainer:
    return Trainer(cfg, lambda n: CueCorridorVecEnv(n), obs_dim=2)


def toy_success(trainer: Trainer) -> float:
    recs = trainer.evaluate(CueCorridorVecEnv(10), 200, 2**31)
    return summarize(recs)["success"]["rate"]


# -- replay ---------------------------------------------------------------------------------


def fill_replay(replay: EpisodeReplay, steps: int, rng: np.random.Generator) -> None:
    """Random episode lengths per lane; obs[0] = episode id, obs[1] = step in episode."""
    n = replay.num_lanes
    ep_id = np.arange(n, dtype=np.float64)
    next_id = n
    t = np.zeros(n, np.int32)
    length = rng.integers(1, 12, size=n)
    for _ in range(steps):
        obs = np.stack([ep_id, t], axis=1).astype(np.float32)
        done = t + 1 >= length
        replay.add(
            obs,
            np.zeros((n, 1)),
            np.zeros((n, 1)),
            np.zeros(n),
            obs,
            done,
            done,
            t,
        )
        for i in np.nonzero(done)[0]:
            ep_id[i] = next_id
            next_id += 1
            length[i] = rng.integers(1, 12)
        t = np.where(done, 0, t + 1).astype(np.int32)


@pytest.mark.parametrize("steps", [50, 333])  # 333 > capacity: the ring has wrapped
def test_windows_never_cross_episode_boundaries(steps: int) -> None:
    rng = np.random.default_rng(0)
    replay = EpisodeReplay(num_lanes=3, capacity_per_lane=100, obs_dim=2, act_dim=1)
    fill_replay(replay, steps, rng)
    crossed_start = 0
    for _ in range(20):
        b = replay.sample_windows(64, window=6, burn_in=3, rng=rng)
        obs = b.obs.numpy()
        mask = b.loss_mask.numpy()
        for w in range(obs.shape[0]):
            valid = mask[w] > 0
            last = int(np.nonzero(valid)[0].max())
            ids = obs[w, : last + 1, 0]
            ts = obs[w, : last + 1, 1]
            assert np.all(ids == ids[0]), "a window mixes two episodes"
            assert np.all(np.diff(ts) == 1), "a window skips or repeats steps"
            if ts[0] == 0:
                crossed_start += 1
                assert valid[0], "a window starting an episode gets a loss from step 0"
            else:
                # burn-in; a window cut short by overwritten data keeps its last step
                assert not valid[: min(3, last)].any(), "mid-episode windows burn in"
    assert crossed_start > 0


def test_episode_sampling_returns_whole_episodes() -> None:
    rng = np.random.default_rng(1)
    replay = EpisodeReplay(num_lanes=2, capacity_per_lane=80, obs_dim=2, act_dim=1)
    fill_replay(replay, 200, rng)
    b = replay.sample_episodes(16, rng)
    obs, mask = b.obs.numpy(), b.loss_mask.numpy()
    for w in range(16):
        n = int(mask[w].sum())
        assert obs[w, 0, 1] == 0
        assert np.all(obs[w, :n, 0] == obs[w, 0, 0])
        assert np.all(obs[w, :n, 1] == np.arange(n))
        assert b.terminated.numpy()[w, n - 1] == 1


def test_replay_state_round_trip() -> None:
    rng = np.random.default_rng(2)
    a = EpisodeReplay(2, 50, 2, 1)
    fill_replay(a, 120, rng)
    b = EpisodeReplay(2, 50, 2, 1)
    b.load_state_dict(a.state_dict())
    ba = a.sample_windows(8, 4, 2, np.random.default_rng(5))
    bb = b.sample_windows(8, 4, 2, np.random.default_rng(5))
    for x, y in zip(ba, bb, strict=True):
        assert torch.equal(x, y)
    with pytest.raises(UsageError, match="lanes"):
        EpisodeReplay(3, 50, 2, 1).load_state_dict(a.state_dict())


# -- networks -------------------------------------------------------------------------------


@pytest.mark.parametrize("recurrent", [True, False])
def test_numpy_actor_matches_torch_unroll_and_step(recurrent: bool) -> None:
    cfg = NetConfig(obs_dim=5, fc1=16, fc2=12, rnn=8, recurrent=recurrent)
    torch.manual_seed(0)
    actor = Actor(cfg)
    for p in actor.parameters():  # make the output non-trivial
        p.data.normal_(0, 0.5)
    obs = torch.rand(1, 7, 5)
    prev = torch.cat([torch.zeros(1, 1, 1), torch.rand(1, 6, 1) * 2 - 1], dim=1)
    with torch.no_grad():
        seq, _ = actor.unroll(obs, prev)
    np_actor = NumpyActor(cfg, {k: v.numpy() for k, v in actor.state_dict().items()})
    h = c = np.zeros(8)
    state = None
    for t in range(7):
        a, h, c = np_actor.step(obs[0, t].numpy(), prev[0, t].numpy(), h, c)
        with torch.no_grad():
            a_t, state = actor.step(obs[:, t], prev[:, t], state)
        assert np.allclose(a, seq[0, t].numpy(), atol=1e-5)
        assert np.allclose(a, a_t[0].numpy(), atol=1e-5)


def test_table_i_typo_is_corrected_targets_track_their_own_nets() -> None:
    cfg = replace(
        AlgoConfig(net=NetConfig(obs_dim=2, fc1=8, fc2=8, rnn=8)), tau=0.5, learning_starts=0
    )
    learner = RecurrentDPG(cfg, seed=0)
    rng = np.random.default_rng(0)
    replay = EpisodeReplay(2, 40, 2, 1)
    fill_replay(replay, 30, rng)
    before = [p.clone() for p in learner.actor_target.parameters()]
    learner.update(learner.sample(replay, rng))
    for b, t, o in zip(
        before, learner.actor_target.parameters(), learner.actor.parameters(), strict=True
    ):
        assert torch.allclose(t, 0.5 * b + 0.5 * o, atol=1e-6)


# -- learning -------------------------------------------------------------------------------


def test_fast_rdpg_solves_the_memory_toy_and_ddpg_cannot() -> None:
    fast = toy_trainer(toy_config("fast-rdpg", 600))
    fast.run()
    ddpg = toy_trainer(toy_config("ddpg", 600))
    ddpg.run()
    s_fast, s_ddpg = toy_success(fast), toy_success(ddpg)
    assert s_fast >= 0.9, s_fast
    assert s_ddpg <= 0.6, s_ddpg


def test_rdpg_learns_the_toy() -> None:
    tr = toy_trainer(toy_config("rdpg", 600))
    tr.run()
    assert toy_success(tr) >= 0.8


def test_late_action_critic_learns_the_toy() -> None:
    cfg = toy_config("fast-rdpg", 600)
    cfg = replace(cfg, algo=replace(cfg.algo, critic_layout="late-action"))
    tr = toy_trainer(cfg)
    tr.run()
    assert toy_success(tr) >= 0.9


def test_td3_options_learn_the_toy_and_survive_resume(tmp_path: Path) -> None:
    cfg = toy_config("fast-rdpg", 600)
    td3 = replace(cfg.algo, twin_critics=True, target_noise=0.2, actor_delay=2)
    tr = toy_trainer(replace(cfg, algo=td3))
    tr.run()
    assert toy_success(tr) >= 0.9
    # the actor moved on every second update only
    assert tr.learner.num_updates > 0
    state = tr.state_dict()
    again = toy_trainer(replace(cfg, algo=td3))
    again.load_state_dict(state)
    c2_again, c2_tr = again.learner.critic2, tr.learner.critic2
    assert c2_again is not None and c2_tr is not None
    for p, q in zip(c2_again.parameters(), c2_tr.parameters(), strict=True):
        assert torch.equal(p, q)
    assert torch.equal(again.learner.noise_gen.get_state(), tr.learner.noise_gen.get_state())


def test_twin_target_is_the_smaller_critic_and_delay_holds_the_actor() -> None:
    net = NetConfig(obs_dim=2, fc1=8, fc2=8, rnn=8)
    cfg = replace(AlgoConfig(net=net), learning_starts=0, twin_critics=True, actor_delay=2)
    learner = RecurrentDPG(cfg, seed=0)
    rng = np.random.default_rng(0)
    replay = EpisodeReplay(2, 40, 2, 1)
    fill_replay(replay, 30, rng)
    batch = learner.sample(replay, rng)
    with torch.no_grad():
        a = torch.zeros_like(batch.act)
        q1 = learner._target_value(learner.critic_target, batch, a)
        assert learner.critic2_target is not None
        q2 = learner._target_value(learner.critic2_target, batch, a)
    assert not torch.allclose(q1, q2)  # two independently drawn critics
    actor0 = [p.clone() for p in learner.actor.parameters()]
    learner.update(batch)  # update 0: critic and actor
    actor1 = [p.clone() for p in learner.actor.parameters()]
    assert any(not torch.equal(x, y) for x, y in zip(actor0, actor1, strict=True))
    learner.update(batch)  # update 1: critic only
    assert all(torch.equal(x, y) for x, y in zip(actor1, learner.actor.parameters(), strict=True))
    with pytest.raises(UsageError, match="actor_delay"):
        AlgoConfig.from_dict({**cfg.to_dict(), "actor_delay": 0})


@pytest.mark.parametrize("layout", ["fig4", "late-action"])
def test_actor_delay_holds_the_actor_and_its_targets_for_both_critic_layouts(layout: str) -> None:
    net = NetConfig(obs_dim=2, fc1=8, fc2=8, rnn=8)
    cfg = replace(AlgoConfig(net=net), learning_starts=0, critic_layout=layout, actor_delay=3)
    learner = RecurrentDPG(cfg, seed=0)
    rng = np.random.default_rng(0)
    replay = EpisodeReplay(2, 40, 2, 1)
    fill_replay(replay, 30, rng)
    batch = learner.sample(replay, rng)

    def params(m: torch.nn.Module) -> list[torch.Tensor]:
        return [p.detach().clone() for p in m.parameters()]

    def same(before: list[torch.Tensor], m: torch.nn.Module) -> bool:
        return all(torch.equal(x, y) for x, y in zip(before, m.parameters(), strict=True))

    moved = []
    for _ in range(6):
        actor, target, critic = (
            params(learner.actor),
            params(learner.actor_target),
            params(learner.critic),
        )
        learner.update(batch)
        held = same(actor, learner.actor)
        assert held == same(target, learner.actor_target)  # the targets move with the actor
        assert not same(critic, learner.critic)
        moved.append(not held)
    assert moved == [True, False, False, True, False, False]
    assert learner.num_updates == 6


def test_ou_noise_is_correlated_with_the_stationary_spread() -> None:
    from policy.trainer import ou_step

    rng = np.random.default_rng(0)
    x = np.zeros((4, 1))
    xs = np.array([ou_step(x, 0.15, 0.2, rng).copy() for _ in range(20000)])[1000:, :, 0]
    assert abs(xs.std() - 0.2 / np.sqrt(0.15 * 1.85)) < 0.02
    lag1 = np.mean([np.corrcoef(xs[:-1, i], xs[1:, i])[0, 1] for i in range(4)])
    assert abs(lag1 - 0.85) < 0.03
    cfg = toy_config("fast-rdpg", 40)
    tr = toy_trainer(replace(cfg, algo=replace(cfg.algo, noise_kind="ou", noise=0.2)))
    tr.run()  # the trainer runs with it (learning is checked on the city env)
    assert tr.episodes >= 40
    with pytest.raises(UsageError, match="noise_kind"):
        AlgoConfig.from_dict({**cfg.algo.to_dict(), "noise_kind": "pink"})


def test_same_seed_same_run_other_seed_differs() -> None:
    runs = []
    for seed in (3, 3, 4):
        tr = toy_trainer(toy_config("fast-rdpg", 60, seed=seed))
        tr.run()
        runs.append(torch.cat([p.flatten() for p in tr.learner.actor.parameters()]))
    assert torch.equal(runs[0], runs[1])
    assert not torch.equal(runs[0], runs[2])


# -- checkpoints ----------------------------------------------------------------------------


def test_checkpoint_resume_restores_replay_counters_and_rng(tmp_path: Path) -> None:
    path = tmp_path / "ckpt.pt"
    tr = toy_trainer(toy_config("fast-rdpg", 80))
    tr.run(checkpoint=lambda t: save_checkpoint(path, t.state_dict()))
    state = load_checkpoint(path)
    cfg = replace(toy_config("fast-rdpg", 80), episodes=120)
    check_compatible(state["config"], cfg.to_dict(), path)
    resumed = toy_trainer(cfg)
    resumed.load_state_dict(state)
    assert resumed.episodes == tr.episodes
    assert len(resumed.replay) == len(tr.replay)
    assert resumed.learner.num_updates == tr.learner.num_updates
    assert resumed.rng.random() == tr.rng.random()
    for p, q in zip(
        resumed.learner.critic.parameters(), tr.learner.critic.parameters(), strict=True
    ):
        assert torch.equal(p, q)
    # optimiser moments restored too
    s1 = resumed.learner.actor_opt.state_dict()["state"][0]["exp_avg"]
    s0 = tr.learner.actor_opt.state_dict()["state"][0]["exp_avg"]
    assert torch.equal(s0, s1)
    resumed.run()
    assert resumed.episodes >= 120
    assert resumed.restarts == 2


def test_corrupt_and_mismatched_checkpoints_give_clear_errors(tmp_path: Path) -> None:
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"\x00not a checkpoint")
    with pytest.raises(UsageError, match="corrupt"):
        load_checkpoint(bad)
    with pytest.raises(UsageError, match="does not exist"):
        load_checkpoint(tmp_path / "missing.pt")
    foreign = tmp_path / "foreign.pt"
    torch.save({"hello": 1}, foreign)
    with pytest.raises(UsageError, match="not a uav-companion"):
        load_checkpoint(foreign)
    a = toy_config("fast-rdpg", 10).to_dict()
    b = toy_config("ddpg", 10).to_dict()
    with pytest.raises(UsageError, match="does not match"):
        check_compatible(a, b, "x.pt")
    # a longer run and a field the old checkpoint predates are compatible
    older = {
        **a,
        "episodes": 5,
        "algo": {k: v for k, v in a["algo"].items() if k != "critic_layout"},
    }
    check_compatible(older, a, "x.pt")
    bad_npz = tmp_path / "bad.npz"
    bad_npz.write_bytes(b"garbage")
    with pytest.raises(UsageError, match="corrupt"):
        load_policy(bad_npz)
    with pytest.raises(UsageError, match="neither a shipped policy"):
        load_policy("no-such-policy")


def test_exported_policy_gives_identical_actions(tmp_path: Path) -> None:
    tr = toy_trainer(toy_config("fast-rdpg", 40))
    tr.run(checkpoint=lambda t: save_checkpoint(tmp_path / "c.pt", t.state_dict()))
    export_policy(tmp_path / "p.npz", tr.learner.actor.state_dict(), tr.cfg.algo.net)
    from_npz = load_policy(tmp_path / "p.npz")
    from_pt = load_policy(tmp_path / "c.pt")
    rng = np.random.default_rng(0)
    obs_seq = rng.random((12, 2)).astype(np.float32)
    state, prev = None, np.zeros((1, 1), np.float32)
    from_npz.reset()
    from_pt.reset()
    for o in obs_seq:
        a_torch, state = tr.learner.act(o[None], prev, state)
        prev = a_torch.astype(np.float32)
        assert from_npz.act(o) == pytest.approx(float(a_torch[0, 0]), abs=1e-5)
        assert from_pt.act(o) == pytest.approx(float(a_torch[0, 0]), abs=1e-5)
    from_npz.reset()
    again = from_npz.act(obs_seq[0])
    from_pt.reset()
    assert again == pytest.approx(from_pt.act(obs_seq[0]), abs=1e-5)
    with pytest.raises(UsageError, match="expects 2"):
        from_npz.act(np.zeros(3))


def test_history_limited_runner_matches_the_carried_state_within_its_window() -> None:
    runner = load_policy("fast-rdpg-city")
    rng = np.random.default_rng(0)
    obs = rng.random((12, 3, 12))
    carried, windowed = runner.batch(3), runner.batch(3, history_steps=5)
    one = runner.batch(3, history_steps=1)
    reset = np.zeros(3, dtype=bool)
    diffs = []
    for t in range(12):
        r = reset.copy()
        if t == 7:
            r[1] = True  # lane 1 starts a new flight: its window restarts too
        a, b, c = carried(obs[t], r), windowed(obs[t], r), one(obs[t], r)
        if t < 5:
            assert np.allclose(a, b, atol=1e-6)
        if t == 0:
            assert np.allclose(a, c, atol=1e-6)
        if 7 <= t < 12:
            assert np.allclose(a[1], b[1], atol=1e-6)
        diffs.append(float(np.abs(a - c).max()))
    assert max(diffs) > 1e-4  # one step of history is a different policy
    with pytest.raises(UsageError, match="history_steps"):
        runner.batch(2, history_steps=-1)


def test_the_paper_network_exports_and_acts_with_carried_state(tmp_path: Path) -> None:
    # (its cost per step: python bench/bench_onnx.py --policy FILE, not asserted here)
    cfg = NetConfig()  # 400 / 300 / LSTM 300
    actor = Actor(cfg)
    export_policy(tmp_path / "big.npz", actor.state_dict(), cfg)
    runner = load_policy(tmp_path / "big.npz")
    runner.reset()
    first = [runner.act(np.full(12, 0.5)) for _ in range(20)]
    runner.reset()
    again = [runner.act(np.full(12, 0.5)) for _ in range(20)]
    assert first == again and all(-1.0 <= a <= 1.0 for a in first)
    assert len(set(first)) > 1  # the LSTM state is carried from step to step


def test_wilson_interval_known_values() -> None:
    lo, hi = wilson_interval(50, 100)
    assert lo == pytest.approx(0.4038, abs=1e-3) and hi == pytest.approx(0.5962, abs=1e-3)
    lo, hi = wilson_interval(300, 300)
    assert hi == 1.0 and lo == pytest.approx(0.9874, abs=1e-3)
    for n in range(1, 60):  # the interval always holds the rate (no negative error bars)
        for k in (0, n // 3, n):
            lo, hi = wilson_interval(k, n)
            assert 0.0 <= lo <= k / n <= hi <= 1.0, (k, n, lo, hi)


def test_eval_refuses_an_env_other_than_the_policys_contract() -> None:
    from types import SimpleNamespace

    from fdm.config import make_config
    from fdm.errors import UsageError
    from fdm.observation import ObservationContract
    from policy.cli_eval import _check_contract

    paper = ObservationContract.from_env_config(make_config("paper"))
    runner = SimpleNamespace(contract=paper, meta={"env": {"preset": "paper"}})
    _check_contract(runner, make_config("paper", obs_goal="explore"), "paper")  # guidance free
    with pytest.raises(UsageError, match=r"trained with .* --preset paper"):
        _check_contract(runner, make_config("default"), "default")


# -- privileged (asymmetric) critic ---------------------------------------------------------


class PrivilegedToy(CueCorridorVecEnv):
    """The cue corridor reporting the goal side (hidden after step 0) as privileged state."""

    def _side01(self) -> np.ndarray:
        return ((self.side + 1.0) / 2.0).astype(np.float32)[:, None]

    def reset(self, **kw):  # type: ignore[no-untyped-def]
        obs, info = super().reset(**kw)
        return obs, {**info, "privileged": self._side01()}

    def step(self, actions):  # type: ignore[no-untyped-def]
        before = self._side01()
        obs, rew, term, trunc, info = super().step(actions)
        return (
            obs,
            rew,
            term,
            trunc,
            {**info, "privileged": self._side01(), "final_privileged": before},
        )


def test_privileged_critic_stores_its_entries_aligned_and_learns_the_toy() -> None:
    cfg = toy_config("fast-rdpg", episodes=500)
    cfg = replace(cfg, algo=replace(cfg.algo, privileged_dim=1))
    tr = Trainer(cfg, lambda n: PrivilegedToy(n), obs_dim=2)
    tr.run()
    rp = tr.replay
    obs, nxt = rp.obs[:, : rp.size], rp.next_obs[:, : rp.size]
    assert obs.shape[-1] == 3
    # the privileged entry is the episode's goal side: the cue at each episode's first step,
    # and the same in the stored next observation (the final one at an episode's end)
    first = rp.t_in_ep[:, : rp.size] == 0
    np.testing.assert_array_equal(obs[first][:, 2], obs[first][:, 0])
    np.testing.assert_array_equal(nxt[..., 2], obs[..., 2])
    assert toy_success(tr) >= 0.9  # the actor still learns to remember the cue itself


def test_privileged_critic_needs_an_env_that_reports_it() -> None:
    cfg = toy_config("fast-rdpg", episodes=5)
    cfg = replace(cfg, algo=replace(cfg.algo, privileged_dim=1))
    with pytest.raises(UsageError, match="privileged"):
        toy_trainer(cfg).run()


def test_actor_ignores_entries_beyond_its_observation() -> None:
    cfg = NetConfig(obs_dim=2, fc1=8, fc2=8, rnn=8)
    actor = Actor(cfg)
    obs = torch.rand(3, 5, 2)
    prev = torch.zeros(3, 5, 1)
    wide = torch.cat([obs, torch.rand(3, 5, 4)], dim=-1)
    a, _ = actor.unroll(obs, prev)
    b, _ = actor.unroll(wide, prev)
    torch.testing.assert_close(a, b)


def test_bc_term_pulls_the_actor_towards_the_privileged_path() -> None:
    from types import SimpleNamespace

    with pytest.raises(UsageError, match="bc_weight"):
        AlgoConfig(bc_weight=0.5).validate()  # needs the privileged path entries
    with pytest.raises(UsageError, match="bc_weight"):
        AlgoConfig(bc_weight=-1.0, privileged_dim=3).validate()
    net = NetConfig(obs_dim=2, fc1=8, fc2=8, rnn=8)
    cfg = AlgoConfig(net=net, privileged_dim=3, bc_weight=0.5, bc_turn_rad=np.pi / 4)
    learner = RecurrentDPG(cfg, seed=0)
    obs = torch.zeros(4, 6, 5)
    obs[..., 3] = np.sin(np.pi / 8)  # the path lies 22.5 deg to the right: a* = 0.5
    obs[..., 4] = np.cos(np.pi / 8)
    batch = SimpleNamespace(obs=obs)
    mask = torch.ones(4, 6)
    mu = torch.full((4, 6, 1), 0.1)
    q_mu = torch.full((4, 6), -20.0)
    term = learner._bc_term(batch, mu, q_mu, mask)
    assert float(term) == pytest.approx(0.5 * 20.0 * (0.1 - 0.5) ** 2, rel=1e-5)
    assert float(learner._bc_term(batch, torch.full((4, 6, 1), 0.5), q_mu, mask)) < 1e-9
    off = RecurrentDPG(AlgoConfig(net=net, privileged_dim=3), seed=0)
    assert float(off._bc_term(batch, mu, q_mu, mask)) == 0.0  # the paper's loss by default


@pytest.mark.parametrize("name", sorted(FIELD_BOUNDS))
def test_learner_bounds_are_one_table_for_the_file_and_the_config(name: str) -> None:
    """Just outside a bound: both the ``learner:`` YAML model and ``validate`` refuse."""
    from policy.config_file import parse_run

    for kind, bound in FIELD_BOUNDS[name].items():
        bad = bound - 1 if kind == "ge" else (bound if kind == "gt" else bound + 1)
        with pytest.raises(UsageError, match=f"learner.{name}"):
            parse_run({"learner": {name: bad}}, "f.yaml")
        with pytest.raises(UsageError, match=f"learner.{name}"):
            replace(AlgoConfig(), **{name: bad}).validate()
        parse_run({"learner": {name: bound + (kind == "gt")}}, "f.yaml")  # within


def test_actor_frozen_updates_train_the_critic_only_then_release_the_actor() -> None:
    net = NetConfig(obs_dim=2, fc1=8, fc2=8, rnn=8)
    cfg = replace(AlgoConfig(net=net), learning_starts=0, actor_frozen_updates=3)
    learner = RecurrentDPG(cfg, seed=0)
    rng = np.random.default_rng(0)
    replay = EpisodeReplay(2, 40, 2, 1)
    fill_replay(replay, 30, rng)
    batch = learner.sample(replay, rng)
    actor0 = [p.detach().clone() for p in learner.actor.parameters()]
    target0 = [p.detach().clone() for p in learner.actor_target.parameters()]
    ctarget0 = [p.detach().clone() for p in learner.critic_target.parameters()]
    for _ in range(3):
        learner.update(batch)
    same = lambda a, m: all(torch.equal(x, y) for x, y in zip(a, m.parameters(), strict=True))  # noqa: E731
    assert same(actor0, learner.actor) and same(target0, learner.actor_target)
    assert not same(ctarget0, learner.critic_target)  # the critic's target follows the critic
    learner.update(batch)  # update 3: the actor is released
    assert not same(actor0, learner.actor)
    with pytest.raises(UsageError, match="actor_frozen_updates"):
        AlgoConfig.from_dict({**cfg.to_dict(), "actor_frozen_updates": -1})
    with pytest.raises(UsageError, match="actor_frozen_updates"):
        AlgoConfig.from_dict({**cfg.to_dict(), "actor_frozen_updates": 2.5})


def test_fig7_evaluations_stay_on_their_multiples_and_the_last_episode_gets_one() -> None:
    # three lanes end their episodes together, so the count steps past 10, 20, ...: each
    # evaluation falls at the first step on or past its multiple (no drift from a late one),
    # and the run's last episode (42, no multiple) is evaluated too
    cfg = replace(toy_config("fast-rdpg", 42), num_envs=3, eval_every_episodes=10,
                  eval_missions=6, eval_num_envs=3)  # fmt: skip
    cfg = replace(cfg, algo=replace(cfg.algo, learning_starts=10**6))
    tr = Trainer(cfg, lambda n: CueCorridorVecEnv(n), obs_dim=2,
                 make_eval_env=lambda n: CueCorridorVecEnv(n))  # fmt: skip
    tr.run()
    at = [h["episode"] for h in tr.eval_history]
    assert at[-1] == 42
    assert [e // 10 for e in at] == [1, 2, 3, 4]  # 42 is also the one past 40 here
    assert all(k * 10 <= e < k * 10 + cfg.num_envs for k, e in enumerate(at[:-1], start=1))


def test_training_wall_time_continues_across_a_resume(tmp_path: Path) -> None:
    # a clock that advances 1 s per call: the resumed run's wall time starts where the
    # checkpoint's stopped, not at zero (eval.csv / episodes.csv wall_s over the whole run)
    def ticking() -> Callable[[], float]:
        t = iter(range(10**9))
        return lambda: float(next(t))

    path = tmp_path / "ckpt.pt"
    cfg = toy_config("fast-rdpg", 24)
    tr = Trainer(cfg, lambda n: CueCorridorVecEnv(n), obs_dim=2, clock=ticking())
    assert tr.wall_s == 0.0
    tr.run(checkpoint=lambda t: save_checkpoint(path, t.state_dict()))
    first = load_checkpoint(path)["counters"]["wall_s"]
    assert first > 0.0
    resumed = Trainer(replace(cfg, episodes=48), lambda n: CueCorridorVecEnv(n), obs_dim=2,
                      clock=ticking())  # fmt: skip
    resumed.load_state_dict(load_checkpoint(path))
    assert resumed.wall_s == first
    resumed.run(checkpoint=lambda t: save_checkpoint(path, t.state_dict()))
    assert load_checkpoint(path)["counters"]["wall_s"] > first
