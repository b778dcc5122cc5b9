# RDPG baseline (eq. 7): whole sampled episodes, one update per finished episode, at the
# budget of the Fast-RDPG city runs (base/city.yaml); 128-wide LSTM nets and the Fig. 4
# critic as Fast-RDPG, 8 episodes per minibatch, same learning rates, tau, noise and env.
# (With critic_layout: late-action this run's actor saturated at +1 within 165 updates.)
base: base/city.yaml
algo: rdpg
episodes: 1000
learner: {batch_size: 8}
