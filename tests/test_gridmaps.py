"""MovingAI-style benchmark grids (stages/scenes/gridmaps.py) and the sets that use them."""

from pathlib import Path

import numpy as np
import pytest
from scipy import ndimage

from stages.artefacts import read_maps
from stages.config import GridMapsConfig, MapSetConfig, from_dict
from stages.errors import GnnnavError
from stages.geometry.polygons import ring_area
from stages.scenes import gridmaps as G
from stages.scenes import maps as M
from stages.scenes.imports import import_movingai


def free_regions(grid):
    return ndimage.label(~grid, structure=ndimage.generate_binary_structure(2, 1))[1]


@pytest.mark.parametrize("kind", G.KINDS)
def test_every_kind_is_one_free_region_and_seeded(kind):
    g = GridMapsConfig(cells=24)
    a = G.draw(kind, np.random.default_rng(3), g)
    b = G.draw(kind, np.random.default_rng(3), g)
    c = G.draw(kind, np.random.default_rng(4), g)
    assert a.shape == (24, 24) and a.dtype == bool
    assert free_regions(a) == 1 and 0.2 < (~a).mean() < 1.0
    assert np.array_equal(a, b) and not np.array_equal(a, c)


def test_random_grid_blocks_about_the_asked_fraction():
    grid = G._random(np.random.default_rng(0), GridMapsConfig(cells=200, blocked=0.2))
    assert abs(grid.mean() - 0.2) < 0.01


def test_maze_is_perfect_and_rooms_are_all_reachable():
    g = GridMapsConfig(cells=32, corridor=2)
    maze = G.draw("maze", np.random.default_rng(1), g)
    n = (32 - 1) // 3
    # A perfect maze over n x n cells has n^2 - 1 passages: count the opened wall cells between cells.
    opened = sum(not maze[1 + a * 3, (b + 1) * 3] for a in range(n) for b in range(n - 1)) + \
        sum(not maze[(a + 1) * 3, 1 + b * 3] for a in range(n - 1) for b in range(n))
    assert opened == n * n - 1 and free_regions(maze) == 1
    rooms = G.draw("rooms", np.random.default_rng(1), GridMapsConfig(cells=32, room=7, door=2, extra_doors=0.0))
    assert free_regions(rooms) == 1
    assert (~rooms[0:7, 0:7]).all()  # a room is free inside


def test_movingai_text_round_trips_through_the_importer(tmp_path):
    grid = G.draw("rooms", np.random.default_rng(2), GridMapsConfig(cells=16, room=3))
    text = G.to_movingai(grid)
    assert text.splitlines()[:4] == ["type octile", "height 16", "width 16", "map"]
    (tmp_path / "r.map").write_text(text)
    (m,) = import_movingai(tmp_path / "r.map", 30.0)
    assert m.width == m.height == 16 * 30.0
    free = m.width * m.height - sum(ring_area(r) for r in m.obstacles)
    assert free == pytest.approx((~grid).sum() * 900.0)


def test_set_overrides_reach_the_generator(cfg):
    big = M.for_set(cfg, MapSetConfig(kind="grid", size=1000.0, block_prob=0.1))
    assert (big.maps.width, big.maps.height, big.maps.grid.block_prob) == (1000.0, 1000.0, 0.1)
    assert cfg.maps.width == 700.0  # the base config is untouched
    (m,) = M.generate(big, "grid", 1, 0)
    assert m.width == 1000.0
    small = M.for_set(cfg, MapSetConfig(kind="random", cells=20, blocked=0.15))
    (m,) = M.generate(small, "random", 1, 0)
    assert m.kind == "random" and m.width == 20 * cfg.imports.cell_size


def test_set_config_ranges():
    with pytest.raises(GnnnavError, match=r"x.yaml: s.blocked: expected a number in \[0, 1\], got 1.5"):
        from_dict(MapSetConfig, {"kind": "random", "blocked": 1.5}, "x.yaml", "s")
    with pytest.raises(GnnnavError, match="s.files: expected a list of map files with kind files"):
        from_dict(MapSetConfig, {"kind": "files"}, "x.yaml", "s")
    with pytest.raises(GnnnavError, match="s.files: expected"):
        from_dict(MapSetConfig, {"kind": "grid", "files": ["a.map"]}, "x.yaml", "s")
    with pytest.raises(GnnnavError, match="g.cells: expected an integer >= 1, got 0"):
        from_dict(GridMapsConfig, {"cells": 0}, "x.yaml", "g")


def test_cli_grid_files_import_to_the_generated_maps(invoke, tmp_path):
    cfg = tmp_path / "c.yaml"
    office = tmp_path / "fixtures"
    office.mkdir()
    for name in ("ros_office.yaml", "ros_office.pgm"):
        (office / name).write_bytes((Path(__file__).parent / "fixtures" / name).read_bytes())
    cfg.write_text("maps:\n  grids: {cells: 20}\n  sets:\n    mz: {kind: maze, count: 2, seed: 4}\n"
                   "    office: {kind: files, files: [fixtures/ros_office.yaml]}\n")
    r = invoke("maps", "grid", "--config", cfg, "--set", "mz", "--out", tmp_path / "grids")
    assert r.exit_code == 0, r.output
    files = sorted((tmp_path / "grids").glob("*.map"))
    assert [f.name for f in files] == ["mz-000000.map", "mz-000001.map"]
    assert invoke("maps", "import", *files, "--config", cfg, "--out", tmp_path / "imp.h5").exit_code == 0
    assert invoke("maps", "generate", "--config", cfg, "--set", "mz", "--out", tmp_path / "gen.h5").exit_code == 0
    for a, b in zip(read_maps(tmp_path / "imp.h5"), read_maps(tmp_path / "gen.h5")):
        assert a.width == b.width and len(a.obstacles) == len(b.obstacles)
        assert all(np.array_equal(p, q) for p, q in zip(a.obstacles, b.obstacles))
    r = invoke("maps", "generate", "--config", cfg, "--set", "office", "--out", tmp_path / "office.h5")
    assert r.exit_code == 0, r.output
    (m,) = read_maps(tmp_path / "office.h5")
    assert m.kind == "imported" and m.attrs["format"] == "ros"
    r = invoke("maps", "sets", "--names", "--config", cfg)
    assert r.exit_code == 0 and r.output.split() == ["mz", "office"]
    r = invoke("maps", "grid", "--config", cfg, "--kind", "grid", "--out", tmp_path / "g2")
    assert r.exit_code == 2 and "kind must be one of random, rooms, maze, game" in r.output


def test_windows_cut_from_a_large_map_are_roomy_connected_seeded_and_apart():
    """``windows``: size x size cuts of a big grid (a 60 x 80 rooms grid here), each at least half free and one
    free region, the same for the same generator, no two overlapping by more than a quarter of a window."""
    big = G.draw("rooms", np.random.default_rng(1), GridMapsConfig(cells=80))[:60]
    wins = G.windows(big, 24, 4, np.random.default_rng(5))
    again = G.windows(big, 24, 4, np.random.default_rng(5))
    assert len(wins) == 4 and [(r, c) for r, c, _ in wins] == [(r, c) for r, c, _ in again]
    for r, c, w in wins:
        assert w.shape == (24, 24) and (~w).mean() >= 0.5 and free_regions(w) == 1
        assert not (~w & big[r:r + 24, c:c + 24]).any()  # a window only blocks cells, never frees one
    for i, (r0, c0, _) in enumerate(wins):
        for r1, c1, _ in wins[i + 1:]:
            assert abs(r0 - r1) >= 12 or abs(c0 - c1) >= 12
    assert G.windows(big, 61, 1, np.random.default_rng(0)) == []  # larger than the map


def test_read_movingai_is_the_grid_that_to_movingai_wrote(tmp_path):
    from stages.scenes.imports import read_movingai

    grid = G.draw("maze", np.random.default_rng(2), GridMapsConfig(cells=16))[:, :12]
    (tmp_path / "g.map").write_text(G.to_movingai(grid))
    assert np.array_equal(read_movingai(tmp_path / "g.map"), grid)
