# A parcel delivery across a type IV city (courtyards, U-shapes, dead ends):
# 950 m from a yard in the south-west to a street in the north-east, with five
# buildings taller than the cruise altitude on the straight line between them.
name: delivery
world: {type: IV, seed: 7}
departure: {lat_deg: 47.3732581, lon_deg: 8.5436782}      # world frame (-405, 149) m
destinations:
  - {lat_deg: 47.3816769, lon_deg: 8.5457947}             # world frame (531, 309) m
cruise: {altitude_m: 90.0, speed_m_s: 5.0}
acceptance_radius_m: 15.0
policy: fast-rdpg-city
on_arrival: land
on_fault: {link_loss: rtl, policy_failure: hold, stray: hold}
