"""Polygon helpers shared by map generation, import and router building.

Shapes:
    ring: (n, 2) float64, counter-clockwise, first vertex not repeated.
"""

from __future__ import annotations

import numpy as np
import shapely
from shapely.errors import GEOSException
from shapely.geometry import MultiPolygon, Polygon, box
from shapely.ops import unary_union

from stages.errors import GnnnavError


def ring_area(ring: np.ndarray) -> float:
    """Signed shoelace area: positive for counter-clockwise rings."""
    x, y = ring[:, 0], ring[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def normalize_ring(ring: np.ndarray) -> np.ndarray:
    """Drop a repeated closing vertex and make the ring counter-clockwise."""
    ring = np.asarray(ring, dtype=np.float64).reshape(-1, 2)
    if len(ring) > 1 and np.array_equal(ring[0], ring[-1]):
        ring = ring[:-1]
    if len(ring) >= 3 and ring_area(ring) < 0:
        ring = ring[::-1]
    return np.ascontiguousarray(ring)


def drop_short_edges(ring: np.ndarray, tol: float) -> np.ndarray:
    """The ring without the vertices that end an edge shorter than ``tol``: ORCA divides by an obstacle edge's
    squared length, which is 0 below about 1e-154 (NaN velocities), and so short an edge means nothing.
    Shapes: ring (n, 2) -> (m, 2), m <= n, the order kept."""
    keep = np.ones(len(ring), bool)
    last = 0
    for k in range(1, len(ring)):
        if np.hypot(*(ring[k] - ring[last])) < tol:
            keep[k] = False
        else:
            last = k
    if keep.sum() > 1 and np.hypot(*(ring[last] - ring[0])) < tol:
        keep[last] = False  # the closing edge
    return np.ascontiguousarray(ring[keep])


def polygon_rings(geom) -> list[np.ndarray]:
    """Exterior rings (CCW, not closed) of every polygon part of ``geom``.

    Interior rings are dropped on purpose: a hole inside an obstacle is a free
    pocket enclosed by that obstacle, unreachable from the rest of the free
    space, so filling it changes nothing a robot could use.
    """
    if geom.is_empty:
        return []
    parts = geom.geoms if hasattr(geom, "geoms") else [geom]
    rings = []
    for part in parts:
        if isinstance(part, Polygon) and part.area > 0:
            rings.append(normalize_ring(np.asarray(part.exterior.coords)))
        elif hasattr(part, "geoms"):
            rings.extend(polygon_rings(part))
    return rings


def validate_ring(ring: np.ndarray, where: str) -> Polygon:
    """Return the ring as a shapely polygon or raise naming ``where``."""
    if ring.ndim != 2 or ring.shape[1] != 2:
        raise GnnnavError(f"{where}: expected an (n, 2) array of vertices, got shape {ring.shape}")
    if len(ring) < 3:
        raise GnnnavError(f"{where}: degenerate polygon with {len(ring)} vertices (need at least 3)")
    if not np.all(np.isfinite(ring)):
        raise GnnnavError(f"{where}: vertices must be finite numbers")
    poly = Polygon(ring)
    if not poly.is_valid:
        reason = shapely.is_valid_reason(poly)
        raise GnnnavError(f"{where}: invalid polygon ({reason}); rings must be simple")
    if poly.area <= 1e-9:
        raise GnnnavError(f"{where}: degenerate polygon with zero area")
    return poly


def obstacle_union(rings: list[np.ndarray]):
    if not rings:
        return Polygon()
    polys = [Polygon(r) for r in rings]
    try:
        return unary_union(polys)
    except GEOSException:
        # Only when GEOS cannot node the rings (see robust_overlay); valid unions stay as they were.
        polys = [repair(p) for p in polys]
        try:
            return unary_union(polys)
        except GEOSException:
            return shapely.union_all(polys, grid_size=overlay_grid(*polys))


# --- robust overlays ------------------------------------------------------------
#
# GEOS computes overlays (difference, intersection, union) in floating point. Two kinds of input
# defeat it: (1) invalid geometry, which a mitred buffer can return (on an irregular 700 x 700 map
# at clearance 16 the re-growth of the opening in ``configuration_space`` came back as a
# MultiPolygon of two overlapping parts), where results are undefined; (2) nearly coincident edges
# that floating-point noding cannot split consistently, where GEOS raises "TopologyException: found
# non-noded intersection". Every artefact built so far went through the plain overlay on valid
# input and is pinned bit for bit (tests/test_golden.py), so the repairs below run only when the
# plain path raises or returns invalid geometry, never otherwise.


def repair(geom):
    """``geom`` itself when valid; else its areal part made valid.

    ``method="structure"``: overlapping parts of a MultiPolygon unite (the default ``linework``
    would cut their overlap out, an even-odd rule); lines and points that collapsed out of the
    repair are dropped, since only area is free (or blocked) space.
    """
    if geom.is_valid:
        return geom
    fixed = shapely.make_valid(geom, method="structure", keep_collapsed=False)
    return areal(fixed)


def areal(geom):
    """The polygons of ``geom`` (any geometry) with positive area, as a Polygon or MultiPolygon."""
    parts = []
    for g in getattr(geom, "geoms", [geom]):
        if isinstance(g, Polygon):
            if g.area > 0:
                parts.append(g)
        elif hasattr(g, "geoms"):
            a = areal(g)
            parts.extend(getattr(a, "geoms", [a]) if not a.is_empty else [])
    if not parts:
        return Polygon()
    return parts[0] if len(parts) == 1 else MultiPolygon(parts)


def overlay_grid(*geoms) -> float:
    """Grid of the snap-rounded fallback: a power of ten about 1e-9 of the coordinates' magnitude
    (1e-7 on a 700-unit map). Snap rounding nodes exactly on that grid, and moves vertices far
    less than ``Visibility``'s 1e-7 tolerance relative to the map, let alone a robot's margin."""
    extent = max([1.0] + [float(np.max(np.abs(g.bounds))) for g in geoms if not g.is_empty])
    return 10.0 ** (np.floor(np.log10(extent)) - 9)


def robust_overlay(op, a, b):
    """``op(a, b)`` for a shapely overlay ``op`` (``shapely.difference``, ``intersection``, ``union``).

    The plain overlay first (on valid input: what every existing artefact was built with). If it
    raises or returns invalid geometry, or an input is invalid: repair the inputs and retry; if
    GEOS still cannot node them, snap-round the overlay on ``overlay_grid`` (``grid_size``), which
    GEOS's snap-rounding noder computes robustly. The result is valid and areal or empty.
    """
    if a.is_valid and b.is_valid:
        try:
            out = op(a, b)
            if out.is_valid:
                return out
        except GEOSException:
            pass
    return repaired_overlay(op, a, b)


def repaired_overlay(op, a, b):
    """The repair steps of ``robust_overlay`` alone, for a caller whose plain overlay already failed."""
    a, b = repair(a), repair(b)
    try:
        out = op(a, b)
    except GEOSException:
        out = op(a, b, grid_size=overlay_grid(a, b))
    return repair(areal(out))


def free_space(width: float, height: float, rings: list[np.ndarray], clearance: float = 0.0):
    """Workspace rectangle minus obstacles, both grown by ``clearance``.

    With ``clearance`` = robot radius + margin this is the configuration free
    space: a disk robot fits wherever its centre lies inside it. Mitre joins keep
    one vertex per convex corner (few vertices, fast covers tests); they are a
    slightly conservative inflation at sharp corners, never a permissive one.
    """
    room = box(0.0, 0.0, width, height)
    obstacles = obstacle_union(rings)
    if clearance > 0:
        room = room.buffer(-clearance, join_style="mitre")
        obstacles = obstacles.buffer(clearance, join_style="mitre", mitre_limit=2.0)
    # The plain difference, as every artefact so far was built. Repaired only where it cannot be right: the
    # grown obstacles are invalid (a mitred buffer's overlapping parts) or GEOS cannot node the rings.
    space = None
    if obstacles.is_valid:
        try:
            space = room.difference(obstacles)
        except GEOSException:
            pass
    if space is None:
        space = repaired_overlay(shapely.difference, room, obstacles)
    # Keep only areal parts: a difference can leave zero-width slivers.
    space = shapely.make_valid(space) if not space.is_valid else space
    parts = [g for g in getattr(space, "geoms", [space]) if isinstance(g, Polygon) and g.area > 1e-9]
    return MultiPolygon(parts) if len(parts) != 1 else parts[0]


def configuration_space(width: float, height: float, rings: list[np.ndarray], config, map_id: str = "?"):
    """The configuration free space C that routers, expert and checks all share.

    Obstacles grow by the robot clearance; then a morphological opening by
    ``routers.min_width / 2`` removes slivers too thin to matter (a channel that
    narrow has less spare room than the margin itself) and that would each
    demand a router of their own. With several pieces left, the largest is C
    (``routers.components: largest``) or it is an error.
    Returns (polygon, number of pieces before choosing).
    """
    space = free_space(width, height, rings, config.robot.clearance)
    half = config.routers.min_width / 2
    if half > 0:
        # an opening never adds area; GEOS's mitred re-growth can (a hole that erosion merged into another
        # came back filled, obstacle and all, on an irregular map at clearance 16): then clip to the original
        # (only then: clipping re-nodes every ring, and the other maps' spaces would move by rounding)
        opened = space.buffer(-half, join_style="mitre").buffer(half, join_style="mitre")
        space = _clip_opening(opened, space)
    parts = components(space)
    if not parts:
        raise GnnnavError(f"map {map_id}: no free space at clearance {config.robot.clearance:g} (robot radius + margin)")
    if len(parts) > 1 and config.routers.components == "error":
        raise GnnnavError(f"map {map_id}: configuration free space has {len(parts)} separate pieces (routers.components: error)")
    return shapely.normalize(parts[0]), len(parts)


def _clip_opening(opened, space):
    """``opened`` clipped to ``space`` where it spilled out of it, as above.

    The same re-growth can also come back invalid: two rotated boxes whose grown outlines pass 1.8
    apart (a neck the opening closes, with one box on the border) gave a MultiPolygon whose parts
    overlap, and overlaying that raised "TopologyException: found non-noded intersection" (issue 30).
    Then, and only then (valid openings keep their bits), ``robust_overlay`` repairs it and clips:
    an opening lies in the space it opens, so the intersection is always right.
    """
    if opened.is_valid:
        try:
            clipped = opened.intersection(space) if opened.difference(space).area > 1e-6 else opened
            if clipped.is_valid:
                return clipped
        except GEOSException:
            pass
    return robust_overlay(shapely.intersection, opened, space)


def components(space) -> list[Polygon]:
    """Connected pieces of a (multi)polygon, largest first."""
    parts = list(space.geoms) if isinstance(space, MultiPolygon) else ([space] if not space.is_empty else [])
    return sorted(parts, key=lambda p: -p.area)


def rings_of_space(space, oriented: bool = True, closed: bool = False) -> list[np.ndarray]:
    """Exterior then holes of each polygon of ``space`` (a Polygon or MultiPolygon), polygon by polygon.

    ``oriented``: exterior CCW, holes CW (shapely ``orient``); otherwise as stored
    (a ``shapely.normalize``d space has them the other way round). ``closed``:
    keep the repeated closing vertex. Shapes: rings (n, 2) float64.
    """
    out = []
    for part in getattr(space, "geoms", [space]):
        if oriented:
            part = shapely.geometry.polygon.orient(part, sign=1.0)
        for ring in (part.exterior, *part.interiors):
            r = np.asarray(ring.coords)
            out.append(np.ascontiguousarray(r if closed else r[:-1], dtype=np.float64))
    return out
