# The config of the shipped policy (policy/shipped/fast-rdpg-city.npz; how it was trained
# and its Table II: policy/shipped/README.md). Fast-RDPG on the city base plus a crash
# penalty in the training reward (r_crash = -50; the paper's reward has none) and 2000
# episodes. Success/crash/stray are judged by the env outcomes, so evaluation is unchanged
# by the reward. (Named fast-rdpg-city-crashpen.yaml before configs/ was reorganised.)
base: base/fast-rdpg-city.yaml
episodes: 2000
env: {r_crash: -50.0}
