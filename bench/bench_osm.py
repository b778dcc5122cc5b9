"""Import time of a large OSM file: a synthesised 100,000-building ``.osm.pbf``.

    python bench/bench_osm.py [--buildings 100000] [--keep DIR]

Tiles the hand-built extract ``tests/data/osm/kreis5_block.osm`` (12 buildings, two of them
multipolygon relations with courtyards, one unclosed way) with osmium's writer
(``bench/osm_synth.py``) until it holds at least ``--buildings`` buildings, then times
``uav-companion world import`` on it in-process, by stage: reading and area assembly
(pyosmium), the world (validation and projection), writing the GeoJSON, wall and process
CPU time. Target: <= 30 s.
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from osm_synth import tile_extract  # noqa: E402

from fdm.geojson import PROVENANCE_MEMBER, save_geojson, world_from_doc  # noqa: E402
from fdm.osm import import_world_doc  # noqa: E402

EXTRACT = Path(__file__).resolve().parents[1] / "tests" / "data" / "osm" / "kreis5_block.osm"
PER_TILE = 12  # buildings of the extract


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--buildings", type=int, default=100_000)
    p.add_argument("--keep", type=Path, help="write the .osm.pbf and the GeoJSON here")
    a = p.parse_args()
    side = math.ceil(math.sqrt(a.buildings / PER_TILE))
    with tempfile.TemporaryDirectory() as tmp:
        folder = a.keep or Path(tmp)
        folder.mkdir(parents=True, exist_ok=True)
        pbf, out = folder / "synthetic.osm.pbf", folder / "synthetic.geojson"
        t0 = time.perf_counter()
        tiles = tile_extract(EXTRACT, pbf, side, side)
        t_synth = time.perf_counter() - t0
        print(
            f"synthesised {pbf.name}: {tiles} tiles, {tiles * PER_TILE} buildings, "
            f"{pbf.stat().st_size / 1e6:.1f} MB in {t_synth:.1f} s"
        )
        c0 = time.process_time()
        t0 = time.perf_counter()
        doc, stats = import_world_doc(pbf, imported_utc="bench")
        t1 = time.perf_counter()
        world = world_from_doc(doc, pbf)
        t2 = time.perf_counter()
        save_geojson(world, out, provenance=doc[PROVENANCE_MEMBER])
        t3 = time.perf_counter()
        cpu = time.process_time() - c0
        print(f"imported {stats.summary()}")
        print(
            f"import {t3 - t0:.1f} s wall, {cpu:.1f} s CPU (target <= 30 s; the CPU time is "
            f"what a loaded machine's wall time hides): read + areas {t1 - t0:.1f} s, "
            f"world {t2 - t1:.1f} s, write {t3 - t2:.1f} s; {len(world.buildings)} footprints, "
            f"map {world.area_km2:.1f} km2, GeoJSON {out.stat().st_size / 1e6:.1f} MB"
        )


if __name__ == "__main__":
    main()
