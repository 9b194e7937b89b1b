import numpy as np
import pytest
from shapely.geometry import box

from stages.errors import GnnnavError
from stages.sim.collisions import CollisionJudge
from stages.sim.instances import sample_instance
from stages.sim.robots import DiskRobot
from tests.conftest import box_ring, room


def test_disk_robot_clips_speed():
    r = DiskRobot(10, 3)
    x = np.zeros((1, 2, 2))
    y = r.step(x, np.array([[[6.0, 8.0], [1.0, 0.0]]]), 1.0)
    assert np.allclose(y, [[[1.8, 2.4], [1.0, 0.0]]])


def test_instances_are_separated_and_inside():
    space = box(12, 12, 288, 288)
    s, t = sample_instance(space, 15, 10, 2, np.random.default_rng(0))
    for p in (s, t):
        d = np.linalg.norm(p[:, None] - p[None], axis=-1) + np.eye(15) * 1e9
        assert d.min() >= 22 and p.min() >= 12 and p.max() <= 288
    with pytest.raises(GnnnavError, match="cannot place 400 robots"):
        sample_instance(space, 400, 10, 2, np.random.default_rng(0))


def test_collision_judge_counts_overlaps():
    m = room([box_ring(100, 100, 200, 200), box_ring(20, 250, 40, 270)])
    judge = CollisionJudge([m, room([])], 10)
    ok = np.array([[50, 50], [71, 50], [150, 89.5], [150, 220], [60, 260]])
    bad = np.array([[50, 50], [65, 50], [150, 95], [150, 150], [5, 200]])
    # one overlapping pair; robots 2 (5 from the box), 3 (deep inside it) and 4 (5 from the wall) hit
    assert judge.step(np.stack([ok, bad])).tolist() == [[0, 0], [1, 1]]  # map 2 has no box: only the wall
    assert CollisionJudge([m], 10).step(bad[None]).tolist() == [[1, 3]]


def test_grid_judge_counts_what_the_scan_counts(monkeypatch):
    """Crowds are judged by grids (robots and edges): the same counts, disks and rectangles."""
    import stages.sim.collisions as C

    m = room([box_ring(100 + 80 * i, 100 + 80 * j, 140 + 80 * i, 130 + 80 * j) for i in range(3) for j in range(3)])
    rng = np.random.default_rng(0)
    x = rng.uniform(-5, 305, (2, 400, 2))
    h = rng.uniform(-3, 3, (2, 400))
    judges = (C.CollisionJudge([m, m], 10), C.RectCollisionJudge([m, m], 30.0, 16.0))
    monkeypatch.setattr(C, "GRID_FROM", 10 ** 9)
    scan = [j.step(x, heading=h) for j in judges]
    monkeypatch.setattr(C, "GRID_FROM", 1)
    grid = [j.step(x, heading=h) for j in judges]
    assert all(np.array_equal(a, b) for a, b in zip(scan, grid)) and scan[0].sum() > 0


def test_the_crowd_stop_test_agrees_with_all_pairs():
    from scipy.spatial import cKDTree

    from stages.sim.loop import _all_reached

    rng = np.random.default_rng(0)
    targets = rng.uniform(0, 1000, (3, 100, 2))
    x = targets[:, rng.permutation(100)] + rng.normal(0, 2, (3, 100, 2))  # every robot near some target
    x[1, 17] += 50.0  # one robot of environment 1 far from all
    trees = [cKDTree(t) for t in targets]
    assert _all_reached(x, targets, 10.0, None).tolist() == _all_reached(x, targets, 10.0, trees).tolist() == [True, False, True]


def test_frozen_heap_nests_and_hands_everything_back():
    """loop.frozen_heap: the outermost use freezes the objects alive, an inner one changes nothing, and on exit
    every object is the collector's again: a cycle that became garbage inside is collected afterwards."""
    import gc
    import weakref

    from stages.sim.loop import frozen_heap

    class Node:
        pass

    gc.collect()
    assert gc.get_freeze_count() == 0
    a, b = Node(), Node()
    a.other, b.other = b, a
    gone = weakref.ref(a)
    with frozen_heap():
        frozen = gc.get_freeze_count()
        assert frozen > 0
        with frozen_heap():
            assert gc.get_freeze_count() == frozen
        assert gc.get_freeze_count() == frozen
        del a, b  # garbage now, but frozen: out of the collector's sight
        gc.collect()
        assert gone() is not None
    assert gc.get_freeze_count() == 0
    gc.collect()
    assert gone() is None


def test_a_batch_holds_no_more_robots_than_sim_batch_robots():
    """sim.batch_robots: a rollout's lockstep batches hold min(sim.batch, batch_robots // N) episodes, at least one
    (32 episodes of 1000 robots in one batch would have needed about 12 GB); the episodes come out in order."""
    from stages.config import Config
    from stages.policies.greedy import GreedyPolicy
    from stages.scenes import routers as R
    from stages.sim import rollout as RO

    c = Config()
    c.sim.batch, c.sim.batch_robots = 8, 10
    assert [RO.batch_size(c, n) for n in (1, 3, 5, 10, 11, 1000)] == [8, 3, 2, 1, 1, 1]
    m = room([])
    sizes = []

    class Counting(GreedyPolicy):
        def controller(self, config, plans, targets, graphs):
            sizes.append(len(plans))
            return super().controller(config, plans, targets, graphs)

    eps = RO.run(c, [m], {m.map_id: R.build(m, c)}, 4, list(range(5)), 0, 30, Counting())
    assert sizes == [2, 2, 1] and [e.episode_id for e in eps] == [f"n004-{k:06d}" for k in range(5)]


def test_an_episode_does_not_depend_on_how_many_share_its_batch():
    """The episodes of a rollout are the same whether they run eight in lockstep or one at a time (sim.batch_robots
    decides which; its default was lowered on that): positions, controls, assignments and outcomes, for the expert
    and the GNN (its batch's graphs are disjoint, its products row by row)."""
    from pathlib import Path

    from stages.config import Config
    from stages.policies import build_policy
    from stages.policies.registry import PolicySpec
    from stages.scenes import routers as R
    from stages.sim import rollout as RO

    m = room([box_ring(130, 90, 170, 210)])
    checkpoint = str(Path(__file__).resolve().parents[1] / "models" / "point-assign.pt")
    for spec in (PolicySpec("expert"), PolicySpec("gnn", checkpoint)):
        runs = []
        for batch_robots in (32, 4):  # 8 episodes of 4 robots a batch, then one
            c = Config()
            c.sim.batch, c.sim.batch_robots = 8, batch_robots
            runs.append(RO.run(c, [m], {m.map_id: R.build(m, c)}, 4, list(range(6)), 0, 80, build_policy(spec)))
        for a, b in zip(*runs):
            assert (a.episode_id, a.failure) == (b.episode_id, b.failure)
            for name in ("positions", "controls", "modulated", "assignment"):
                assert np.array_equal(getattr(a, name), getattr(b, name)), (spec.name, name)


def test_a_written_stream_holds_one_batch_at_a_time(tmp_path):
    """rollout.stream through the CLI's tally into write_rollouts: no episode of a batch is alive (not even the one
    last written) while the next batch runs, so a run's memory does not grow with its episodes; the file holds what
    rollout.run returns."""
    import gc
    import weakref

    from gnnnav_cli.common import Tally
    from stages.artefacts import read_rollouts, write_rollouts
    from stages.config import Config
    from stages.policies.greedy import GreedyPolicy
    from stages.scenes import routers as R
    from stages.sim import rollout as RO

    c = Config()
    c.sim.batch, c.sim.batch_robots = 8, 8
    m = room([])
    graphs, refs, alive = {m.map_id: R.build(m, c)}, [], []

    class Watching(GreedyPolicy):
        def controller(self, config, plans, targets, graphs):
            gc.collect()
            alive.append(sum(r() is not None for r in refs))
            return super().controller(config, plans, targets, graphs)

    def watched(eps):
        for ep in eps:
            refs.append(weakref.ref(ep))
            yield ep
            del ep

    tally = Tally(c)
    write_rollouts(tmp_path / "s.h5", tally.passed(watched(RO.stream(c, [m], graphs, 4, list(range(5)), 0, 30, Watching()))),
                   "c", {}, {"robots": "[4]"})
    assert alive == [0, 0, 0] and len(refs) == 5 and (tally.total, tally.ok) == (5, 0)
    kept, _ = read_rollouts(tmp_path / "s.h5")
    ran = RO.run(c, [m], graphs, 4, list(range(5)), 0, 30, GreedyPolicy())
    assert [e.episode_id for e in kept] == [e.episode_id for e in ran]
    assert all(np.array_equal(a.positions, b.positions) and np.array_equal(a.assignment, b.assignment) for a, b in zip(kept, ran))


def test_a_stream_that_fails_midway_leaves_the_old_file(tmp_path):
    """Episodes are written while later batches still run: an error in a later batch leaves no half-written file
    (the earlier file stays as it was, no temporary beside it)."""
    from stages.artefacts import read_rollouts, write_rollouts
    from stages.config import Config
    from stages.policies.greedy import GreedyPolicy
    from stages.scenes import routers as R
    from stages.sim import rollout as RO

    c = Config()
    c.sim.batch, c.sim.batch_robots = 8, 8
    m = room([])
    graphs, out, batches = {m.map_id: R.build(m, c)}, tmp_path / "s.h5", []
    write_rollouts(out, RO.stream(c, [m], graphs, 4, [7], 0, 10, GreedyPolicy()), "c", {}, {"robots": "[4]"})

    class Failing(GreedyPolicy):
        def controller(self, config, plans, targets, graphs):
            batches.append(len(plans))
            if len(batches) == 2:
                raise GnnnavError("the second batch fails")
            return super().controller(config, plans, targets, graphs)

    with pytest.raises(GnnnavError, match="second batch"):
        write_rollouts(out, RO.stream(c, [m], graphs, 4, list(range(5)), 0, 10, Failing()), "c", {}, {"robots": "[4]"})
    assert batches == [2, 2] and [p.name for p in tmp_path.iterdir()] == ["s.h5"]
    assert [e.episode_id for e in read_rollouts(out)[0]] == ["n004-000007"]
