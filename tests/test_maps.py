import numpy as np
import pytest
from shapely.geometry import Polygon

from stages.scenes import maps as M
from stages.artefacts import read_maps
from stages.errors import GnnnavError
from stages.geometry.polygons import components, free_space, ring_area


def test_same_seed_same_maps_and_prefix_stability(cfg):
    a = M.generate(cfg, "grid", 3, 11)
    b = M.generate(cfg, "grid", 2, 11)
    c = M.generate(cfg, "grid", 2, 12)
    for x, y in zip(a, b):
        assert x.seed == y.seed and all(np.array_equal(p, q) for p, q in zip(x.obstacles, y.obstacles))
    assert not all(np.array_equal(p, q) for p, q in zip(a[0].obstacles, c[0].obstacles))


@pytest.mark.parametrize("kind", ["grid", "irregular"])
def test_generated_scenes_are_valid_connected_and_roomy(cfg, kind):
    for m in M.generate(cfg, kind, 4, 3):
        assert m.kind == kind and len(m.obstacles) >= 8
        for r in m.obstacles:
            assert ring_area(r) > 0 and Polygon(r).is_valid  # CCW, simple
            assert r.min() >= 0 and r[:, 0].max() <= m.width and r[:, 1].max() <= m.height
        space = free_space(m.width, m.height, m.obstacles, cfg.robot.clearance)
        assert len(components(space)) == 1


def test_grid_is_axis_aligned_and_irregular_is_not(cfg):
    def edges(m):
        return np.concatenate([np.roll(r, -1, axis=0) - r for r in m.obstacles])

    for m in M.generate(cfg, "grid", 3, 1):
        e = edges(m)
        assert np.all((np.abs(e[:, 0]) < 1e-9) | (np.abs(e[:, 1]) < 1e-9))
    irregular = M.generate(cfg, "irregular", 3, 1)
    e = np.concatenate([edges(m) for m in irregular])
    assert np.mean((np.abs(e[:, 0]) > 1e-6) & (np.abs(e[:, 1]) > 1e-6)) > 0.9
    nonconvex = [r for m in irregular for r in m.obstacles if Polygon(r).convex_hull.area > Polygon(r).area * 1.05]
    assert len(nonconvex) >= 5


def test_pack_points_respects_separation():
    rng = np.random.default_rng(0)
    pts = M.pack_points(Polygon([(0, 0), (200, 0), (200, 200), (0, 200)]), 30, 22.0, rng)
    assert len(pts) == 30
    d = np.linalg.norm(pts[:, None] - pts[None], axis=-1) + np.eye(30) * 1e9
    assert d.min() >= 22.0


def test_too_tight_scene_is_rejected(cfg):
    cfg.maps.max_robots = 400  # cannot fit 800 disks in 700 x 700 with these obstacles
    cfg.maps.max_attempts = 3
    with pytest.raises(GnnnavError, match="no acceptable grid scene"):
        M.generate(cfg, "grid", 1, 0)


def test_cli_generate(invoke, config_file, tmp_path):
    out = tmp_path / "m.h5"
    r = invoke("maps", "generate", "--config", config_file, "--set", "tiny", "--out", out)
    assert r.exit_code == 0, r.output
    maps = read_maps(out)
    assert [m.map_id for m in maps] == ["000000", "000001"] and maps[0].kind == "grid"
    r = invoke("maps", "generate", "--config", config_file, "--set", "odd", "--count", "1", "--seed", "3", "--out", out)
    assert r.exit_code == 0 and [m.kind for m in read_maps(out)] == ["irregular"]


def test_cli_generate_bad_input(invoke, config_file, tmp_path):
    r = invoke("maps", "generate", "--config", config_file, "--set", "nope", "--out", tmp_path / "m.h5")
    assert r.exit_code == 2 and "maps.sets has no set 'nope'" in r.output
    r = invoke("maps", "generate", "--config", config_file, "--set", "tiny", "--out", tmp_path / "m.txt")
    assert r.exit_code == 2 and "expected a file ending in .h5" in r.output
    bad = tmp_path / "bad.yaml"
    bad.write_text("maps: {sets: {a: {kind: grid, count: 1, seed: 0, colour: red}}}\n")
    r = invoke("maps", "generate", "--config", bad, "--set", "a", "--out", tmp_path / "m.h5")
    assert r.exit_code == 2 and "maps.sets.a.colour: unknown key" in r.output
    assert not (tmp_path / "m.h5").exists()


def test_cli_merge_joins_and_renumbers(invoke, config_file, tmp_path):
    a, b, out = tmp_path / "a.h5", tmp_path / "b.h5", tmp_path / "ab.h5"
    assert invoke("maps", "generate", "--config", config_file, "--set", "tiny", "--out", a).exit_code == 0
    assert invoke("maps", "generate", "--config", config_file, "--set", "odd", "--count", "1", "--out", b).exit_code == 0
    r = invoke("maps", "merge", a, b, "--out", out)
    assert r.exit_code == 0, r.output
    merged = read_maps(out)
    assert [m.map_id for m in merged] == ["000000", "000001", "000002"] and [m.kind for m in merged] == ["grid", "grid", "irregular"]
    assert np.array_equal(merged[2].obstacles[0], read_maps(b)[0].obstacles[0])
    r = invoke("maps", "merge", a, b, "--interleave", "--out", tmp_path / "ba.h5")  # one from each in turn, then a's rest
    assert r.exit_code == 0, r.output
    mixed = read_maps(tmp_path / "ba.h5")
    assert [m.kind for m in mixed] == ["grid", "irregular", "grid"]
    assert np.array_equal(mixed[1].obstacles[0], read_maps(b)[0].obstacles[0])
    assert np.array_equal(mixed[2].obstacles[0], read_maps(a)[1].obstacles[0])
    before = a.read_bytes()
    r = invoke("maps", "merge", a, b, "--out", a)
    assert r.exit_code == 2 and "is also an input" in r.output and a.read_bytes() == before
