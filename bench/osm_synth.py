"""Synthesise OSM files by tiling a small extract (for the demo world and bench_osm.py).

``tile_extract(src, dst, nx, ny)`` reads ``src`` with pyosmium and writes ``nx * ny``
copies of it, shifted by ``pitch_m`` north/east and renumbered, with osmium's writer
(the format follows ``dst``'s suffix: ``.osm``, ``.osm.pbf``). A tile is left out (an
open square) with probability ``skip_p`` drawn from ``rng``.

    python bench/osm_synth.py tests/data/osm/kreis5_block.osm city.osm --nx 5 --ny 5
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Any

import numpy as np


def read_extract(src: Path) -> tuple[list, list, list]:
    """(nodes [(id, lon, lat, tags)], ways [(id, refs, tags)], relations [(id, members, tags)])."""
    import osmium

    nodes, ways, rels = [], [], []
    for item in osmium.FileProcessor(str(src)):
        obj: Any = item
        tags = dict(obj.tags)
        if obj.is_node():
            nodes.append((obj.id, obj.location.lon, obj.location.lat, tags))
        elif obj.is_way():
            ways.append((obj.id, [n.ref for n in obj.nodes], tags))
        elif obj.is_relation():
            rels.append((obj.id, [(m.type, m.ref, m.role) for m in obj.members], tags))
    return nodes, ways, rels


def tile_extract(
    src: Path,
    dst: Path,
    nx: int,
    ny: int,
    *,
    pitch_m: tuple[float, float] = (180.0, 220.0),
    skip_p: float = 0.0,
    rng: np.random.Generator | None = None,
) -> int:
    """Write the tiled file; returns the number of tiles written."""
    import osmium
    from osmium.osm.mutable import Node, Relation, Way

    nodes, ways, rels = read_extract(src)
    lat0 = float(np.mean([n[2] for n in nodes]))
    dlat = pitch_m[0] / 111_200.0
    dlon = pitch_m[1] / (111_320.0 * math.cos(math.radians(lat0)))
    step = 10 ** len(str(max([n[0] for n in nodes] + [w[0] for w in ways] + [r[0] for r in rels])))
    rng = rng if rng is not None else np.random.default_rng(0)
    if dst.exists():
        dst.unlink()
    writer = osmium.SimpleWriter(str(dst))
    tiles: list[tuple[int, int, int]] = []
    for j in range(ny):
        for i in range(nx):
            if skip_p > 0 and rng.random() < skip_p:
                continue
            tiles.append((len(tiles) + 1, j, i))
    try:
        for k, j, i in tiles:  # pbf wants nodes, then ways, then relations
            for nid, lon, lat, tags in nodes:
                writer.add_node(
                    Node(id=k * step + nid, location=(lon + i * dlon, lat + j * dlat), tags=tags)
                )
        for k, _j, _i in tiles:
            for wid, refs, tags in ways:
                writer.add_way(
                    Way(id=k * step + wid, nodes=[k * step + r for r in refs], tags=tags)
                )
        for k, _j, _i in tiles:
            for rid, members, tags in rels:
                mem = [(t, k * step + ref, role) for t, ref, role in members]
                writer.add_relation(Relation(id=k * step + rid, members=mem, tags=tags))
    finally:
        writer.close()
    return len(tiles)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("src", type=Path)
    p.add_argument("dst", type=Path)
    p.add_argument("--nx", type=int, default=5)
    p.add_argument("--ny", type=int, default=5)
    p.add_argument("--skip", type=float, default=0.0, help="probability of an empty tile")
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args()
    n = tile_extract(a.src, a.dst, a.nx, a.ny, skip_p=a.skip, rng=np.random.default_rng(a.seed))
    print(f"wrote {a.dst}: {n} tiles")


if __name__ == "__main__":
    main()
