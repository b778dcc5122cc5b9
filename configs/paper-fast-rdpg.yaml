# Fast-RDPG with the paper's settings (Sec. VI-A, Fig. 4): 400/300/LSTM 300, Adam 1e-4 /
# 1e-3, critic weight decay 1e-2, gamma 0.99, tau 0.001, U(-0.25, 0.25) noise. Runnable,
# but ~0.24 s per update on one core: slow.
algo: fast-rdpg
episodes: 3000
num_envs: 16
eval_every_episodes: 500
eval_missions: 200
learner: {window_steps: 16, burn_in_steps: 8, batch_size: 64}
env: {preset: default, world: mixed, fdm: kinematic, collision: {enabled: false}}
