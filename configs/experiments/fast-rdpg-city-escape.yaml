# fast-rdpg-city-terminal.yaml with an escape curriculum: half of the training missions
# depart from an enclosed point (>= 12 of 16 beams blocked within 100 m: inside a courtyard,
# U-shape or dead end), about 17 % of departures in world IV otherwise. A third of the
# shipped actor's world-IV failures are orbits inside a courtyard it never leaves.
base: fast-rdpg-city-terminal.yaml
env: {mission_enclosed_fraction: 0.5}
