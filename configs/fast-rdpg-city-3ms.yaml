# configs/fast-rdpg-city-terminal.yaml flown at 3 m/s instead of 5 m/s: the vehicle's heading
# rate is capped (0.56 rad/s fitted to the JSBSim multirotor, like PX4's MPC_YAWRAUTO_MAX),
# so its turn radius shrinks from 8.9 m to 5.4 m and a U-turn fits in the 16-22 m alleys and
# 18-30 m courtyard gaps of world IV. 700 steps (2.1 km) per episode; the transition reward
# scale follows the step length (sigma * 3 m / 1.5 m = 4 per full-progress step, as at 5 m/s).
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
      speed_m_s: 3.0, max_steps: 700, transition_scale_m: 1.5}
