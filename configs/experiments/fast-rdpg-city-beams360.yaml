# fast-rdpg-city-terminal.yaml with 16 range finders all around (every 22.5 deg over 360 deg,
# one straight ahead; observation of 19 entries) instead of the paper's 9 over the front
# half-plane. A perception experiment: can an actor that also sees behind and beside it
# leave the courtyards of world IV? (The endpoint and the companion fly the paper's 9.)
base: fast-rdpg-city-terminal.yaml
env: {range_finder_beams: 16, range_finder_fov_deg: 360.0}
