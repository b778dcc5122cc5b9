# What every city run shares, whatever its algorithm (configs/ddpg-city.yaml,
# configs/rdpg-city.yaml and the Fast-RDPG runs through base/fast-rdpg-city.yaml): kinematic
# env, default preset, world "mixed"; 16 batched envs with one update per batched step;
# 128-wide networks; tau 0.005, Adam 3e-4 / 1e-3, no critic weight decay, 3000 steps before
# learning, a 480,000-step replay; Fig. 7 evaluation on 200 missions every 250 episodes.
# Collision prevention pinned off: every run on this base (the shipped policy, the
# experiments) was trained before the default preset turned it on; a run that trains with
# it says so (experiments/fast-rdpg-city-explore-brake.yaml).
# Not a run by itself: a run names its algorithm, its episodes and its minibatch.
num_envs: 16
seed: 0
eval_every_episodes: 250
eval_missions: 200
checkpoint_every_episodes: 100
threads: 1
net: {fc1: 128, fc2: 128, rnn: 128}
learner:
  updates_per_step: 1
  tau: 0.005
  lr_actor: 3.0e-4
  lr_critic: 1.0e-3
  critic_weight_decay: 0.0
  learning_starts: 3000
  replay_size: 480000
env: {preset: default, world: mixed, fdm: kinematic, collision: {enabled: false}}
