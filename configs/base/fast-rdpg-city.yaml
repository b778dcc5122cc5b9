# Fast-RDPG's faster-than-paper learner on the city budget of base/city.yaml (see
# policy/shipped/README.md for the ablation): windows of 8 steps after 8 steps of burn-in,
# a loss at every window position, 32 windows per minibatch. The base of every Fast-RDPG
# city run; not a run by itself.
base: city.yaml
algo: fast-rdpg
learner: {window_steps: 8, burn_in_steps: 8, batch_size: 32}
