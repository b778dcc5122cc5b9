# fast-rdpg-city-terminal.yaml (terminal penalties r_crash = r_leave = -150) plus TD3's
# three fixes: twin critics with the smaller target value, target policy smoothing
# (N(0, 0.2) clipped to 0.5 on mu'(h_{t+1})), and the actor and targets updated every second
# critic update. Aimed at the value over-estimation that lets the actor drift after its
# Fig. 7 peak. Success/crash/stray are judged by the env outcomes, so evaluation is unchanged.
base: fast-rdpg-city-terminal.yaml
learner: {twin_critics: true, target_noise: 0.2, target_noise_clip: 0.5, actor_delay: 2}
