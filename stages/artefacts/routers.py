"""The routers artefact (``gnnnav/routers``): Algorithm 1's output, readable with plain h5py.

    /maps/<map_id>            attrs clearance (float), plus build statistics
      router_positions  (M, 2) float64
      router_edges      (E, 2) int64, undirected, each pair once (i < j)
      skeleton_vertices (S, 2) float64
      skeleton_edges    (F, 2) int64
      triangles         (R, 3, 2) float64
      edge_vertices     (Q, 2) float64   polyline of router edge e (inside the
      edge_offsets      (E+1,) int64     configuration free space) runs from
                                         router_edges[e, 0] to router_edges[e, 1]
      edge_lengths      (E,) float64     length of that polyline
      free_vertices     (P, 2) float64   configuration free space: ring 0 is the
      free_offsets      (L+1,) int64     exterior (CCW), the others holes (CW)
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from stages.artefacts.io import Schema, _attr_plain, atomic_h5, members, pack_rings, read_array, unpack_rings
from stages.errors import GnnnavError

ROUTERS = Schema("gnnnav/routers", 1, "gnnnav routers build")


@dataclass
class RouterGraph:
    """Algorithm 1's output for one map.

    Shapes:
        router_positions (M, 2); router_edges (E, 2) int64 with i < j;
        skeleton_vertices (S, 2); skeleton_edges (F, 2) int64;
        triangles (R, 3, 2); free_rings[0] exterior CCW, free_rings[1:] holes CW;
        edge_paths[e] (n_e, 2) polyline from router edges[e, 0] to edges[e, 1].
    """

    map_id: str
    clearance: float
    router_positions: np.ndarray
    router_edges: np.ndarray
    skeleton_vertices: np.ndarray
    skeleton_edges: np.ndarray
    triangles: np.ndarray
    free_rings: list[np.ndarray]
    edge_paths: list[np.ndarray]
    stats: dict = field(default_factory=dict)

    @property
    def edge_lengths(self) -> np.ndarray:
        return np.array([np.linalg.norm(np.diff(p, axis=0), axis=1).sum() for p in self.edge_paths])


def write_routers(path, graphs: list[RouterGraph], config_sha256: str, inputs: dict[str, str],
                  input_sha256: dict[str, str] | None = None) -> None:
    with atomic_h5(path, ROUTERS, config_sha256, inputs, input_sha256) as f:
        root = f.create_group("maps", track_order=True)
        for r in graphs:
            g = root.create_group(r.map_id)
            g.attrs["clearance"] = float(r.clearance)
            for k, v in r.stats.items():
                g.attrs[k] = v
            g.create_dataset("router_positions", data=np.asarray(r.router_positions, np.float64).reshape(-1, 2))
            g.create_dataset("router_edges", data=np.asarray(r.router_edges, np.int64).reshape(-1, 2))
            g.create_dataset("skeleton_vertices", data=np.asarray(r.skeleton_vertices, np.float64).reshape(-1, 2))
            g.create_dataset("skeleton_edges", data=np.asarray(r.skeleton_edges, np.int64).reshape(-1, 2))
            g.create_dataset("triangles", data=np.asarray(r.triangles, np.float64).reshape(-1, 3, 2))
            verts, offsets = pack_rings(r.edge_paths)
            g.create_dataset("edge_vertices", data=verts)
            g.create_dataset("edge_offsets", data=offsets)
            g.create_dataset("edge_lengths", data=r.edge_lengths.astype(np.float64))
            verts, offsets = pack_rings(r.free_rings)
            g.create_dataset("free_vertices", data=verts)
            g.create_dataset("free_offsets", data=offsets)


def read_routers(path) -> dict[str, RouterGraph]:
    out = {}
    with members(path, ROUTERS, "maps") as (_, items):
        for mid, g in items:
            where = f"{path}:/maps/{mid}"
            need = ("router_positions", "router_edges", "skeleton_vertices", "skeleton_edges", "triangles")
            for ds in need:
                if ds not in g:
                    raise GnnnavError(f"{where}: missing dataset '{ds}'")
            if "clearance" not in g.attrs:
                raise GnnnavError(f"{where}: missing attribute 'clearance'")
            pos = np.asarray(read_array(g, "router_positions", where), np.float64)
            edges = np.asarray(read_array(g, "router_edges", where), np.int64).reshape(-1, 2)
            if pos.ndim != 2 or pos.shape[1] != 2 or len(pos) == 0:
                raise GnnnavError(f"{where}/router_positions: expected shape (M, 2) with M >= 1, got {pos.shape}")
            if edges.size and (edges.min() < 0 or edges.max() >= len(pos)):
                raise GnnnavError(f"{where}/router_edges: indices must lie in [0, {len(pos)})")
            free = _rings(g, "free", where)
            paths = _rings(g, "edge", where)
            if paths and len(paths) != len(edges):
                raise GnnnavError(f"{where}/edge_offsets: {len(paths)} polylines for {len(edges)} router edges")
            if not paths:  # another tool's file: straight router edges
                paths = [pos[list(e)] for e in edges]
            stats = {k: _attr_plain(v) for k, v in g.attrs.items() if k != "clearance"}
            out[mid] = RouterGraph(
                mid, float(g.attrs["clearance"]), pos, edges,
                np.asarray(read_array(g, "skeleton_vertices", where), np.float64).reshape(-1, 2),
                np.asarray(read_array(g, "skeleton_edges", where), np.int64).reshape(-1, 2),
                np.asarray(read_array(g, "triangles", where), np.float64).reshape(-1, 3, 2),
                free, paths, stats,
            )
    if not out:
        raise GnnnavError(f"{path}: the file holds no router graphs")
    return out


def merge_routers(files: list, out) -> int:
    """Join routers files built with ``routers build --shard`` from one maps file and config into
    ``out`` (graphs sorted by map id); the number of graphs. A map in two files is refused."""
    from stages.artefacts.io import open_artefact, provenance

    graphs, first = {}, None
    for f in files:
        with open_artefact(f, ROUTERS) as h:
            prov = provenance(h)
        key = (prov.get("config_sha256"), str(prov.get("inputs")))
        if first is None:
            first = (key, prov)
        elif key != first[0]:
            raise GnnnavError(f"{f}: built with another config or from other maps than {files[0]}; merge shards of one build only")
        for mid, g in read_routers(f).items():
            if mid in graphs:
                raise GnnnavError(f"{f}: map {mid} is also in an earlier file; merge each shard once")
            graphs[mid] = g
    prov = first[1]
    write_routers(out, [graphs[k] for k in sorted(graphs)], prov["config_sha256"], {}, prov.get("inputs") or {})
    return len(graphs)


def _rings(g, prefix: str, where: str) -> list[np.ndarray]:
    if f"{prefix}_vertices" in g and f"{prefix}_offsets" in g:
        verts, offsets = read_array(g, f"{prefix}_vertices", where), read_array(g, f"{prefix}_offsets", where)
        return unpack_rings(verts, np.asarray(offsets, np.int64), where)
    return []


