# configs/fast-rdpg-city-terminal.yaml with an escape curriculum: half of the training
# missions depart from an enclosed point (>= 12 of 16 beams blocked within 100 m: inside a
# courtyard, U-shape or dead end), about 17 % of departures in world IV otherwise. A third of
# the shipped actor's world-IV failures are orbits inside a courtyard it never leaves.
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
env: {preset: default, world: mixed, fdm: kinematic, r_crash: -150.0, r_leave: -150.0,
      mission_enclosed_fraction: 0.5}
