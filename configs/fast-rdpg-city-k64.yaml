# configs/fast-rdpg-city-terminal.yaml with long history windows: K=64 loss steps after
# 16 burn-in steps, 8 windows per minibatch (the same 512 loss positions per update as
# K=8 x 32). The shipped actor uses ~4 steps of memory (recomputing its state from the
# last 4 observations flies world IV as well as carrying it); an orbit inside a
# courtyard lasts ~60 steps, so noticing one needs gradients through that many steps.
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
  window_steps: 64
  burn_in_steps: 16
  batch_size: 8
  updates_per_step: 1
  tau: 0.005
  lr_actor: 3.0e-4
  lr_critic: 1.0e-3
  critic_weight_decay: 0.0
  learning_starts: 3000
  replay_size: 480000
env: {preset: default, world: mixed, fdm: kinematic, r_crash: -150.0, r_leave: -150.0}
