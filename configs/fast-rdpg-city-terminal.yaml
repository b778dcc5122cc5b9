# Fast-RDPG as configs/fast-rdpg-city-crashpen.yaml, with terminal penalties that are worse
# than being trapped: r_crash = r_leave = -150 (a trapped agent's discounted return is about
# -60 to -100 at gamma 0.99, so the -50 of crashpen made a wall pay better than a courtyard).
# Leaving the city's area is terminal (no bootstrap) since this change to the env.
# Success/crash/stray are judged by the env outcomes, so evaluation is unchanged by the reward.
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
env: {preset: default, world: mixed, fdm: kinematic, r_crash: -150.0, r_leave: -150.0}
