"""Instances as an artefact: MovingAI .scen files, a user's own starts and targets, the seeded draws."""

import numpy as np
import pytest

from stages.artefacts import read_rollouts
from stages.artefacts.instances import read_instances
from tests.conftest import FIXTURES

ROWS = (FIXTURES / "maze24.map").read_text().splitlines()[4:]
FREE = [(x, y) for y, r in enumerate(ROWS) for x, c in enumerate(r) if c == "."]
WALL = next((x, y) for y, r in enumerate(ROWS) for x, c in enumerate(r) if c == "@")


def scen(path, cells, name="maze24.map", size=(24, 24), head="version 1"):
    """A .scen file whose row k goes from cells[k][0] to cells[k][1]."""
    lines = [head] + [f"{k % 10}\t{name}\t{size[0]}\t{size[1]}\t{s[0]}\t{s[1]}\t{g[0]}\t{g[1]}\t10.5" for k, (s, g) in enumerate(cells)]
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.fixture(scope="module")
def maze(tmp_path_factory):
    from typer.testing import CliRunner

    from gnnnav_cli.main import app

    d = tmp_path_factory.mktemp("maze")
    run = CliRunner().invoke
    assert run(app, ["maps", "import", str(FIXTURES / "maze24.map"), "--out", str(d / "m.h5")]).exit_code == 0
    assert run(app, ["routers", "build", "--maps", str(d / "m.h5"), "--out", str(d / "r.h5")]).exit_code == 0
    return d


def pairs(k, offset=0):
    """k (start, goal) cell pairs, all cells apart."""
    cells = FREE[offset::7][: 2 * k]
    return list(zip(cells[0::2], cells[1::2]))


def test_a_scen_file_runs_end_to_end_from_its_cells(maze, invoke, tmp_path):
    """Import (first N rows, cell centres in map units, y from the top) -> expert rollout --instances: the
    episode starts exactly there, and its targets are the goals (unlabeled: robots end on any of them)."""
    cells = pairs(6)
    r = invoke("instances", "import", scen(tmp_path / "a.scen", cells), "--maps", maze / "m.h5", "--robots", 4, "--out", tmp_path / "i.h5")
    assert r.exit_code == 0, r.output
    inst, attrs = read_instances(tmp_path / "i.h5")
    want = np.array([((x + 0.5) * 30, (24 - y - 0.5) * 30) for (x, y), _ in cells[:4]])
    assert inst.robots == 4 and inst.episodes.tolist() == [0] and np.allclose(inst.starts[0], want)
    assert attrs["radius"] == 10.0 and "a.scen" in inst.source
    r = invoke("expert", "rollout", "--maps", maze / "m.h5", "--routers", maze / "r.h5", "--instances", tmp_path / "i.h5",
               "--horizon", 400, "--out", tmp_path / "e.h5")
    assert r.exit_code == 0, r.output
    (ep,), _ = read_rollouts(tmp_path / "e.h5")
    assert np.array_equal(ep.positions[0], inst.starts[0]) and np.array_equal(ep.targets, inst.targets[0])
    r = invoke("expert", "rollout", "--maps", maze / "m.h5", "--routers", maze / "r.h5", "--instances", tmp_path / "i.h5",
               "--robots", 3, "--out", tmp_path / "x.h5")
    assert r.exit_code == 2 and "--robots: the instances file" in r.output and not (tmp_path / "x.h5").exists()


@pytest.mark.parametrize("case, expected", [
    ("wall", "a.scen:line 3: start"),
    ("same", "a.scen:line 3: start is 0 from the start of"),
    ("off", "a.scen:line 2: goal cell (24, 3) is off the 24 x 24 map"),
    ("few", "a.scen: 3 scenario rows, fewer than --robots 4"),
    ("name", "a.scen:line 2: map 'other.map' is not in the maps file"),
    ("size", "a.scen:line 2: the row says maze24.map is 30 x 24 cells, the imported map is 24 x 24"),
    ("version", "a.scen:line 1: scenario version 2 (this gnnnav reads version 1)"),
    ("fields", "a.scen:line 2: expected 9 fields"),
])
def test_an_invalid_scen_row_is_one_line_naming_it(maze, invoke, tmp_path, case, expected):
    cells = pairs(4)
    kw = {}
    if case == "wall":
        cells[1] = (WALL, cells[1][1])
    elif case == "same":
        cells[1] = (cells[0][0], cells[1][1])
    elif case == "off":
        cells[0] = (cells[0][0], (24, 3))
    elif case == "few":
        cells = cells[:3]
    elif case == "name":
        kw["name"] = "other.map"
    elif case == "size":
        kw["size"] = (30, 24)
    elif case == "version":
        kw["head"] = "version 2"
    path = scen(tmp_path / "a.scen", cells, **kw)
    if case == "fields":
        path.write_text("version 1\n0\tmaze24.map\t24\t24\t1\t1\n")
    r = invoke("instances", "import", path, "--maps", maze / "m.h5", "--robots", 1 if case == "fields" else 4, "--out", tmp_path / "i.h5")
    assert r.exit_code == 2 and expected in r.output and len(r.output.strip().splitlines()) == 1, r.output
    assert not (tmp_path / "i.h5").exists()


def test_generated_instances_are_the_seeded_draws(maze, invoke, tmp_path):
    """`instances generate` writes what a rollout draws from --seed: the two rollouts are identical."""
    r = invoke("instances", "generate", "--maps", maze / "m.h5", "--robots", 3, "--episodes", 3, "--seed", 4, "--out", tmp_path / "i.h5")
    assert r.exit_code == 0, r.output
    common = ["--maps", maze / "m.h5", "--routers", maze / "r.h5", "--horizon", 60]
    assert invoke("expert", "rollout", *common, "--instances", tmp_path / "i.h5", "--out", tmp_path / "a.h5").exit_code == 0
    assert invoke("expert", "rollout", *common, "--robots", 3, "--episodes", 3, "--seed", 4, "--out", tmp_path / "b.h5").exit_code == 0
    (a, _), (b, _) = read_rollouts(tmp_path / "a.h5"), read_rollouts(tmp_path / "b.h5")
    assert [e.episode_id for e in a] == [e.episode_id for e in b] == ["n003-000000", "n003-000001", "n003-000002"]
    assert all(np.array_equal(x.positions, y.positions) for x, y in zip(a, b))


def test_your_own_starts_and_targets_from_yaml(maze, invoke, tmp_path):
    (x0, y0), (x1, y1) = FREE[0], FREE[40]
    ok = f"episodes:\n  - starts: [[{(x0 + .5) * 30}, {(23.5 - y0) * 30}]]\n    targets: [[{(x1 + .5) * 30}, {(23.5 - y1) * 30}]]\n"
    (tmp_path / "mine.yaml").write_text(ok)
    r = invoke("instances", "import", tmp_path / "mine.yaml", "--maps", maze / "m.h5", "--out", tmp_path / "i.h5")
    assert r.exit_code == 0 and "1 episodes of 1 robots" in r.output, r.output
    (tmp_path / "bad.yaml").write_text(ok.replace("targets: [[", "targets: [[1, 1], ["))
    r = invoke("instances", "import", tmp_path / "bad.yaml", "--maps", maze / "m.h5", "--out", tmp_path / "j.h5")
    assert r.exit_code == 2 and "episodes[0]: 1 starts and 2 targets" in r.output
    (tmp_path / "wall.yaml").write_text("episodes:\n  - {starts: [[1, 1]], targets: [[400, 400]]}\n")
    r = invoke("instances", "import", tmp_path / "wall.yaml", "--maps", maze / "m.h5", "--out", tmp_path / "k.h5")
    assert r.exit_code == 2 and "episodes[0].starts[0] / targets[0]: start (1, 1) is within an obstacle's clearance" in r.output


def test_your_own_headings_are_kept_and_checked(maze, invoke, tmp_path):
    (x0, y0), (x1, y1) = FREE[0], FREE[40]
    ep = f"  - starts: [[{(x0 + .5) * 30}, {(23.5 - y0) * 30}]]\n    targets: [[{(x1 + .5) * 30}, {(23.5 - y1) * 30}]]\n"
    (tmp_path / "mine.yaml").write_text("episodes:\n" + ep + "    headings: [1.5]\n")
    r = invoke("instances", "import", tmp_path / "mine.yaml", "--maps", maze / "m.h5", "--out", tmp_path / "i.h5")
    assert r.exit_code == 0, r.output
    assert np.array_equal(read_instances(tmp_path / "i.h5")[0].headings, [[1.5]])
    for text, fragment in [("episodes:\n" + ep + "    headings: [1.5, 2]\n", "episodes[0].headings: expected 1 numbers (radians"),
                           ("episodes:\n" + ep + "    headings: [1.5]\n" + ep, "episodes[1].headings: give headings in every episode or in none")]:
        (tmp_path / "bad.yaml").write_text(text)
        r = invoke("instances", "import", tmp_path / "bad.yaml", "--maps", maze / "m.h5", "--out", tmp_path / "j.h5")
        assert r.exit_code == 2 and fragment in r.output, r.output
        assert not (tmp_path / "j.h5").exists()


def test_instances_of_other_maps_or_robots_are_refused(maze, invoke, tmp_path, config_file):
    r = invoke("instances", "generate", "--maps", maze / "m.h5", "--robots", 2, "--episodes", 1, "--out", tmp_path / "i.h5")
    assert r.exit_code == 0
    assert invoke("maps", "import", FIXTURES / "rooms32.map", "--out", tmp_path / "o.h5").exit_code == 0
    assert invoke("routers", "build", "--maps", tmp_path / "o.h5", "--out", tmp_path / "or.h5").exit_code == 0
    r = invoke("expert", "rollout", "--maps", tmp_path / "o.h5", "--routers", tmp_path / "or.h5", "--instances", tmp_path / "i.h5",
               "--out", tmp_path / "e.h5")
    assert r.exit_code == 2 and "i.h5" in r.output and "not the maps file" in r.output, r.output
    big = config_file.parent / "big.yaml"
    big.write_text("robot: {radius: 12.0, margin: 2.0}\n")
    r = invoke("expert", "rollout", "--config", big, "--maps", maze / "m.h5", "--routers", maze / "r.h5", "--instances",
               tmp_path / "i.h5", "--out", tmp_path / "e.h5")
    assert r.exit_code == 2 and "made for robots of radius 10 and margin 2, this config's have 12 and 2" in r.output, r.output


def test_evaluate_runs_the_instances_of_scen_files(maze, invoke, tmp_path):
    """Two .scen files -> two episodes of 3 robots for every policy; metrics.json records the instances file."""
    import json

    files = [scen(tmp_path / f"{k}.scen", pairs(3, offset=k)) for k in range(2)]
    assert invoke("instances", "import", *files, "--maps", maze / "m.h5", "--robots", 3, "--out", tmp_path / "i.h5").exit_code == 0
    r = invoke("evaluate", "--maps", maze / "m.h5", "--routers", maze / "r.h5", "--instances", tmp_path / "i.h5", "--horizon", 50,
               "--out", tmp_path / "ev")
    assert r.exit_code == 0, r.output
    metrics = json.loads((tmp_path / "ev" / "metrics.json").read_text())
    assert metrics["robots"] == [3] and metrics["episodes_per_count"] == 2 and "instances" in metrics["inputs"]
    (ep, _), _ = read_rollouts(tmp_path / "ev" / "greedy.h5")
    assert np.array_equal(ep.positions[0], read_instances(tmp_path / "i.h5")[0].starts[0])
