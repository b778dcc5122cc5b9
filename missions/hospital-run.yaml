# a sample run across a type III city.
# Written by scripts/pick_missions.py: the first sampled pair(s) of
# 800-1200 m (mission seeds 0..1) with buildings taller than the
# cruise altitude on the straight line that fly accepts; never chosen by flying.
name: hospital-run
world: {type: III, seed: 1}
departure: {lat_deg: 47.3728352, lon_deg: 8.5436002}   # world frame (-452, 144) m
destinations:
  - {lat_deg: 47.3825371, lon_deg: 8.5370128}   # world frame (627, -354) m
cruise: {altitude_m: 90.0, speed_m_s: 5.0}
acceptance_radius_m: 15.0
policy: fast-rdpg-city-explore
guidance: explore
on_arrival: land
on_fault: {link_loss: rtl, policy_failure: hold, stray: hold, sensor_loss: hold}
