# fast-rdpg-city-terminal.yaml with a memory of the flight's own path in the observation
# (env.obs_revisit_radius_m: how many earlier steps were flown within 25 m of the current
# estimated position): an orbit inside a courtyard shows up in one number instead of having
# to be remembered by the LSTM over ~60 steps. Observation of 13 entries; an experiment
# outside the paper's observation (the companion flies only the paper's 12).
base: fast-rdpg-city-terminal.yaml
env: {obs_revisit_radius_m: 25.0}
