# fast-rdpg-city-terminal.yaml with temporally correlated exploration: DDPG's
# Ornstein-Uhlenbeck noise (theta 0.15, sigma 0.15 per step: stationary spread 0.28 of the
# full steering, correlated over ~7 steps) instead of the paper's white U(-0.25, 0.25). In
# world IV a third of the failures are orbits inside a courtyard; white noise averages out
# in the heading lag and never carries the actor out of one, correlated noise can.
base: fast-rdpg-city-terminal.yaml
learner: {noise_kind: ou, noise: 0.15, noise_theta: 0.15}
