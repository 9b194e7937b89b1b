"""Evaluation (section VII): the GNN, the centralized expert and a no-communication greedy
baseline on the same seeded instances, compared per robot count (Tables III-V).

Definitions, per robot count N (``stages.metrics`` holds the per-policy ones):
* SR: episodes in which every robot ended within d_s / 8 of some target, within
  the horizon, without any collision ÷ episodes;
* RR: fraction of robots within d_s / 8 of some target at the end, averaged over
  the collision-free episodes;
* TO: mean path length of the policy ÷ mean path length of the expert, both over
  the episodes *both* solved (a path length is the distance a robot travelled,
  averaged over the episode's robots); 1 for the expert itself;
* collision rate: episodes with any robot-robot or robot-obstacle overlap ÷ episodes.

The greedy baseline is described in ``stages.policies.greedy``.
"""

from __future__ import annotations

from dataclasses import replace
from itertools import islice

import numpy as np

from stages.errors import GnnnavError
from stages.evaluate.metrics import numbers, summarize_numbers
from stages.sim import rollout as ro

POLICIES = ("gnn", "expert", "greedy")


def trajectory_optimality(policy_eps, expert_eps) -> dict[int, dict]:
    """TO per robot count over the episodes both solved (paired by episode id and map)."""
    return trajectory_optimality_numbers([numbers(e) for e in policy_eps], [numbers(e) for e in expert_eps])


def trajectory_optimality_numbers(policy, expert) -> dict[int, dict]:
    """``trajectory_optimality`` from the episodes' ``metrics.numbers``."""
    ref = {(e["episode_id"], e["map_id"]): e for e in expert}
    out: dict[int, dict] = {}
    pairs: dict[int, list] = {}
    for e in policy:
        r = ref.get((e["episode_id"], e["map_id"]))
        if r is None:
            raise ValueError(f"episode {e['episode_id']} on map {e['map_id']} has no expert episode to compare with")
        pairs.setdefault(e["robots"], [])
        if e["success"] and r["success"]:
            pairs[e["robots"]].append((e["path"], r["path"]))
    for n, p in sorted(pairs.items()):
        a = np.array(p).reshape(-1, 2)
        out[n] = {"trajectory_optimality": float(a[:, 0].mean() / a[:, 1].mean()) if len(a) else float("nan"), "both_solved": len(a)}
    return out


def compare(runs: dict[str, list]) -> dict[str, dict[int, dict]]:
    """Metrics of every policy per robot count, with TO against ``runs['expert']``."""
    return compare_numbers({name: [numbers(e) for e in eps] for name, eps in runs.items()})


def compare_numbers(runs: dict[str, list]) -> dict[str, dict[int, dict]]:
    """``compare`` from the episodes' ``metrics.numbers``, per policy."""
    expert = runs["expert"]
    out = {}
    for name, recs in runs.items():
        s = summarize_numbers(recs)
        to = trajectory_optimality_numbers(recs, expert)
        for n, row in s.items():
            row["collision_rate"] = row["collision_episodes"] / row["episodes"]
            row.update(to[n])
        out[name] = s
    return out


def table(result: dict[str, dict[int, dict]]) -> str:
    """Plain-text comparison: one row per (robot count, policy)."""
    head = f"{'N':>4} {'policy':<8} {'episodes':>8} {'SR':>6} {'± SE':>6} {'RR':>6} {'TO':>6} {'coll.':>6} {'timeout':>7} {'deadlock':>8}"
    rows = [head, "-" * len(head)]
    counts = sorted({n for s in result.values() for n in s})
    for n in counts:
        for name, s in result.items():
            if n not in s:
                continue
            r, f = s[n], s[n]["failures"]
            rows.append(f"{n:>4} {name:<8} {r['episodes']:>8} {r['success_rate']:>6.3f} {r['success_rate_se']:>6.3f} {r['reach_rate']:>6.3f} "
                        f"{r['trajectory_optimality']:>6.3f} {r['collision_rate']:>6.3f} {f['timeout']:>7} {f['deadlock']:>8}")
    return "\n".join(rows)


def run(executor, config, maps: str, routers: str, policies: dict, robots: list[int], episodes: list[int], seed: int,
        horizon: int, progress=ro.no_progress, instances=None) -> dict[str, list]:
    """Rollouts of every policy (name -> ``PolicySpec``) on the same instances (same seed, episode ids, maps, or
    the ``instances`` file's), as tasks of ``executor`` (``stages.exec``); ``maps`` and ``routers`` are the files' paths."""
    from stages.exec import rollout_tasks

    tasks = {name: rollout_tasks(config, maps, routers, robots, episodes, seed, horizon, spec, instances)
             for name, spec in policies.items()}
    flat = [t for ts in tasks.values() for t in ts]
    # One call for all policies: a cluster works on the three at once.
    done, runs, i = executor.rollouts(flat, progress), {}, 0
    for name, ts in tasks.items():  # one episode per episode id, in task order
        n = sum(len(t.episodes) for t in ts)
        runs[name], i = done[i:i + n], i + n
    return runs


def stream(executor, config, maps: str, routers: str, policies: dict, robots: list[int], episodes: list[int], seed: int,
           horizon: int, progress=ro.no_progress, instances=None):
    """``run``'s rollouts as they come (``executor.stream``): (policy name, its episodes) pairs in ``policies``' order;
    take each pair's episodes to the end before the next pair (they are one stream, cut in turn)."""
    from stages.exec import rollout_tasks

    tasks = {name: rollout_tasks(config, maps, routers, robots, episodes, seed, horizon, spec, instances)
             for name, spec in policies.items()}
    # One stream for all policies: a cluster works on the three at once.
    done = executor.stream([t for ts in tasks.values() for t in ts], progress)
    for name, ts in tasks.items():  # one episode per episode id, in task order
        yield name, islice(done, sum(len(t.episodes) for t in ts))


def stream_at(executor, config, comm_range: float, maps: str, routers: str, policies: dict, robots: list[int],
              episodes: list[int], seed: int, horizon: int, progress=ro.no_progress, instances=None):
    """One evaluation with the GNN's graph built at d_l = ``comm_range`` (only the GNN reads it: the
    expert is centralized, greedy silent). Returns (the config it runs with, ``stream``'s pairs)."""
    at = replace(config, scenario=replace(config.scenario, comm_range=comm_range))
    return at, stream(executor, at, maps, routers, policies, robots, episodes, seed, horizon, progress, instances)


def merged_summary(shards: list, parts: list[dict]) -> dict:
    """The metrics.json header of the merge of evaluation shards (``parts``: their metrics.json), which
    must be shards of one evaluation."""
    keep = ("horizon", "seed", "robots", "comm_range", "inputs")
    for d, p in zip(shards[1:], parts[1:]):
        if any(p.get(k) != parts[0].get(k) for k in keep):
            raise GnnnavError(f"{d}: another evaluation than {shards[0]} (horizon, seed, robots, d_l or inputs differ)")
    summary = {k: v for k, v in parts[0].items() if k not in ("policies", "schema", "schema_version")}
    return summary | {"shard": "0/1", "episodes_per_count": sum(p["episodes_per_count"] for p in parts),
                      "merged_from": [str(d) for d in shards]}
