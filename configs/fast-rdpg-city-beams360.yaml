# configs/fast-rdpg-city-terminal.yaml with 16 range finders all around (every 22.5 deg over
# 360 deg, one straight ahead; observation of 19 entries) instead of the paper's 9 over the
# front half-plane. A perception experiment: can an actor that also sees behind and beside
# it leave the courtyards of world IV? (The endpoint and the companion fly the paper's 9.)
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
      range_finder_beams: 16, range_finder_fov_deg: 360.0}
