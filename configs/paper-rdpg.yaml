# RDPG (eq. 7: whole sampled episodes, one update per finished episode) in the paper's env
# at the budget of paper-fast-rdpg.yaml (base/paper.yaml): the Fig. 4 LSTM nets, 8 episodes
# per minibatch, as configs/rdpg-city.yaml in the default preset.
base: base/paper.yaml
algo: rdpg
learner: {batch_size: 8}
