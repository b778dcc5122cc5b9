# configs/fast-rdpg-city-terminal.yaml with a longer horizon, gamma 0.995 (200 steps,
# 1 km of flight, instead of 100): escaping a courtyard means flying away from the goal
# for tens of steps, which gamma 0.99 discounts hard. Terminal penalties scaled with the
# horizon (-300: below a trapped agent's discounted return at this gamma).
algo: fast-rdpg
episodes: 2500
num_envs: 16
seed: 0
eval_every_episodes: 250
eval_missions: 200
checkpoint_every_episodes: 100
threads: 1
net: {fc1: 128, fc2: 128, rnn: 128}
learner:
  window_steps: 8
  burn_in_steps: 8
  batch_size: 32
  updates_per_step: 1
  tau: 0.005
  lr_actor: 3.0e-4
  lr_critic: 1.0e-3
  critic_weight_decay: 0.0
  learning_starts: 3000
  replay_size: 480000
  gamma: 0.995
env: {preset: default, world: mixed, fdm: kinematic, r_crash: -300.0, r_leave: -300.0}
