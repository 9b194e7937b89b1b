"""Seeded instances: episode e with N robots uses map ``e % len(maps)`` and the generator
``SeedSequence([seed, N, e])`` for its starts and targets, so a given (maps, seed, N, e)
is the same instance for every policy, every shard and every executor."""

from __future__ import annotations

import numpy as np

from stages.errors import GnnnavError
from stages.geometry.points import pack_points


def sample_instance(space, n: int, radius: float, margin: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Starts and targets in the configuration free space, each set pairwise >= 2r + margin apart.

    Both come from the same space the planner uses, so every target is reachable
    and all robots can rest on targets at once. Shapes: returns (n, 2), (n, 2).
    """
    sep = 2 * radius + margin
    starts = pack_points(space, n, sep, rng)
    targets = pack_points(space, n, sep, rng)
    if len(starts) < n or len(targets) < n:
        raise GnnnavError(f"cannot place {n} robots and targets {sep:g} apart in this map; use fewer robots")
    return starts, targets


def shard_episodes(count: int, shard: tuple[int, int] | None) -> list[int]:
    ids = list(range(count))
    return ids if shard is None else [e for e in ids if e % shard[1] == shard[0]]


def instance_rng(seed: int, robots: int, episode: int) -> np.random.Generator:
    """Starts and targets of episode ``episode`` with ``robots`` robots: the same for every policy."""
    return np.random.default_rng(np.random.SeedSequence([seed, robots, episode]))


def episode_name(robots: int, episode: int) -> str:
    return f"n{robots:03d}-{episode:06d}"


HEADINGS = 1  # appended to an instance's seed key: headings have a stream of their own, so starts and targets stay the seed's


def start_headings(config, robot, seed: int, robots: int, episode: int) -> np.ndarray | None:
    """Initial headings (N,) of a seeded episode: uniform in [-pi, pi) from ``SeedSequence([seed, N, e,
    HEADINGS])`` when ``scenario.start_heading`` is random and the robot model is oriented (a car); None
    (facing +x) otherwise. Any heading is free of overlaps: a car's planning radius is at least its
    circumscribed radius (config check), starts are 2 r + margin apart and r + margin from obstacles."""
    if config.scenario.start_heading != "random" or not robot.oriented:
        return None
    rng = np.random.default_rng(np.random.SeedSequence([seed, robots, episode, HEADINGS]))
    return rng.uniform(-np.pi, np.pi, robots)


def seeded_instance(config, robot, space, seed: int, robots: int, episode: int):
    """Episode ``episode``'s seeded starts, targets (N, 2) and headings (N,) or None, in ``space`` (the map's
    configuration free space): what a rollout, ``instances generate`` and the Python env all draw."""
    starts, targets = sample_instance(space, robots, config.robot.radius, config.robot.margin, instance_rng(seed, robots, episode))
    return starts, targets, start_headings(config, robot, seed, robots, episode)


# --- instances as an artefact (stages.artefacts.instances): generated, from MovingAI .scen, a user's own ---------


def generate(config, maps, robots: int, episodes: list[int], seed: int, spaces=None):
    """The seeded instances a rollout draws without ``--instances``: episode e on map ``e % len(maps)``,
    with the headings ``start_headings`` draws (none for disks, or with ``scenario.start_heading: zero``)."""
    from stages.artefacts.instances import InstanceSet
    from stages.geometry.polygons import configuration_space
    from stages.sim.models import robot_model

    spaces = {} if spaces is None else spaces
    robot = robot_model(config)
    starts, targets, ids, headings = [], [], [], []
    for e in episodes:
        m = maps[e % len(maps)]
        if m.map_id not in spaces:
            spaces[m.map_id] = configuration_space(m.width, m.height, m.obstacles, config, m.map_id)[0]
        s, t, h = seeded_instance(config, robot, spaces[m.map_id], seed, robots, e)
        starts.append(s)
        targets.append(t)
        ids.append(m.map_id)
        headings.append(h)
    return InstanceSet(np.asarray(episodes, np.int64), ids, np.stack(starts), np.stack(targets), f"generated: seed {seed}",
                       None if headings[0] is None else np.stack(headings))


def check_instance(config, m, starts: np.ndarray, targets: np.ndarray, rows: list[str], space=None) -> None:
    """Refuse, naming the row, a start or target off the map, within an obstacle's clearance (outside the
    configuration free space), or closer than 2 r + margin to another start (target). ``rows[i]`` names
    where robot i's start and target came from. Shapes: starts, targets (N, 2)."""
    import shapely
    from scipy.spatial import cKDTree

    from stages.geometry.polygons import configuration_space

    if space is None:
        space = configuration_space(m.width, m.height, m.obstacles, config, m.map_id)[0]
    sep = 2 * config.robot.radius + config.robot.margin
    for what, p in (("start", starts), ("target", targets)):
        off = np.flatnonzero((p[:, 0] < 0) | (p[:, 1] < 0) | (p[:, 0] > m.width) | (p[:, 1] > m.height))
        if len(off):
            i = off[0]
            raise GnnnavError(f"{rows[i]}: {what} ({p[i, 0]:g}, {p[i, 1]:g}) is off map {m.map_id} "
                              f"({m.width:g} x {m.height:g})")
        out = np.flatnonzero(~shapely.covers(space, shapely.points(p)))
        if len(out):
            i = out[0]
            raise GnnnavError(f"{rows[i]}: {what} ({p[i, 0]:g}, {p[i, 1]:g}) is within an obstacle's clearance on map "
                              f"{m.map_id} (robot radius + margin = {config.robot.clearance:g}) or in a part of the free "
                              "space the routers leave out")
        pairs = cKDTree(p).query_pairs(sep * (1 - 1e-9), output_type="ndarray")
        if len(pairs):
            i, j = sorted(pairs[np.lexsort((pairs[:, 0], pairs[:, 1]))][0])
            d = float(np.linalg.norm(p[i] - p[j]))
            raise GnnnavError(f"{rows[j]}: {what} is {d:g} from the {what} of {rows[i]}; robots need 2 r + margin = {sep:g}")


def from_scen(config, paths: list, maps, robots: int):
    """MovingAI scenario files (version 1): one episode per file, its first ``robots`` rows (the MAPF
    convention: the instance with N agents is a scenario's first N), labels dropped. A row's cell (x, y),
    x the column and y the row from the top, becomes the cell's centre in map units; the row's map must be a
    map of ``maps`` imported from a ``.map`` of that name and size."""
    from pathlib import Path

    from stages.artefacts.instances import InstanceSet

    by_source = {}
    for m in maps:
        if m.attrs.get("format") == "movingai":
            by_source.setdefault(str(m.attrs.get("source")), m)
    if robots < 1:
        raise GnnnavError(f"--robots: expected a positive number, got {robots}")
    starts, targets, ids = [], [], []
    for path in paths:
        path = Path(path)
        try:
            lines = path.read_text().splitlines()
        except (OSError, UnicodeDecodeError) as e:
            raise GnnnavError(f"{path}: cannot read it as a text file ({type(e).__name__})") from None
        head = lines[0].split() if lines else []
        if head[:1] != ["version"]:
            raise GnnnavError(f"{path}:line 1: expected 'version 1' (a MovingAI .scen file), got {(lines or [''])[0][:40]!r}")
        if head != ["version", "1"]:
            raise GnnnavError(f"{path}:line 1: scenario {' '.join(head)} (this gnnnav reads version 1)")
        rows = [(n + 1, line) for n, line in enumerate(lines) if n and line.strip()]
        if len(rows) < robots:
            raise GnnnavError(f"{path}: {len(rows)} scenario rows, fewer than --robots {robots}")
        m, s, t, names = None, [], [], []
        for n, line in rows[:robots]:
            where = f"{path}:line {n}"
            f = line.split("\t") if "\t" in line else line.split()
            if len(f) != 9:
                raise GnnnavError(f"{where}: expected 9 fields (bucket, map, width, height, start x, start y, goal x, goal y, "
                                  f"optimal length), got {len(f)}")
            try:
                w, h, sx, sy, gx, gy = (int(v) for v in f[2:8])
            except ValueError:
                raise GnnnavError(f"{where}: width, height and the start and goal cells must be integers") from None
            name = Path(f[1].strip()).name
            mm = by_source.get(name)
            if mm is None:
                raise GnnnavError(f"{where}: map {name!r} is not in the maps file (import it with gnnnav maps import "
                                  f"{name}; it has {', '.join(sorted(by_source)) or 'no MovingAI maps'})")
            if m is not None and mm is not m:
                raise GnnnavError(f"{where}: map {name!r}, but the rows above are on {m.attrs.get('source')!r} (one map per file)")
            m, cell = mm, float(mm.attrs.get("scale", 0.0))
            if round(mm.width / cell) != w or round(mm.height / cell) != h:
                raise GnnnavError(f"{where}: the row says {name} is {w} x {h} cells, the imported map is "
                                  f"{round(mm.width / cell)} x {round(mm.height / cell)}")
            for x, y, what in ((sx, sy, "start"), (gx, gy, "goal")):
                if not (0 <= x < w and 0 <= y < h):
                    raise GnnnavError(f"{where}: {what} cell ({x}, {y}) is off the {w} x {h} map")
            s.append(((sx + 0.5) * cell, (h - sy - 0.5) * cell))
            t.append(((gx + 0.5) * cell, (h - gy - 0.5) * cell))
            names.append(where)
        s, t = np.array(s, np.float64), np.array(t, np.float64)
        check_instance(config, m, s, t, names)
        starts.append(s)
        targets.append(t)
        ids.append(m.map_id)
    shown = ", ".join(Path(p).name for p in paths[:3]) + (" ..." if len(paths) > 3 else "")
    return InstanceSet(np.arange(len(paths), dtype=np.int64), ids, np.stack(starts), np.stack(targets),
                       f"movingai scen: {shown} (first {robots} rows each)")


def from_user(config, path, maps, robots: int | None = None):
    """A user's own starts and targets, YAML or JSON::

        episodes:
          - map: "000000"          # a map id of the maps file (optional with one map)
            starts: [[x, y], ...]  # map units
            targets: [[x, y], ...] # as many as starts; unlabeled
            headings: [th, ...]    # optional: initial headings of the robots (cars), radians from +x

    Every episode needs the same number of robots (``robots``, if given, must match); headings are given
    for every episode or for none (then a rollout draws them as ``scenario.start_heading`` says)."""
    from pathlib import Path

    import yaml

    from stages.artefacts.instances import InstanceSet

    path = Path(path)
    try:
        doc = yaml.safe_load(path.read_text())
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as e:
        raise GnnnavError(f"{path}: cannot read it as YAML or JSON ({str(e).splitlines()[0][:100]})") from None
    eps = doc.get("episodes") if isinstance(doc, dict) else None
    if not isinstance(eps, list) or not eps:
        raise GnnnavError(f"{path}: expected a mapping with 'episodes': a non-empty list of {{map, starts, targets}}")
    by_id = {m.map_id: m for m in maps}
    starts, targets, ids, headings = [], [], [], []
    for k, ep in enumerate(eps):
        where = f"{path}: episodes[{k}]"
        if not isinstance(ep, dict) or not {"starts", "targets"} <= set(ep) or set(ep) - {"map", "starts", "targets", "headings"}:
            raise GnnnavError(f"{where}: expected a mapping with keys starts, targets, (optional with one map) map "
                              "and (optional) headings")
        mid = str(ep["map"]) if "map" in ep else (maps[0].map_id if len(maps) == 1 else None)
        if mid not in by_id:
            raise GnnnavError(f"{where}.map: " + (f"{mid!r} is not a map id of the maps file ({', '.join(list(by_id)[:6])})"
                                                  if mid is not None else "needed: the maps file has several maps"))
        pts = []
        for key in ("starts", "targets"):
            try:
                a = np.array(ep[key], np.float64)
            except (TypeError, ValueError):
                a = np.zeros((0, 3))
            if a.ndim != 2 or a.shape[1] != 2 or not len(a) or not np.isfinite(a).all():
                raise GnnnavError(f"{where}.{key}: expected a list of [x, y] pairs of numbers (map units)")
            pts.append(a)
        s, t = pts
        n = robots if robots is not None else (starts[0].shape[0] if starts else len(s))
        if len(s) != len(t) or len(s) != n:
            raise GnnnavError(f"{where}: {len(s)} starts and {len(t)} targets; every episode needs {n} of each")
        check_instance(config, by_id[mid], s, t, [f"{where}.starts[{i}] / targets[{i}]" for i in range(len(s))])
        if ("headings" in ep) != ("headings" in eps[0]):
            raise GnnnavError(f"{where}.headings: give headings in every episode or in none (episodes[0] "
                              f"{'has' if 'headings' in eps[0] else 'has none'})")
        if "headings" in ep:
            try:
                h = np.array(ep["headings"], np.float64)
            except (TypeError, ValueError):
                h = np.zeros(0)
            if h.shape != (len(s),) or not np.isfinite(h).all():
                raise GnnnavError(f"{where}.headings: expected {len(s)} numbers (radians from +x), one per start")
            headings.append(h)
        starts.append(s)
        targets.append(t)
        ids.append(mid)
    return InstanceSet(np.arange(len(eps), dtype=np.int64), ids, np.stack(starts), np.stack(targets), f"user: {path.name}",
                       np.stack(headings) if headings else None)
