"""Map importers: MovingAI ``.map`` grids, ROS map_server occupancy images, polygon files.

Every importer returns ``list[MapData]`` with kind "imported", seed 0 and
provenance in ``attrs``. The workspace is [0, width] x [0, height]; free space is
that rectangle minus the union of the obstacle rings.

Rings cannot carry holes, and blocked cells usually form one wall system (border
plus inner walls) whose "hole" is the whole walkable map. So holes are handled
by who owns them: an obstacle that reaches the map border is cut into hole-free
pieces (its holes are the rooms), while pockets enclosed by an obstacle that does
not reach the border are filled (nothing outside it can get in).

Shapes:
    ring: (n, 2) float64, counter-clockwise, first vertex not repeated.
"""

from __future__ import annotations

import json
import math
import numbers
from pathlib import Path

import numpy as np
import shapely
from scipy import ndimage
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components
from shapely.geometry import Polygon, box

from stages.artefacts import MapData, map_id
from stages.errors import GnnnavError
from stages.geometry.polygons import drop_short_edges, normalize_ring, polygon_rings, ring_area, validate_ring

SHORT_EDGE = 1e-6  # map units: an imported polygon's edges shorter than this are merged away (drop_short_edges)

# MovingAI terrain: 0 passable, 1 blocked, 2 not a terrain character.
_TERRAIN = np.full(256, 2, np.uint8)
_TERRAIN[list(b".GS")] = 0
_TERRAIN[list(b"@TOW")] = 1


def import_files(paths: list, imports, scale: float | None = None) -> list[MapData]:
    """Every map of the files, numbered 000000, 000001, ... in order (``imports``: the config section)."""
    maps = []
    for p in map(Path, paths):
        if not p.exists():
            raise GnnnavError(f"{p}: no such file")
        maps.extend(import_any(p, scale=scale, cell_size=imports.cell_size, units_per_meter=imports.ros_units_per_meter))
    for i, m in enumerate(maps):
        m.map_id = map_id(i)
    return maps


def import_any(path, scale: float | None = None, cell_size: float = 30.0, units_per_meter: float = 50.0) -> list[MapData]:
    """Import by suffix: .map (MovingAI), .yaml/.yml (ROS if it has 'image', else polygons), .json.

    ``scale`` (units per cell) overrides ``cell_size`` for .map and the derived
    ``units_per_meter * resolution`` for ROS; polygon files are already in units.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".map":
        return import_movingai(path, cell_size if scale is None else scale)
    if suffix in (".yaml", ".yml"):
        data = _load_yaml(path)
        if isinstance(data, dict) and "image" in data:
            return _ros(path, data, scale, units_per_meter)
        return _polygons(path, data)
    if suffix == ".json":
        return _polygons(path, _load_json(path))
    raise GnnnavError(f"{path}: unknown map format '{suffix}' (expected .map, .yaml, .yml or .json)")


def import_movingai(path, scale: float) -> list[MapData]:
    """One map from a MovingAI benchmark ``.map`` file; a cell is ``scale`` units wide."""
    path = Path(path)
    scale = _positive(scale, f"{path}: scale")
    blocked = read_movingai(path)
    h, w = blocked.shape
    rings, free_cells = _grid_rings(blocked, scale)
    _require_free(path, 0, free_cells)
    attrs = {"source": path.name, "format": "movingai", "scale": scale}
    return [MapData(map_id(0), w * scale, h * scale, "imported", 0, rings, attrs)]


def read_movingai(path) -> np.ndarray:
    """The blocked cells of a MovingAI ``.map`` file, (H, W) bool indexed [row, col], row 0 the top line."""
    path = Path(path)
    lines = [line.rstrip() for line in _read(path).splitlines()]
    keys = [("height", "a positive integer"), ("width", "a positive integer")]
    if not (lines and lines[0].split()[:1] == [b"height"]):  # 'type' is optional: some public files start at 'height'
        keys.insert(0, ("type", "a word"))
    header = {}
    for n, (key, what) in enumerate(keys):
        words = lines[n].split() if n < len(lines) else []
        ok = len(words) == 2 and words[0] == key.encode() and (key == "type" or words[1].isdigit() and int(words[1]) > 0)
        if not ok:
            raise GnnnavError(f"{path}:line {n + 1}: expected '{key} <{what}>', got {_shown(lines, n)}")
        header[key] = words[1]
    first = len(keys) + 1  # index of the first map row, after the 'map' line
    if len(lines) < first or lines[first - 1] != b"map":
        raise GnnnavError(f"{path}:line {first}: expected 'map', got {_shown(lines, first - 1)}")
    h, w = int(header["height"]), int(header["width"])
    rows = lines[first:first + h]
    if len(rows) < h:
        raise GnnnavError(f"{path}:line {len(lines) + 1}: expected {h} map rows (header says height {h}), the file ends after {len(rows)}")
    for r, row in enumerate(rows):
        if len(row) != w:
            raise GnnnavError(f"{path}:line {r + first + 1}: expected {w} characters (header says width {w}), got {len(row)}")
    extra = next((n for n in range(first + h, len(lines)) if lines[n]), None)
    if extra is not None:
        raise GnnnavError(f"{path}:line {extra + 1}: expected the end of the file after {h} map rows")
    codes = _TERRAIN[np.frombuffer(b"".join(rows), np.uint8)].reshape(h, w)
    bad = np.argwhere(codes == 2)
    if len(bad):
        r, c = bad[0]
        raise GnnnavError(
            f"{path}:line {r + first + 1}: unexpected character {chr(rows[r][c])!r} in column {c + 1} "
            "(expected one of . G S passable, @ T O W blocked)"
        )
    return codes == 1


def grid_to_rings(blocked: np.ndarray, scale: float) -> list[np.ndarray]:
    """Obstacle rings covering the blocked cells of a grid, one edge per straight wall.

    Cell (row, col) is [col, col+1] x [H-1-row, H-row] times ``scale``: row 0 is
    the top, as in the picture. Blocked cells touching only at a corner count
    as joined (nothing passes between them); their rings touch at that point.
    See the module docstring for how holes are handled.

    Shapes: blocked (H, W) bool, indexed [row, col]; returns rings (n_k, 2)
    float64, CCW, with disjoint interiors.
    """
    return _grid_rings(np.asarray(blocked, dtype=bool), scale)[0]


# --- grids -------------------------------------------------------------------

_EIGHT = np.ones((3, 3), bool)


def _grid_rings(blocked: np.ndarray, scale: float) -> tuple[list[np.ndarray], int]:
    """``grid_to_rings`` plus the number of cells left free (pockets filled).

    Shapes: blocked (H, W) bool; returns rings (n_k, 2) float64 and an int.
    """
    g = np.ascontiguousarray(blocked[::-1])  # g[y, x] with y up
    h, w = g.shape
    # Blocked cells connect across corners (no robot fits through a corner), so
    # free regions connect only through edges.
    walls = ndimage.label(g, structure=_EIGHT)[0]
    attached = np.isin(walls, _rim_labels(walls))
    g = g | ndimage.binary_fill_holes(g & ~attached)
    # Free regions still missing the rim are holes of border-attached walls:
    # cut those walls along the middle of one row through each hole. Rows are
    # doubled so that the cut lies on a lattice line.
    free = ndimage.label(~g)[0]
    rim = set(_rim_labels(free).tolist())
    spans = [(s[0].start, s[0].stop - 1) for k, s in enumerate(ndimage.find_objects(free), 1) if s and k not in rim]
    rows = np.array(_stab(spans), dtype=np.int64)
    sever = np.zeros((2 * h + 1, w), bool)
    sever[2 * rows + 1] = attached[rows]
    xy, offsets, area2 = _trace(np.repeat(g, 2, axis=0), sever)
    shells = area2 > 0
    lengths = np.diff(offsets)[shells]
    verts = xy[np.repeat(shells, np.diff(offsets))] * [scale, 0.5 * scale]
    ends = np.cumsum(lengths).tolist()
    return [verts[a:b] for a, b in zip([0] + ends, ends)], int((~g).sum())


def _rim_labels(labels: np.ndarray) -> np.ndarray:
    """The nonzero labels on the array's outer rows and columns."""
    rim = np.unique(np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]]))
    return rim[rim > 0]


def _stab(intervals: list[tuple[int, int]]) -> list[int]:
    """Few integers such that every closed interval holds one (greedy by right end)."""
    out, last = [], -math.inf
    for lo, hi in sorted(intervals, key=lambda t: t[1]):
        if lo > last:
            last = hi
            out.append(hi)
    return out


def _trace(g: np.ndarray, sever: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Simple closed loops along the boundary of blocked cells, blocked side on the left.

    g[y, x] is the unit cell [x, x+1] x [y, y+1]. sever[k, x] cuts cell column x
    along the line y = k as if a zero-width gap ran there. Where two blocked
    cells meet only at a corner the loop turns right and so joins them, unless
    that makes it meet itself: then it turns left there, which splits it into
    loops touching at that point. On a cut line left turns keep the two sides
    apart. Collinear vertices are dropped.

    Shapes: g (Hg, Wg) bool, sever (Hg+1, Wg) bool; returns vertices (V, 2)
    int64 loop after loop, offsets (Q+1,) and doubled signed areas (Q,):
    shells > 0, holes < 0.
    """
    hg, wg = g.shape
    p = np.pad(g, 1)
    below, above, west, east = p[:-1, 1:-1], p[1:, 1:-1], p[1:-1, :-1], p[1:-1, 1:]
    # Unit edges by direction 0 +x, 1 +y, 2 -x, 3 -y: horizontal ones are
    # (Hg+1, Wg) [line y, cell x], vertical ones (Hg, Wg+1) [cell y, line x].
    edges = [above & (~below | sever), west & ~east, below & (~above | sever), east & ~west]
    hor, ver = edges[0] | edges[2], edges[1] | edges[3]
    touch_h = np.zeros((hg + 1, wg + 1), bool)
    touch_v = np.zeros_like(touch_h)
    touch_h[:, :-1] |= hor
    touch_h[:, 1:] |= hor
    touch_v[:-1] |= ver
    touch_v[1:] |= ver
    corner = touch_h & touch_v  # a straight run must stop where another edge meets it
    seg = [[], [], [], [], []]  # start x, start y, end x, end y, direction
    for d, e in enumerate(edges):
        line, a, b = _runs(e, corner) if d % 2 == 0 else _runs(e.T, corner.T)
        if d >= 2:
            a, b = b, a
        for acc, v in zip(seg, [(a, line, b, line), (line, a, line, b)][d % 2] + (np.full(len(line), d),)):
            acc.append(v)
    sx, sy, ex, ey, dirs = (np.concatenate(v).astype(np.int64) for v in seg)
    n = len(dirs)
    if n == 0:
        return np.zeros((0, 2), np.int64), np.zeros(1, np.int64), np.zeros(0, np.int64)
    start = sy * (wg + 1) + sx
    table = np.full((hg + 1) * (wg + 1) * 4, -1, np.int64)
    table[start * 4 + dirs] = np.arange(n)
    end = (ey * (wg + 1) + ex) * 4
    on_cut = sever.any(axis=1)
    first = np.where(on_cut[ey], 1, 3)  # left turn (+1) on cut lines, else right (+3)
    succ = np.full(n, -1, np.int64)
    for turn in (first, np.zeros(n, np.int64), 4 - first):  # then straight, then the other turn
        miss = succ < 0
        succ[miss] = table[end[miss] + (dirs[miss] + turn[miss]) % 4]
    if succ.min() < 0 or np.any(np.bincount(succ, minlength=n) != 1):
        raise RuntimeError("grid boundary tracing produced an open chain (bug)")
    by_start = np.argsort(start, kind="stable")
    twin = np.flatnonzero(start[by_start][1:] == start[by_start][:-1])
    s1, s2 = by_start[twin], by_start[twin + 1]  # two passes through a corner-to-corner vertex
    s1, s2 = s1[~on_cut[sy[s1]]], s2[~on_cut[sy[s1]]]
    for _ in range(8):  # touching points nest, so one round is expected
        lead = _leaders(succ)
        same = lead[s1] == lead[s2]
        if not same.any():
            break
        pred = np.empty(n, np.int64)
        pred[succ] = np.arange(n)
        succ[pred[s1[same]]], succ[pred[s2[same]]] = s2[same], s1[same]
    else:
        raise RuntimeError("grid boundary tracing could not separate touching loops (bug)")
    order = np.lexsort((_ranks(succ, lead), lead))
    offsets = np.concatenate([[0], np.flatnonzero(np.diff(lead[order])) + 1, [n]])
    xy = np.stack([sx[order], sy[order]], axis=1)
    loop_of = np.repeat(np.arange(len(offsets) - 1), np.diff(offsets))
    idx = np.arange(n)
    prev = np.where(idx == offsets[loop_of], offsets[loop_of + 1] - 1, idx - 1)
    nxt = np.where(idx == offsets[loop_of + 1] - 1, offsets[loop_of], idx + 1)
    area2 = np.add.reduceat(xy[:, 0] * xy[nxt, 1] - xy[nxt, 0] * xy[:, 1], offsets[:-1])
    u, v = xy - xy[prev], xy[nxt] - xy
    keep = u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0] != 0
    kept = np.add.reduceat(keep.astype(np.int64), offsets[:-1])
    return xy[keep], np.concatenate([[0], np.cumsum(kept)]), area2


def _leaders(succ: np.ndarray) -> np.ndarray:
    """Each member's cycle, named by its smallest member. Shapes: succ (N,) a permutation; returns (N,)."""
    n = len(succ)
    graph = csr_matrix((np.ones(n, bool), (np.arange(n), succ)), shape=(n, n))
    label = connected_components(graph, directed=True, connection="weak")[1]
    return np.unique(label, return_index=True)[1][label]


def _ranks(succ: np.ndarray, lead: np.ndarray) -> np.ndarray:
    """Position along each cycle from its leader on, by pointer jumping (list ranking).

    Shapes: succ (N,), lead (N,); returns (N,), increasing along ``succ``.
    """
    n = len(succ)
    tail = succ == lead  # the last member before coming back to the leader
    dist, jump = (~tail).astype(np.int64), np.where(tail, np.arange(n), succ)
    for _ in range(int(np.bincount(lead).max()).bit_length()):
        dist = dist + dist[jump]
        jump = jump[jump]
    return -dist


def _runs(e: np.ndarray, brk: np.ndarray):
    """Maximal runs of unit edges along axis 1, split at ``brk`` vertices.

    Shapes: e (L, K) bool, brk (L, K+1) bool; returns the line, first vertex
    and last vertex of each run, (R,) each.
    """
    joined = e[:, :-1] & e[:, 1:] & ~brk[:, 1:-1]
    first, last = e.copy(), e.copy()
    first[:, 1:] &= ~joined
    last[:, :-1] &= ~joined
    line, a = np.nonzero(first)
    _, b = np.nonzero(last)
    return line, a, b + 1


# --- ROS map_server ----------------------------------------------------------


def _ros(path: Path, data, scale: float | None, units_per_meter: float) -> list[MapData]:
    if not isinstance(data, dict):
        raise GnnnavError(f"{path}: expected a ROS map_server mapping with keys image, resolution, origin, ...")
    for key in ("image", "resolution", "origin", "occupied_thresh", "free_thresh", "negate"):
        if key not in data:
            raise GnnnavError(f"{path}: missing key '{key}' (ROS map_server YAML)")
    image = data["image"]
    if not isinstance(image, str) or not image:
        raise GnnnavError(f"{path}: key 'image' must be the image file name, got {image!r}")
    resolution = _positive(data["resolution"], f"{path}: key 'resolution' (metres per pixel)")
    origin = data["origin"]
    if not (isinstance(origin, list) and len(origin) == 3 and all(_is_number(v) for v in origin)):
        raise GnnnavError(f"{path}: key 'origin' must be [x, y, yaw] (numbers), got {origin!r}")
    occ, free = (_fraction(data[k], f"{path}: key '{k}'") for k in ("occupied_thresh", "free_thresh"))
    if free > occ:
        raise GnnnavError(f"{path}: key 'free_thresh' ({free}) must not exceed 'occupied_thresh' ({occ})")
    negate = data["negate"]
    if negate not in (0, 1):  # also admits true/false
        raise GnnnavError(f"{path}: key 'negate' must be 0 or 1, got {negate!r}")
    mode = data.get("mode", "trinary")
    if mode not in ("trinary", "scale", "raw"):
        raise GnnnavError(f"{path}: key 'mode' must be trinary, scale or raw, got {mode!r}")
    if scale is None:
        scale = _positive(units_per_meter, f"{path}: units_per_meter") * resolution
    scale = _positive(scale, f"{path}: scale")

    img_path = Path(image) if Path(image).is_absolute() else path.parent / image
    if not img_path.is_file():
        raise GnnnavError(f"{path}: key 'image': file {img_path} not found")
    from PIL import Image

    try:
        with Image.open(img_path) as im:
            v = np.asarray(im.convert("L"), dtype=np.float64)
    except Exception as e:  # Pillow raises several types for unreadable images
        raise GnnnavError(f"{path}: key 'image': cannot read {img_path} as an image ({_first_line(e)})") from None
    p = v / 255.0 if negate else (255.0 - v) / 255.0
    # Occupied (p > occupied_thresh) and unknown (in between) are both blocked:
    # unexplored space is not known to be safe to drive through.
    rings, free_cells = _grid_rings(~(p < free), scale)
    _require_free(path, 0, free_cells)
    h, w = p.shape
    # Our (0, 0) is the image's lower-left corner, which ROS puts at origin:
    # metres = origin + (x, y) * resolution / scale (before the yaw rotation).
    attrs = {
        "source": path.name, "format": "ros", "image": image, "scale": float(scale),
        "resolution": float(resolution), "origin_x": float(origin[0]), "origin_y": float(origin[1]),
        "origin_yaw": float(origin[2]),
    }
    return [MapData(map_id(0), w * scale, h * scale, "imported", 0, rings, attrs)]


# --- polygon files -----------------------------------------------------------


def _polygons(path: Path, data) -> list[MapData]:
    """Maps from ``{width, height, obstacles}``, a list of those, or ``{maps: [...]}``.

    Obstacles are lists of [x, y] vertices, either orientation, closed or not;
    they are clipped to the workspace and overlapping ones merged.
    """
    if isinstance(data, dict) and "maps" in data:
        entries = data["maps"]
        if not isinstance(entries, list) or not entries:
            raise GnnnavError(f"{path}: key 'maps' must be a non-empty list of maps")
    elif isinstance(data, dict):
        entries = [data]
    elif isinstance(data, list) and data:
        entries = data
    else:
        raise GnnnavError(f"{path}: expected a mapping {{width, height, obstacles}}, a list of them, or {{maps: [...]}}")
    out = []
    for i, m in enumerate(entries):
        where = f"{path}: maps[{i}]"
        if not isinstance(m, dict):
            raise GnnnavError(f"{where}: expected a mapping with width, height and obstacles")
        for key in ("width", "height"):
            if key not in m:
                raise GnnnavError(f"{where}: missing field '{key}' (a positive number)")
        width = _positive(m["width"], f"{where}.width")
        height = _positive(m["height"], f"{where}.height")
        obstacles = m.get("obstacles", [])
        if not isinstance(obstacles, list):
            raise GnnnavError(f"{where}.obstacles: expected a list of polygons")
        room = box(0.0, 0.0, width, height)
        parts = []
        for k, ring in enumerate(obstacles):
            try:
                arr = np.asarray(ring, dtype=np.float64)
            except (TypeError, ValueError):
                arr = None
            if arr is None or arr.ndim != 2 or arr.shape[1] != 2:
                raise GnnnavError(f"{where}.obstacles[{k}]: expected a list of [x, y] number pairs")
            parts.append(validate_ring(normalize_ring(arr), f"{where}.obstacles[{k}]").intersection(room))
        rings = _hole_free(shapely.union_all(parts), room) if parts else []
        rings = [r for r in (drop_short_edges(r, SHORT_EDGE) for r in rings) if len(r) >= 3 and abs(ring_area(r)) > 1e-9]
        covered = shapely.union_all([Polygon(r) for r in rings]) if rings else Polygon()
        _require_free(path, i, room.difference(covered).area)
        out.append(MapData(map_id(i), width, height, "imported", 0, rings, {"source": path.name, "format": "polygons"}))
    return out


def _hole_free(geom, room) -> list[np.ndarray]:
    """Rings of ``geom``: holes of parts touching the border kept by cutting those parts
    into horizontal bands through every hole, other holes filled."""
    rings = []
    for part in getattr(geom, "geoms", [geom]):
        if not isinstance(part, Polygon) or not part.interiors or not part.intersects(room.exterior):
            rings.extend(polygon_rings(part))
            continue
        x0, y0, x1, y1 = part.bounds
        # A line through a hole's middle height crosses its interior, so no band keeps it.
        cuts = sorted({(h.bounds[1] + h.bounds[3]) / 2 for h in part.interiors})
        for lo, hi in zip([y0] + cuts, cuts + [y1]):
            rings.extend(polygon_rings(part.intersection(box(x0, lo, x1, hi))))
    return rings


# --- shared helpers ----------------------------------------------------------


def _require_free(path: Path, index: int, free_area: float) -> None:
    if free_area <= 1e-9:
        raise GnnnavError(f"{path}: map {map_id(index)} has no free space (obstacles cover the whole workspace)")


def _read(path: Path) -> bytes:
    try:
        return path.read_bytes()
    except FileNotFoundError:
        raise GnnnavError(f"{path}: no such file") from None
    except OSError as e:
        raise GnnnavError(f"{path}: cannot read ({e.strerror or _first_line(e)})") from None


def _load_yaml(path: Path):
    import yaml

    try:
        return yaml.safe_load(_read(path))
    except yaml.MarkedYAMLError as e:
        mark = e.problem_mark or e.context_mark
        line = f":line {mark.line + 1}" if mark else ""
        raise GnnnavError(f"{path}{line}: invalid YAML ({e.problem or e.context})") from None
    except yaml.YAMLError as e:
        raise GnnnavError(f"{path}: invalid YAML ({_first_line(e)})") from None


def _load_json(path: Path):
    try:
        return json.loads(_read(path))
    except json.JSONDecodeError as e:
        raise GnnnavError(f"{path}:line {e.lineno}: invalid JSON ({e.msg})") from None
    except UnicodeDecodeError:
        raise GnnnavError(f"{path}: invalid JSON (not UTF-8 text)") from None


def _is_number(v) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isfinite(v)


def _positive(v, what: str) -> float:
    if not _is_number(v) or v <= 0:
        raise GnnnavError(f"{what} must be a positive number, got {v!r}")
    return float(v)


def _fraction(v, what: str) -> float:
    if not _is_number(v) or not 0 <= v <= 1:
        raise GnnnavError(f"{what} must be a number in [0, 1], got {v!r}")
    return float(v)


def _shown(lines: list[bytes], n: int) -> str:
    return repr(lines[n].decode("latin-1")) if n < len(lines) else "the end of the file"


def _first_line(e: BaseException) -> str:
    return (str(e).strip().splitlines() or [type(e).__name__])[0]
