# What every paper-preset run shares (configs/paper-*.yaml; docs/reproduction.md): the city
# base (base/city.yaml: 16 batched envs, one update per batched step, 128-wide networks,
# tau 0.005, Adam 3e-4 / 1e-3, one torch thread) in the env preset `paper` of fdm/config.py
# (Sec. VI-A as read: 2 m per 1 s step, steering up to +-pi per step, ideal sensors, the
# paper's reward on metres, 1,000 steps). One budget for every algorithm: at most 3000
# episodes (the paper's Fast-RDPG converged in ~2,500), a Fig. 7 evaluation on 200 fresh
# missions every 100 episodes. Not a run by itself: a run names its algorithm and minibatch.
base: city.yaml
episodes: 3000
eval_every_episodes: 100
env: {preset: paper}
