"""Uniform grids for neighbour queries: the crowd paths of ORCA, the collision judge and the expert
ask a grid instead of scanning every robot, target or edge (N x N work at 1000 robots).

A grid is (meta, start, items): meta = (x0, y0, cell, nx, ny) as float64, start (nx * ny + 1,)
CSR offsets, items the point or segment indices of each cell, in increasing index order within a
cell. Points go in the one cell that holds them; a segment in every cell its bounding box meets.
Cells outside the grid clamp to its border, so every point is found.
"""

from __future__ import annotations

import numba as nb
import numpy as np
from scipy.spatial import cKDTree

CROWD = 64  # robots per environment from which the crowd paths run (grids, k-d trees, the sparse assignment): below it
# every module keeps its dense form, the reference the golden digests pin


def nearest_in_each(points: np.ndarray, others: np.ndarray, trees: list | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Per environment b, the distance to and index of each points[b, i]'s nearest others[b, j]. Below CROWD others
    from the dense (B, n, m) distances, all environments at once: a k-d tree's build and query per environment cost
    ~0.1 ms each, a tenth of a 15-robot GNN rollout when done every step; from CROWD from ``trees`` (one cKDTree of
    others[b] per environment; built here when None). Shapes: points (B, n, 2), others (B, m, 2), m >= 1 ->
    (B, n) float64, (B, n) int64."""
    if others.shape[1] < CROWD:
        d = np.linalg.norm(points[:, :, None] - others[:, None], axis=-1)
        i = d.argmin(axis=2)
        return np.take_along_axis(d, i[..., None], axis=2)[..., 0], i
    q = [tree.query(p) for tree, p in zip(trees or [cKDTree(o) for o in others], points)]
    return np.stack([a for a, _ in q]), np.stack([b for _, b in q]).astype(np.int64)


@nb.njit(cache=True, inline="always")
def cell_of(meta, x, y):
    """(column, row) of the cell holding (x, y), clamped to the grid."""
    cx = int(min(max((x - meta[0]) / meta[2], 0.0), meta[3] - 1))
    cy = int(min(max((y - meta[1]) / meta[2], 0.0), meta[4] - 1))
    return cx, cy


@nb.njit(cache=True)
def _meta(lox, loy, hix, hiy, cell, max_cells):
    """Grid geometry covering the box, cells of at least ``cell``, at most about ``max_cells`` of them."""
    w, h = max(hix - lox, 1e-9), max(hiy - loy, 1e-9)
    c = max(cell, np.sqrt(w * h / max_cells))
    nx = int(w / c) + 1
    ny = int(h / c) + 1
    meta = np.empty(5)
    meta[0], meta[1], meta[2], meta[3], meta[4] = lox, loy, c, nx, ny
    return meta


@nb.njit(cache=True)
def point_grid(p, active, cell):
    """Grid of the points p (n, 2) whose ``active`` is set, cells of at least ``cell``."""
    n = p.shape[0]
    lox, loy, hix, hiy = np.inf, np.inf, -np.inf, -np.inf
    for i in range(n):
        if active[i]:
            lox, loy = min(lox, p[i, 0]), min(loy, p[i, 1])
            hix, hiy = max(hix, p[i, 0]), max(hiy, p[i, 1])
    if lox == np.inf:
        lox, loy, hix, hiy = 0.0, 0.0, 1.0, 1.0
    meta = _meta(lox, loy, hix, hiy, cell, 4 * n + 16)
    nc = int(meta[3]) * int(meta[4])
    start = np.zeros(nc + 1, np.int64)
    cells = np.empty(n, np.int64)
    for i in range(n):
        if active[i]:
            cx, cy = cell_of(meta, p[i, 0], p[i, 1])
            cells[i] = cy * int(meta[3]) + cx
            start[cells[i] + 1] += 1
    for c in range(nc):
        start[c + 1] += start[c]
    fill = start[:-1].copy()
    items = np.empty(start[nc], np.int64)
    for i in range(n):
        if active[i]:
            items[fill[cells[i]]] = i
            fill[cells[i]] += 1
    return meta, start, items


@nb.njit(cache=True)
def counting_groups(key, n):
    """A stable counting sort of the positions of ``key`` (values in [0, n)): one array, the n + 1 group starts, then
    the positions group by group (each in increasing order)."""
    out = np.zeros(n + 1 + key.shape[0], np.int64)
    for v in key:
        out[v + 1] += 1
    for v in range(n):
        out[v + 1] += out[v]
    fill = out[:n].copy()
    for t in range(key.shape[0]):
        out[n + 1 + fill[key[t]]] = t
        fill[key[t]] += 1
    return out


@nb.njit(cache=True)
def segment_grid(segs, cell):
    """Grid of segments (m, 4) rows ax, ay, bx, by: each in every cell its bounding box meets."""
    m = segs.shape[0]
    lox, loy, hix, hiy = np.inf, np.inf, -np.inf, -np.inf
    for k in range(m):
        lox, hix = min(lox, segs[k, 0], segs[k, 2]), max(hix, segs[k, 0], segs[k, 2])
        loy, hiy = min(loy, segs[k, 1], segs[k, 3]), max(hiy, segs[k, 1], segs[k, 3])
    if m == 0:
        lox, loy, hix, hiy = 0.0, 0.0, 1.0, 1.0
    meta = _meta(lox, loy, hix, hiy, cell, 4 * m + 16)
    nx = int(meta[3])
    nc = nx * int(meta[4])
    start = np.zeros(nc + 1, np.int64)
    items = np.empty(0, np.int64)
    for rep in range(2):
        fill = start[:-1].copy()
        for k in range(m):
            x0, y0 = cell_of(meta, min(segs[k, 0], segs[k, 2]), min(segs[k, 1], segs[k, 3]))
            x1, y1 = cell_of(meta, max(segs[k, 0], segs[k, 2]), max(segs[k, 1], segs[k, 3]))
            for cy in range(y0, y1 + 1):
                for cx in range(x0, x1 + 1):
                    c = cy * nx + cx
                    if rep == 0:
                        start[c + 1] += 1
                    else:
                        items[fill[c]] = k
                        fill[c] += 1
        if rep == 0:
            for c in range(nc):
                start[c + 1] += start[c]
            items = np.empty(start[nc], np.int64)
    return meta, start, items


@nb.njit(cache=True, inline="always")
def cell_range(meta, x, y, r):
    """Cells (x0, x1, y0, y1), inclusive, that the box of half-size r around (x, y) meets."""
    x0, y0 = cell_of(meta, x - r, y - r)
    x1, y1 = cell_of(meta, x + r, y + r)
    return x0, x1, y0, y1


@nb.njit(cache=True, inline="always")
def insert_nearest(ids, dists, t, j, d):
    """Put point j at squared distance d into ids / dists, kept sorted by (distance, index), from slot t
    downward (t: the slot it may take, the count so far, or the last slot when the list is full)."""
    while t > 0 and (dists[t - 1] > d or (dists[t - 1] == d and ids[t - 1] > j)):
        dists[t] = dists[t - 1]
        ids[t] = ids[t - 1]
        t -= 1
    dists[t] = d
    ids[t] = j


@nb.njit(cache=True, inline="always")
def keep_nearest(ids, dists, m, k, j, d):
    """Offer point j at squared distance d to a list of at most k, nearest first (ties: lower index
    first) holding m; the new count."""
    if m < k or d < dists[m - 1] or (d == dists[m - 1] and j < ids[m - 1]):
        m = min(m + 1, k)  # when full, the farthest drops out
        insert_nearest(ids, dists, m - 1, j, d)
    return m


@nb.njit(cache=True, inline="always")
def offer_cell(p, start, items, c, x, y, skip, below, ids, dists, m, k):
    """Offer the points of grid cell c nearer (x, y) than sqrt(``below``) (``skip``, -1: none, left out) to a list of
    at most k nearest (``keep_nearest``, squared distances); the new count."""
    for q in range(start[c], start[c + 1]):
        j = items[q]
        if j == skip:
            continue
        dx, dy = p[j, 0] - x, p[j, 1] - y
        d = dx * dx + dy * dy
        if d < below:
            m = keep_nearest(ids, dists, m, k, j, d)
    return m


@nb.njit(cache=True, inline="always")
def ring_cells(meta, cx, cy, ring, out):
    """The cells of the grid on the square ring ``ring`` around cell (cx, cy) (ring 0: that cell) into out, as
    flat indices, row by row; their count. out holds at least 4 (nx + ny) + 8."""
    nx, ny = int(meta[3]), int(meta[4])
    m = 0
    for gy in range(max(cy - ring, 0), min(cy + ring, ny - 1) + 1):
        step = 1 if gy == cy - ring or gy == cy + ring else 2 * ring
        gx = cx - ring
        while gx <= cx + ring:
            if 0 <= gx < nx:
                out[m] = gy * nx + gx
                m += 1
            gx += step
    return m


@nb.njit(cache=True, inline="always")
def block_reach(meta, x, y, cx, cy, ring):
    """How near to (x, y), in cell (cx, cy), a point outside the rings 0..ring around that cell can lie: every
    unsearched point lies outside that block of cells; a side of the block at the grid's border has nothing
    beyond it (the grid's points lie inside it). inf: the block covers the grid."""
    c, nx, ny = meta[2], int(meta[3]), int(meta[4])
    reach = np.inf
    if cx - ring > 0:
        reach = min(reach, x - (meta[0] + (cx - ring) * c))
    if cx + ring < nx - 1:
        reach = min(reach, meta[0] + (cx + ring + 1) * c - x)
    if cy - ring > 0:
        reach = min(reach, y - (meta[1] + (cy - ring) * c))
    if cy + ring < ny - 1:
        reach = min(reach, meta[1] + (cy + ring + 1) * c - y)
    return reach


@nb.njit(cache=True)
def knn_points(meta, start, items, p, x, y, k, skip, ids, dists):
    """The up to ``k`` points of the grid nearest (x, y), nearest first (ties: lower index first), into
    ids / dists (squared distances); ``skip`` (-1: none) is left out. Returns their count. Rings of
    cells are searched outward until the k-th is nearer than any unsearched cell."""
    cx, cy = cell_of(meta, x, y)
    cells = np.empty(4 * int(meta[3] + meta[4]) + 8, np.int64)
    m = 0
    ring = 0
    while True:
        for r in range(ring_cells(meta, cx, cy, ring, cells)):
            m = offer_cell(p, start, items, cells[r], x, y, skip, np.inf, ids, dists, m, k)
        reach = block_reach(meta, x, y, cx, cy, ring)
        if reach == np.inf or (m == k and reach > 0 and reach * reach > dists[m - 1]):
            return m
        ring += 1
