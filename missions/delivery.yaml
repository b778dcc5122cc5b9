# A parcel delivery across a type IV city (courtyards, U-shapes, dead ends):
# 980 m from a street in the west to a street in the east, with three buildings
# taller than the cruise altitude on the straight line between them.
# Chosen among sampled type IV missions of 850-1000 m (departure and destination free
# at ground level) as one the shipped policy flies with margin: 6/6 kinematic and 3/3
# JSBSim env rollouts succeed with 5.1-8.6 m minimum clearance, and two full-loop
# flights at --speedup 20 succeeded (3.2 and 5.4 m). The first delivery (world seed 7)
# crashed in one of four full-loop flights.
name: delivery
world: {type: IV, seed: 1941874781}
departure: {lat_deg: 47.3783255, lon_deg: 8.5343536}      # world frame (159, -555) m
destinations:
  - {lat_deg: 47.3780275, lon_deg: 8.5473141}             # world frame (125, 424) m
cruise: {altitude_m: 90.0, speed_m_s: 5.0}
acceptance_radius_m: 15.0
policy: fast-rdpg-city
on_arrival: land
on_fault: {link_loss: rtl, policy_failure: hold, stray: hold}
