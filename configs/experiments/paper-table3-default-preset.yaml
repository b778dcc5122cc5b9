# Table III in the default preset: experiments/fast-rdpg-city.yaml (Fast-RDPG, the paper's
# reward, no crash penalty) with r_free = 1.5 and r_step = 0.0, at the 1000 episodes of the
# default-preset DDPG / RDPG comparison (configs/ddpg-city.yaml, configs/rdpg-city.yaml).
base: fast-rdpg-city.yaml
episodes: 1000
env: {r_free: 1.5, r_step: 0.0}
