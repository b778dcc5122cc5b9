# a parcel across a type IV city.
# Written by scripts/pick_missions.py: the first sampled pair(s) of
# 800-1200 m (mission seeds 0..0) with buildings taller than the
# cruise altitude on the straight line that fly accepts; never chosen by flying.
name: delivery
world: {type: IV, seed: 1}
departure: {lat_deg: 47.3716565, lon_deg: 8.5421263}   # world frame (-583, 32) m
destinations:
  - {lat_deg: 47.3802717, lon_deg: 8.5405231}   # world frame (375, -89) m
cruise: {altitude_m: 90.0, speed_m_s: 5.0}
acceptance_radius_m: 15.0
policy: fast-rdpg-city-explore
guidance: explore
on_arrival: land
on_fault: {link_loss: rtl, policy_failure: hold, stray: hold, sensor_loss: hold}
