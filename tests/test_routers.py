import h5py
import numpy as np
import pytest
from shapely.geometry import box

from stages.scenes import maps as M
from stages.scenes import routers as R
from stages.artefacts import RouterGraph, read_routers, write_maps
from stages.scenes.checks import check_map
from stages.config import Config
from stages.errors import GnnnavError
from stages.geometry.polygons import configuration_space
from stages.geometry.visibility import Visibility
from tests.conftest import FIXTURES, box_ring, room


def build_ok(m, cfg) -> RouterGraph:
    g = R.build(m, cfg)
    result = check_map(m, g, cfg, 3000)
    assert result.ok, result.problems
    return g


def test_empty_room_needs_one_router(cfg):
    g = build_ok(room([]), cfg)
    assert len(g.router_positions) == 1 and len(g.router_edges) == 0


def test_cover_range_gives_an_open_room_routers_within_reach(cfg):
    """``routers.cover_range``: a 1920 x 1920 open room has one router (Algorithm 1), 1357 from its corners;
    with 350 every triangle centroid and corner sees one within 350, so every sampled point of the free space
    within 2 x 350 = d_l (the farthest is 450 here), and the graph passes the checks."""
    from shapely import points

    from stages.geometry.polygons import configuration_space

    m = room([], 1920.0, 1920.0)
    plain = build_ok(m, cfg)
    cfg.routers.cover_range = 350.0
    g = build_ok(m, cfg)
    assert len(plain.router_positions) == 1 and len(g.router_positions) > 8
    space = configuration_space(m.width, m.height, m.obstacles, cfg)[0]
    sight = Visibility(space)
    rng = np.random.default_rng(0)
    p = rng.uniform(0, 1920, (4000, 2))
    p = p[space.contains(points(p))]
    d = np.linalg.norm(p[:, None] - g.router_positions[None], axis=-1)
    seen = np.stack([sight.segments(p, np.repeat(r[None], len(p), axis=0)) for r in g.router_positions], axis=1)
    assert (np.where(seen, d, np.inf).min(axis=1) <= 2 * 350.0).all()
    assert R.out_of_reach(plain, 700.0) > 0.5 and R.out_of_reach(g, 700.0) == 0.0  # routers build warns on the first
    assert np.array_equal(R.build(m, cfg).router_positions, g.router_positions)  # deterministic


def test_ring_corridor(cfg):
    """Square room around a central block: a loop; a few routers see all of it."""
    g = build_ok(room([box_ring(60, 60, 240, 240)]), cfg)
    assert 2 <= len(g.router_positions) <= 4
    assert g.clearance == cfg.robot.clearance


def test_skeleton_edges_are_triangle_edges(cfg):
    g = R.build(room([box_ring(60, 60, 140, 240), box_ring(180, 30, 240, 200)]), cfg)
    tri_edges = set()
    for t in g.triangles:
        for a, b in ((0, 1), (1, 2), (2, 0)):
            tri_edges.add(frozenset((tuple(t[a]), tuple(t[b]))))
    skel = [frozenset((tuple(g.skeleton_vertices[a]), tuple(g.skeleton_vertices[b]))) for a, b in g.skeleton_edges]
    assert all(e in tri_edges for e in skel)


def test_greedy_removal_hand_case():
    vis = np.array([[1, 1, 0], [0, 1, 1], [1, 1, 1]], bool)
    assert R.greedy_routers(vis).tolist() == [2]
    vis = np.array([[1, 0, 0], [0, 1, 0], [0, 1, 1]], bool)
    assert R.greedy_routers(vis).tolist() == [0, 2]


def test_router_edges_on_four_node_graph():
    """Square 0-1-2-3-0 with routers 0, 1, 3: 1 reaches 3 through non-router 2."""
    space = box(-10, -10, 110, 110)
    sv = np.array([[0, 0], [100, 0], [100, 100], [0, 100]], float)
    se = np.array([[0, 1], [1, 2], [2, 3], [3, 0]])
    edges, paths = R.router_edges(Visibility(space), sv, se, np.array([0, 1, 3]))
    assert sorted(map(tuple, edges.tolist())) == [(0, 1), (0, 2), (1, 2)]
    # the 1 -> 3 edge is pulled taut: convex space, so a straight segment
    k = [tuple(e) for e in edges.tolist()].index((1, 2))
    assert np.allclose(paths[k], [[100, 0], [0, 100]])


def test_router_edges_tie_takes_one_of_the_shortest_paths():
    """Square 0-1-2-3-0 around a hole, routers 0 and 2: both ways round are 200 long; one edge, by either."""
    space = box(-10, -10, 110, 110).difference(box(10, 10, 90, 90))
    sv = np.array([[0, 0], [100, 0], [100, 100], [0, 100]], float)
    se = np.array([[0, 1], [1, 2], [2, 3], [3, 0]])
    edges, paths = R.router_edges(Visibility(space), sv, se, np.array([0, 2]))
    assert edges.tolist() == [[0, 1]]
    assert any(np.array_equal(paths[0], [[0, 0], c, [100, 100]]) for c in ([100, 0], [0, 100]))


def test_hull_visibility_detects_hole_inside_fan():
    space = box(0, 0, 100, 100).difference(box(48, 48, 52, 52))
    verts = np.array([[80, 30], [80, 70], [95, 90]], float)
    sight = Visibility(space)
    x = np.array([[10, 50]], float)
    assert sight.pairwise(x, verts).all()  # every vertex seen...
    assert not R.triangle_visibility(sight, x, verts, np.array([[0, 1, 2]]))[0, 0]  # ...but not the hull
    assert R.triangle_visibility(sight, np.array([[90, 60]], float), verts, np.array([[0, 1, 2]]))[0, 0]



def test_pairwise_is_shapely_on_every_pair(cfg):
    """The compiled pre-test only drops pairs GEOS would call blocked: the same matrix as one line per pair,
    on a map with holes, for skeleton, triangle and random points (some outside the space)."""
    m = M.generate(cfg, "irregular", 1, 7)[0]
    space, _ = configuration_space(m.width, m.height, m.obstacles, cfg, m.map_id)
    sight = Visibility(space)
    sv, se = R.medial_axis(space, sight, cfg.routers)
    verts, _, _ = R.triangulate(space, sv, se)
    rng = np.random.default_rng(0)
    a = np.concatenate([sv, rng.uniform(0, m.width, (40, 2))])
    aa, bb = np.broadcast_arrays(a[:, None], verts[None])
    want = sight.segments(aa.reshape(-1, 2), bb.reshape(-1, 2)).reshape(len(a), len(verts))
    assert 0.01 < want.mean() < 0.9  # both answers are common, so either kind of mistake would show
    assert np.array_equal(sight.pairwise(a, verts), want)



def test_corners_seen_is_the_three_column_gather():
    rng = np.random.default_rng(2)
    seg = rng.random((50, 30)) < 0.7
    tris = rng.integers(0, 30, (80, 3))
    want = seg[:, tris[:, 0]] & seg[:, tris[:, 1]] & seg[:, tris[:, 2]]
    assert 0 < want.sum() < want.size
    assert np.array_equal(R._corners_seen(seg, tris), want)

def _holes_in_fans_numpy(q, cand, verts, tris, s_idx, t_idx):
    """The (K, H) numpy form ``_hole_in_fan`` replaced."""
    def side(p0, p1):
        d = p1 - p0
        return d[:, None, 0] * (q[None, :, 1] - p0[:, None, 1]) - d[:, None, 1] * (q[None, :, 0] - p0[:, None, 0])

    x, tri = cand[s_idx], verts[tris[t_idx]]
    bad = np.zeros(len(s_idx), bool)
    for a, b in ((0, 1), (1, 2), (2, 0)):
        s1, s2, s3 = side(x, tri[:, a]), side(tri[:, a], tri[:, b]), side(tri[:, b], x)
        bad |= (((s1 > 0) & (s2 > 0) & (s3 > 0)) | ((s1 < 0) & (s2 < 0) & (s3 < 0))).any(axis=1)
    return bad


def test_hole_in_fan_matches_the_numpy_form():
    """On a small integer lattice, so that points on fan edges and collinear fans are common."""
    rng = np.random.default_rng(3)
    q = rng.integers(0, 8, (30, 2)).astype(float)
    cand = rng.integers(0, 8, (20, 2)).astype(float)
    verts = rng.integers(0, 8, (25, 2)).astype(float)
    tris = rng.integers(0, 25, (40, 3))
    s_idx, t_idx = (g.ravel() for g in np.meshgrid(np.arange(20), np.arange(40), indexing="ij"))
    want = _holes_in_fans_numpy(q, cand, verts, tris, s_idx, t_idx)
    assert 0 < want.sum() < len(want)
    assert np.array_equal(R._hole_in_fan(q, cand, verts, tris, s_idx, t_idx), want)


def test_greedy_routers_matches_the_row_scan():
    """The index-run form keeps what the scan over dense rows kept."""
    rng = np.random.default_rng(1)
    vis = rng.random((300, 500)) < 0.02
    vis[rng.integers(0, 300, 500), np.arange(500)] = True  # every triangle seen
    count = vis.sum(axis=0)
    keep = np.ones(len(vis), bool)
    for s in np.argsort(vis.sum(axis=1), kind="stable"):
        if np.all(count[vis[s]] >= 2):
            keep[s] = False
            count[vis[s]] -= 1
    assert 0 < keep.sum() < len(vis)
    assert R.greedy_routers(vis).tolist() == np.flatnonzero(keep).tolist()

def test_build_is_deterministic(cfg):
    m = M.generate(cfg, "irregular", 1, 4)[0]
    a, b = R.build(m, cfg), R.build(m, cfg)
    for f in ("router_positions", "router_edges", "skeleton_vertices", "skeleton_edges", "triangles"):
        assert np.array_equal(getattr(a, f), getattr(b, f))


def test_disconnected_free_space_keeps_largest_or_fails(cfg):
    # A wall with no gap splits the room: left 100 wide, right 180 wide.
    m = room([box_ring(100, 0, 120, 300)])
    g = build_ok(m, cfg)
    assert g.stats["free_pieces"] == 2 and g.router_positions[:, 0].min() > 120
    cfg.routers.components = "error"
    with pytest.raises(GnnnavError, match="2 separate pieces"):
        R.build(m, cfg)


def test_map_without_free_space(cfg):
    with pytest.raises(GnnnavError, match="map 000000: no free space"):
        R.build(room([box_ring(0, 0, 300, 300)]), cfg)
    with pytest.raises(GnnnavError, match="no free space"):
        R.build(room([], w=20, h=20), cfg)  # narrower than a robot


@pytest.mark.parametrize("kind", ["grid", "irregular"])
def test_invariants_on_generated_maps(cfg, kind):
    for m in M.generate(cfg, kind, 3, 21):
        g = build_ok(m, cfg)
        assert 5 <= len(g.router_positions) <= 60


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["grid", "irregular"])
def test_invariants_on_100_maps(cfg, kind):
    counts = []
    for m in M.generate(cfg, kind, 100, 1000):
        counts.append(len(build_ok(m, cfg).router_positions))
    assert min(counts) >= 3


def test_invariants_on_imported_movingai_maps(cfg):
    from stages.scenes.imports import import_any

    files = sorted(FIXTURES.glob("*.map"))
    assert files
    for f in files:
        for m in import_any(f, cell_size=cfg.imports.cell_size):
            build_ok(m, cfg)


def test_cli_build_check_and_foreign_file(invoke, tmp_path):
    p = tmp_path / "foreign.h5"
    with h5py.File(p, "w") as f:  # another tool's file: the layout only
        f.attrs.update({"schema": "gnnnav/maps", "schema_version": 1})
        for i, rings in enumerate([[box_ring(60, 60, 240, 240)], [box_ring(50, 0, 70, 200), box_ring(150, 100, 170, 300)]]):
            g = f.create_group(f"maps/{i:06d}")
            g.attrs.update({"width": 300.0, "height": 300.0, "kind": "imported", "seed": 0})
            g["obstacle_vertices"] = np.concatenate(rings)
            g["obstacle_offsets"] = np.cumsum([0] + [len(r) for r in rings])
    out = tmp_path / "r.h5"
    r = invoke("routers", "build", "--maps", p, "--out", out)
    assert r.exit_code == 0, r.output
    assert "routers per map" in r.output and set(read_routers(out)) == {"000000", "000001"}
    r = invoke("routers", "check", "--maps", p, "--routers", out, "--out", tmp_path / "c.json")
    assert r.exit_code == 0 and "2/2 maps pass" in r.output
    assert (tmp_path / "c.json").exists()


def test_cli_check_reports_a_broken_graph(invoke, tmp_path, cfg):
    m = room([box_ring(60, 60, 240, 240)])
    write_maps(tmp_path / "m.h5", [m], "x")
    assert invoke("routers", "build", "--maps", tmp_path / "m.h5", "--out", tmp_path / "r.h5").exit_code == 0
    with h5py.File(tmp_path / "r.h5", "a") as f:  # drop all routers but one, and their edges
        g = f["maps/000000"]
        keep = g["router_positions"][:1]
        del g["router_positions"], g["router_edges"], g["edge_offsets"], g["edge_vertices"]
        g["router_positions"] = keep
        g["router_edges"] = np.zeros((0, 2), np.int64)
    r = invoke("routers", "check", "--maps", tmp_path / "m.h5", "--routers", tmp_path / "r.h5")
    assert r.exit_code == 1 and "see no router" in r.output


def test_cli_build_bad_inputs_leave_no_output(invoke, tmp_path):
    out = tmp_path / "r.h5"
    junk = tmp_path / "junk.h5"
    junk.write_bytes(b"\x89HDF\r\n" + b"0" * 500)
    r = invoke("routers", "build", "--maps", junk, "--out", out)
    assert r.exit_code == 2 and "not a readable HDF5" in r.output and len(r.output.strip().splitlines()) == 1
    r = invoke("routers", "build", "--maps", tmp_path / "none.h5", "--out", out)
    assert r.exit_code == 2 and "no such file" in r.output
    write_maps(tmp_path / "full.h5", [room([]), room([box_ring(0, 0, 300, 300)], mid="000001")], "x")
    r = invoke("routers", "build", "--maps", tmp_path / "full.h5", "--out", out)
    assert r.exit_code == 2 and "map 000001: no free space" in r.output
    r = invoke("routers", "build", "--maps", tmp_path / "full.h5", "--config", tmp_path / "missing.yaml", "--out", out)
    assert r.exit_code == 2 and "config file not found" in r.output
    assert not out.exists() and not list(tmp_path.glob(".r.h5*"))


def test_the_configuration_space_never_covers_an_obstacle():
    """A map where GEOS's mitred opening of the free space (routers.min_width) re-grew a hole shut,
    obstacle and all, at clearance 16: cars were then placed inside that obstacle."""
    import json

    from shapely.geometry import Polygon

    from stages.geometry.polygons import configuration_space

    fx = json.loads((FIXTURES / "irregular-hole.json").read_text())
    c = Config()
    c.robot.radius = 14.0
    space, _ = configuration_space(fx["width"], fx["height"], [np.asarray(o) for o in fx["obstacles"]], c)
    assert max(space.intersection(Polygon(o)).area for o in fx["obstacles"]) < 1e-6
