"""Visibility between points in a free space.

Two implementations with one meaning (a segment is visible when it stays in the
free space): the compiled kernels test a segment against the blocking edges of a
space (``edges`` (K, 4) rows ax, ay, bx, by), for the per-step work of the
policies; ``Visibility`` asks shapely, for the one-off work of the router builder
and the metrics.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba as nb
import numpy as np
import shapely
from shapely.errors import GEOSException
from shapely.geometry import Polygon, box

from stages.geometry.polygons import repair, repaired_overlay
from stages.geometry.spatial import block_reach, cell_of, cell_range, counting_groups, keep_nearest, point_grid, ring_cells


@nb.njit(cache=True, inline="always")
def _orient(ax, ay, bx, by, cx, cy):
    return (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)


@nb.njit(cache=True)
def segment_free(px, py, qx, qy, edges):
    """True if segment p-q touches no blocking edge.

    Shapes: edges (K, 4), sorted by their smaller x (``plan_map`` sorts them), so
    the scan stops at the first edge that starts right of the segment.
    """
    lox, hix = min(px, qx), max(px, qx)
    loy, hiy = min(py, qy), max(py, qy)
    for k in range(edges.shape[0]):
        ax, ay, bx, by = edges[k, 0], edges[k, 1], edges[k, 2], edges[k, 3]
        if min(ax, bx) > hix:
            break
        if max(ax, bx) < lox or max(ay, by) < loy or min(ay, by) > hiy:
            continue
        d1 = _orient(ax, ay, bx, by, px, py)
        d2 = _orient(ax, ay, bx, by, qx, qy)
        if (d1 > 0 and d2 > 0) or (d1 < 0 and d2 < 0):
            continue
        d3 = _orient(px, py, qx, qy, ax, ay)
        d4 = _orient(px, py, qx, qy, bx, by)
        if (d3 > 0 and d4 > 0) or (d3 < 0 and d4 < 0):
            continue
        return False
    return True


@nb.njit(cache=True, inline="always")
def _crosses(px, py, qx, qy, ax, ay, bx, by):
    d1 = _orient(ax, ay, bx, by, px, py)
    d2 = _orient(ax, ay, bx, by, qx, qy)
    if (d1 > 0 and d2 > 0) or (d1 < 0 and d2 < 0):
        return False
    d3 = _orient(px, py, qx, qy, ax, ay)
    d4 = _orient(px, py, qx, qy, bx, by)
    if (d3 > 0 and d4 > 0) or (d3 < 0 and d4 < 0):
        return False
    return True


@nb.njit(cache=True)
def segment_free_grid(px, py, qx, qy, edges, meta, start, items):
    """``segment_free`` through an ``EdgeGrid``: walk the cells the segment crosses
    (Amanatides-Woo) and test only their edges. Same answers, far fewer tests."""
    x0, y0, cell, nx, ny = meta[0], meta[1], meta[2], int(meta[3]), int(meta[4])
    ix = min(max(int((px - x0) / cell), 0), nx - 1)
    iy = min(max(int((py - y0) / cell), 0), ny - 1)
    jx = min(max(int((qx - x0) / cell), 0), nx - 1)
    jy = min(max(int((qy - y0) / cell), 0), ny - 1)
    dx, dy = qx - px, qy - py
    sx = 1 if dx > 0 else -1
    sy = 1 if dy > 0 else -1
    inf = np.inf
    tdx = cell / abs(dx) if dx != 0 else inf
    tdy = cell / abs(dy) if dy != 0 else inf
    tx = ((x0 + (ix + (1 if dx > 0 else 0)) * cell) - px) / dx if dx != 0 else inf
    ty = ((y0 + (iy + (1 if dy > 0 else 0)) * cell) - py) / dy if dy != 0 else inf
    lox, hix, loy, hiy = min(px, qx), max(px, qx), min(py, qy), max(py, qy)
    for _ in range(nx + ny + 2):
        c = iy * nx + ix
        for t in range(start[c], start[c + 1]):
            k = items[t]
            ax, ay, bx, by = edges[k, 0], edges[k, 1], edges[k, 2], edges[k, 3]
            if max(ax, bx) < lox or min(ax, bx) > hix or max(ay, by) < loy or min(ay, by) > hiy:
                continue
            if _crosses(px, py, qx, qy, ax, ay, bx, by):
                return False
        if ix == jx and iy == jy:
            break
        if tx < ty:
            tx += tdx
            ix += sx
        else:
            ty += tdy
            iy += sy
        if ix < 0 or iy < 0 or ix >= nx or iy >= ny:
            break
    return True


@nb.njit(cache=True)
def visibility_matrix(p, q, edges):
    """vis[i, j]: segment p[i]-q[j] is free. Shapes: p (n, 2), q (m, 2) -> (n, m)."""
    out = np.empty((p.shape[0], q.shape[0]), np.bool_)
    for i in range(p.shape[0]):
        for j in range(q.shape[0]):
            out[i, j] = segment_free(p[i, 0], p[i, 1], q[j, 0], q[j, 1], edges)
    return out


@nb.njit(cache=True)
def visibility_pairs(p, q, rows, cols, edges):
    """vis[k]: segment p[rows[k]]-q[cols[k]] is free: only the candidate pairs, no (n, m) array.
    Shapes: p (n, 2), q (m, 2), rows and cols (K,) -> (K,)."""
    out = np.empty(rows.shape[0], np.bool_)
    for k in range(rows.shape[0]):
        i, j = rows[k], cols[k]
        out[k] = segment_free(p[i, 0], p[i, 1], q[j, 0], q[j, 1], edges)
    return out


@nb.njit(cache=True)
def visibility_pairs_grid(p, q, rows, cols, edges, meta, start, items):
    """``visibility_pairs`` through an ``EdgeGrid`` (``segment_free_grid``): the same answers; a long segment
    in a large map tests the edges of the cells it crosses, not every edge in its x-range."""
    out = np.empty(rows.shape[0], np.bool_)
    for k in range(rows.shape[0]):
        i, j = rows[k], cols[k]
        out[k] = segment_free_grid(p[i, 0], p[i, 1], q[j, 0], q[j, 1], edges, meta, start, items)
    return out


FAN_BINS = 256  # angular bins of a sight fan: at 1000 robots on a 2400 x 2400 grid scene 97.5 % of a router's
# robot pairs are decided by its fan (2.5 % still walk the edge grid), at 0.4 s to build the fans of 3 509 routers
_FAN_WIDEN = 1e-6  # radians a bin is widened by on both sides: far above the rounding of its angles


@nb.njit(cache=True, inline="always")
def _pseudo_angle(x, y):
    """A pseudo-angle of the direction (x, y) in [0, 4], increasing with its angle from -pi to pi (a diamond angle):
    a fan's bins are equal steps of it, so a query costs one division instead of an arctan2."""
    s = abs(x) + abs(y)
    if s == 0:
        return 0.0
    r = y / s
    if x >= 0:
        return 2 + r
    return -r if y < 0 else 4 - r


@nb.njit(cache=True)
def _bin_angles(bins):
    """The angles in [-pi, pi] where a fan's bins start, and pi: bin b holds the directions of pseudo-angle in
    [4 b / bins, 4 (b + 1) / bins). Shapes: -> (bins + 1,)."""
    out = np.empty(bins + 1)
    for t in range(bins + 1):
        p = 4.0 * t / bins
        if p <= 1:
            out[t] = np.arctan2(-p, -(1 - p))
        elif p <= 3:
            out[t] = np.arctan2(p - 2, 1 - abs(p - 2))
        else:
            out[t] = np.arctan2(4 - p, -(1 - (4 - p)))
    return out


@nb.njit(cache=True, inline="always")
def _fan_bin(theta, bins):
    """The bin of the direction at angle ``theta`` (any real), counted on from bin 0 at -pi (so a range of angles
    past pi keeps increasing bins)."""
    turns = np.floor((theta + np.pi) / (2 * np.pi))
    t = theta - 2 * np.pi * turns
    return min(int(_pseudo_angle(np.cos(t), np.sin(t)) * (bins / 4)), bins - 1) + int(turns) * bins


@nb.njit(cache=True)
def sight_fans(c, edges, meta, start, items, reach, bins):
    """The sight fans of the points c: per point and angular bin b (``_bin_angles``, seen from c[j]), ``near`` a
    distance below which every segment from c[j] in that bin is free (no edge within ``reach`` comes nearer in the
    bin's wedge), and ``far`` one beyond which every such segment crosses an edge that spans the whole wedge (inf:
    none does). Both keep margins (relative 1e-7 and 1e-5 / 1e-3 units) far
    above the compiled test's rounding, so a segment the fan decides gets ``segment_free``'s answer; between the two
    only the exact test can tell. Edges come from the ``EdgeGrid`` (meta, start, items).
    Shapes: c (m, 2), edges (K, 4) -> near, far (m, bins) float64."""
    m, angles = c.shape[0], _bin_angles(bins)
    near = np.full((m, bins), reach)
    far = np.full((m, bins), np.inf)
    seen = np.full(edges.shape[0], -1, np.int64)
    nx = int(meta[3])
    for j in range(m):
        cx, cy = c[j, 0], c[j, 1]
        gx0, gx1, gy0, gy1 = cell_range(meta, cx, cy, reach)
        for gy in range(gy0, gy1 + 1):
            for gx in range(gx0, gx1 + 1):
                g = gy * nx + gx
                for t in range(start[g], start[g + 1]):
                    k = items[t]
                    if seen[k] == j:
                        continue
                    seen[k] = j
                    _fan_edge(near[j], far[j], edges[k, 0] - cx, edges[k, 1] - cy, edges[k, 2] - cx, edges[k, 3] - cy,
                              reach, angles)
    return near, far


@nb.njit(cache=True, inline="always")
def _fan_edge(near, far, ax, ay, bx, by, reach, angles):
    """Enter the edge a-b (relative to the fan's centre) into one fan's ``near`` and ``far`` (``sight_fans``)."""
    bins = near.shape[0]
    ex, ey = bx - ax, by - ay
    ll = ex * ex + ey * ey
    t = 0.0 if ll == 0 else min(max(-(ax * ex + ay * ey) / ll, 0.0), 1.0)
    dx, dy = ax + t * ex, ay + t * ey
    dseg = np.sqrt(dx * dx + dy * dy)
    if dseg > reach:
        return
    if dseg < 1e-3:  # (nearly) through the centre: no segment from it is sure to be free
        near[:] = 0.0
        return
    ta, tb = np.arctan2(ay, ax), np.arctan2(by, bx)
    span = tb - ta
    if span > np.pi:
        span -= 2 * np.pi
    elif span < -np.pi:
        span += 2 * np.pi
    lo, d_lo, d_hi = (ta, np.sqrt(ax * ax + ay * ay), np.sqrt(bx * bx + by * by)) if span >= 0 else \
        (tb, np.sqrt(bx * bx + by * by), np.sqrt(ax * ax + ay * ay))
    hi = lo + abs(span)
    el = np.sqrt(ll)
    h, normal = dseg, ta  # a point (an edge of length 0) blocks its own direction only
    if el > 0:
        nx_, ny_ = -ey / el, ex / el  # the edge line's unit normal, toward it, and its distance
        h = ax * nx_ + ay * ny_
        if h < 0:
            nx_, ny_, h = -nx_, -ny_, -h
        normal = np.arctan2(ny_, nx_)
    for tt in range(_fan_bin(lo - _FAN_WIDEN, bins), _fan_bin(hi + _FAN_WIDEN, bins) + 1):
        b = tt % bins
        turn = 2 * np.pi * ((tt - b) // bins)
        f0, f1 = angles[b] + turn - _FAN_WIDEN, angles[b + 1] + turn + _FAN_WIDEN
        s0, s1 = max(f0, lo), min(f1, hi)  # the edge's angles inside the (widened) bin
        h0, h1 = d_lo, d_hi
        if s0 > lo:
            cs = np.cos(s0 - normal)
            h0 = h / cs if cs > 1e-12 else np.inf
        if s1 < hi:
            cs = np.cos(s1 - normal)
            h1 = h / cs if cs > 1e-12 else np.inf
        least = h if (normal - s0) % (2 * np.pi) <= s1 - s0 else min(h0, h1)
        near[b] = min(near[b], least * (1 - 1e-7) - 1e-5)
        # the whole wedge crosses the edge, away from its ends, and not at a grazing angle
        if f0 >= lo + _FAN_WIDEN and f1 <= hi - _FAN_WIDEN and h >= 0.5 and el >= 0.1:
            c0, c1 = np.cos(f0 - normal), np.cos(f1 - normal)
            if c0 > 1e-9 and c1 > 1e-9:
                far[b] = min(far[b], max(h / c0, h / c1) * (1 + 1e-7) + 1e-3)


@nb.njit(cache=True)
def nearest_visible_per_column(p, seen, q, reach, k, near, far, edges, meta, start, items):
    """Of the points ``p`` within ``reach`` of q[j] whose segment seen[i]-q[j] is free, the k nearest to each q[j]
    (ties: the lower i), as row-major pairs. Candidates come from a grid of the points, ring by ring outward from
    q[j] until no unsearched point can be in range or among the k; each is tested through q[j]'s
    sight fan (``near``, ``far`` from ``sight_fans`` of q; the exact test where it cannot decide), then the free
    ones are ranked. Why: at 1000 robots each of 3 509 routers has ~240 robots in range, of which it keeps 32;
    sorting every candidate and walking the edge grid for each cost more than half the round.
    Shapes: p, seen (n, 2), q (m, 2), near and far (m, bins), k >= 1 -> rows, cols (K,) int64."""
    rows, cols = _nearest_visible(p, seen, q, reach, k, 0, near, far, edges, meta, start, items)
    order = counting_groups(rows, p.shape[0])[p.shape[0] + 1:]  # row-major: the pairs come column by column
    return rows[order], cols[order]


@nb.njit(cache=True)
def nearest_visible_per_row(p, seen, q, reach, k, window, near, far, edges, meta, start, items):
    """Of the ``window`` points of ``q`` nearest p[i] within ``reach`` (ties: the lower j), the first k, nearest
    first, whose segment seen[i]-q[j] is free, as row-major pairs (each row's columns ascending). The sight fans are
    still those of q (from one bin of zeros and infinities every pair gets the exact test); candidates come from a
    grid of q, ring by ring outward from p[i] until the window is settled. Why the window: it is what a robot's
    ``sense_k`` targets have been since the bound came in (a k-d tree's 4 k nearest); the k nearest visible
    anywhere in range (and a target's ``target_k`` routers so too) took the shipped crowd reading from 13 to 7
    successes in 16 episodes at 1000 robots (docs/scale.md).
    Shapes: p, seen (n, 2), q (m, 2), near and far (m, bins), k, window >= 1 -> rows, cols (K,) int64."""
    return _nearest_visible(p, seen, q, reach, k, window, near, far, edges, meta, start, items)


@nb.njit(cache=True)
def _nearest_visible(p, seen, q, reach, k, window, near, far, edges, meta, start, items):
    """The two kernels above, from a grid of the candidates searched ring by ring outward from each query. With
    ``window`` 0 (per column: queries q[j], candidates p) each ring's candidates that could still enter the list of
    k are tested and ranked, until no unsearched candidate can be in range or beat the k-th (the nearest fill the list
    first, so most farther ones fail on distance before any sight test). With a window (per row: queries p[i],
    candidates q) the ``window`` nearest in range are found first, then tested nearest first until k are free. Pairs
    (i, j) come query by query; per p[i], its j ascending."""
    bins = near.shape[1]
    per_unit = bins / 4  # bins per unit of pseudo-angle
    per_q = window == 0
    queries, cands = (q, p) if per_q else (p, q)
    nq, nc = queries.shape[0], cands.shape[0]
    rows, cols = np.empty(min(nc, k) * nq, np.int64), np.empty(min(nc, k) * nq, np.int64)
    if nc == 0:
        return rows[:0], cols[:0]
    g_meta, g_start, g_items = point_grid(cands, np.ones(nc, np.bool_), reach / 8)
    ids, dists = np.empty(k + 1, np.int64), np.empty(k + 1)
    w_ids, w_dists = np.empty(window + 1, np.int64), np.empty(window + 1)
    pending, pending_d = np.empty(nc, np.int64), np.empty(nc)  # a ring's candidates to test, and their distances
    cells = np.empty(4 * int(g_meta[3] + g_meta[4]) + 8, np.int64)
    count = 0
    for u in range(nq):
        ux, uy = queries[u, 0], queries[u, 1]
        cx, cy = cell_of(g_meta, ux, uy)
        kept, in_window, ring = 0, 0, 0
        while True:
            n_pending = 0
            for r in range(ring_cells(g_meta, cx, cy, ring, cells)):
                g = cells[r]
                for t in range(g_start[g], g_start[g + 1]):
                    v = g_items[t]
                    dx, dy = cands[v, 0] - ux, cands[v, 1] - uy
                    d = np.sqrt(dx * dx + dy * dy)
                    if d > reach:
                        continue
                    if not per_q:
                        in_window = keep_nearest(w_ids, w_dists, in_window, window, v, d)
                    elif kept < k or d < dists[k - 1] or (d == dists[k - 1] and v < ids[k - 1]):
                        pending[n_pending], pending_d[n_pending] = v, d
                        n_pending += 1
            unsearched = block_reach(g_meta, ux, uy, cx, cy, ring)  # no unsearched candidate nearer
            settled = not per_q and (unsearched > reach or (in_window == window and unsearched > w_dists[window - 1]))
            if settled:  # the window's candidates are tested, nearest first
                pending[:in_window] = w_ids[:in_window]
                n_pending = in_window
            for t in range(n_pending):
                v = pending[t]
                i, j = (v, u) if per_q else (u, v)
                # q[j]'s sight fan decides, or the exact test where it cannot (written out here: as a
                # function, inlined or not, it cost twice the loop)
                vx, vy = seen[i, 0] - q[j, 0], seen[i, 1] - q[j, 1]
                dv = np.sqrt(vx * vx + vy * vy)
                b = min(int(_pseudo_angle(vx, vy) * per_unit), bins - 1)
                if dv > far[j, b] or (dv >= near[j, b] and not segment_free_grid(
                        seen[i, 0], seen[i, 1], q[j, 0], q[j, 1], edges, meta, start, items)):
                    continue
                if not per_q:
                    ids[kept] = v
                    kept += 1
                    if kept == k:
                        break
                else:
                    kept = keep_nearest(ids, dists, kept, k, v, pending_d[t])
            if settled or (per_q and (unsearched > reach or (kept == k and unsearched > dists[k - 1]))):
                break
            ring += 1
        if not per_q:
            ids[:kept] = np.sort(ids[:kept])
        for t in range(kept):
            rows[count], cols[count] = (ids[t], u) if per_q else (u, ids[t])
            count += 1
    return rows[:count], cols[:count]


@nb.njit(cache=True)
def visibility_where(p, q, mask, edges):
    """visibility_matrix on the pairs ``mask`` selects (False elsewhere): range tests first, then segments."""
    out = np.zeros((p.shape[0], q.shape[0]), np.bool_)
    for i in range(p.shape[0]):
        for j in range(q.shape[0]):
            if mask[i, j]:
                out[i, j] = segment_free(p[i, 0], p[i, 1], q[j, 0], q[j, 1], edges)
    return out


@nb.njit(cache=True)
def _maybe_free(p, q, edges, meta, start, items):
    """maybe[i, j]: segment p[i]-q[j] touches none of ``edges`` through their ``EdgeGrid``; ``Visibility.pairwise``
    decides these pairs with GEOS. Shapes: p (n, 2), q (m, 2) -> (n, m)."""
    out = np.empty((p.shape[0], q.shape[0]), np.bool_)
    for i in range(p.shape[0]):
        for j in range(q.shape[0]):
            out[i, j] = segment_free_grid(p[i, 0], p[i, 1], q[j, 0], q[j, 1], edges, meta, start, items)
    return out


@dataclass
class EdgeGrid:
    """Uniform grid over the blocking edges, so a segment test looks only at the
    edges of the cells the segment crosses.

    Shapes: meta (5,) = x0, y0, cell, nx, ny; start (nx * ny + 1,) CSR offsets
    into items, the edge indices of each cell (row-major, x fastest).
    """

    meta: np.ndarray
    start: np.ndarray
    items: np.ndarray

    @staticmethod
    def build(edges: np.ndarray, cell: float) -> "EdgeGrid":
        x0 = min(edges[:, 0].min(), edges[:, 2].min()) - 1.0
        y0 = min(edges[:, 1].min(), edges[:, 3].min()) - 1.0
        x1 = max(edges[:, 0].max(), edges[:, 2].max()) + 1.0
        y1 = max(edges[:, 1].max(), edges[:, 3].max()) + 1.0
        nx, ny = max(1, int(np.ceil((x1 - x0) / cell))), max(1, int(np.ceil((y1 - y0) / cell)))
        pad = 1e-6  # an edge touching a cell border is listed on both sides
        lo_x = np.floor((np.minimum(edges[:, 0], edges[:, 2]) - pad - x0) / cell).astype(int).clip(0, nx - 1)
        hi_x = np.floor((np.maximum(edges[:, 0], edges[:, 2]) + pad - x0) / cell).astype(int).clip(0, nx - 1)
        lo_y = np.floor((np.minimum(edges[:, 1], edges[:, 3]) - pad - y0) / cell).astype(int).clip(0, ny - 1)
        hi_y = np.floor((np.maximum(edges[:, 1], edges[:, 3]) + pad - y0) / cell).astype(int).clip(0, ny - 1)
        cells: list[list[int]] = [[] for _ in range(nx * ny)]
        for k in range(len(edges)):
            for iy in range(lo_y[k], hi_y[k] + 1):
                for ix in range(lo_x[k], hi_x[k] + 1):
                    cells[iy * nx + ix].append(k)
        start = np.cumsum([0] + [len(c) for c in cells]).astype(np.int64)
        items = np.array([k for c in cells for k in c], np.int64)
        return EdgeGrid(np.array([x0, y0, cell, nx, ny], np.float64), start, items)


class Visibility:
    """Fast segment-in-space tests for a polygonal free space.

    A segment lies in the closed free space iff it misses the open blocked set;
    the blocked set (workspace frame + holes) shrunk by ``eps`` stands in for the
    open set, and a prepared ``intersects`` on it is ~9x faster than ``covers``
    on the free space. Segments that graze the boundary within ``eps`` count as
    visible, which is the tolerant side (see NOTES: grazing robots).
    """

    # How deep (in units of eps) the edges of ``_deep_grid`` lie in the blocked set: far above the rounding of
    # the compiled test on coordinates of a few 10^4 map units (~1e-8), far below any corridor.
    DEEP = 1e4
    CHUNK = 1 << 16  # segments per GEOS call in ``pairwise``: a shapely line costs a few hundred bytes

    def __init__(self, space, eps: float = 1e-7):
        x0, y0, x1, y1 = space.bounds
        frame = box(x0 - 1, y0 - 1, x1 + 1, y1 + 1)
        self.space = space
        # The plain overlay and buffer; repaired only where GEOS raises or returns invalid geometry
        # (stages/geometry/polygons.py, robust overlays), so every space that worked keeps its bits.
        try:
            outside = frame.difference(space)
        except GEOSException:
            outside = repaired_overlay(shapely.difference, frame, space)
        self.blocked = repair(outside.buffer(-eps, join_style="mitre"))
        shapely.prepare(self.blocked)
        self._outside, self._eps, self._deep = outside, eps, None

    def _deep_grid(self) -> tuple[np.ndarray, EdgeGrid] | None:
        """Edges of the blocked set shrunk by ``DEEP * eps`` (its ring edges, (K, 4)) in an ``EdgeGrid``, or None
        when the shrinking leaves nothing. Every point of these edges lies that deep inside the blocked set, so
        a segment that touches one, even by the rounding of the compiled test, meets the blocked set:
        ``pairwise`` drops such pairs without asking GEOS, and asks it about the rest as before."""
        if self._deep is None:
            deep = self._outside.buffer(-self.DEEP * self._eps, join_style="mitre")
            rings = [r for g in getattr(deep, "geoms", [deep]) if isinstance(g, Polygon) and not g.is_empty
                     for r in (g.exterior, *g.interiors)]
            if not rings:
                self._deep = ()
            else:
                edges = np.concatenate([np.concatenate([c[:-1], c[1:]], axis=1)
                                        for c in (np.asarray(r.coords, np.float64) for r in rings)])
                # cells about as long as a mean edge, so a walk tests few edges per cell, but no more cells
                # than 4 per edge (many tiny edges, as of a finely segmentized curve, would ask for millions)
                x0, y0, x1, y1 = deep.bounds
                mean = float(np.hypot(edges[:, 2] - edges[:, 0], edges[:, 3] - edges[:, 1]).mean())
                cell = max(mean, float(np.sqrt((x1 - x0) * (y1 - y0) / (4 * len(edges)))))
                self._deep = (edges, EdgeGrid.build(edges, cell))
        return self._deep or None

    def segments(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """ok[k]: segment a[k]-b[k] is free. Shapes: a, b (K, 2) -> (K,) bool."""
        lines = shapely.linestrings(np.stack([a, b], axis=1))
        return ~shapely.intersects(self.blocked, lines)

    def pairwise(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """vis[i, j]: segment a[i]-b[j] is free. Shapes: a (A, 2), b (B, 2) -> (A, B) bool.

        The same answers as ``segments`` on every pair, but GEOS sees only the pairs the compiled test
        cannot rule out (``_deep_grid``), a few at a time: on a 256 x 256 MovingAI map most of the
        tens of millions of pairs cross a wall, and one shapely line each took seconds and gigabytes.
        """
        a, b = np.ascontiguousarray(a, np.float64).reshape(-1, 2), np.ascontiguousarray(b, np.float64).reshape(-1, 2)
        deep = self._deep_grid()
        if deep is None:
            maybe = np.ones((len(a), len(b)), bool)
        else:
            edges, grid = deep
            maybe = _maybe_free(a, b, edges, grid.meta, grid.start, grid.items)
        rows, cols = np.nonzero(maybe)
        for k in range(0, len(rows), self.CHUNK):
            r, c = rows[k:k + self.CHUNK], cols[k:k + self.CHUNK]
            maybe[r, c] = self.segments(a[r], b[c])
        return maybe

    def segment(self, a, b) -> bool:
        return not self.blocked.intersects(shapely.LineString([a, b]))




@nb.njit(cache=True)
def _outside(points, edges):
    """outside[i]: point i lies outside the closed rings ``edges`` by the even-odd rule (a ray to -x), in one
    compiled pass: an (n, K) array per call cost 11 ms a round for 1000 robots on a 2400 x 2400 map."""
    out = np.empty(points.shape[0], np.bool_)
    for i in range(points.shape[0]):
        px, py = points[i, 0], points[i, 1]
        inside = False
        for k in range(edges.shape[0]):
            ay, by = edges[k, 1], edges[k, 3]
            if (ay > py) != (by > py):
                ax, bx = edges[k, 0], edges[k, 2]
                if px < ax + (py - ay) * (bx - ax) / (by - ay):
                    inside = not inside
        out[i] = not inside
    return out


def into_space(points: np.ndarray, edges: np.ndarray, depth: float, margin: float = 0.05) -> np.ndarray:
    """``points`` outside the space bounded by the closed rings ``edges``, by at most ``depth``, moved
    just inside it: to the nearest boundary point plus ``margin`` toward the free side. Points
    inside, and points deeper out (no robot stands there), stay.

    Why: visibility spaces are grown with mitre joins, ORCA's obstacles have round corners, so
    a robot pressed into a convex corner stands a few units inside the mitred boundary, where
    every segment from it crosses the boundary and it would see nothing.
    Shapes: points (n, 2); edges (K, 4) rows ax, ay, bx, by -> (n, 2).
    """
    a, b = edges[:, :2], edges[:, 2:]
    outside = _outside(np.ascontiguousarray(points, np.float64), np.ascontiguousarray(edges, np.float64))
    if not outside.any():
        return points
    q = points[outside]
    d = b - a
    t = np.clip(((q[:, None] - a) * d).sum(-1) / np.maximum((d * d).sum(-1), 1e-300), 0.0, 1.0)
    near = a + t[..., None] * d  # (m, K, 2) nearest point of each edge
    k = np.linalg.norm(near - q[:, None], axis=-1).argmin(axis=1)
    p = near[np.arange(len(q)), k]
    v = p - q
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    out = points.copy()
    out[outside] = np.where((n > 0) & (n <= depth), p + v / np.maximum(n, 1e-300) * margin, q)
    return out
