"""The artefact contract: schema names, versions, layouts, read/write helpers.

Every artefact file is HDF5 with root attributes ``schema``, ``schema_version``,
``config_sha256``, ``inputs`` (JSON: input name -> sha256 of that file) and
``gnnnav_version``. Writes go to a temporary file in the target folder and are
renamed into place, so a crash or a bad input never leaves a half-written file.

Layouts (schema_version 1), readable with plain h5py:

maps (``gnnnav/maps``)
    /maps/<map_id>            attrs width, height (float), kind, seed
      obstacle_vertices (V, 2) float64, all rings concatenated, CCW, not closed
      obstacle_offsets  (K+1,) int64, ring k = vertices[offsets[k]:offsets[k+1]]

routers (``gnnnav/routers``)
    /maps/<map_id>            attrs clearance (float), plus build statistics
      router_positions  (M, 2) float64
      router_edges      (E, 2) int64, undirected, each pair once (i < j)
      skeleton_vertices (S, 2) float64
      skeleton_edges    (F, 2) int64
      triangles         (R, 3, 2) float64
      edge_vertices     (Q, 2) float64   polyline of router edge e (inside the
      edge_offsets      (E+1,) int64     configuration free space) runs from
                                         router_edges[e, 0] to router_edges[e, 1]
      edge_lengths      (E,) float64     length of that polyline
      free_vertices     (P, 2) float64   configuration free space: ring 0 is the
      free_offsets      (L+1,) int64     exterior (CCW), the others holes (CW)

rollouts (``gnnnav/rollouts``)
    root attrs also: robots (N), seed, episodes_total (episodes of the full run), shard ("i/n")
    /episodes/<episode_id>    attrs map_id, robot (disk|car), radius, dt, horizon,
                              reach_tolerance, success (bool), policy, failure
                              ("" | timeout | deadlock | collision), steps (T)
      targets     (N, 2) float64
      positions   (T+1, N, 2) float64   robot centres at every simulated step
      controls    (T, N, 2) float64     unmodulated policy control u
      modulated   (T, N, 2) float64     control actually applied (ORCA output)
      assignment  (T, N) int64          target index of each robot
      collisions  (T, 2) int64          robot-robot overlapping pairs, robots overlapping obstacles
      expert_waypoints (T, N, 2) float64  (expert and DAgger runs) the expert's next position on
                                          path at each step: the imitation labels

dataset (``gnnnav/dataset``): the states a GNN learns from, every H0 steps
    root attrs also: comm_interval (H0), rounds (R = H // H0), label_reach (L)
    /episodes/<id>            attrs map_id, dagger_round, source (rollout episode id)
      routers        (M, 2) float64;  router_edges (E, 2) int64;  targets (N, 2) float64
      positions      (R, N, 2) float32  robot positions at steps 0, H0, 2 H0, ...
      labels         (R, N, 2) float32  expert waypoint - position, clipped to L, divided by L
      robot_router   (R, N, M) bool     communication edges (visible and within d_l)
      target_router  (N, M) bool
      robot_target   (R, N, N) bool     targets each robot senses (learn.sense_range)
      robot_reached  (R, N) bool;  target_reached (R, N) bool
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

import numpy as np

from stages.errors import GnnnavError

_UMASK = os.umask(0)
os.umask(_UMASK)


def _publish(tmp: str, path: Path) -> None:
    """Rename a finished temporary file onto ``path`` with ordinary permissions (mkstemp makes 0600)."""
    os.chmod(tmp, 0o666 & ~_UMASK)
    os.replace(tmp, path)


try:
    from importlib.metadata import version as _pkg_version

    GNNNAV_VERSION = _pkg_version("gnnnav")
except Exception:  # running from a source tree that was never installed
    GNNNAV_VERSION = "0+unknown"


@dataclass(frozen=True)
class Schema:
    name: str
    version: int
    regenerate: str  # the command a user runs to rebuild such a file


MAPS = Schema("gnnnav/maps", 1, "gnnnav maps generate (or gnnnav maps import)")
ROUTERS = Schema("gnnnav/routers", 1, "gnnnav routers build")
ROLLOUTS = Schema("gnnnav/rollouts", 1, "gnnnav expert rollout (or gnnnav rollouts merge)")
DATASET = Schema("gnnnav/dataset", 1, "gnnnav dagger (or gnnnav dataset build)")
SCHEMAS = {s.name: s for s in (MAPS, ROUTERS, ROLLOUTS, DATASET)}
EPISODE_ARRAYS = ("targets", "positions", "controls", "modulated", "assignment", "collisions")


@dataclass
class MapData:
    """One scene. Shapes: obstacles[k] (n_k, 2) float64, CCW, first vertex not repeated."""

    map_id: str
    width: float
    height: float
    kind: str
    seed: int
    obstacles: list[np.ndarray]
    attrs: dict = field(default_factory=dict)


@dataclass
class RouterGraph:
    """Algorithm 1's output for one map.

    Shapes:
        router_positions (M, 2); router_edges (E, 2) int64 with i < j;
        skeleton_vertices (S, 2); skeleton_edges (F, 2) int64;
        triangles (R, 3, 2); free_rings[0] exterior CCW, free_rings[1:] holes CW;
        edge_paths[e] (n_e, 2) polyline from router edges[e, 0] to edges[e, 1].
    """

    map_id: str
    clearance: float
    router_positions: np.ndarray
    router_edges: np.ndarray
    skeleton_vertices: np.ndarray
    skeleton_edges: np.ndarray
    triangles: np.ndarray
    free_rings: list[np.ndarray]
    edge_paths: list[np.ndarray]
    stats: dict = field(default_factory=dict)

    @property
    def edge_lengths(self) -> np.ndarray:
        return np.array([np.linalg.norm(np.diff(p, axis=0), axis=1).sum() for p in self.edge_paths])


def map_id(index: int) -> str:
    return f"{index:06d}"


def sha256_file(path: str | os.PathLike) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def sha256_json(obj) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def pack_rings(rings: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Concatenate rings into (V, 2) vertices and (K+1,) offsets."""
    lengths = [len(r) for r in rings]
    offsets = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)
    verts = np.concatenate(rings).astype(np.float64) if rings else np.zeros((0, 2))
    return verts.reshape(-1, 2), offsets


def unpack_rings(verts: np.ndarray, offsets: np.ndarray, where: str) -> list[np.ndarray]:
    if verts.ndim != 2 or verts.shape[1] != 2:
        raise GnnnavError(f"{where}: vertices must have shape (V, 2), got {verts.shape}")
    if offsets.ndim != 1 or len(offsets) < 1 or offsets[0] != 0 or offsets[-1] != len(verts):
        raise GnnnavError(f"{where}: offsets must start at 0 and end at {len(verts)} (the vertex count)")
    if np.any(np.diff(offsets) < 0):
        raise GnnnavError(f"{where}: offsets must be non-decreasing")
    return [np.ascontiguousarray(verts[a:b], dtype=np.float64) for a, b in zip(offsets[:-1], offsets[1:])]


@contextmanager
def atomic_h5(path: str | os.PathLike, schema: Schema, config_sha256: str, inputs: dict[str, str],
              input_sha256: dict[str, str] | None = None) -> Iterator:
    """Open a temporary HDF5 file with the provenance stamped; rename it onto ``path`` on success.

    ``inputs`` maps an input name to the path of that file, whose sha256 is
    recorded; ``input_sha256`` passes hashes on unchanged (a merge of shards).
    """
    import h5py

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        with h5py.File(tmp, "w", track_order=True) as f:
            f.attrs["schema"] = schema.name
            f.attrs["schema_version"] = schema.version
            f.attrs["config_sha256"] = config_sha256
            hashes = dict(input_sha256 or {}) | {k: sha256_file(v) for k, v in inputs.items()}
            f.attrs["inputs"] = json.dumps(hashes, sort_keys=True)
            f.attrs["gnnnav_version"] = GNNNAV_VERSION
            yield f
        _publish(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        _publish(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    atomic_write_bytes(path, text.encode())


def open_artefact(path: str | os.PathLike, expected: Schema | None = None):
    """Open an artefact read-only and check its schema; returns an h5py.File.

    Raises GnnnavError for a missing, non-HDF5, truncated or wrong-schema file.
    """
    import h5py

    path = Path(path)
    if not path.exists():
        hint = f" (create it with: {expected.regenerate})" if expected else ""
        raise GnnnavError(f"{path}: no such file{hint}")
    try:
        f = h5py.File(path, "r")
    except OSError as e:
        raise GnnnavError(f"{path}: not a readable HDF5 file (corrupt or truncated?): {_first_line(e)}") from None
    name = _attr_str(f, "schema")
    if name is None:
        f.close()
        raise GnnnavError(f"{path}: missing root attribute 'schema'; not a gnnnav artefact")
    if expected is not None:
        if name != expected.name:
            f.close()
            raise GnnnavError(f"{path}: schema is '{name}', expected '{expected.name}' (regenerate with: {expected.regenerate})")
        version = f.attrs.get("schema_version")
        if version is None or int(version) != expected.version:
            f.close()
            raise GnnnavError(
                f"{path}: schema_version is {version}, this gnnnav reads version {expected.version} of "
                f"'{expected.name}' (regenerate with: {expected.regenerate})"
            )
    return f


def provenance(f) -> dict:
    """Root attributes of an open artefact, with ``inputs`` decoded."""
    out = {k: _attr_plain(f.attrs[k]) for k in f.attrs}
    if isinstance(out.get("inputs"), str):
        try:
            out["inputs"] = json.loads(out["inputs"])
        except json.JSONDecodeError:
            pass
    return out


def write_maps(path, maps: list[MapData], config_sha256: str, inputs: dict[str, str] | None = None) -> None:
    with atomic_h5(path, MAPS, config_sha256, inputs or {}) as f:
        root = f.create_group("maps", track_order=True)
        for m in maps:
            g = root.create_group(m.map_id)
            g.attrs["width"] = float(m.width)
            g.attrs["height"] = float(m.height)
            g.attrs["kind"] = m.kind
            g.attrs["seed"] = int(m.seed)
            for k, v in m.attrs.items():
                g.attrs[k] = v
            verts, offsets = pack_rings(m.obstacles)
            g.create_dataset("obstacle_vertices", data=verts)
            g.create_dataset("obstacle_offsets", data=offsets)


def read_maps(path) -> list[MapData]:
    """Read and validate every map of a maps file (ours or another tool's)."""
    from stages.geometry import normalize_ring, validate_ring

    out = []
    with open_artefact(path, MAPS) as f:
        if "maps" not in f:
            raise GnnnavError(f"{path}: missing group /maps")
        try:
            for mid, g in f["maps"].items():
                where = f"{path}:/maps/{mid}"
                attrs = {}
                for key in ("width", "height"):
                    if key not in g.attrs:
                        raise GnnnavError(f"{where}: missing attribute '{key}' (float)")
                    attrs[key] = float(g.attrs[key])
                    if not np.isfinite(attrs[key]) or attrs[key] <= 0:
                        raise GnnnavError(f"{where}: attribute '{key}' must be a positive number")
                kind = _attr_str(g, "kind") or "imported"
                if kind not in ("grid", "irregular", "imported"):
                    raise GnnnavError(f"{where}: attribute 'kind' must be grid, irregular or imported, got '{kind}'")
                for ds in ("obstacle_vertices", "obstacle_offsets"):
                    if ds not in g:
                        raise GnnnavError(f"{where}: missing dataset '{ds}'")
                verts = np.asarray(g["obstacle_vertices"][()], dtype=np.float64)
                offsets = np.asarray(g["obstacle_offsets"][()])
                if not np.issubdtype(offsets.dtype, np.integer):
                    raise GnnnavError(f"{where}/obstacle_offsets: expected integers, got {offsets.dtype}")
                rings = unpack_rings(verts, offsets.astype(np.int64), where)
                rings = [normalize_ring(r) for r in rings]
                for k, r in enumerate(rings):
                    validate_ring(r, f"{where} obstacle {k}")
                extra = {k: _attr_plain(v) for k, v in g.attrs.items() if k not in ("width", "height", "kind", "seed")}
                out.append(MapData(mid, attrs["width"], attrs["height"], kind, int(g.attrs.get("seed", -1)), rings, extra))
        except (OSError, KeyError, ValueError) as e:
            raise GnnnavError(f"{path}: corrupt or truncated HDF5 data: {_first_line(e)}") from None
    if not out:
        raise GnnnavError(f"{path}: the file holds no maps")
    return out


def write_routers(path, graphs: list[RouterGraph], config_sha256: str, inputs: dict[str, str]) -> None:
    with atomic_h5(path, ROUTERS, config_sha256, inputs) as f:
        root = f.create_group("maps", track_order=True)
        for r in graphs:
            g = root.create_group(r.map_id)
            g.attrs["clearance"] = float(r.clearance)
            for k, v in r.stats.items():
                g.attrs[k] = v
            g.create_dataset("router_positions", data=np.asarray(r.router_positions, np.float64).reshape(-1, 2))
            g.create_dataset("router_edges", data=np.asarray(r.router_edges, np.int64).reshape(-1, 2))
            g.create_dataset("skeleton_vertices", data=np.asarray(r.skeleton_vertices, np.float64).reshape(-1, 2))
            g.create_dataset("skeleton_edges", data=np.asarray(r.skeleton_edges, np.int64).reshape(-1, 2))
            g.create_dataset("triangles", data=np.asarray(r.triangles, np.float64).reshape(-1, 3, 2))
            verts, offsets = pack_rings(r.edge_paths)
            g.create_dataset("edge_vertices", data=verts)
            g.create_dataset("edge_offsets", data=offsets)
            g.create_dataset("edge_lengths", data=r.edge_lengths.astype(np.float64))
            verts, offsets = pack_rings(r.free_rings)
            g.create_dataset("free_vertices", data=verts)
            g.create_dataset("free_offsets", data=offsets)


def read_routers(path) -> dict[str, RouterGraph]:
    out = {}
    with open_artefact(path, ROUTERS) as f:
        if "maps" not in f:
            raise GnnnavError(f"{path}: missing group /maps")
        try:
            for mid, g in f["maps"].items():
                where = f"{path}:/maps/{mid}"
                need = ("router_positions", "router_edges", "skeleton_vertices", "skeleton_edges", "triangles")
                for ds in need:
                    if ds not in g:
                        raise GnnnavError(f"{where}: missing dataset '{ds}'")
                if "clearance" not in g.attrs:
                    raise GnnnavError(f"{where}: missing attribute 'clearance'")
                pos = np.asarray(g["router_positions"][()], np.float64)
                edges = np.asarray(g["router_edges"][()], np.int64).reshape(-1, 2)
                if pos.ndim != 2 or pos.shape[1] != 2 or len(pos) == 0:
                    raise GnnnavError(f"{where}/router_positions: expected shape (M, 2) with M >= 1, got {pos.shape}")
                if edges.size and (edges.min() < 0 or edges.max() >= len(pos)):
                    raise GnnnavError(f"{where}/router_edges: indices must lie in [0, {len(pos)})")
                free = _rings(g, "free", where)
                paths = _rings(g, "edge", where)
                if paths and len(paths) != len(edges):
                    raise GnnnavError(f"{where}/edge_offsets: {len(paths)} polylines for {len(edges)} router edges")
                if not paths:  # another tool's file: straight router edges
                    paths = [pos[list(e)] for e in edges]
                stats = {k: _attr_plain(v) for k, v in g.attrs.items() if k != "clearance"}
                out[mid] = RouterGraph(
                    mid, float(g.attrs["clearance"]), pos, edges,
                    np.asarray(g["skeleton_vertices"][()], np.float64).reshape(-1, 2),
                    np.asarray(g["skeleton_edges"][()], np.int64).reshape(-1, 2),
                    np.asarray(g["triangles"][()], np.float64).reshape(-1, 3, 2),
                    free, paths, stats,
                )
        except (OSError, KeyError, ValueError) as e:
            raise GnnnavError(f"{path}: corrupt or truncated HDF5 data: {_first_line(e)}") from None
    if not out:
        raise GnnnavError(f"{path}: the file holds no router graphs")
    return out


def _rings(g, prefix: str, where: str) -> list[np.ndarray]:
    if f"{prefix}_vertices" in g and f"{prefix}_offsets" in g:
        return unpack_rings(g[f"{prefix}_vertices"][()], np.asarray(g[f"{prefix}_offsets"][()], np.int64), where)
    return []


def _first_line(e: BaseException) -> str:
    return (str(e).strip().splitlines() or [type(e).__name__])[0]


def _attr_str(obj, key: str) -> str | None:
    v = obj.attrs.get(key)
    if v is None:
        return None
    return v.decode() if isinstance(v, bytes) else str(v)


def _attr_plain(v):
    if isinstance(v, bytes):
        return v.decode()
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, np.ndarray):
        return v.tolist()
    return v


def write_rollouts(path, episodes, config_sha256: str, inputs: dict[str, str], run_attrs: dict,
                   input_sha256: dict[str, str] | None = None) -> None:
    """``episodes``: stages.rollout.Episode objects; ``run_attrs`` go on the root (robots, seed, ...)."""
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
            for name in EPISODE_ARRAYS + ("expert_waypoints",):
                if getattr(ep, name) is not None:
                    g.create_dataset(name, data=getattr(ep, name), compression="gzip", compression_opts=4, shuffle=True)


def read_rollouts(path):
    """All episodes of a rollouts file, as stages.rollout.Episode objects, plus the root attributes."""
    from stages.rollout import Episode

    out = []
    with open_artefact(path, ROLLOUTS) as f:
        root = {k: _attr_plain(v) for k, v in f.attrs.items()}
        if "episodes" not in f:
            raise GnnnavError(f"{path}: missing group /episodes")
        try:
            for eid, g in f["episodes"].items():
                where = f"{path}:/episodes/{eid}"
                for name in EPISODE_ARRAYS:
                    if name not in g:
                        raise GnnnavError(f"{where}: missing dataset '{name}'")
                for key in ("map_id", "radius", "dt", "horizon", "reach_tolerance", "policy"):
                    if key not in g.attrs:
                        raise GnnnavError(f"{where}: missing attribute '{key}'")
                arrays = {name: g[name][()] for name in EPISODE_ARRAYS}
                arrays["expert_waypoints"] = g["expert_waypoints"][()] if "expert_waypoints" in g else None
                T = len(arrays["controls"])
                if arrays["positions"].shape[0] != T + 1 or arrays["assignment"].shape[0] != T:
                    raise GnnnavError(f"{where}: positions must have T+1 rows and assignment T rows (T = {T} controls)")
                known = {"map_id", "robot", "radius", "dt", "horizon", "reach_tolerance", "success", "policy", "failure", "steps"}
                out.append(Episode(
                    eid, _attr_str(g, "map_id"), _attr_str(g, "robot") or "disk", float(g.attrs["radius"]), float(g.attrs["dt"]),
                    int(g.attrs["horizon"]), float(g.attrs["reach_tolerance"]), _attr_str(g, "policy"),
                    failure=_attr_str(g, "failure") or "",
                    attrs={k: _attr_plain(v) for k, v in g.attrs.items() if k not in known},
                    **arrays,
                ))
        except (OSError, KeyError, ValueError) as e:
            raise GnnnavError(f"{path}: corrupt or truncated HDF5 data: {_first_line(e)}") from None
    return out, root


DATASET_ARRAYS = ("routers", "router_edges", "targets", "positions", "labels", "robot_router", "target_router", "robot_target",
                  "robot_reached", "target_reached")


def write_dataset(path, episodes: list[dict], config_sha256: str, inputs: dict[str, str], run_attrs: dict,
                  append: bool = False, input_sha256: dict[str, str] | None = None) -> None:
    """Write dataset episodes (dicts of DATASET_ARRAYS plus 'id', 'map_id', 'dagger_round', 'source').

    With ``append`` the existing file's episodes are kept untouched and the new
    ones added; the result still replaces the file atomically.
    """
    import shutil

    import h5py

    path = Path(path)
    if append and path.exists():
        open_artefact(path, DATASET).close()
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
        os.close(fd)
        try:
            shutil.copyfile(path, tmp)
            with h5py.File(tmp, "a") as f:
                _dataset_groups(f["episodes"], episodes)
            _publish(tmp, path)
        except BaseException:
            if os.path.exists(tmp):
                os.unlink(tmp)
            raise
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
    with open_artefact(path, DATASET) as f:
        root = {k: _attr_plain(v) for k, v in f.attrs.items()}
        if "episodes" not in f:
            raise GnnnavError(f"{path}: missing group /episodes")
        try:
            for eid, g in f["episodes"].items():
                r = int(g.attrs.get("dagger_round", 0))
                if max_round is not None and r > max_round:
                    continue
                missing = [n for n in DATASET_ARRAYS if n not in g]
                if missing:
                    raise GnnnavError(f"{path}:/episodes/{eid}: missing dataset '{missing[0]}'")
                ep = {n: g[n][()] for n in DATASET_ARRAYS}
                ep.update(id=eid, map_id=_attr_str(g, "map_id"), dagger_round=r, source=_attr_str(g, "source") or "",
                          live_rounds=int(g.attrs.get("live_rounds", len(ep["positions"]))))
                out.append(ep)
        except (OSError, KeyError, ValueError) as e:
            raise GnnnavError(f"{path}: corrupt or truncated HDF5 data: {_first_line(e)}") from None
    return out, root
