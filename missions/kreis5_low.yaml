# A delivery over the real-layout city (missions/worlds/kreis5_city.geojson, tiled from the
# hand-built OSM extract tests/data/osm/kreis5_block.osm) at 20 m, where the perimeter
# blocks (22 m), the "82 ft" houses, the towers and the untagged (30 m default) buildings
# are obstacles and the low houses and garages are not: 8 buildings taller than the cruise
# altitude lie on the straight line. The depot is 60 m south of the world's derived map area
# (buildings + 100 m): the map grows to hold the mission's own points. 911 m straight.
# In the kinematic env the shipped policy flies it 3/3 (noise seeds of run_missions, seed 3).
# Full loop (uav-companion fly --fdm kinematic --speedup 10, 2026-12-17, load average ~7 on
# 2 cores): success, 1099 m flown, min clearance 1.8 m; with --policy actor.onnx (exported,
# onnxruntime) success, 1100 m, 3.8 m, after one ONNX run aborted on a 5.7 s telemetry gap.
# Paths below are relative to this file.
name: kreis5-low
world: {geojson: worlds/kreis5_city.geojson}
departure: {lat_deg: 47.3855607, lon_deg: 8.5236624}      # world frame (-600, -491) m
destinations:
  - {lat_deg: 47.3924589, lon_deg: 8.5301649}             # world frame (167, 0) m
cruise: {altitude_m: 20.0, speed_m_s: 5.0}
acceptance_radius_m: 15.0
policy: fast-rdpg-city
guidance: explore
on_arrival: land
on_fault: {link_loss: rtl, policy_failure: hold, stray: hold}
