# fast-rdpg-city-terminal.yaml flown at 3 m/s instead of 5 m/s: the vehicle's heading rate
# is capped (0.56 rad/s fitted to the JSBSim multirotor, like PX4's MPC_YAWRAUTO_MAX), so
# its turn radius shrinks from 8.9 m to 5.4 m and a U-turn fits in the 16-22 m alleys and
# 18-30 m courtyard gaps of world IV. 700 steps (2.1 km) per episode; the transition reward
# scale follows the step length (sigma * 3 m / 1.5 m = 4 per full-progress step, as at 5 m/s).
base: fast-rdpg-city-terminal.yaml
env: {speed_m_s: 3.0, max_steps: 700, transition_scale_m: 1.5}
