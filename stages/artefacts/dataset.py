"""The dataset artefact (``gnnnav/dataset``): the states a GNN learns from, every H0 steps.

    root attrs also: comm_interval (H0), rounds (R = H // H0), label_reach (L)
    /episodes/<id>            attrs map_id, dagger_round, source (rollout episode id), live_rounds
      routers        (M, 2) float64;  router_edges (E, 2) int64;  targets (N, 2) float64
      positions      (R, N, 2) float32  robot positions at steps 0, H0, 2 H0, ...
      labels         (R, N, 2) float32  expert waypoint - position, clipped to L, divided by L
      robot_router   (R, N, M) bool     communication edges (visible and within d_l)
      target_router  (N, M) bool
      robot_target   (R, N, N) bool     targets each robot senses (learn.sense_range)
      robot_reached  (R, N) bool;  target_reached (R, N) bool
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np

from stages.artefacts.io import Schema, _attr_str, atomic_h5, members, open_artefact, staged_file, read_array
from stages.errors import GnnnavError

DATASET = Schema("gnnnav/dataset", 1, "gnnnav dagger (or gnnnav dataset build)")


DATASET_ARRAYS = ("routers", "router_edges", "targets", "positions", "labels", "robot_router", "target_router", "robot_target",
                  "robot_reached", "target_reached")


def write_dataset(path, episodes: list[dict], config_sha256: str, inputs: dict[str, str], run_attrs: dict,
                  append: bool = False, input_sha256: dict[str, str] | None = None) -> None:
    """Write dataset episodes (dicts of DATASET_ARRAYS plus 'id', 'map_id', 'dagger_round', 'source').

    With ``append`` the existing file's episodes are kept untouched and the new
    ones added; the result still replaces the file atomically.
    """
    import h5py

    path = Path(path)
    if append and path.exists():
        open_artefact(path, DATASET).close()
        with staged_file(path) as tmp:
            shutil.copyfile(path, tmp)
            with h5py.File(tmp, "a") as f:
                _dataset_groups(f["episodes"], episodes)
        return
    with atomic_h5(path, DATASET, config_sha256, inputs, input_sha256) as f:
        for k, v in run_attrs.items():
            f.attrs[k] = v
        _dataset_groups(f.create_group("episodes", track_order=True), episodes)


def _dataset_groups(root, episodes: list[dict]) -> None:
    for ep in episodes:
        if ep["id"] in root:
            raise GnnnavError(f"dataset already holds episode {ep['id']}")
        g = root.create_group(ep["id"])
        g.attrs.update({"map_id": ep["map_id"], "dagger_round": int(ep["dagger_round"]), "source": ep["source"],
                        "live_rounds": int(ep["live_rounds"])})
        for name in DATASET_ARRAYS:
            g.create_dataset(name, data=ep[name], compression="gzip", compression_opts=4, shuffle=True)


def dataset_rounds(path) -> list[int]:
    """dagger_round of every episode of a dataset file (cheap: attributes only)."""
    with open_artefact(path, DATASET) as f:
        return [int(g.attrs.get("dagger_round", 0)) for g in f["episodes"].values()] if "episodes" in f else []


def read_dataset(path, max_round: int | None = None) -> tuple[list[dict], dict]:
    """Episodes (dicts as written) with dagger_round <= ``max_round``, and the root attributes."""
    out = []
    with members(path, DATASET, "episodes") as (root, items):
        for eid, g in items:
            r = int(g.attrs.get("dagger_round", 0))
            if max_round is not None and r > max_round:
                continue
            missing = [n for n in DATASET_ARRAYS if n not in g]
            if missing:
                raise GnnnavError(f"{path}:/episodes/{eid}: missing dataset '{missing[0]}'")
            ep = {n: read_array(g, n, f"{path}:/episodes/{eid}") for n in DATASET_ARRAYS}
            _check_shapes(f"{path}:/episodes/{eid}", ep)
            ep.update(id=eid, map_id=_attr_str(g, "map_id"), dagger_round=r, source=_attr_str(g, "source") or "",
                      live_rounds=int(g.attrs.get("live_rounds", len(ep["positions"]))))
            if not 1 <= ep["live_rounds"] <= len(ep["positions"]):
                raise GnnnavError(f"{path}:/episodes/{eid}: live_rounds {ep['live_rounds']} outside 1..{len(ep['positions'])} "
                                  "(the rounds stored); rebuild the dataset with gnnnav dagger or gnnnav dataset build")
            out.append(ep)
    return out, root




def _check_shapes(where: str, a: dict) -> None:
    """The episode's arrays agree with the layout in the module docstring (M routers from ``routers``,
    N robots from ``targets``, R rounds from ``positions``) and every router edge names a router."""
    m = a["routers"].shape[0] if a["routers"].ndim == 2 else -1
    n = a["targets"].shape[0] if a["targets"].ndim == 2 else -1
    r = a["positions"].shape[0] if a["positions"].ndim >= 1 else -1
    want = {"routers": (m, 2), "targets": (n, 2), "positions": (r, n, 2), "labels": (r, n, 2), "robot_router": (r, n, m),
            "target_router": (n, m), "robot_target": (r, n, n), "robot_reached": (r, n), "target_reached": (r, n)}
    e = a["router_edges"]
    bad = {k: v for k, v in want.items() if a[k].shape != v}
    if e.ndim != 2 or e.shape[1] != 2:
        bad["router_edges"] = "(E, 2)"
    if bad:
        name, shape = next(iter(bad.items()))
        raise GnnnavError(f"{where}/{name}: shape {a[name].shape}, expected {shape} (M = {m} routers, N = {n} robots, "
                          f"R = {r} rounds); rebuild the dataset with gnnnav dagger or gnnnav dataset build")
    if e.size and (not np.issubdtype(e.dtype, np.integer) or e.min() < 0 or e.max() >= m):
        raise GnnnavError(f"{where}/router_edges: names a router outside 0..{m - 1}; rebuild the dataset with gnnnav dagger "
                          "or gnnnav dataset build")
