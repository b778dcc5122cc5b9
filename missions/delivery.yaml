# A parcel delivery across a type IV city (courtyards, U-shapes, dead ends).
name: delivery
world: {type: IV, seed: 7}
departure: {north_m: 150.0, east_m: 150.0}
destinations:
  - {north_m: 700.0, east_m: 650.0}
cruise: {altitude_m: 90.0, speed_m_s: 5.0}
acceptance_radius_m: 15.0
policy: fast-rdpg-city
on_arrival: land
on_fault: {link_loss: rtl, policy_failure: hold, stray: hold}
