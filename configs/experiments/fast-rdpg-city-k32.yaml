# fast-rdpg-city-terminal.yaml with long history windows: K=32 loss steps after 16 burn-in
# steps, 16 windows per minibatch (the same 512 loss positions per update as K=8 x 32). The
# shipped actor uses ~4 steps of memory (recomputing its state from the last 4 observations
# flies world IV as well as carrying it); an orbit inside a courtyard lasts ~60 steps, so
# noticing one needs gradients through that many steps.
base: fast-rdpg-city-terminal.yaml
learner: {window_steps: 32, burn_in_steps: 16, batch_size: 16}
