# Fast-RDPG on the city base with the paper's reward (no crash penalty), 1500 episodes: the
# first city run, before the shipped config added a crash penalty.
base: ../base/fast-rdpg-city.yaml
episodes: 1500
