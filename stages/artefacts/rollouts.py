"""The rollouts artefact (``gnnnav/rollouts``) and its in-memory form, ``Episode``.

    root attrs also: robots (N), seed, episodes_total (episodes of the full run), shard ("i/n")
    /episodes/<episode_id>    attrs map_id, robot (disk|car), radius, dt, horizon,
                              reach_tolerance, success (bool), policy, failure
                              ("" | timeout | deadlock | collision), steps (T)
      targets     (N, 2) float64
      positions   (T+1, N, 2) float64   robot centres at every simulated step
      controls    (T, N, 2) float64     unmodulated policy control u
      modulated   (T, N, 2) float64     control actually applied (the modulator's output)
      assignment  (T, N) int64          target index of each robot
      collisions  (T, 2) int64          robot-robot overlapping pairs, robots overlapping obstacles
      headings    (T+1, N) float64      heading of each robot in radians (0 for disks; files older than
                                        this field read as all 0); a car's episode also has attrs
                                        length, width, wheelbase, max_steer, max_speed, reverse_speed,
                                        reference ("centre")
      expert_waypoints (T, N, 2) float64  (expert and DAgger runs) the expert's next position on
                                          path at each step: the imitation labels
      trace/      (optional; GNN runs) what the robots heard and output, for ``gnnnav view``;
                  attr comm_interval (H0); R = ceil(T / H0) rounds, round r at step r H0:
        nodes          (M, 2) float32     the GNN's router nodes (Algorithm 1's routers, then relays)
        node_edges     (E, 2) int32       router-router edges between them
        target_router  (N, M) bool        target-router edges (fixed)
        robot_router   (R, N, M) bool     robot-router edges at each round
        robot_target   (R, N, N) bool     targets each robot senses at each round
        waypoints      (R, N, 2) float32  the point each robot's output names, held for H0 steps
      Files without trace/ (older ones, expert runs) read as before.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from stages.artefacts.io import Schema, _attr_plain, _attr_str, atomic_h5, members, open_artefact, provenance, read_array
from stages.errors import GnnnavError
from stages.geometry.points import reached

ROLLOUTS = Schema("gnnnav/rollouts", 1, "gnnnav expert rollout (or gnnnav rollouts merge)")


@dataclass
class Episode:
    """One rollout, as the rollouts artefact stores it. Shapes: targets (N, 2), positions (T+1, N, 2), controls and
    modulated (T, N, 2), assignment (T, N), collisions (T, 2) = robot-robot pairs,
    robots overlapping obstacles at each step."""

    episode_id: str
    map_id: str
    robot: str
    radius: float
    dt: float
    horizon: int
    reach_tolerance: float
    policy: str
    targets: np.ndarray
    positions: np.ndarray
    controls: np.ndarray
    modulated: np.ndarray
    assignment: np.ndarray
    collisions: np.ndarray
    failure: str = ""  # "", "timeout", "deadlock" or "collision"
    attrs: dict = field(default_factory=dict)
    expert_waypoints: np.ndarray | None = None  # (T, N, 2) the expert's next position on path: imitation labels
    trace: dict = field(default_factory=dict)  # optional trace/ arrays by name (module docstring)
    headings: np.ndarray | None = None  # (T+1, N) radians; None reads as 0 (disks)

    @property
    def success(self) -> bool:
        return self.failure == ""

    @property
    def reached(self) -> np.ndarray:
        """(N,) robot within the reach tolerance of some target at the last step."""
        return reached(self.positions[-1], self.targets, self.reach_tolerance)


EPISODE_ARRAYS = ("targets", "positions", "controls", "modulated", "assignment", "collisions")


def write_rollouts(path, episodes, config_sha256: str, inputs: dict[str, str], run_attrs: dict,
                   input_sha256: dict[str, str] | None = None) -> None:
    """``episodes``: ``Episode`` objects, any iterable (``rollout.stream``'s: each is written and let go of before the
    next is taken); ``run_attrs`` go on the root (robots, seed, ...). The file appears whole or not at all."""
    with atomic_h5(path, ROLLOUTS, config_sha256, inputs, input_sha256) as f:
        for k, v in run_attrs.items():
            f.attrs[k] = v
        root = f.create_group("episodes", track_order=True)
        for ep in episodes:
            g = root.create_group(ep.episode_id)
            g.attrs.update({
                "map_id": ep.map_id, "robot": ep.robot, "radius": float(ep.radius), "dt": float(ep.dt),
                "horizon": int(ep.horizon), "reach_tolerance": float(ep.reach_tolerance), "success": bool(ep.success),
                "policy": ep.policy, "failure": ep.failure, "steps": int(len(ep.controls)),
            })
            for k, v in ep.attrs.items():
                g.attrs[k] = v
            for name in EPISODE_ARRAYS + ("expert_waypoints", "headings"):
                if getattr(ep, name) is not None:
                    g.create_dataset(name, data=getattr(ep, name), compression="gzip", compression_opts=4, shuffle=True)
            if ep.trace:
                t = g.create_group("trace")
                for name, a in ep.trace.items():
                    if name == "comm_interval":
                        t.attrs[name] = int(a)
                    else:
                        t.create_dataset(name, data=a, compression="gzip", compression_opts=4, shuffle=True)
            del ep  # not held while the next one is made


def read_rollouts(path):
    """All episodes of a rollouts file, as ``Episode`` objects, plus the root attributes."""
    with members(path, ROLLOUTS, "episodes") as (root, items):
        return [_episode(path, eid, g) for eid, g in items], root


def iter_rollouts(path) -> Iterator[Episode]:
    """The episodes of a rollouts file one at a time, read as they are asked for (a 1000-robot episode of 2 500 steps
    is about 0.2 GB): ``read_rollouts`` without holding them all."""
    with members(path, ROLLOUTS, "episodes") as (_, items):
        for eid, g in items:
            yield _episode(path, eid, g)


def _episode(path, eid: str, g) -> Episode:
    """Episode ``eid`` of an open rollouts file (its group ``g``), checked."""
    where = f"{path}:/episodes/{eid}"
    for name in EPISODE_ARRAYS:
        if name not in g:
            raise GnnnavError(f"{where}: missing dataset '{name}'")
    for key in ("map_id", "radius", "dt", "horizon", "reach_tolerance", "policy"):
        if key not in g.attrs:
            raise GnnnavError(f"{where}: missing attribute '{key}'")
    arrays = {name: read_array(g, name, where) for name in EPISODE_ARRAYS}
    arrays["expert_waypoints"] = read_array(g, "expert_waypoints", where) if "expert_waypoints" in g else None
    arrays["headings"] = read_array(g, "headings", where) if "headings" in g else None
    _check_shapes(where, arrays)
    trace = _read_trace(g, where, arrays) if "trace" in g else {}
    known = {"map_id", "robot", "radius", "dt", "horizon", "reach_tolerance", "success", "policy", "failure", "steps"}
    return Episode(
        eid, _attr_str(g, "map_id"), _attr_str(g, "robot") or "disk", float(g.attrs["radius"]), float(g.attrs["dt"]),
        int(g.attrs["horizon"]), float(g.attrs["reach_tolerance"]), _attr_str(g, "policy"),
        failure=_attr_str(g, "failure") or "",
        attrs={k: _attr_plain(v) for k, v in g.attrs.items() if k not in known}, trace=trace,
        **arrays,
    )


_STAMP = ("schema", "schema_version", "config_sha256", "inputs", "gnnnav_version")
_PER_SHARD = ("shard", "merged_from", "run_id")  # root attributes that differ between the shards of one run


def _check_shapes(where: str, a: dict) -> None:
    """The episode's arrays agree: targets (N, 2), positions (T+1, N, 2), controls and modulated (T, N, 2),
    assignment (T, N), collisions (T, 2), expert_waypoints (T, N, 2) if present."""
    n = a["targets"].shape[0] if a["targets"].ndim == 2 else -1
    T = a["controls"].shape[0] if a["controls"].ndim >= 1 else -1
    want = {"targets": (n, 2), "positions": (T + 1, n, 2), "controls": (T, n, 2), "modulated": (T, n, 2),
            "assignment": (T, n), "collisions": (T, 2)}
    if a.get("expert_waypoints") is not None:
        want["expert_waypoints"] = (T, n, 2)
    if a.get("headings") is not None:
        want["headings"] = (T + 1, n)
    for name, shape in want.items():
        if a[name].shape != shape:
            raise GnnnavError(f"{where}/{name}: shape {a[name].shape}, expected {shape} (N = {n} robots from targets, "
                              f"T = {T} steps from controls); regenerate the file with the command that wrote it")


TRACE_ARRAYS = ("nodes", "node_edges", "target_router", "robot_router", "robot_target", "waypoints")


def _read_trace(g, where: str, a: dict) -> dict:
    """The optional trace/ group, its shapes checked against the episode's N and each other."""
    where += "/trace"
    t = {name: read_array(g["trace"], name, where) for name in TRACE_ARRAYS if name in g["trace"]}
    missing = [n for n in TRACE_ARRAYS if n not in t]
    if missing:
        raise GnnnavError(f"{where}: missing dataset '{missing[0]}'")
    n, m = a["targets"].shape[0], t["nodes"].shape[0] if t["nodes"].ndim == 2 else -1
    r = t["robot_router"].shape[0] if t["robot_router"].ndim == 3 else -1
    want = {"nodes": (m, 2), "target_router": (n, m), "robot_router": (r, n, m), "robot_target": (r, n, n), "waypoints": (r, n, 2)}
    for name, shape in want.items():
        if t[name].shape != shape:
            raise GnnnavError(f"{where}/{name}: shape {t[name].shape}, expected {shape}; regenerate the file with the command that wrote it")
    e = t["node_edges"]
    if e.ndim != 2 or e.shape[1] != 2 or (e.size and (e.min() < 0 or e.max() >= m)):
        raise GnnnavError(f"{where}/node_edges: expected (E, 2) indices of the {m} nodes; regenerate the file with the command that wrote it")
    h0 = g["trace"].attrs.get("comm_interval")
    if h0 is None or int(h0) < 1 or r != -(-max(len(a["controls"]), 1) // int(h0)):
        raise GnnnavError(f"{where}: attribute comm_interval {h0} does not give the {r} rounds stored; "
                          "regenerate the file with the command that wrote it")
    return t | {"comm_interval": int(h0)}


def merge_shards(files: list[Path], out: Path, extra: dict | None = None) -> list:
    """Check that ``files`` are shards of one run (config, inputs and every run-defining root attribute:
    seed, robot counts, episodes, policy), write them as one rollouts file with ``extra`` root
    attributes; the merged episodes."""
    eps, first, defining = [], None, None
    for f in files:
        with open_artefact(f, ROLLOUTS) as h:
            prov = provenance(h)
        key = (prov.get("config_sha256"), prov.get("inputs"))
        if first is None:
            first = key
        elif key != first:
            raise GnnnavError(f"{f}: made with another config or other inputs than {files[0]}; merge shards of one run only")
        part, root = read_rollouts(f)
        run = {k: _attr_plain(v) for k, v in root.items() if k not in _STAMP + _PER_SHARD}
        if defining is None:
            defining = run
        elif run != defining:
            k = next(k for k in sorted(set(run) | set(defining)) if run.get(k) != defining.get(k))
            raise GnnnavError(f"{f}: another run than {files[0]} ({k} {run.get(k)!r} there, {defining.get(k)!r} here); "
                              "merge shards of one run only")
        eps += part
    ids = [e.episode_id for e in eps]
    if len(set(ids)) != len(ids):
        dup = next(i for i in ids if ids.count(i) > 1)
        raise GnnnavError(f"episode {dup} appears in more than one shard")
    eps.sort(key=lambda e: e.episode_id)
    run_attrs = defining | {"shard": "0/1", "merged_from": json.dumps([str(f) for f in files])} | (extra or {})
    write_rollouts(out, eps, first[0], {}, run_attrs, input_sha256=first[1])
    return eps


