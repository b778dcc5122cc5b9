# The shipped config with terminal penalties that are worse than being trapped:
# r_crash = r_leave = -150 (a trapped agent's discounted return is about -60 to -100 at
# gamma 0.99, so the -50 of the shipped config made a wall pay better than a courtyard);
# 2500 episodes. Leaving the city's area is terminal (no bootstrap) since this change to the
# env. Success/crash/stray are judged by the env outcomes, so evaluation is unchanged.
# The base of most experiments in this folder.
base: ../shipped-fast-rdpg-city.yaml
episodes: 2500
env: {r_crash: -150.0, r_leave: -150.0}
