# The shipped config with windows of 16 steps (+ 8 burn-in): longer memory for the trap
# world IV, 1.5x the update cost; 3000 episodes.
base: ../shipped-fast-rdpg-city.yaml
episodes: 3000
learner: {window_steps: 16}
