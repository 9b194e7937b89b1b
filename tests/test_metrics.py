import numpy as np
import pytest

from stages.artefacts import Episode
from stages.evaluate.metrics import summarize, table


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


def test_rollouts_read_one_at_a_time_summarize_as_a_list_does(tmp_path):
    """gnnnav metrics reads a file episode by episode (iter_rollouts) and summarize keeps none: the same metrics,
    the same episodes as read_rollouts, and an episode is let go of before the next is read."""
    import gc
    import weakref

    from stages.artefacts import iter_rollouts, read_rollouts, write_rollouts

    t = [[0, 0], [100, 0]]
    eps = [episode("a", [[[0, 30], [100, 40]], [[0, 0], [100, 0]]], t),
           episode("b", [[[0, 50], [100, 50]], [[0, 5], [100, 50]]], t, failure="timeout"),
           episode("c", [[[0, 20], [100, 20], [90, 0]], [[0, 0], [100, 0], [0, 0]]], [[0, 0], [100, 0], [90, 0]]),
           episode("d", [[[0, 20], [100, 20], [90, 0]], [[0, 0], [100, 0], [90, 0]]], [[0, 0], [100, 0], [90, 0]])]
    write_rollouts(tmp_path / "r.h5", eps, "c", {}, {"robots": "[2, 3]"})
    refs, alive = [], []

    def watched(it):
        for ep in it:
            gc.collect()
            alive.append(sum(r() is not None for r in refs))
            refs.append(weakref.ref(ep))
            yield ep
            del ep

    assert summarize(watched(iter_rollouts(tmp_path / "r.h5"))) == summarize(read_rollouts(tmp_path / "r.h5")[0]) == summarize(eps)
    assert alive == [0, 0, 0, 0]
    assert [e.episode_id for e in iter_rollouts(tmp_path / "r.h5")] == ["a", "b", "c", "d"]


def test_visibility_graph_lengths_around_a_block():
    from shapely.geometry import box

    from stages.evaluate.metrics import visibility_graph_lengths

    space = box(0, 0, 100, 100).difference(box(40, 0, 60, 80))  # a wall from the floor, gap above 80
    one = visibility_graph_lengths(space, np.array([[20, 10.0]]), np.array([[80, 10.0]]))
    assert one[0] == pytest.approx(np.hypot(20, 70) + 20 + np.hypot(20, 70))  # over the wall's top corners
    # Two robots, one target on each side: the min-sum assignment keeps both on their side.
    two = visibility_graph_lengths(space, np.array([[20, 10.0], [80, 50.0]]), np.array([[80, 10.0], [20, 50.0]]))
    assert two.tolist() == pytest.approx([40.0, 40.0])


def test_standard_errors_beside_the_rates():
    """SE of a mean over episodes: 1 of 3 succeeded -> sqrt(1/3 * 2/3 * 3/2 / 3) = 1/3; one episode has none."""
    from stages.evaluate.metrics import standard_error

    t = [[0, 0], [100, 0]]
    at = [[[0, 0], [100, 0]], [[0, 0], [100, 0]]]
    far = [[[0, 0], [100, 0]], [[50, 50], [100, 0]]]
    s = summarize([episode("a", at, t), episode("b", far, t, "timeout"), episode("c", far, t, "timeout")])[2]
    assert s["success_rate"] == pytest.approx(1 / 3) and s["success_rate_se"] == pytest.approx(1 / 3)
    assert s["reach_rate"] == pytest.approx(2 / 3) and s["reach_rate_se"] == pytest.approx(standard_error([1.0, 0.5, 0.5]))
    assert np.isnan(summarize([episode("a", at, t)])[2]["success_rate_se"])
    assert "± SE" in table({2: s})


def test_cut_short_finds_time_outs_with_most_robots_still_travelling():
    from stages.evaluate.metrics import cut_short

    t = [[0, 0], [300, 0], [600, 0]]
    line = lambda y: [[[0, y], [300, y], [600, y]]]
    travelling = episode("a", line(200) + line(150) + line(100), t, failure="timeout")  # all three 100 away, moving
    stuck = episode("b", line(100) + line(100) + line(100), t, failure="timeout")  # far, but nobody moved: not the horizon
    mostly_there = episode("c", [[[0, 50], [300, 0], [600, 0]]] * 2 + [[[0, 20], [300, 0], [600, 0]]], t, failure="timeout")
    deadlocked = episode("d", line(200) + line(150) + line(100), t, failure="deadlock")
    assert [e.episode_id for e in cut_short([travelling, stuck, mostly_there, deadlocked], window=2)] == ["a"]


def test_a_horizon_too_short_for_the_maps_is_said(invoke, tmp_path):
    from stages.artefacts import write_maps
    from stages.config import Config
    from stages.scenes import maps as M

    write_maps(tmp_path / "m.h5", M.generate(Config(), "grid", 1, 2), "x")
    assert invoke("routers", "build", "--maps", tmp_path / "m.h5", "--out", tmp_path / "r.h5").exit_code == 0
    common = ["expert", "rollout", "--maps", tmp_path / "m.h5", "--routers", tmp_path / "r.h5", "--robots", "3", "--episodes", "2"]
    r = invoke(*common, "--horizon", "25", "--out", tmp_path / "short.h5")
    assert r.exit_code == 0 and "warning: 2 of 2 episodes timed out at H = 25 with most robots still travelling" in r.output
    assert "--horizon 50 or more" in r.output
    r = invoke(*common, "--horizon", "500", "--out", tmp_path / "long.h5")
    assert r.exit_code == 0 and "2 succeeded" in r.output and "warning" not in r.output
