# The shipped config (configs/shipped-fast-rdpg-city.yaml) trained with the onboard-map
# carrot in the loop (obs_goal: explore, fdm.mapping) and without collision prevention, from
# scratch: the actor learns to follow the carrot the companion's explore mode gives it and
# still to avoid walls itself (the crash penalty), as the shipped actor does (issue 13).
# Same observation contract as the shipped actor (9 beams, 5 m/s, 1 s). Results:
# docs/experiments/2026-12-25-actors-trained-with-the-carrot.md.
base: ../shipped-fast-rdpg-city.yaml
env:
  obs_goal: explore
  collision: {enabled: false}
