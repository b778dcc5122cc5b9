# configs/fast-rdpg-city-terminal.yaml with temporally correlated exploration: DDPG's
# Ornstein-Uhlenbeck noise (theta 0.15, sigma 0.15 per step: stationary spread 0.28 of the
# full steering, correlated over ~7 steps) instead of the paper's white U(-0.25, 0.25). In
# world IV a third of the failures are orbits inside a courtyard; white noise averages out
# in the heading lag and never carries the actor out of one, correlated noise can.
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
  noise_kind: ou
  noise: 0.15
  noise_theta: 0.15
env: {preset: default, world: mixed, fdm: kinematic, r_crash: -150.0, r_leave: -150.0}
