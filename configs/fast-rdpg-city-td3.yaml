# configs/fast-rdpg-city-terminal.yaml (terminal penalties r_crash = r_leave = -150) plus
# TD3's three fixes: twin critics with the smaller target value, target policy smoothing
# (N(0, 0.2) clipped to 0.5 on mu'(h_{t+1})), and the actor and targets updated every second
# critic update. Aimed at the value over-estimation that lets the actor drift after its
# Fig. 7 peak. Success/crash/stray are judged by the env outcomes, so evaluation is unchanged.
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
  twin_critics: true
  target_noise: 0.2
  target_noise_clip: 0.5
  actor_delay: 2
env: {preset: default, world: mixed, fdm: kinematic, r_crash: -150.0, r_leave: -150.0}
