"""Map importers: MovingAI grids, ROS map_server images, polygon files."""

from __future__ import annotations

import json
from collections import deque
from pathlib import Path

import numpy as np
import pytest
import shapely
from PIL import Image
from scipy import ndimage
from shapely.geometry import Polygon, box

from stages.artefacts import read_maps, write_maps
from stages.errors import GnnnavError
from stages.geometry.polygons import components, free_space, ring_area
from stages.scenes.imports import grid_to_rings, import_any, import_movingai

FIXTURES = Path(__file__).parent / "fixtures"
CLEARANCE = 12.0  # robot radius 10 + margin 2


def write_map(path: Path, rows: list[str], header: str | None = None) -> Path:
    head = header if header is not None else f"type octile\nheight {len(rows)}\nwidth {len(rows[0])}\nmap\n"
    path.write_text(head + "\n".join(rows) + "\n")
    return path


def union(rings):
    return shapely.union_all([Polygon(r) for r in rings]) if rings else Polygon()


def assert_rings_ok(rings):
    for r in rings:
        assert r.dtype == np.float64 and r.ndim == 2 and r.shape[1] == 2
        assert not np.array_equal(r[0], r[-1]), "first vertex repeated"
        assert ring_area(r) > 0, "not counter-clockwise"
        assert Polygon(r).is_valid, shapely.is_valid_reason(Polygon(r))


def cells_polygon(blocked: np.ndarray, scale: float = 1.0):
    """Reference geometry: the plain union of one square per blocked cell."""
    h, _ = blocked.shape
    rc = np.argwhere(blocked)
    if not len(rc):
        return Polygon()
    return shapely.union_all(shapely.box(rc[:, 1] * scale, (h - 1 - rc[:, 0]) * scale, (rc[:, 1] + 1) * scale, (h - rc[:, 0]) * scale))


def read_grid(path: Path) -> np.ndarray:
    """Blocked mask of a .map file, parsed independently of the importer."""
    rows = path.read_text().splitlines()[4:]
    return np.array([[c in "@TOW" for c in row] for row in rows])


def four_connected(free: np.ndarray) -> bool:
    start = tuple(np.argwhere(free)[0])
    seen, todo = {start}, deque([start])
    while todo:
        r, c = todo.popleft()
        for n in ((r + 1, c), (r - 1, c), (r, c + 1), (r, c - 1)):
            if 0 <= n[0] < free.shape[0] and 0 <= n[1] < free.shape[1] and free[n] and n not in seen:
                seen.add(n)
                todo.append(n)
    return len(seen) == free.sum()


# --- MovingAI ----------------------------------------------------------------


def test_tiny_movingai_exact_geometry(tmp_path):
    path = write_map(tmp_path / "tiny.map", ["@....", ".TTT.", "..O..", "....W"])
    (m,) = import_movingai(path, scale=10.0)
    assert (m.map_id, m.kind, m.seed, m.width, m.height) == ("000000", "imported", 0, 50.0, 40.0)
    assert m.attrs == {"source": "tiny.map", "format": "movingai", "scale": 10.0}
    assert_rings_ok(m.obstacles)
    # @ top-left, the T wall with O under it, W bottom-right; @ and T meet only at a corner.
    expected = [box(0, 30, 10, 40), box(10, 20, 40, 30).union(box(20, 10, 30, 20)), box(40, 0, 50, 10)]
    assert len(m.obstacles) == 3
    for want in expected:
        assert any(Polygon(r).symmetric_difference(want).area < 1e-9 for r in m.obstacles)
    assert sum(ring_area(r) for r in m.obstacles) == pytest.approx(6 * 100.0)
    assert union(m.obstacles).bounds == (0.0, 0.0, 50.0, 40.0)
    wall = next(r for r in m.obstacles if len(r) == 8)  # T shape: one edge per straight side
    assert Polygon(wall).bounds == (10.0, 10.0, 40.0, 30.0)


def test_row_zero_is_the_top(tmp_path):
    path = write_map(tmp_path / "flip.map", ["..@", "...", "..."])
    (m,) = import_movingai(path, scale=2.5)
    (ring,) = m.obstacles
    assert Polygon(ring).bounds == (5.0, 5.0, 7.5, 7.5)
    assert len(ring) == 4


@pytest.mark.parametrize("char", list("@TOW"))
def test_all_blocking_characters(tmp_path, char):
    path = write_map(tmp_path / "c.map", ["...", f".{char}.", "..."])
    (m,) = import_movingai(path, scale=1.0)
    assert [Polygon(r).bounds for r in m.obstacles] == [(1.0, 1.0, 2.0, 2.0)]


def test_passable_characters(tmp_path):
    path = write_map(tmp_path / "p.map", [".GS", "SG."])
    (m,) = import_movingai(path, scale=1.0)
    assert m.obstacles == []


def test_corridor_keeps_width_at_default_scale(tmp_path):
    # The border wall encloses the whole corridor: it must not be filled in.
    path = write_map(tmp_path / "corridor.map", ["@@@@@@@", "@.....@", "@@@@@@@"])
    (m,) = import_any(path)
    assert m.attrs["scale"] == 30.0 and (m.width, m.height) == (210.0, 90.0)
    assert_rings_ok(m.obstacles)
    space = free_space(m.width, m.height, m.obstacles)
    assert space.area == pytest.approx(5 * 30 * 30)
    assert space.bounds == (30.0, 30.0, 180.0, 60.0)
    assert len(components(free_space(m.width, m.height, m.obstacles, CLEARANCE))) == 1


def test_bent_corridor_inside_border(tmp_path):
    rows = ["@@@@@@", "@....@", "@@@@.@", "@@@@.@", "@@@@@@"]
    (m,) = import_movingai(write_map(tmp_path / "bend.map", rows), scale=30.0)
    assert_rings_ok(m.obstacles)
    assert free_space(m.width, m.height, m.obstacles).area == pytest.approx(6 * 900)
    assert len(components(free_space(m.width, m.height, m.obstacles, CLEARANCE))) == 1


def test_enclosed_pocket_of_an_inner_obstacle_is_filled(tmp_path):
    rows = [".......", ".@@@@@.", ".@...@.", ".@@@@@.", "......."]
    (m,) = import_movingai(write_map(tmp_path / "pocket.map", rows), scale=1.0)
    assert len(m.obstacles) == 1 and len(m.obstacles[0]) == 4
    assert ring_area(m.obstacles[0]) == pytest.approx(15.0)


@pytest.mark.parametrize("name", ["rooms32.map", "maze24.map"])
def test_fixture_maps_are_one_region_robots_can_cross(name):
    path = FIXTURES / name
    blocked = read_grid(path)
    assert four_connected(~blocked)
    (m,) = import_any(path)  # default cell size 30
    assert_rings_ok(m.obstacles)
    h, w = blocked.shape
    assert (m.width, m.height) == (w * 30.0, h * 30.0)
    space = free_space(m.width, m.height, m.obstacles)
    assert space.geom_type == "Polygon"
    assert space.area == pytest.approx((~blocked).sum() * 900.0)
    # One-cell doors (30) stay open for an inflated clearance of 12 (24 < 30).
    assert len(components(free_space(m.width, m.height, m.obstacles, CLEARANCE))) == 1


def test_grid_to_rings_matches_cell_union_on_random_grids():
    rng = np.random.default_rng(5)
    for i in range(150):
        h, w = rng.integers(1, 20, 2)
        blocked = rng.random((h, w)) < rng.random()
        if i % 2:
            blocked[[0, -1]] = True
            blocked[:, [0, -1]] = True
        rings = grid_to_rings(blocked, 3.0)
        assert_rings_ok(rings)
        got = union(rings)
        ref = cells_polygon(blocked, 3.0)
        assert ref.difference(got).area < 1e-9  # every blocked cell covered
        # Only pockets sealed inside obstacles that miss the border are added.
        walls = ndimage.label(blocked, structure=np.ones((3, 3)))[0]
        rim = np.unique(np.r_[walls[0], walls[-1], walls[:, 0], walls[:, -1]])
        inner = blocked & ~np.isin(walls, rim[rim > 0])
        want = cells_polygon(blocked | ndimage.binary_fill_holes(inner), 3.0)
        assert got.symmetric_difference(want).area < 1e-9
        assert sum(ring_area(r) for r in rings) == pytest.approx(want.area)  # no overlaps


def test_large_random_grid():
    blocked = np.random.default_rng(0).random((512, 512)) < 0.45
    rings = grid_to_rings(blocked, 30.0)
    assert len(rings) > 1000
    which = np.repeat(np.arange(len(rings)), [len(r) for r in rings])
    polys = shapely.polygons(shapely.linearrings(np.concatenate(rings), indices=which))
    assert shapely.is_valid(polys).all() and shapely.is_ccw(shapely.get_exterior_ring(polys)).all()
    assert shapely.area(polys).sum() >= blocked.sum() * 900.0


def test_straight_wall_is_one_edge():
    blocked = np.zeros((6, 40), bool)
    blocked[2, 3:37] = True
    (ring,) = grid_to_rings(blocked, 1.0)
    assert len(ring) == 4


# --- ROS map_server ------------------------------------------------------------


def ros_map(tmp_path: Path, pixels: np.ndarray, negate: int = 0, free_thresh: float = 0.196, suffix=".pgm") -> Path:
    image = tmp_path / f"occ{suffix}"
    Image.fromarray(pixels.astype(np.uint8), "L").save(image)
    yaml_path = tmp_path / "occ.yaml"
    yaml_path.write_text(
        f"image: {image.name}\nresolution: 0.1\norigin: [2.0, -3.0, 0.5]\nnegate: {negate}\n"
        f"occupied_thresh: 0.65\nfree_thresh: {free_thresh}\n"
    )
    return yaml_path


def ros_pixels() -> np.ndarray:
    """8 x 10 image: free 254, one occupied block (0) top-left, an unknown patch (205)."""
    a = np.full((8, 10), 254)
    a[0:2, 0:3] = 0
    a[5:7, 6:9] = 205
    return a


@pytest.mark.parametrize("negate", [0, 1])
def test_ros_occupied_and_unknown_are_blocked(tmp_path, negate):
    a = ros_pixels()
    path = ros_map(tmp_path, 255 - a if negate else a, negate=negate)
    (m,) = import_any(path, scale=None, units_per_meter=50.0)
    assert m.attrs["scale"] == pytest.approx(5.0)  # 50 units/m * 0.1 m
    assert (m.width, m.height) == pytest.approx((50.0, 40.0))
    assert_rings_ok(m.obstacles)
    want = box(0, 30, 15, 40).union(box(30, 5, 45, 15))  # image row 0 on top
    assert union(m.obstacles).symmetric_difference(want).area < 1e-9
    assert (m.attrs["origin_x"], m.attrs["origin_y"], m.attrs["origin_yaw"], m.attrs["resolution"]) == (2.0, -3.0, 0.5, 0.1)
    assert m.attrs["format"] == "ros" and m.attrs["source"] == "occ.yaml"


def test_ros_thresholds_decide_unknown(tmp_path):
    path = ros_map(tmp_path, ros_pixels(), free_thresh=0.25, suffix=".png")  # 205 -> p 0.196: now free
    (m,) = import_any(path, scale=2.0, units_per_meter=50.0)
    assert m.attrs["scale"] == 2.0
    assert union(m.obstacles).symmetric_difference(box(0, 12, 6, 16)).area < 1e-9


def test_ros_fixtures_pgm_and_negated_png_agree():
    (a,) = import_any(FIXTURES / "ros_office.yaml")
    (b,) = import_any(FIXTURES / "ros_office_negated.yaml", units_per_meter=50.0)
    assert (a.width, a.height) == pytest.approx((24 * 25.0, 16 * 25.0))  # 50 units/m * 0.5 m
    assert_rings_ok(a.obstacles)
    assert union(a.obstacles).symmetric_difference(union(b.obstacles)).area < 1e-9
    # Border, wall with a door, a box and the unknown patch: 24*16 - free cells.
    free = free_space(a.width, a.height, a.obstacles)
    assert free.area == pytest.approx((22 * 14 - 14 + 2 - 9 - 15) * 25.0**2)
    assert len(components(free)) == 1  # the door joins both rooms


# --- polygon files -------------------------------------------------------------


def test_polygons_yaml_fixture():
    (m,) = import_any(FIXTURES / "polygons.yaml")
    assert (m.width, m.height, m.kind, m.attrs["format"]) == (300.0, 200.0, "imported", "polygons")
    assert_rings_ok(m.obstacles)
    polys = [Polygon(r) for r in m.obstacles]
    assert len(polys) == 4  # square, triangle, clipped box, merged L; the outside one dropped
    square = next(r for r in m.obstacles if Polygon(r).equals(box(50, 50, 100, 100)))
    assert len(square) == 4  # closed CW input: de-duplicated and turned CCW
    clipped = next(p for p in polys if p.bounds[2] == 300.0)
    assert clipped.area == pytest.approx(40 * 40)
    assert any(p.area == pytest.approx(70 * 20 + 20 * 40) for p in polys)
    assert max(p.bounds[3] for p in polys) <= 200.0


def test_polygons_json_list_of_maps_and_frame():
    maps = import_any(FIXTURES / "polygons.json")
    assert [m.map_id for m in maps] == ["000000", "000001"]
    assert [len(m.obstacles) for m in maps][0] == 2
    frame = maps[1]  # four border walls and a box: the walled room must stay free
    assert_rings_ok(frame.obstacles)
    assert free_space(frame.width, frame.height, frame.obstacles).area == pytest.approx(400 * 240 - 80 * 80)


def test_polygons_plain_list_form_and_cw_ring(tmp_path):
    path = tmp_path / "list.json"
    cw = [[10, 10], [10, 20], [20, 20], [20, 10]]
    path.write_text(json.dumps([{"width": 50, "height": 50, "obstacles": [cw]}, {"width": 30, "height": 40}]))
    maps = import_any(path)
    assert len(maps) == 2 and maps[1].obstacles == [] and maps[1].width == 30.0
    (ring,) = maps[0].obstacles
    assert ring_area(ring) == pytest.approx(100.0)


def test_an_imported_polygon_keeps_no_edge_too_short_for_orca(tmp_path):
    """Two vertices 1e-200 apart make a valid polygon whose edge ORCA cannot use (its squared length is 0):
    the importer merges them, and the obstacle is the same square."""
    from stages.scenes.imports import SHORT_EDGE

    path = tmp_path / "short.json"
    square = [[0, 0], [10, 0], [10, 10], [0, 10]]  # at the origin: 10 + 1e-200 would just be 10
    tiny = square[:1] + [[1e-200, 1e-200]] + square[1:]
    path.write_text(json.dumps({"width": 50, "height": 50, "obstacles": [tiny]}))
    (ring,) = import_any(path)[0].obstacles
    edges = np.linalg.norm(np.roll(ring, -1, axis=0) - ring, axis=1)
    assert edges.min() >= SHORT_EDGE and ring_area(ring) == pytest.approx(100.0)


def test_polygons_inner_ring_obstacle_fills_its_pocket(tmp_path):
    path = tmp_path / "ring.yaml"
    outer = [[10, 10], [90, 10], [90, 90], [10, 90]]
    # A thick ring built from two overlapping U shapes enclosing [30, 70]^2.
    u1 = [[10, 10], [90, 10], [90, 50], [70, 50], [70, 30], [30, 30], [30, 50], [10, 50]]
    u2 = [[10, 50], [30, 50], [30, 70], [70, 70], [70, 50], [90, 50], [90, 90], [10, 90]]
    path.write_text(json.dumps({"width": 100, "height": 100, "obstacles": [u1, u2]}))
    (m,) = import_any(path)
    assert union(m.obstacles).symmetric_difference(Polygon(outer)).area < 1e-9


def test_imported_maps_round_trip_through_the_maps_artefact(tmp_path):
    maps = import_any(FIXTURES / "rooms32.map") + import_any(FIXTURES / "ros_office.yaml")
    maps += import_any(FIXTURES / "polygons.json")
    for i, m in enumerate(maps):
        m.map_id = f"{i:06d}"
    write_maps(tmp_path / "maps.h5", maps, config_sha256="0" * 64)
    back = read_maps(tmp_path / "maps.h5")  # re-validates every ring
    assert [len(m.obstacles) for m in back] == [len(m.obstacles) for m in maps]
    assert back[1].attrs["format"] == "ros" and back[1].attrs["origin_x"] == -1.5


# --- bad input -----------------------------------------------------------------


def bad(fn, path, match=None, **kw):
    with pytest.raises(GnnnavError) as err:
        fn(path, **kw)
    msg = str(err.value)
    assert Path(path).name in msg and "\n" not in msg
    if match:
        assert match in msg, msg
    return msg


def test_garbled_header(tmp_path):
    p = write_map(tmp_path / "h.map", ["..."], header="type octile\nhieght 1\nwidth 3\nmap\n")
    assert "h.map:line 2: expected 'height" in bad(import_movingai, p, scale=1.0)
    p = write_map(tmp_path / "m.map", ["..."], header="type octile\nheight 1\nwidth 3\nmaps\n")
    bad(import_movingai, p, "line 4: expected 'map'", scale=1.0)
    p = write_map(tmp_path / "n.map", ["..."], header="type octile\nheight -1\nwidth 3\nmap\n")
    bad(import_movingai, p, "line 2", scale=1.0)
    (tmp_path / "e.map").write_text("")
    bad(import_movingai, tmp_path / "e.map", "line 1: expected 'type", scale=1.0)


def test_row_count_and_length(tmp_path):
    p = write_map(tmp_path / "r.map", ["...", "....", "..."])
    bad(import_movingai, p, "r.map:line 6: expected 3 characters", scale=1.0)
    p = write_map(tmp_path / "s.map", ["...", "..."], header="type octile\nheight 3\nwidth 3\nmap\n")
    bad(import_movingai, p, "expected 3 map rows", scale=1.0)
    p = write_map(tmp_path / "t.map", ["...", "...", "..."], header="type octile\nheight 2\nwidth 3\nmap\n")
    bad(import_movingai, p, "line 7: expected the end of the file", scale=1.0)


def test_unknown_character(tmp_path):
    p = write_map(tmp_path / "u.map", ["...", ".x.", "..."])
    bad(import_movingai, p, "u.map:line 6: unexpected character 'x' in column 2", scale=1.0)


def test_bad_scale_and_missing_file(tmp_path):
    p = write_map(tmp_path / "ok.map", ["..."])
    bad(import_movingai, p, "scale must be a positive number", scale=0)
    bad(import_any, tmp_path / "none.map", "no such file")
    bad(import_any, tmp_path / "x.txt", "unknown map format")


def test_fully_blocked_map(tmp_path):
    p = write_map(tmp_path / "full.map", ["@@", "TW"])
    bad(import_movingai, p, "full.map: map 000000 has no free space", scale=1.0)
    q = tmp_path / "full.yaml"
    q.write_text("width: 10\nheight: 10\nobstacles:\n  - [[-1, -1], [11, -1], [11, 11], [-1, 11]]\n")
    bad(import_any, q, "map 000000 has no free space")
    (tmp_path / "full.pgm").write_bytes(b"P5\n2 2\n255\n\x00\x00\x00\x00")
    r = tmp_path / "ros_full.yaml"
    r.write_text("image: full.pgm\nresolution: 0.05\norigin: [0, 0, 0]\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.2\n")
    bad(import_any, r, "no free space")


def test_ros_missing_key_bad_values_and_missing_image(tmp_path):
    p = tmp_path / "noimg.yaml"
    p.write_text("resolution: 0.05\norigin: [0, 0, 0]\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.2\n")
    bad(import_any, p, "missing field 'width'")  # no 'image': read as a polygon file
    path = ros_map(tmp_path, ros_pixels())
    text = path.read_text()
    path.write_text(text.replace("resolution: 0.1", "resolution: fast"))
    bad(import_any, path, "key 'resolution'")
    path.write_text(text.replace("origin: [2.0, -3.0, 0.5]", "origin: [2.0]"))
    bad(import_any, path, "key 'origin'")
    path.write_text(text.replace("negate: 0", "negate: 2"))
    bad(import_any, path, "key 'negate'")
    path.write_text(text.replace("image: occ.pgm", "image: gone.pgm"))
    bad(import_any, path, "key 'image': file")
    (tmp_path / "junk.pgm").write_text("not an image")
    path.write_text(text.replace("image: occ.pgm", "image: junk.pgm"))
    bad(import_any, path, "cannot read")


def test_polygon_errors(tmp_path):
    def poly_file(name, doc):
        p = tmp_path / name
        p.write_text(json.dumps(doc))
        return p

    p = poly_file("two.json", {"width": 10, "height": 10, "obstacles": [[[1, 1], [2, 2]]]})
    bad(import_any, p, "two.json: maps[0].obstacles[0]: degenerate polygon with 2 vertices")
    bowtie = [[0, 0], [6, 6], [6, 0], [0, 3]]  # lobes of unequal area
    p = poly_file("bow.json", {"maps": [{"width": 10, "height": 10}, {"width": 10, "height": 10, "obstacles": [bowtie]}]})
    bad(import_any, p, "maps[1].obstacles[0]: invalid polygon")
    p = poly_file("neg.json", {"width": -5, "height": 10})
    bad(import_any, p, "maps[0].width must be a positive number")
    p = poly_file("noh.json", [{"width": 5}])
    bad(import_any, p, "missing field 'height'")
    p = poly_file("pts.json", {"width": 5, "height": 5, "obstacles": [[1, 2, 3]]})
    bad(import_any, p, "obstacles[0]: expected a list of [x, y] number pairs")
    p = tmp_path / "broken.yaml"
    p.write_text("width: [1, 2\n")
    bad(import_any, p, "invalid YAML")
    p = tmp_path / "broken.json"
    p.write_text("{")
    bad(import_any, p, "broken.json:line 1: invalid JSON")


def test_a_map_without_the_type_line_imports_as_with_it(tmp_path):
    """Some public benchmark files start at 'height' (no 'type octile'): the same map, errors on the same rows."""
    rows = ["....", ".@@.", "...."]
    a = import_movingai(write_map(tmp_path / "a.map", rows), 30.0)[0]
    b = import_movingai(write_map(tmp_path / "b.map", rows, header="height 3\nwidth 4\nmap\n"), 30.0)[0]
    assert (a.width, a.height) == (b.width, b.height) and all(np.array_equal(p, q) for p, q in zip(a.obstacles, b.obstacles))
    p = write_map(tmp_path / "c.map", ["....", ".x..", "...."], header="height 3\nwidth 4\nmap\n")
    bad(import_movingai, p, "c.map:line 5: unexpected character 'x' in column 2", scale=1.0)
