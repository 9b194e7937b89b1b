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
