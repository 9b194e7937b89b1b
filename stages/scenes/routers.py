"""Router-graph construction, Algorithm 1 of the paper.

On the configuration free space C (obstacles grown by robot radius + margin):

1. medial axis of C from the Voronoi diagram of densely sampled boundary
   points (ridges kept when they lie inside C), pruned of sampling spurs and
   straightened into a skeleton graph of moderate size;
2. constrained Delaunay triangulation of C in which every skeleton edge is a
   triangle edge (Triangle with the skeleton as extra segments);
3. triangle T is visible from x when hull(T u {x}) lies in C; skeleton
   vertices are removed greedily while every triangle stays visible;
4. router edges are shortest skeleton paths between routers that pass no other
   router; each keeps its geometry (pulled taut inside C), since two routers
   joined along the skeleton need not see each other (E_r subset of E_f).

Coverage of every triangle implies every point of C is seen by some router: a
point p of T lies in hull(T u {x}), so segment x-p does too.
"""

from __future__ import annotations

from collections import defaultdict

import numba as nb
import numpy as np
import shapely
import triangle as tr
from scipy.sparse import coo_matrix, csr_matrix
from scipy.sparse.csgraph import connected_components, dijkstra
from scipy.spatial import Voronoi, cKDTree

from stages.artefacts import MapData, RouterGraph
from stages.config import Config, RoutersConfig
from stages.errors import GnnnavError
from stages.geometry.polygons import configuration_space, rings_of_space
from stages.geometry.visibility import Visibility


def build(m: MapData, config: Config) -> RouterGraph:
    rc = config.routers
    space, pieces = configuration_space(m.width, m.height, m.obstacles, config, m.map_id)
    sight = Visibility(space)
    sv, se = medial_axis(space, sight, rc)
    verts, tris, offset = triangulate(space, sv, se)
    vis = triangle_visibility(sight, sv, verts, tris)
    sv, se, vis, extra = _cover_all(sight, sv, se, vis, verts, tris, offset)
    keep = greedy_routers(vis)
    if rc.cover_range > 0:
        sv, se, keep = routers_within_range(sight, sv, se, keep, verts[tris].mean(axis=1), verts, rc.cover_range)
    edges, paths = router_edges(sight, sv, se, keep)
    return RouterGraph(
        m.map_id, config.robot.clearance, sv[keep], edges, sv, se, verts[tris],
        rings_of_space(space), paths,
        {"free_pieces": pieces, "free_area": float(space.area), "extra_candidates": extra},
    )


# --- 1. medial axis -------------------------------------------------------

def medial_axis(space, sight: Visibility, rc: RoutersConfig) -> tuple[np.ndarray, np.ndarray]:
    """Skeleton graph of ``space``.

    Shapes: returns vertices (S, 2) float64 and edges (F, 2) int64.
    """
    pts = _boundary_samples(space, rc.boundary_spacing)
    vor = Voronoi(pts)
    rv = np.asarray(vor.ridge_vertices)
    ok = np.all(rv >= 0, axis=1)
    rv = rv[ok]
    inside = shapely.contains_xy(space, vor.vertices[:, 0], vor.vertices[:, 1])
    # Vertices hugging the boundary (tips of branches into corners) would put
    # routers where visibility tests graze; keep half the narrowest corridor.
    # The nearest boundary sample is the Voronoi radius, close enough here.
    radius, _ = cKDTree(pts).query(vor.vertices)
    inside &= radius >= rc.min_width / 2
    rv = rv[inside[rv[:, 0]] & inside[rv[:, 1]]]
    rv = rv[sight.segments(vor.vertices[rv[:, 0]], vor.vertices[rv[:, 1]])]
    if len(rv) == 0:
        raise GnnnavError("free space too thin for a medial axis; lower routers.boundary_spacing")
    used, inv = np.unique(rv, return_inverse=True)
    v = vor.vertices[used]
    e = inv.reshape(-1, 2)
    v, e = _largest_component(v, e)
    v, e = _prune_spurs(v, e, rc.prune_length)
    return _straighten(sight, v, e, rc.chain_tolerance)


def _boundary_samples(space, spacing: float) -> np.ndarray:
    return np.concatenate(rings_of_space(shapely.segmentize(space, spacing), oriented=False))


def _adjacency(n: int, e: np.ndarray) -> list[list[int]]:
    adj: list[list[int]] = [[] for _ in range(n)]
    for a, b in e:
        adj[a].append(b)
        adj[b].append(a)
    return adj


def _largest_component(v, e):
    n = len(v)
    g = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n))
    _, lab = connected_components(g, directed=False)
    big = np.bincount(lab[e[:, 0]]).argmax()
    return _subgraph(v, e, lab == big)


def _subgraph(v, e, keep: np.ndarray):
    idx = -np.ones(len(v), dtype=np.int64)
    idx[keep] = np.arange(int(keep.sum()))
    e = idx[e]
    e = e[np.all(e >= 0, axis=1)]
    return v[keep], e


def _prune_spurs(v, e, min_len: float):
    """Drop leaf branches shorter than ``min_len``; repeat until none is left.

    Voronoi of sampled boundaries grows short spurs toward every sample near a
    concave stretch; real medial-axis branches (to corners of C) are longer.
    """
    alive = np.ones(len(v), bool)
    changed = True
    while changed:
        changed = False
        adj = _adjacency(len(v), e)
        deg = np.array([len(a) for a in adj])
        for leaf in np.flatnonzero(deg == 1):
            chain, prev, cur, length = [leaf], -1, leaf, 0.0
            while deg[cur] <= 2:
                nxt = [u for u in adj[cur] if u != prev]
                if not nxt:
                    break
                prev, cur = cur, nxt[0]
                length += float(np.linalg.norm(v[cur] - v[prev]))
                if deg[cur] <= 2:
                    chain.append(cur)
                if length >= min_len:
                    break
            if length < min_len and deg[cur] >= 3:
                alive[chain] = False
                changed = True
        if changed:
            keep_e = alive[e[:, 0]] & alive[e[:, 1]]
            e = e[keep_e]
            v, e = _subgraph(v, e, alive)
            alive = np.ones(len(v), bool)
    return v, e


def _straighten(sight: Visibility, v, e, tol: float):
    """Replace chains of degree-2 vertices by few straight segments inside C.

    A segment may skip vertices while every skipped vertex lies within ``tol``
    of it and the segment stays in C; junctions and leaves are always kept.
    """
    adj = _adjacency(len(v), e)
    deg = np.array([len(a) for a in adj])
    key = deg != 2
    if not key.any():  # a pure loop (one hole, no branch): anchor it anywhere
        key[0] = True
    keep = key.copy()
    new_edges = set()
    seen_edge = set()
    for start in np.flatnonzero(key):
        for first in adj[start]:
            if (start, first) in seen_edge:
                continue
            chain = [start, first]
            while not key[chain[-1]]:
                a, b = adj[chain[-1]]
                chain.append(b if a == chain[-2] else a)
            seen_edge.add((chain[-1], chain[-2]))
            seen_edge.add((start, first))
            kept = _shortcut(sight, v, chain, tol)
            keep[kept] = True
            for a, b in zip(kept[:-1], kept[1:]):
                if a != b:
                    new_edges.add((min(a, b), max(a, b)))
    e2 = np.array(sorted(new_edges), dtype=np.int64).reshape(-1, 2)
    return _subgraph(v, e2, keep)


def _shortcut(sight: Visibility, pts: np.ndarray, chain: list[int], tol: float = np.inf) -> list[int]:
    """Greedy string pulling of the polyline ``pts[chain]``: from each kept vertex jump to
    the farthest later one it sees, provided every vertex jumped over lies within ``tol``
    of the jump (``inf``: no such limit, the path is pulled taut). Returns the kept indices.
    """
    kept = [chain[0]]
    i = 0
    while i < len(chain) - 1:
        j = i + 1
        for k in range(len(chain) - 1, i + 1, -1):
            a, b = pts[chain[i]], pts[chain[k]]
            if (tol == np.inf or _deviation(pts[chain[i + 1:k]], a, b) <= tol) and sight.segment(a, b):
                j = k
                break
        kept.append(chain[j])
        i = j
    return kept


def _deviation(mid: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    """Largest distance of the points ``mid`` (k, 2) from the line through a and b (from a when a == b)."""
    d = b - a
    L = float(np.hypot(*d))
    rel = mid - a
    dev = np.abs(d[0] * rel[:, 1] - d[1] * rel[:, 0]) / L if L > 0 else np.linalg.norm(rel, axis=1)
    return dev.max()


# --- 2. constrained Delaunay triangulation --------------------------------

def triangulate(space, sv: np.ndarray, se: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """CDT of ``space`` whose edges include the skeleton edges.

    Shapes: returns vertices (P, 2), triangles (R, 3) int indices into them, and
    the index of the first skeleton vertex (Triangle keeps input vertices first,
    in order: boundary rings, then skeleton, then any Steiner points).
    """
    rings = rings_of_space(space)
    verts, segs, start = [], [], 0
    for r in rings:
        n = len(r)
        verts.append(r)
        idx = np.arange(n) + start
        segs.append(np.stack([idx, np.roll(idx, -1)], axis=1))
        start += n
    segs.append(se + start)
    verts.append(sv)
    holes = [np.asarray(shapely.Polygon(h).representative_point().coords[0]) for h in rings[1:]]
    data = {"vertices": np.concatenate(verts), "segments": np.concatenate(segs)}
    if holes:
        data["holes"] = np.asarray(holes)
    out = tr.triangulate(data, "pQ")
    return np.asarray(out["vertices"], np.float64), np.asarray(out["triangles"], np.int64), start


# --- 3. visibility and greedy simplification ------------------------------

def triangle_visibility(sight: Visibility, cand: np.ndarray, verts: np.ndarray, tris: np.ndarray) -> np.ndarray:
    """vis[s, t]: hull(triangle t u {cand s}) lies in C. Shapes: cand (S, 2), tris (R, 3) -> (S, R).

    The hull is T plus the fan triangles (x, a, b); their edges lie in C when the
    three segments x-a, x-b, x-c do, and then only a hole lying wholly inside a
    fan triangle can break the hull, which one interior point per hole detects.
    """
    seg = sight.pairwise(cand, verts)
    vis = _corners_seen(seg, tris)
    holes = [shapely.Polygon(h) for h in sight.space.interiors]
    if holes and vis.any():
        q = np.array([h.representative_point().coords[0] for h in holes])  # (H, 2)
        s_idx, t_idx = np.nonzero(vis)
        bad = _hole_in_fan(q, np.ascontiguousarray(cand, np.float64), verts, tris, s_idx, t_idx)
        vis[s_idx[bad], t_idx[bad]] = False
    return vis


@nb.njit(cache=True)
def _corners_seen(seg, tris):
    """vis[s, t]: seg[s, c] for the three corners c of tris[t]. One pass, where three column gathers of
    the (S, P) flags cost seconds on a 256 x 256 map. Shapes: seg (S, P), tris (R, 3) -> (S, R) bool."""
    vis = np.empty((seg.shape[0], tris.shape[0]), np.bool_)
    for s in range(seg.shape[0]):
        for t in range(tris.shape[0]):
            vis[s, t] = seg[s, tris[t, 0]] and seg[s, tris[t, 1]] and seg[s, tris[t, 2]]
    return vis


@nb.njit(cache=True, inline="always")
def _side(p0x, p0y, p1x, p1y, qx, qy):
    return (p1x - p0x) * (qy - p0y) - (p1y - p0y) * (qx - p0x)


@nb.njit(cache=True)
def _hole_in_fan(q, cand, verts, tris, s_idx, t_idx):
    """bad[k]: some point q[h] lies strictly inside a fan triangle (cand[s_idx[k]], a, b) of triangle
    tris[t_idx[k]]. A loop, not (K, H) arrays: K runs to millions on a 256 x 256 map. The sides are the
    expressions, in the order, of the (K, H) numpy form this replaced, so the same floats decide.
    Shapes: q (H, 2), cand (S, 2), verts (P, 2), tris (R, 3), s_idx and t_idx (K,) -> (K,) bool."""
    bad = np.zeros(s_idx.shape[0], np.bool_)
    for k in range(s_idx.shape[0]):
        xx, xy = cand[s_idx[k], 0], cand[s_idx[k], 1]
        for f in range(3):
            a, b = tris[t_idx[k], f], tris[t_idx[k], (f + 1) % 3]
            ax, ay, bx, by = verts[a, 0], verts[a, 1], verts[b, 0], verts[b, 1]
            for h in range(q.shape[0]):
                qx, qy = q[h, 0], q[h, 1]
                s1 = _side(xx, xy, ax, ay, qx, qy)
                if s1 == 0:
                    continue
                s2 = _side(ax, ay, bx, by, qx, qy)
                if (s1 > 0) != (s2 > 0) or s2 == 0:
                    continue
                s3 = _side(bx, by, xx, xy, qx, qy)
                if (s1 > 0) == (s3 > 0) and s3 != 0:
                    bad[k] = True
                    break
            if bad[k]:
                break
    return bad


def greedy_routers(vis: np.ndarray) -> np.ndarray:
    """Algorithm 1 lines 3-12: drop candidates while every triangle stays visible.

    Candidates that see the fewest triangles are tried first (deterministic ties
    by index). One pass reaches the paper's fixed point: a candidate that is the
    sole viewer of some triangle stays so as others are removed.
    Shapes: vis (S, R) bool -> sorted indices of kept candidates.
    """
    # The triangles each candidate sees as index runs (row-major nonzero): a step touches only those,
    # not a row of R flags (thousands of candidates x tens of thousands of triangles on a 256 x 256 map).
    rows, cols = np.nonzero(vis)
    count = np.bincount(cols, minlength=vis.shape[1])
    if np.any(count == 0):
        raise GnnnavError("internal: a triangle is visible from no candidate")
    start = np.searchsorted(rows, np.arange(len(vis) + 1))
    keep = np.ones(len(vis), bool)
    for s in np.argsort(np.diff(start), kind="stable"):
        seen = cols[start[s]:start[s + 1]]
        if np.all(count[seen] >= 2):
            keep[s] = False
            count[seen] -= 1
    return np.flatnonzero(keep)


def routers_within_range(sight: Visibility, sv: np.ndarray, se: np.ndarray, keep: np.ndarray, centroids: np.ndarray,
                         corners: np.ndarray, reach: float):
    """``routers.cover_range`` (not in the paper): more routers until every triangle's centroid and corner sees a
    router within ``reach``. Why: Algorithm 1 keeps the fewest routers that see the whole space, so an open room
    of 1920 x 1920 gets one router in its middle, 1357 from its corners, beyond d_l: a robot there hears no
    router and the GNN has nothing to go by. Candidates are the skeleton's vertices and the triangles'
    centroids (an open room's skeleton is its two diagonals); greedy set cover over the candidate-point pairs
    within ``reach`` that see each other (k-d tree, no all-pairs array), ties to the lower index. A centroid
    kept joins the skeleton by a straight edge to the nearest skeleton vertex it sees, so router edges still
    run along the skeleton. Shapes: sv (S, 2), se (F, 2), keep (K,) sorted, centroids (R, 2), corners (Q, 2) ->
    (sv, se, keep) with the centroids kept appended to sv."""
    cand = np.concatenate([sv, centroids])
    points = np.concatenate([centroids, corners])
    p_idx, c_idx = _seen_within(sight, points, cand, reach)
    kept = np.zeros(len(cand), bool)
    kept[keep] = True
    covered = np.zeros(len(points), bool)
    covered[p_idx[kept[c_idx]]] = True
    while True:
        open_ = ~covered[p_idx]
        if not open_.any():
            break
        best = int(np.argmax(np.bincount(c_idx[open_], minlength=len(cand))))
        kept[best] = True
        covered[p_idx[c_idx == best]] = True
    new = np.flatnonzero(kept[len(sv):])
    if not len(new):
        return sv, se, np.flatnonzero(kept)
    tree, k = cKDTree(sv), min(len(sv), 32)
    links = []
    for j in new:
        near = np.atleast_1d(tree.query(centroids[j], k=k)[1])
        seen = sight.segments(np.repeat(centroids[j][None], len(near), axis=0), sv[near])
        links.append(int(near[np.argmax(seen)]) if seen.any() else int(near[0]))
    sv2 = np.concatenate([sv, centroids[new]])
    se2 = np.concatenate([se, np.stack([np.array(links), len(sv) + np.arange(len(new))], axis=1)])
    return sv2, se2, np.concatenate([np.flatnonzero(kept[:len(sv)]), len(sv) + np.arange(len(new))])


def out_of_reach(g: RouterGraph, reach: float) -> float:
    """The share of a router graph's free space (by triangle area) whose triangle centroid sees no router within
    ``reach`` (d_l): where a robot of the GNN hears no router. Shapes: g.triangles (R, 3, 2)."""
    from shapely.geometry import Polygon

    if not len(g.triangles):
        return 0.0
    sight = Visibility(Polygon(g.free_rings[0], g.free_rings[1:]))
    t = g.triangles
    centroids = t.mean(axis=1)
    u, v = t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]
    area = 0.5 * np.abs(u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0])
    seen = np.zeros(len(centroids), bool)
    seen[_seen_within(sight, centroids, g.router_positions, reach)[0]] = True
    return float(area[~seen].sum() / area.sum())


def _seen_within(sight: Visibility, points: np.ndarray, others: np.ndarray, reach: float):
    """(i, j): the pairs where points[i] sees others[j] within ``reach``, from two k-d trees (no all-pairs
    array, no per-point lists). Shapes: points (P, 2), others (Q, 2) -> (K,), (K,) int64."""
    pairs = cKDTree(points).sparse_distance_matrix(cKDTree(others), reach, output_type="ndarray")
    i, j = pairs["i"].astype(np.int64), pairs["j"].astype(np.int64)
    ok = sight.segments(points[i], others[j])
    return i[ok], j[ok]


def _cover_all(sight: Visibility, sv, se, vis, verts, tris, skel_offset: int):
    """Give every triangle that no skeleton vertex sees a viewer of its own.

    Such triangles sit in short dead-end pockets whose skeleton spurs were
    pruned. The pocket's centroid sees it; it joins the skeleton along the dual
    graph (centroid -> shared-edge midpoint -> next centroid ...) up to a
    triangle with a skeleton vertex as corner: each hop stays inside a single
    triangle, hence inside C.
    """
    lost = np.flatnonzero(~vis.any(axis=0))
    if len(lost) == 0:
        return sv, se, vis, 0
    n_sv = len(sv)
    k = tris - skel_offset
    corner_skel = np.where((k >= 0) & (k < n_sv), k, -1)
    has_corner = (corner_skel >= 0).any(axis=1)
    nbr = _dual_neighbours(tris)
    cent = verts[tris].mean(axis=1)
    ta = np.repeat(np.arange(len(tris)), [len(us) for us in nbr])
    tb = np.array([u for us in nbr for u in us], np.int64)
    dual = _graph(len(tris), ta, tb, np.linalg.norm(cent[tb] - cent[ta], axis=1))
    new_v: list[np.ndarray] = []
    new_e: list[tuple[int, int]] = []
    node_of_tri: dict[int, int] = {}

    def add(p):
        new_v.append(p)
        return n_sv + len(new_v) - 1

    for t0 in lost:
        if t0 in node_of_tri:
            continue
        # Shortest dual-graph path to the nearest triangle with a skeleton corner or a pocket node.
        is_goal = has_corner.copy()
        is_goal[list(node_of_tri)] = True
        dist, pred = dijkstra(dual, indices=int(t0), return_predecessors=True)
        dist = np.where(is_goal, dist, np.inf)
        if not np.isfinite(dist).any():
            raise GnnnavError("a pocket of the free space cannot be joined to the skeleton")
        chain = _path(pred, int(t0), int(np.argmin(dist)))
        chain = chain[::-1]
        goal = chain[0]
        # chain runs goal -> ... -> t0; anchor at a skeleton corner or an existing pocket node.
        if goal in node_of_tri:
            last = node_of_tri[goal]
        else:
            last = int(corner_skel[goal][corner_skel[goal] >= 0][0])
            node_of_tri[goal] = add(cent[goal])
            new_e.append((last, node_of_tri[goal]))
            last = node_of_tri[goal]
        for a, b in zip(chain[:-1], chain[1:]):
            shared = np.intersect1d(tris[a], tris[b])
            mid = add(verts[shared].mean(axis=0))
            new_e.append((last, mid))
            node_of_tri[b] = add(cent[b])
            new_e.append((mid, node_of_tri[b]))
            last = node_of_tri[b]
    new_v = np.asarray(new_v).reshape(-1, 2)
    sv = np.concatenate([sv, new_v])
    se = np.concatenate([se, np.asarray(new_e, np.int64).reshape(-1, 2)])
    vis = np.concatenate([vis, triangle_visibility(sight, new_v, verts, tris)])
    return sv, se, vis, len(new_v)


def _dual_neighbours(tris: np.ndarray) -> list[list[int]]:
    """Triangles sharing an edge with each triangle."""
    owner: dict[tuple[int, int], list[int]] = defaultdict(list)
    for t, (a, b, c) in enumerate(tris):
        for u, v in ((a, b), (b, c), (c, a)):
            owner[(min(u, v), max(u, v))].append(t)
    nbr: list[list[int]] = [[] for _ in range(len(tris))]
    for ts in owner.values():
        if len(ts) == 2:
            nbr[ts[0]].append(ts[1])
            nbr[ts[1]].append(ts[0])
    return nbr


# --- 4. router edges ------------------------------------------------------

def router_edges(sight: Visibility, sv, se, routers: np.ndarray) -> tuple[np.ndarray, list[np.ndarray]]:
    """Lines 13-17: router pairs joined by a shortest skeleton path through no other router.

    Each edge keeps its geometry: the skeleton path pulled taut (shortcuts taken
    while they stay in C), so it lies in C, and it is a straight segment when the
    two routers see each other. Later stages drive along these polylines.
    Shapes: returns edges (E, 2) int64 indices into ``routers`` (i < j) and E
    polylines (n_e, 2) running from router i to router j.

    Paths never pass through a router: the skeleton graph is directed both ways
    and every router is split in two, its incoming edges ending at the vertex
    itself (a dead end) and its outgoing ones leaving from a copy n + k, the
    source of the search from router k. A router reached this way at the same
    distance as a route through another router is still its own shortest path,
    which is the paper's test on line 16.
    """
    n, r = len(sv), len(routers)
    routers = np.asarray(routers, dtype=np.int64)
    slot = -np.ones(n, np.int64)
    slot[routers] = np.arange(r)
    a, b = np.concatenate([se[:, 0], se[:, 1]]), np.concatenate([se[:, 1], se[:, 0]])
    skel = _graph(n + r, np.where(slot[a] >= 0, n + slot[a], a), b, np.linalg.norm(sv[a] - sv[b], axis=1))
    dist, pred = dijkstra(skel, indices=n + np.arange(r), return_predecessors=True)
    vertex = np.append(np.arange(n), routers)  # the skeleton vertex of each graph node
    edges, paths = [], []
    for k, src in enumerate(routers.tolist()):
        for dst in sorted(d for d in routers.tolist() if d > src and np.isfinite(dist[k, d])):
            edges.append((k, int(slot[dst])))
            paths.append(sv[_shortcut(sight, sv, vertex[_path(pred[k], n + k, dst)].tolist())])
    return np.array(edges, dtype=np.int64).reshape(-1, 2), paths


def _graph(n: int, a: np.ndarray, b: np.ndarray, w: np.ndarray) -> csr_matrix:
    """Directed graph a[i] -> b[i] of length w[i] for scipy's Dijkstra (of parallel edges the shortest)."""
    order = np.lexsort((w, b, a))
    a, b, w = a[order], b[order], w[order]
    first = np.ones(len(a), bool)
    first[1:] = (a[1:] != a[:-1]) | (b[1:] != b[:-1])
    return csr_matrix((w[first], (a[first], b[first])), shape=(n, n))


def _path(pred: np.ndarray, src: int, dst: int) -> list[int]:
    """The nodes src ... dst of a shortest-path tree given by its predecessors (a row of scipy's)."""
    path = [dst]
    while path[-1] != src:
        path.append(int(pred[path[-1]]))
    return path[::-1]