# Fast-RDPG with the late-action critic (fused LSTM kernels), for the equal-budget comparison.
# Faster-than-paper choices (see policy/shipped/README.md for the ablation):
#   128-wide networks, windows of 8 steps with 8 steps of burn-in and a loss at every
#   window position, 16 batched envs with one update per batched step, tau 0.005.
algo: fast-rdpg
episodes: 1000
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
  critic_layout: late-action
  updates_per_step: 1
  tau: 0.005
  lr_actor: 3.0e-4
  lr_critic: 1.0e-3
  critic_weight_decay: 0.0
  learning_starts: 3000
  replay_size: 480000
env: {preset: default, world: mixed, fdm: kinematic}
