# u-trap-400m: a trap of fdm.traps (written by bench/bench_traps.py --write)
name: u-trap-400m
world: {geojson: u-trap-400m.geojson}
departure: {lat_deg: 47.3777995, lon_deg: 8.5417}
destinations:
  - {lat_deg: 47.380228, lon_deg: 8.5417}
cruise: {altitude_m: 90.0, speed_m_s: 5.0}
time_limit_s: 900.0   # the way out of a trap is far longer than the straight line
acceptance_radius_m: 15.0
policy: fast-rdpg-city-explore
guidance: explore
on_arrival: land
on_fault: {link_loss: rtl, policy_failure: hold, stray: hold}
