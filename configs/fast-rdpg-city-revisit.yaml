# configs/fast-rdpg-city-terminal.yaml with a memory of the flight's own path in the
# observation (env.obs_revisit_radius_m: how many earlier steps were flown within 25 m of the
# current estimated position): an orbit inside a courtyard shows up in one number instead of
# having to be remembered by the LSTM over ~60 steps. Observation of 13 entries; an experiment
# outside the paper's observation (the companion flies only the paper's 12).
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
      obs_revisit_radius_m: 25.0}
