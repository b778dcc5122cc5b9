# Fast-RDPG in the paper's env (base/paper.yaml) with the learner of the default-preset
# runs (base/fast-rdpg-city.yaml): windows of 8 steps after 8 of burn-in, a loss at every
# position, 32 windows per minibatch. Table II / Fig. 7-9 in docs/reproduction.md. The
# paper's own learner (400/300/300, tau 0.001): experiments/paper-fast-rdpg-paper-learner.yaml.
base: base/paper.yaml
algo: fast-rdpg
learner: {window_steps: 8, burn_in_steps: 8, batch_size: 32}
