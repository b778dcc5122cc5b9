# Fast-RDPG with the paper's learner as well as its env (Sec. VI-A, Fig. 4): 400/300/LSTM
# 300, Adam 1e-4 / 1e-3, critic weight decay 1e-2, gamma 0.99, tau 0.001, U(-0.25, 0.25)
# noise (the fast-rdpg preset of policy/algos.py), windows of 16 after 8 of burn-in, 64 per
# minibatch, a Fig. 7 evaluation every 500 episodes. Runnable, not run: ~0.24 s per update
# on one core, several times the 128-wide learner of configs/paper-fast-rdpg.yaml, too slow
# for the budget of docs/reproduction.md. Was configs/paper-fast-rdpg.yaml, the same run
# in env preset default.
base: ../base/paper.yaml
algo: fast-rdpg
eval_every_episodes: 500
net: {fc1: 400, fc2: 300, rnn: 300}
learner:
  window_steps: 16
  burn_in_steps: 8
  batch_size: 64
  tau: 0.001
  lr_actor: 1.0e-4
  lr_critic: 1.0e-3
  critic_weight_decay: 1.0e-2
  learning_starts: 1000
  replay_size: 200000
