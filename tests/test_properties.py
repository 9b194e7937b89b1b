"""Properties of the geometry on random scenes (hypothesis), the way an independent map generator
draws them (issue 30): a handful of star-shaped, rotated-box and round obstacles at random places,
sizes and turns, possibly overlapping, imported as a polygon file is (clipped, merged, validated).

Every robot footprint the configs plan with: the disk (configs/default.yaml, clearance 12) and the
car (configs/car.yaml, recipes/finetune-car.yaml: a disk of radius 14, clearance 16). Settings are
derandomized (the same examples on every run and machine: same input, same result) and keep no
example database (derandomized runs would not replay it; hypothesis's own .hypothesis/ cache
ignores itself in git).
The whole file takes about 50 s on two cores, the 200-map test (slow) some 30 s of it.
"""

from pathlib import Path

import numpy as np
import pytest
import shapely
from hypothesis import HealthCheck, example, given, reject, settings
from hypothesis import strategies as st
from shapely.geometry import Point, Polygon, box

from stages.artefacts import MapData
from stages.config import load_config
from stages.errors import GnnnavError
from stages.geometry.points import pack_points
from stages.geometry.polygons import (configuration_space, free_space, obstacle_union, repair, repaired_overlay,
                                      rings_of_space)
from stages.geometry.visibility import (FAN_BINS, EdgeGrid, Visibility, nearest_visible_per_column, nearest_visible_per_row,
                                        sight_fans, visibility_matrix)
from stages.scenes import routers
from stages.scenes.checks import check_map
from stages.scenes.imports import _polygons
from stages.sim.modulators.orca import OrcaModulator, compute_velocities

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = {name: load_config(ROOT / path) for name, path in (("default", "configs/default.yaml"), ("car", "configs/car.yaml"),
                                                          ("finetune-car", "recipes/finetune-car.yaml"))}
CAR = CONFIGS["car"]

# Scenes on which the configuration space raised GEOS's TopologyException (issue 30), each reduced
# to two obstacles; the floats are exact (rounded to 7 decimals the first no longer fails). Both
# are rotated boxes whose outlines, grown by the clearance, pass closer than routers.min_width: the
# opening's mitred re-growth came back as overlapping parts, and clipping it to the free space
# raised (stages/geometry/polygons.py, robust overlays). "car": the reported map at clearance 16
# (found non-noded intersection); "default": one of six uniform scenes in 1500 that failed at the
# disk's clearance 12 (side location conflict).
REGRESSIONS = {
    "car": [
        [[646.0010632719857, 66.11973826243769], [622.9235273923244, 81.81125547489933],
         [595.1404525934837, 40.95064927371135], [618.2179884731449, 25.259132061249716]],
        [[580.124423021831, 90.42385194463822], [564.2338049911878, 140.49653913389028],
         [551.2063650460374, 136.36226786334493], [567.0969830766807, 86.28958067409286]],
    ],
    "default": [
        [[133.0464448263524, 511.9942298292172], [121.42423574540115, 418.4855363935645],
         [168.53193335404697, 412.63051381957604], [180.15414243499822, 506.13920725522877]],
        [[170.58973268825488, 545.3613271902852], [165.23873885357662, 561.3219373631484],
         [151.41383640778216, 556.6869662090849], [156.76483024246042, 540.7263560362217]],
    ],
}


def properties(n: int):
    return settings(max_examples=n, deadline=None, derandomize=True, database=None,
                    suppress_health_check=[HealthCheck.too_slow])


def coordinate(lo: float, hi: float):
    """A number in [lo, hi], with a fraction of the range under 1e-6 taken as 0. Hypothesis's raw
    floats love 1e-300, and a centre that close to the border leaves an edge 1e-300 long whose
    squared length underflows to 0 (ORCA's edge directions turn NaN); no generator writes those.
    (Its integers would favour small values: most scenes in one corner.)"""
    return st.floats(0, 1).map(lambda u: lo + (hi - lo) * (u if u > 1e-6 else 0.0))


@st.composite
def obstacle(draw, size: float) -> list:
    """One obstacle's vertices: a star (sorted angles, jagged radii), a rotated box or a disk (polygon)."""
    kind = draw(st.sampled_from(["star", "box", "round"]))
    cx, cy = draw(coordinate(0, size)), draw(coordinate(0, size))
    r = draw(coordinate(0.02, 0.15)) * size
    turn = draw(coordinate(0, 2 * np.pi))
    if kind == "star":
        k = draw(st.integers(5, 12))
        ang = np.sort(draw(st.lists(coordinate(0, 2 * np.pi), min_size=k, max_size=k, unique_by=lambda a: a % (2 * np.pi)))) + turn
        rad = r * np.array(draw(st.lists(coordinate(0.35, 1.0), min_size=k, max_size=k)))
        pts = np.stack([cx + rad * np.cos(ang), cy + rad * np.sin(ang)], axis=1)
    elif kind == "box":
        hl, hw = r * draw(coordinate(0.1, 1.0)), r * draw(coordinate(0.1, 1.0))
        c, s = np.cos(turn), np.sin(turn)
        local = np.array([[hl, hw], [-hl, hw], [-hl, -hw], [hl, -hw]])
        pts = np.stack([cx + c * local[:, 0] - s * local[:, 1], cy + s * local[:, 0] + c * local[:, 1]], axis=1)
    else:
        pts = np.asarray(Point(cx, cy).buffer(r, quad_segs=draw(st.integers(2, 16))).exterior.coords)[:-1]
    return pts.tolist()


def valid_ring(pts) -> bool:
    p = Polygon(pts)
    return p.is_valid and p.area > 1e-6


@st.composite
def scene(draw, sizes=(700.0,), least: int = 4, most: int = 14) -> MapData:
    """A scene as an independent generator would write it, imported as a polygon file is.

    The count is drawn first, then that many obstacles: a plain list strategy favours short lists
    (most of its scenes had one or two obstacles, nearly empty rooms). About half the obstacles
    stand beside an earlier one, 20 to 40 units off: twice a clearance (24 disk, 32 car) plus up to
    ``routers.min_width``, where grown outlines pass closer than the opening keeps. That is where
    GEOS failed (issue 30: 6 of 1500 and 1 of 1500 uniform scenes at clearance 12 and 16, each
    reduced to two such obstacles), and uniform placement alone seldom gets there."""
    size = draw(st.sampled_from(sizes))
    n = draw(st.integers(least, most))
    obstacles: list[np.ndarray] = []
    for _ in range(n):
        pts = np.asarray(draw(obstacle(size).filter(valid_ring)))
        if obstacles and draw(st.booleans()):
            other = obstacles[draw(st.integers(0, len(obstacles) - 1))]
            pts = _beside(pts, other, draw(coordinate(20.0, 40.0)))
        obstacles.append(pts)
    return _import(size, [o.tolist() for o in obstacles])


def _beside(pts: np.ndarray, other: np.ndarray, gap: float) -> np.ndarray:
    """``pts`` moved along the line of centres until it is ``gap`` from ``other``: first clear of it,
    then stepped in by the distance still too much (each step undershoots, so it never overlaps)."""
    a, b = Polygon(pts), Polygon(other)
    ca, cb = np.asarray(a.centroid.coords[0]), np.asarray(b.centroid.coords[0])
    u = ca - cb
    u = u / np.linalg.norm(u) if np.linalg.norm(u) > 1e-9 else np.array([1.0, 0.0])
    reach = np.linalg.norm(pts - ca, axis=1).max() + np.linalg.norm(other - cb, axis=1).max()
    pts = pts - ca + cb + u * (reach + gap)
    for _ in range(6):
        d = Polygon(pts).distance(b)
        pts = pts - u * (d - gap)
    return pts


def _import(size: float, obstacles) -> MapData:
    try:
        return _polygons(Path("hypothesis.json"), {"width": size, "height": size, "obstacles": obstacles})[0]
    except GnnnavError:  # obstacles that cover the whole workspace: no map to test
        reject()


def regression(name: str) -> MapData:
    return _polygons(Path(f"issue30-{name}.json"), {"width": 700.0, "height": 700.0, "obstacles": REGRESSIONS[name]})[0]


def _room_clear_of(m: MapData, dist: float) -> bool:
    """Some lattice point lies ``dist`` from every obstacle and from the workspace border."""
    g = np.arange(dist, m.width - dist + 1e-9, 10.0)
    if len(g) == 0:
        return False
    x, y = np.meshgrid(g, g)
    d = shapely.distance(obstacle_union(m.obstacles), shapely.points(x.ravel(), y.ravel()))
    return bool(np.any(d >= dist)) if m.obstacles else True


def _space_or_none(m: MapData, name: str):
    """The configuration space of m for ``CONFIGS[name]``'s robot, or None where the robot fits nowhere."""
    try:
        return configuration_space(m.width, m.height, m.obstacles, CONFIGS[name], m.map_id)[0]
    except GnnnavError:
        return None


def _edges_of(space) -> np.ndarray:
    """The blocking edges of a space (K, 4), sorted by their smaller x, as ``plan_map`` lays them out."""
    rings = rings_of_space(space, oriented=False, closed=True)
    edges = np.concatenate([np.concatenate([r[:-1], r[1:]], axis=1) for r in rings])
    return np.ascontiguousarray(edges[np.argsort(np.minimum(edges[:, 0], edges[:, 2]), kind="stable")])


# --- the configuration space -------------------------------------------------------------------


@pytest.mark.parametrize("name", sorted(REGRESSIONS))
def test_issue_30_scenes_build_at_their_clearance(name):
    """The reduced failures: the space is valid, only the opening's slivers short of the free space,
    and routers build on it and pass the independent check."""
    config, m = CONFIGS[name], regression(name)
    space, pieces = configuration_space(m.width, m.height, m.obstacles, config, m.map_id)
    free = free_space(m.width, m.height, m.obstacles, config.robot.clearance)
    assert space.is_valid and pieces == 1
    assert space.difference(free).area < 1e-6  # an opening never adds area
    assert space.area > 0.99 * free.area
    assert check_map(m, routers.build(m, config), config, 500).problems == []


def test_repair_unites_overlapping_parts_and_the_last_resort_snaps_to_a_grid():
    """The two repairs the robust path relies on: an invalid MultiPolygon of overlapping parts (what the
    mitred re-growth returned) becomes their union, not their symmetric difference; and an overlay that
    GEOS cannot node even on repaired input is computed on ``overlay_grid`` (here one that always
    raises without ``grid_size``, as no valid input reliably makes GEOS do)."""
    overlapping = shapely.MultiPolygon([box(0, 0, 2, 2), box(1, 1, 3, 3)])
    assert not overlapping.is_valid
    fixed = repair(overlapping)
    assert fixed.is_valid and fixed.area == pytest.approx(7.0)
    valid = box(0, 0, 1, 1)
    assert repair(valid) is valid  # valid geometry is passed through untouched, bits and all

    grids = []

    def stubborn(a, b, grid_size=None):
        if grid_size is None:
            raise shapely.errors.GEOSException("TopologyException: found non-noded intersection")
        grids.append(grid_size)
        return shapely.intersection(a, b, grid_size=grid_size)

    out = repaired_overlay(stubborn, overlapping, box(0.5, 0.5, 700.0, 2.5))
    assert grids == [1e-7] and out.is_valid  # 1e-9 of a 700-unit map, rounded to a power of ten
    assert out.area == pytest.approx(fixed.intersection(box(0.5, 0.5, 700.0, 2.5)).area, abs=1e-5)


@properties(200)
@given(m=scene(sizes=(350.0, 700.0), most=20), name=st.sampled_from(sorted(CONFIGS)))
@example(m=regression("car"), name="car")
@example(m=regression("default"), name="default")
def test_configuration_space_is_valid_safe_and_never_throws(m, name):
    """C is one valid polygon, never permissive (the clearance from every obstacle and the border),
    a subset of the free space, and missing only where no point stands well clear of everything."""
    config = CONFIGS[name]
    c = config.robot.clearance
    try:
        space, pieces = configuration_space(m.width, m.height, m.obstacles, config, m.map_id)
    except GnnnavError:
        # only "no free space": then no point may stand well clear of everything
        assert not _room_clear_of(m, 2 * c + 6 * config.routers.min_width)
        return
    assert isinstance(space, Polygon) and space.is_valid and space.area > 0 and pieces >= 1
    # never permissive: inside the workspace shrunk by the clearance, the clearance from every obstacle
    assert box(c, c, m.width - c, m.height - c).buffer(1e-7).covers(space)
    if m.obstacles:
        assert shapely.distance(space, obstacle_union(m.obstacles)) >= c - 1e-6
    # and the opening only takes away from the free space
    assert space.difference(free_space(m.width, m.height, m.obstacles, c)).area < 1e-6


# --- routers ---------------------------------------------------------------------------------


@properties(40)
@given(m=scene(sizes=(350.0, 700.0), most=14), name=st.sampled_from(sorted(CONFIGS)))
def test_routers_cover_the_free_space(m, name):
    """The independent check (stages/scenes/checks.py) on a few hundred sampled points per map."""
    config = CONFIGS[name]
    try:
        g = routers.build(m, config)
    except GnnnavError as e:
        assert "no free space" in str(e)
        return
    report = check_map(m, g, config, samples=300)
    assert report.problems == [], report.problems


@pytest.mark.slow
def test_car_routers_build_on_200_random_irregular_maps():
    """Issue 30's acceptance: car routers (configs/car.yaml) on 200 distinct maps of the strategy at
    the reported 700 x 700, each checked: 100 sampled free points see a router, routers and edges
    lie in the free space, one graph. (A 350 x 350 map would save only a fifth: hypothesis's
    drawing costs about as much as the build, some 0.03 s for either.)"""
    built: dict[bytes, int] = {}

    # 230 draws: an obstacle placed beside another forgets its drawn centre, so a few draws repeat a map
    @properties(230)
    @given(m=scene(sizes=(700.0,), least=6, most=20))
    @example(m=regression("car"))
    def build(m):
        g = routers.build(m, CAR)
        report = check_map(m, g, CAR, samples=100)
        assert report.problems == [], report.problems
        built[b"".join(o.tobytes() for o in m.obstacles)] = len(g.router_positions)

    build()
    assert len(built) >= 200


# --- visibility ------------------------------------------------------------------------------


@properties(50)
@given(m=scene(sizes=(350.0, 700.0), most=14), name=st.sampled_from(sorted(CONFIGS)), seed=st.integers(0, 2**32 - 1))
def test_visibility_is_symmetric(m, name, seed):
    """a sees b iff b sees a, for shapely's ``Visibility`` and the compiled edge kernel, on points
    inside the space and on its boundary vertices (where grazing segments would tell first)."""
    space = _space_or_none(m, name)
    if space is None:
        return
    rng = np.random.default_rng(seed)
    inner = pack_points(space, 25, 1.0, rng)
    corners = np.concatenate(rings_of_space(space, oriented=False))
    pts = np.concatenate([inner, corners[rng.choice(len(corners), min(25, len(corners)), replace=False)]])
    vis = Visibility(space).pairwise(pts, pts)
    assert np.array_equal(vis, vis.T)
    edges = _edges_of(space)
    kernel = visibility_matrix(inner, inner, edges)
    assert np.array_equal(kernel, kernel.T)


@properties(50)
@given(m=scene(sizes=(350.0, 700.0), most=14), name=st.sampled_from(sorted(CONFIGS)), seed=st.integers(0, 2**32 - 1),
       bins=st.sampled_from([4, 64, FAN_BINS]))
def test_sight_fans_decide_as_the_exact_test(m, name, seed, bins):
    """A point's sight fan (``sight_fans``) only decides segments the exact test decides the same way: every
    centre's k nearest visible points of ``nearest_visible_per_column`` and every point's first k visible of its
    nearest centres of ``nearest_visible_per_row`` (fan first, exact test between its bounds; the row kernel also
    without fans) are those of the dense ``visibility_matrix``, for centres and points inside the space, on its
    boundary vertices
    and a hair off them (where grazing segments and collinear edges would tell first), some centres on one point."""
    space = _space_or_none(m, name)
    if space is None:
        return
    rng = np.random.default_rng(seed)
    corners = np.concatenate(rings_of_space(space, oriented=False))
    on = corners[rng.choice(len(corners), min(30, len(corners)), replace=False)]
    pts = np.concatenate([pack_points(space, 60, 1.0, rng), on, on + rng.normal(0, 1e-6, on.shape)])
    centres = np.concatenate([pack_points(space, 20, 1.0, rng), on[:10], pts[:5]])
    edges = _edges_of(space)
    g = EdgeGrid.build(edges, 50.0)
    reach = float(rng.uniform(50.0, m.width))
    near, far = sight_fans(centres, edges, g.meta, g.start, g.items, reach + 1.0, bins)
    assert (near < far).all()
    seen = visibility_matrix(pts, centres, edges) & (np.linalg.norm(pts[:, None] - centres[None], axis=-1) <= reach)
    for k in (3, len(pts)):
        rows, cols = nearest_visible_per_column(pts, pts, centres, reach, k, near, far, edges, g.meta, g.start, g.items)
        d = np.linalg.norm(pts[:, None] - centres[None], axis=-1)
        want = np.zeros_like(seen)
        for j in range(len(centres)):
            i = np.flatnonzero(seen[:, j])
            want[i[np.lexsort((i, d[i, j]))[:k]], j] = True
        assert np.array_equal(np.stack([rows, cols]), np.stack(np.nonzero(want)))
        for window in (2 * k, len(centres)):
            want = np.zeros_like(seen)
            for i in range(len(pts)):
                j = np.flatnonzero(d[i] <= reach)
                j = j[np.lexsort((j, d[i, j]))[:window]]  # the window, nearest first
                j = j[seen[i, j]]
                want[i, j[:k]] = True
            for fan in ((near, far), (np.zeros((len(centres), 1)), np.full((len(centres), 1), np.inf))):
                rows, cols = nearest_visible_per_row(pts, pts, centres, reach, k, window, *fan, edges, g.meta, g.start,
                                                     g.items)
                assert np.array_equal(np.stack([rows, cols]), np.stack(np.nonzero(want)))


# --- ORCA --------------------------------------------------------------------------------------


@properties(50)
@given(m=scene(sizes=(350.0,), most=10), name=st.sampled_from(["default", "car"]), seed=st.integers(0, 2**32 - 1),
       slant=st.floats(-1.2, 1.2))
def test_orca_never_pushes_a_robot_into_a_wall(m, name, seed, slant):
    """A robot whose preferred velocity points at the nearest obstacle (or wall), at full speed and
    ``slant`` radians off, keeps its centre its radius away from every obstacle, step after step.
    The modulator is built as the simulator builds it (obstacles plus the workspace wall)."""
    config = CONFIGS[name]
    r = config.robot.radius
    start_space = free_space(m.width, m.height, m.obstacles, r + config.orca.buffer)
    if start_space.is_empty:
        return
    start = pack_points(start_space, 1, 1.0, np.random.default_rng(seed))
    if len(start) == 0:
        return
    orca = OrcaModulator.for_maps(config, [m])
    solid = obstacle_union(m.obstacles)
    wall = box(0, 0, m.width, m.height).exterior
    blocked = shapely.union(solid.boundary, wall) if m.obstacles else wall
    c, s = np.cos(slant), np.sin(slant)
    pos, vel = start[None].copy(), np.zeros((1, 1, 2))
    for _ in range(80):
        p = shapely.Point(pos[0, 0])
        near = np.asarray(shapely.shortest_line(p, blocked).coords[1]) - pos[0, 0]
        d = near / max(np.linalg.norm(near), 1e-12) * config.sim.speed
        pref = np.array([[[c * d[0] - s * d[1], s * d[0] + c * d[1]]]])
        vel = compute_velocities(pos, vel, pref, orca.obstacles, orca.params)
        pos = pos + vel * config.sim.dt
        q = shapely.Point(pos[0, 0])
        assert not solid.contains(q)
        assert shapely.distance(blocked, q) >= r - 1e-6
