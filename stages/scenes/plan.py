"""What a policy needs of a map at every step, computed once per map: the blocking edges
of its visibility space and the router graph with the routers file's polylines as
pass-through nodes (so each hop is a straight drivable segment)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.sparse import coo_matrix

from stages.artefacts import MapData, RouterGraph
from stages.geometry.polygons import free_space, rings_of_space
from stages.geometry.visibility import FAN_BINS, EdgeGrid, sight_fans


@dataclass
class MapPlan:
    """Per-map static data: blocking edges and the router graph with pass-through nodes.

    Shapes: nodes (G, 2), the first M of which are routers; adjacency as a sparse
    (G, G) matrix of segment lengths; edges (K, 4) of the visibility space.
    """

    nodes: np.ndarray
    n_routers: int
    graph: object
    edges: np.ndarray
    grid: "EdgeGrid"
    radius: float  # the planning radius the obstacles were grown by (r + buffer)
    _fans: dict = field(default_factory=dict, init=False, repr=False, compare=False)  # fans(): per points and reach

    def fans(self, points: np.ndarray, reach: float, keep: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """The sight fans (``visibility.sight_fans``) of fixed points of this map, such as the GNN's routers, for
        segments within ``reach`` (and the planning radius: a robot's test starts where ``into_space`` puts it),
        built once per points and reach: 0.36 s for 3 509 routers on a 2400 x 2400 grid scene, against ~60 ms a
        round saved at 1000 robots. ``keep=False`` builds them without keeping them (an episode's targets: the plan
        outlives its episodes). Shapes: points (m, 2) float64 -> near, far (m, FAN_BINS)."""
        key = (points.shape, hash(points.tobytes()), reach)
        if key in self._fans:
            return self._fans[key]
        g = self.grid
        fans = sight_fans(np.ascontiguousarray(points, np.float64), self.edges, g.meta, g.start, g.items,
                          reach + 2 * self.radius + 1.0, FAN_BINS)
        if keep:
            self._fans[key] = fans
        return fans


def plan_map(m: MapData, g: RouterGraph, radius: float, buffer: float, eps: float = 0.05) -> MapPlan:
    """Visibility space: obstacles grown by the ORCA radius (r + buffer) minus ``eps``,
    so every robot centre ORCA allows lies strictly inside it (see NOTES: grazing)."""
    space = free_space(m.width, m.height, m.obstacles, radius + buffer - eps)
    rings = rings_of_space(space, oriented=False, closed=True)
    edges = np.concatenate([np.concatenate([r[:-1], r[1:]], axis=1) for r in rings])
    edges = edges[np.argsort(np.minimum(edges[:, 0], edges[:, 2]), kind="stable")]
    nodes = [g.router_positions]
    M = len(g.router_positions)
    rows, cols, w = [], [], []
    nxt = M
    for (a, b), path in zip(g.router_edges, g.edge_paths):
        inner = path[1:-1]
        ids = [int(a)] + list(range(nxt, nxt + len(inner))) + [int(b)]
        nxt += len(inner)
        nodes.append(inner.reshape(-1, 2))
        for u, v, p0, p1 in zip(ids[:-1], ids[1:], path[:-1], path[1:]):
            length = float(np.linalg.norm(p1 - p0))
            rows += [u, v]
            cols += [v, u]
            w += [length, length]
    nodes = np.concatenate(nodes)
    G = len(nodes)
    graph = coo_matrix((w, (rows, cols)), shape=(G, G)).tocsr()
    edges = np.ascontiguousarray(edges)
    return MapPlan(nodes, M, graph, edges, EdgeGrid.build(edges, cell=50.0), radius + buffer)


