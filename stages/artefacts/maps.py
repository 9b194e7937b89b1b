"""The maps artefact (``gnnnav/maps``), readable with plain h5py.

    /maps/<map_id>            attrs width, height (float), kind, seed
      obstacle_vertices (V, 2) float64, all rings concatenated, CCW, not closed
      obstacle_offsets  (K+1,) int64, ring k = vertices[offsets[k]:offsets[k+1]]
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from stages.artefacts.io import Schema, _attr_plain, _attr_str, atomic_h5, members, pack_rings, read_array, unpack_rings
from stages.errors import GnnnavError
from stages.geometry.polygons import normalize_ring, validate_ring

MAPS = Schema("gnnnav/maps", 1, "gnnnav maps generate (or gnnnav maps import)")


@dataclass
class MapData:
    """One scene. Shapes: obstacles[k] (n_k, 2) float64, CCW, first vertex not repeated."""

    map_id: str
    width: float
    height: float
    kind: str
    seed: int
    obstacles: list[np.ndarray]
    attrs: dict = field(default_factory=dict)


# generated (stages.scenes.maps.KINDS) or imported
MAP_KINDS = ("grid", "irregular", "random", "rooms", "maze", "game", "imported")


def map_id(index: int) -> str:
    return f"{index:06d}"


def write_maps(path, maps: list[MapData], config_sha256: str, inputs: dict[str, str] | None = None) -> None:
    with atomic_h5(path, MAPS, config_sha256, inputs or {}) as f:
        root = f.create_group("maps", track_order=True)
        for m in maps:
            g = root.create_group(m.map_id)
            g.attrs["width"] = float(m.width)
            g.attrs["height"] = float(m.height)
            g.attrs["kind"] = m.kind
            g.attrs["seed"] = int(m.seed)
            for k, v in m.attrs.items():
                g.attrs[k] = v
            verts, offsets = pack_rings(m.obstacles)
            g.create_dataset("obstacle_vertices", data=verts)
            g.create_dataset("obstacle_offsets", data=offsets)


def read_maps(path) -> list[MapData]:
    """Read and validate every map of a maps file (ours or another tool's)."""
    out = []
    with members(path, MAPS, "maps") as (_, items):
        for mid, g in items:
            where = f"{path}:/maps/{mid}"
            attrs = {}
            for key in ("width", "height"):
                if key not in g.attrs:
                    raise GnnnavError(f"{where}: missing attribute '{key}' (float)")
                attrs[key] = float(g.attrs[key])
                if not np.isfinite(attrs[key]) or attrs[key] <= 0:
                    raise GnnnavError(f"{where}: attribute '{key}' must be a positive number")
            kind = _attr_str(g, "kind") or "imported"
            if kind not in MAP_KINDS:
                raise GnnnavError(f"{where}: attribute 'kind' must be one of {', '.join(MAP_KINDS)}, got '{kind}'")
            for ds in ("obstacle_vertices", "obstacle_offsets"):
                if ds not in g:
                    raise GnnnavError(f"{where}: missing dataset '{ds}'")
            verts = np.asarray(read_array(g, "obstacle_vertices", where), dtype=np.float64)
            offsets = np.asarray(read_array(g, "obstacle_offsets", where))
            if not np.issubdtype(offsets.dtype, np.integer):
                raise GnnnavError(f"{where}/obstacle_offsets: expected integers, got {offsets.dtype}")
            rings = unpack_rings(verts, offsets.astype(np.int64), where)
            rings = [normalize_ring(r) for r in rings]
            for k, r in enumerate(rings):
                validate_ring(r, f"{where} obstacle {k}")
            extra = {k: _attr_plain(v) for k, v in g.attrs.items() if k not in ("width", "height", "kind", "seed")}
            out.append(MapData(mid, attrs["width"], attrs["height"], kind, int(g.attrs.get("seed", -1)), rings, extra))
    if not out:
        raise GnnnavError(f"{path}: the file holds no maps")
    return out


