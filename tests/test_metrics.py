import numpy as np
import pytest

from stages.metrics import summarize, table
from stages.rollout import Episode


def episode(eid, positions, targets, failure="", collisions=None):
    positions = np.asarray(positions, float)
    T = len(positions) - 1
    n = positions.shape[1]
    return Episode(
        eid, "000000", "disk", 10.0, 1.0, 500, 10.0, "expert", np.asarray(targets, float), positions,
        np.zeros((T, n, 2)), np.zeros((T, n, 2)), np.zeros((T, n), np.int64),
        np.zeros((T, 2), np.int64) if collisions is None else np.asarray(collisions), failure=failure,
    )


def test_known_answers():
    t = [[0, 0], [100, 0]]
    ok = episode("a", [[[0, 30], [100, 40]], [[0, 0], [100, 0]]], t)  # both reach; lengths 30 and 40
    timeout = episode("b", [[[0, 50], [100, 50]], [[0, 5], [100, 50]]], t, failure="timeout")  # one of two reaches
    collided = episode("c", [[[0, 20], [100, 20]], [[0, 0], [100, 0]]], t, failure="collision", collisions=[[1, 0]])
    s = summarize([ok, timeout, collided])[2]
    assert s["episodes"] == 3
    assert s["success_rate"] == pytest.approx(1 / 3)
    assert s["reach_rate"] == pytest.approx((1.0 + 0.5) / 2)  # collision-free episodes only
    assert s["mean_path_length"] == pytest.approx(np.mean([35.0, 22.5, 20.0]))
    assert s["collision_episodes"] == 1 and s["robot_robot_overlaps"] == 1
    assert s["failures"] == {"timeout": 1, "deadlock": 0, "collision": 1}
    assert s["mean_steps_success"] == 1
    assert "0.333" in table({2: s})
