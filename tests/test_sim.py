import numpy as np
import pytest
from shapely.geometry import box

from stages.errors import GnnnavError
from stages.sim import CollisionJudge, DiskRobot, sample_instance
from tests.conftest import box_ring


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
    judge = CollisionJudge(300, 300, [box_ring(100, 100, 200, 200)], 10)
    ok = np.array([[50, 50], [71, 50], [150, 89.5]])
    assert judge.step(ok) == (0, 0)
    bad = np.array([[50, 50], [65, 50], [150, 95], [150, 150], [5, 200]])
    # one overlapping pair; robots 2 (5 from the box), 3 (inside it) and 4 (5 from the wall) hit obstacles
    assert judge.step(bad) == (1, 3)
