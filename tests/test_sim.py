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
