# RDPG baseline (eq. 7): whole sampled episodes, one update per finished episode, at the
# episode budget of configs/fast-rdpg-city.yaml; 128-wide LSTM nets and the Fig. 4 critic
# as Fast-RDPG, 8 episodes per minibatch, same learning rates, tau, noise and env.
# (With critic_layout: late-action this run's actor saturated at +1 within 165 updates.)
algo: rdpg
episodes: 1000
num_envs: 16
seed: 0
eval_every_episodes: 250
eval_missions: 200
checkpoint_every_episodes: 100
threads: 1
net: {fc1: 128, fc2: 128, rnn: 128}
learner:
  batch_size: 8
  updates_per_step: 1
  tau: 0.005
  lr_actor: 3.0e-4
  lr_critic: 1.0e-3
  critic_weight_decay: 0.0
  learning_starts: 3000
  replay_size: 480000
env: {preset: default, world: mixed, fdm: kinematic}
