# DDPG baseline at the budget of configs/fast-rdpg-city.yaml: feed-forward 128-wide nets,
# single transitions (batch 256 = the 32 x 8 positions of a Fast-RDPG minibatch), one
# update per batched step, same learning rates, tau, noise and env.
algo: ddpg
episodes: 1000
num_envs: 16
seed: 0
eval_every_episodes: 250
eval_missions: 200
checkpoint_every_episodes: 100
threads: 1
net: {fc1: 128, fc2: 128, rnn: 128}
learner:
  batch_size: 256
  updates_per_step: 1
  tau: 0.005
  lr_actor: 3.0e-4
  lr_critic: 1.0e-3
  critic_weight_decay: 0.0
  learning_starts: 3000
  replay_size: 480000
env: {preset: default, world: mixed, fdm: kinematic}
