# two parcels, one after the other, type IV.
# Written by scripts/pick_missions.py: the first sampled pair(s) of
# 600-1000 m (mission seeds 0..3) with buildings taller than the
# cruise altitude on the straight line that fly accepts; never chosen by flying.
name: two-drops
world: {type: IV, seed: 2}
departure: {lat_deg: 47.3784644, lon_deg: 8.5355633}   # world frame (174, -463) m
destinations:
  - {lat_deg: 47.3745876, lon_deg: 8.5472367}   # world frame (-257, 418) m
  - {lat_deg: 47.3807176, lon_deg: 8.5440185}   # world frame (424, 175) m
cruise: {altitude_m: 90.0, speed_m_s: 5.0}
acceptance_radius_m: 15.0
policy: fast-rdpg-city-explore
guidance: explore
on_arrival: land
on_fault: {link_loss: rtl, policy_failure: hold, stray: hold, sensor_loss: hold}
