"""Independent verification of router graphs (``gnnnav routers check``).

Deliberately shares nothing with the construction but the definition of the
configuration free space: coverage is judged on densely sampled points with
exact shapely ``covers`` (no triangles, no tolerance), connectivity with
networkx.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import networkx as nx
import numpy as np
import shapely

from stages.artefacts import MapData, RouterGraph
from stages.config import Config
from stages.geometry.polygons import configuration_space, rings_of_space


@dataclass
class MapCheck:
    map_id: str
    routers: int
    edges: int
    samples: int
    uncovered: int  # sampled free points that see no router
    edges_outside: int  # router edges whose polyline leaves the free space
    routers_outside: int
    components: int  # of the router graph
    problems: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.problems


def check_map(m: MapData, g: RouterGraph, config: Config, samples: int, seed: int = 0) -> MapCheck:
    space, _ = configuration_space(m.width, m.height, m.obstacles, config, m.map_id)
    shapely.prepare(space)
    pts = sample_free(space, samples, np.random.default_rng([seed, int(m.map_id) if m.map_id.isdigit() else 0]))
    routers = g.router_positions
    uncovered = 0
    for chunk in np.array_split(pts, max(1, len(pts) // 500)):
        a, b = np.broadcast_arrays(routers[None, :, :], chunk[:, None, :])
        seen = shapely.covers(space, shapely.linestrings(np.stack([a, b], axis=2).reshape(-1, 2, 2)))
        uncovered += int((~seen.reshape(len(chunk), len(routers)).any(axis=1)).sum())
    edges_outside = int((~shapely.covers(space, [shapely.LineString(p) for p in g.edge_paths])).sum()) if g.edge_paths else 0
    routers_outside = int((~shapely.covers(space, shapely.points(routers))).sum())
    graph = nx.Graph()
    graph.add_nodes_from(range(len(routers)))
    graph.add_edges_from(map(tuple, g.router_edges.tolist()))
    comps = nx.number_connected_components(graph)
    problems = []
    if abs(g.clearance - config.robot.clearance) > 1e-9:
        problems.append(f"built with clearance {g.clearance:g}, config says {config.robot.clearance:g}")
    if uncovered:
        problems.append(f"{uncovered} of {len(pts)} sampled free points see no router")
    if edges_outside:
        problems.append(f"{edges_outside} router edges leave the free space")
    if routers_outside:
        problems.append(f"{routers_outside} routers lie outside the free space")
    if comps != 1:
        problems.append(f"router graph has {comps} connected components")
    return MapCheck(m.map_id, len(routers), len(g.router_edges), len(pts), uncovered, edges_outside, routers_outside, comps, problems)


def sample_free(space, n: int, rng: np.random.Generator) -> np.ndarray:
    """About ``n`` points of ``space``: a jittered lattice (even cover) plus its vertices' neighbourhoods.

    Shapes: returns (k, 2).
    """
    x0, y0, x1, y1 = space.bounds
    step = np.sqrt((x1 - x0) * (y1 - y0) / max(n, 1))
    gx, gy = np.meshgrid(np.arange(x0, x1, step), np.arange(y0, y1, step))
    lattice = np.stack([gx.ravel(), gy.ravel()], axis=1) + rng.uniform(0, step, size=(gx.size, 2))
    # Corners are where coverage fails first: sample just inside every boundary vertex too.
    corners = np.concatenate(rings_of_space(space, oriented=False))
    near = corners[:, None, :] + rng.normal(0, 1.5, size=(len(corners), 4, 2))
    pts = np.concatenate([lattice, near.reshape(-1, 2)])
    return pts[shapely.contains_xy(space, pts[:, 0], pts[:, 1])]


def run(config: Config, maps: list[MapData], graphs: dict[str, RouterGraph], samples: int, progress=lambda it, total, desc: it) -> list[MapCheck]:
    missing = [m.map_id for m in maps if m.map_id not in graphs]
    out = []
    for m in progress(maps, len(maps), "check"):
        if m.map_id in missing:
            out.append(MapCheck(m.map_id, 0, 0, 0, 0, 0, 0, 0, ["no router graph for this map"]))
        else:
            out.append(check_map(m, graphs[m.map_id], config, samples))
    return out
