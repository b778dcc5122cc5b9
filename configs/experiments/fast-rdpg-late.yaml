# Fast-RDPG with the late-action critic (fused LSTM kernels), for the equal-budget
# comparison with configs/ddpg-city.yaml and configs/rdpg-city.yaml (1000 episodes).
base: ../base/fast-rdpg-city.yaml
episodes: 1000
learner: {critic_layout: late-action}
