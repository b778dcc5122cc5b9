# As configs/fast-rdpg-city-crashpen.yaml with windows of 16 steps (+ 8 burn-in): longer
# memory for the trap world IV, 1.5x the update cost; 3000 episodes.
algo: fast-rdpg
episodes: 3000
num_envs: 16
seed: 0
eval_every_episodes: 250
eval_missions: 200
checkpoint_every_episodes: 100
threads: 1
net: {fc1: 128, fc2: 128, rnn: 128}
learner:
  window_steps: 16
  burn_in_steps: 8
  batch_size: 32
  updates_per_step: 1
  tau: 0.005
  lr_actor: 3.0e-4
  lr_critic: 1.0e-3
  critic_weight_decay: 0.0
  learning_starts: 3000
  replay_size: 480000
env: {preset: default, world: mixed, fdm: kinematic, r_crash: -50.0}
