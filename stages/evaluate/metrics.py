"""Success-Rate, Reach-Rate, path length, collisions and failures of rollouts (section VII).

Definitions (per robot count N):
* an episode *succeeds* when every robot is within the reach tolerance (d_s / 8)
  of some target at the end, within the horizon, and no collision happened;
* SR = succeeded episodes / episodes;
* RR = mean fraction of robots that reached some target, over collision-free episodes;
* the standard error of SR and of RR (``success_rate_se``, ``reach_rate_se``) is that of a mean
  over independent episodes, s / sqrt(n) with the sample standard deviation s: with 100
  episodes an SR of 0.7 is known to +-0.046, with 50 to +-0.065;
* path length = distance a robot travelled, averaged over robots and episodes;
* collisions are counted, never hidden: episodes with any overlap, robot-robot
  overlapping pair-steps, robot-obstacle overlapping robot-steps;
* failures: collision, deadlock (no unreached robot moved a radius in the last
  window), timeout (the rest).
"""

from __future__ import annotations

from collections import defaultdict

import numpy as np


def path_lengths(ep) -> np.ndarray:
    """(N,) distance travelled by each robot."""
    return np.linalg.norm(np.diff(ep.positions, axis=0), axis=-1).sum(axis=0)


def standard_error(values) -> float:
    """Standard error of the mean of per-episode values (NaN for fewer than two)."""
    v = np.asarray(values, float)
    return float(v.std(ddof=1) / np.sqrt(len(v))) if len(v) > 1 else float("nan")


def summarize(episodes) -> dict[int, dict]:
    """Metrics per robot count, keyed by N (sorted). ``episodes``: any iterable (``iter_rollouts``' included): each is
    reduced to its ``numbers`` as it comes and not kept."""
    records = []
    for ep in episodes:
        records.append(numbers(ep))
        del ep  # not held while the next one is read
    return summarize_numbers(records)


def summarize_numbers(records) -> dict[int, dict]:
    """``summarize`` from the episodes' ``numbers``."""
    groups: dict[int, list] = defaultdict(list)
    for r in records:
        groups[r["robots"]].append(r)
    out = {}
    for n in sorted(groups):
        eps = groups[n]
        free = [e for e in eps if e["free"]]
        failures = {"timeout": 0, "deadlock": 0, "collision": 0}
        for e in eps:
            if e["failure"]:
                failures[e["failure"]] = failures.get(e["failure"], 0) + 1
        ok = [e for e in eps if e["success"]]
        out[n] = {
            "episodes": len(eps),
            "success_rate": float(np.mean([e["success"] for e in eps])),
            "success_rate_se": standard_error([e["success"] for e in eps]),
            "reach_rate": float(np.mean([e["reached"] for e in free])) if free else float("nan"),
            "reach_rate_se": standard_error([e["reached"] for e in free]),
            "mean_path_length": float(np.mean([e["path"] for e in eps])),
            "mean_steps_success": float(np.mean([e["steps"] for e in ok])) if ok else float("nan"),
            "collision_episodes": len(eps) - len(free),
            "robot_robot_overlaps": int(sum(e["robot_robot"] for e in eps)),
            "robot_obstacle_overlaps": int(sum(e["robot_obstacle"] for e in eps)),
            "failures": failures,
            "policies": sorted({e["policy"] for e in eps}),
        }
    return out


def numbers(ep) -> dict:
    """What ``summarize`` and the evaluation's TO need of one episode: a few numbers, so that the episodes
    themselves need not be kept."""
    return {"episode_id": ep.episode_id, "map_id": ep.map_id, "robots": len(ep.targets), "success": ep.success, "free": ep.collisions.sum() == 0, "reached": ep.reached.mean(),
            "path": path_lengths(ep).mean(), "steps": len(ep.controls), "failure": ep.failure,
            "robot_robot": int(ep.collisions[:, 0].sum()), "robot_obstacle": int(ep.collisions[:, 1].sum()), "policy": ep.policy}


def cut_short(episodes, window: int) -> list:
    """Episodes that timed out while most of their robots were still travelling: more than half of them off
    every target and each of those moved at least a radius in the last ``window`` steps. A horizon too short
    for the maps (a 32 x 32 MovingAI maze needs H ~ 2400, not 500) fails every episode this way, and nothing
    else in a 0.000 success rate says so."""
    out = []
    for ep in episodes:
        if ep.failure != "timeout":
            continue
        away = ~ep.reached
        w = min(window, len(ep.positions) - 1)
        moved = np.linalg.norm(ep.positions[-1] - ep.positions[-1 - w], axis=-1) >= ep.radius
        if away.mean() > 0.5 and moved[away].all():
            out.append(ep)
    return out


def table(summary: dict[int, dict]) -> str:
    """Plain-text table, one row per robot count."""
    head = f"{'N':>4} {'episodes':>8} {'SR':>6} {'± SE':>6} {'RR':>6} {'path':>8} {'steps':>7} {'coll.ep':>7} {'timeout':>7} {'deadlock':>8}"
    rows = [head, "-" * len(head)]
    for n, s in summary.items():
        f = s["failures"]
        rows.append(
            f"{n:>4} {s['episodes']:>8} {s['success_rate']:>6.3f} {s['success_rate_se']:>6.3f} {s['reach_rate']:>6.3f} {s['mean_path_length']:>8.1f} "
            f"{s['mean_steps_success']:>7.1f} {s['collision_episodes']:>7} {f['timeout']:>7} {f['deadlock']:>8}"
        )
    return "\n".join(rows)


def visibility_graph_lengths(space, starts: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """Per-robot lengths of exact shortest paths in ``space`` under the min-sum assignment.

    The reference for the router graph's detour cost: a visibility graph over
    the free-space vertices, starts and targets (robots ignore each other).
    Shapes: starts, targets (N, 2) -> (N,).
    """
    from scipy.optimize import linear_sum_assignment
    from scipy.sparse.csgraph import dijkstra

    from stages.geometry.polygons import rings_of_space
    from stages.geometry.visibility import Visibility

    pts = np.concatenate([starts, targets] + rings_of_space(space, oriented=False))
    sight = Visibility(space)
    vis = sight.pairwise(pts, pts)
    w = np.linalg.norm(pts[:, None] - pts[None], axis=-1)
    n = len(starts)
    dist = dijkstra(np.where(vis, w, 0.0), directed=False, indices=np.arange(n))[:, n:2 * n]
    rows, cols = linear_sum_assignment(dist)
    return dist[rows, cols]


def detour_ratio(episodes, maps: dict, config) -> dict[int, dict]:
    """Mean expert path length / mean exact shortest-path length, per robot count."""
    from stages.geometry.polygons import configuration_space

    spaces, groups = {}, defaultdict(lambda: ([], []))
    for ep in episodes:
        m = maps[ep.map_id]
        if m.map_id not in spaces:
            spaces[m.map_id] = configuration_space(m.width, m.height, m.obstacles, config, m.map_id)[0]
        ours, ref = groups[len(ep.targets)]
        ours.append(path_lengths(ep).mean())
        ref.append(visibility_graph_lengths(spaces[m.map_id], ep.positions[0], ep.targets).mean())
    return {n: {"expert_path": float(np.mean(o)), "shortest_path": float(np.mean(r)), "ratio": float(np.mean(o) / np.mean(r))}
            for n, (o, r) in sorted(groups.items())}
