# DDPG (feed-forward nets, single transitions) in the paper's env at the budget of
# paper-fast-rdpg.yaml (base/paper.yaml): 256 transitions per minibatch (the 32 x 8
# positions of a Fast-RDPG minibatch), as configs/ddpg-city.yaml in the default preset.
base: base/paper.yaml
algo: ddpg
learner: {batch_size: 256}
