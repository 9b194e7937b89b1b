"""The instances artefact (``gnnnav/instances``): the starts and targets of every episode a run is to
simulate, readable with plain h5py.

    root attrs   robots N (int), source (str: how they were made), radius and margin (the robot footprint
                 they were checked for) and config_sha256 of those two,
                 inputs {"maps": sha256 of the maps file they belong to}
    episode      (E,) int64 episode ids (rollouts name episode e of N robots ``n{N:03d}-{e:06d}``)
    map_id       (E,) str, the map of each episode (a map of the maps file)
    starts       (E, N, 2) float64, map units
    targets      (E, N, 2) float64, map units; unlabeled: any robot may end on any target
    headings     (E, N) float64 radians, optional: the robots' initial headings (cars); without it a
                 rollout draws them as ``scenario.start_heading`` says (stages.sim.instances.start_headings)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stages.artefacts.io import Schema, _attr_plain, atomic_h5, open_artefact, read_array
from stages.errors import GnnnavError

INSTANCES = Schema("gnnnav/instances", 1, "gnnnav instances generate (or gnnnav instances import)")


@dataclass
class InstanceSet:
    """Episodes' starts and targets. Shapes: episodes (E,), map_ids (E,), starts and targets (E, N, 2),
    headings (E, N) or None."""

    episodes: np.ndarray
    map_ids: list[str]
    starts: np.ndarray
    targets: np.ndarray
    source: str
    headings: np.ndarray | None = None

    @property
    def robots(self) -> int:
        return int(self.starts.shape[1])

    def by_episode(self) -> dict[int, tuple[str, np.ndarray, np.ndarray, np.ndarray | None]]:
        """episode id -> (map id, starts (N, 2), targets (N, 2), headings (N,) or None)."""
        h = [None] * len(self.episodes) if self.headings is None else list(self.headings)
        return {int(e): (m, s, t, hh) for e, m, s, t, hh in zip(self.episodes, self.map_ids, self.starts, self.targets, h)}


def write_instances(path, inst: InstanceSet, config, maps_path) -> None:
    """Write ``inst``, checked for ``config``'s robot footprint (recorded: radius, margin)."""
    import h5py

    from stages.artefacts.io import sha256_json

    robot = {"radius": config.robot.radius, "margin": config.robot.margin}
    with atomic_h5(path, INSTANCES, sha256_json(robot), {"maps": str(maps_path)}) as f:
        f.attrs["robots"] = inst.robots
        f.attrs["radius"], f.attrs["margin"] = robot["radius"], robot["margin"]
        f.attrs["source"] = inst.source
        f.create_dataset("episode", data=np.asarray(inst.episodes, np.int64))
        f.create_dataset("map_id", data=np.array(inst.map_ids, dtype=object), dtype=h5py.string_dtype())
        f.create_dataset("starts", data=np.asarray(inst.starts, np.float64))
        f.create_dataset("targets", data=np.asarray(inst.targets, np.float64))
        if inst.headings is not None:
            f.create_dataset("headings", data=np.asarray(inst.headings, np.float64))


def read_instances(path) -> tuple[InstanceSet, dict]:
    """The instances of a file and its root attributes; shapes and values checked."""
    with open_artefact(path, INSTANCES) as f:
        where = str(path)
        try:
            for name in ("episode", "map_id", "starts", "targets"):
                if name not in f:
                    raise GnnnavError(f"{where}: missing dataset '{name}'")
            episodes = np.asarray(read_array(f, "episode", where))
            map_ids = [m.decode() if isinstance(m, bytes) else str(m) for m in f["map_id"][()]]
            starts = np.asarray(read_array(f, "starts", where), np.float64)
            targets = np.asarray(read_array(f, "targets", where), np.float64)
            headings = np.asarray(read_array(f, "headings", where), np.float64) if "headings" in f else None
            attrs = {k: _attr_plain(v) for k, v in f.attrs.items()}
        except (OSError, KeyError, ValueError) as e:
            raise GnnnavError(f"{where}: corrupt or truncated HDF5 data: {str(e).splitlines()[0]}") from None
    E = len(episodes)
    if not np.issubdtype(episodes.dtype, np.integer) or episodes.ndim != 1 or (episodes < 0).any():
        raise GnnnavError(f"{where}/episode: expected (E,) non-negative integers")
    if len(set(episodes.tolist())) != E:
        raise GnnnavError(f"{where}/episode: episode ids repeat")
    for name, a in (("starts", starts), ("targets", targets)):
        if a.ndim != 3 or a.shape[0] != E or a.shape[2] != 2 or a.shape[1] < 1:
            raise GnnnavError(f"{where}/{name}: expected shape ({E}, N, 2), got {a.shape}")
        if not np.isfinite(a).all():
            raise GnnnavError(f"{where}/{name}: holds non-finite coordinates")
    if starts.shape != targets.shape or len(map_ids) != E:
        raise GnnnavError(f"{where}: starts {starts.shape}, targets {targets.shape} and map_id ({len(map_ids)},) disagree")
    if headings is not None and (headings.shape != starts.shape[:2] or not np.isfinite(headings).all()):
        raise GnnnavError(f"{where}/headings: expected {starts.shape[:2]} finite angles (radians), got shape {headings.shape}")
    source = str(attrs.get("source", ""))
    return InstanceSet(episodes, map_ids, starts, targets, source, headings), attrs
