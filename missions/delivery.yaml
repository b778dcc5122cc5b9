# A parcel delivery across a type IV city (courtyards, U-shapes, dead ends):
# 943 m from a street in the north-west to a street in the east, with 3 buildings
# taller than the cruise altitude on the straight line between them.
# Chosen among 150 sampled type IV missions of 850-1000 m (both ends free at ground level)
# as one the shipped policy flies with margin: 6/6 kinematic and 3/3 JSBSim env rollouts
# succeed (4.0-6.8 m minimum clearance) and three full-loop flights (--speedup 10, 20, 10)
# succeeded with 4.9-7.4 m. The first delivery (world IV seed 7) crashed in one of four
# full-loop flights, the second candidate in one of three.
name: delivery
world: {type: IV, seed: 1855280068}
departure: {lat_deg: 47.3808848, lon_deg: 8.5353385}      # world frame (443, -480) m
destinations:
  - {lat_deg: 47.3775124, lon_deg: 8.5467958}             # world frame (68, 385) m
cruise: {altitude_m: 90.0, speed_m_s: 5.0}
acceptance_radius_m: 15.0
policy: fast-rdpg-city
on_arrival: land
on_fault: {link_loss: rtl, policy_failure: hold, stray: hold}
