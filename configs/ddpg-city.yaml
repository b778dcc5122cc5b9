# DDPG baseline at the budget of the Fast-RDPG city runs (base/city.yaml): feed-forward
# 128-wide nets, single transitions (batch 256 = the 32 x 8 positions of a Fast-RDPG
# minibatch), one update per batched step, same learning rates, tau, noise and env.
base: base/city.yaml
algo: ddpg
episodes: 1000
learner: {batch_size: 256}
