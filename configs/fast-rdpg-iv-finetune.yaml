# Fine-tuning of runs/fast2 (configs/fast-rdpg-city-crashpen.yaml) in the trap world IV:
#   uav-companion train --config configs/fast-rdpg-iv-finetune.yaml --init-from runs/fast2/checkpoint.pt --out runs/fast3
algo: fast-rdpg
episodes: 800
num_envs: 16
seed: 0
eval_every_episodes: 200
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
env: {preset: default, world: IV, fdm: kinematic, r_crash: -50.0}
