# fast-rdpg-city-terminal.yaml with a longer horizon, gamma 0.995 (200 steps, 1 km of
# flight, instead of 100): escaping a courtyard means flying away from the goal for tens of
# steps, which gamma 0.99 discounts hard. Terminal penalties scaled with the horizon (-300:
# below a trapped agent's discounted return at this gamma).
base: fast-rdpg-city-terminal.yaml
learner: {gamma: 0.995}
env: {r_crash: -300.0, r_leave: -300.0}
