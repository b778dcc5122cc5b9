# A delivery over the real-layout city (missions/worlds/kreis5_city.geojson, tiled from the
# hand-built OSM extract tests/data/osm/kreis5_block.osm) at 20 m, where the perimeter
# blocks (22 m), the "82 ft" houses, the towers and the untagged (30 m default) buildings
# are obstacles and the low houses and garages are not: 8 buildings taller than the cruise
# altitude lie on the straight line. The depot is 60 m south of the world's derived map area
# (buildings + 100 m): the map grows to hold the mission's own points. 911 m straight.
# It flies guidance explore: the onboard map, nothing known of the city beforehand.
# Full loop (uav-companion fly --speedup 4, JSBSim, 2026-12-17 06:54 UTC, load average ~9 on
# 2 cores): success, 1088 m flown, min clearance 9.7 m. At --speedup 10 under the same load
# the companion aborted on a 1.4 s telemetry gap 62 m before the destination (decision p99
# 265 ms): on a loaded machine, fly slower. With guidance direct (2026-12-17, --fdm
# kinematic --speedup 10): success, 1099 m; with --policy actor.onnx (exported, onnxruntime)
# success, 1100 m, after one ONNX run aborted on a 5.7 s telemetry gap. (Those flights:
# fast-rdpg-city.) 2026-12-25, JSBSim, --speedup 4, idle VM: fast-rdpg-city-explore success,
# 2140 m flown (loops at the destination's block), min clearance 2.4 m; fast-rdpg-city
# success, 2181 m, after a fix of the approach onto the destination (tests/test_approach.py).
# Paths below are relative to this file.
name: kreis5-low
world: {geojson: worlds/kreis5_city.geojson}
departure: {lat_deg: 47.3855607, lon_deg: 8.5236624}      # world frame (-600, -491) m
destinations:
  - {lat_deg: 47.3924589, lon_deg: 8.5301649}             # world frame (167, 0) m
cruise: {altitude_m: 20.0, speed_m_s: 5.0}
acceptance_radius_m: 15.0
policy: fast-rdpg-city-explore
guidance: explore
on_arrival: land
on_fault: {link_loss: rtl, policy_failure: hold, stray: hold}
