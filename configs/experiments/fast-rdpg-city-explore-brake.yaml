# The shipped config (configs/shipped-fast-rdpg-city.yaml) trained with the onboard-map
# carrot (obs_goal: explore, fdm.mapping) and collision prevention (fdm.collision, the
# default CP_* values) in the loop, from scratch: the actor learns to turn when the limiter
# slows it and to follow the carrot the companion's explore mode gives it (issues 13, 14).
# Same observation contract as the shipped actor (9 beams, 5 m/s, 1 s). Results:
# docs/experiments/2026-12-25-actors-trained-with-the-carrot.md (stopped at 55 episodes on
# 12-17: docs/experiments/2026-12-17-brake-in-the-loop.md).
base: ../shipped-fast-rdpg-city.yaml
env:
  obs_goal: explore
  collision: {enabled: true}
