"""MovingAI-style benchmark grids: random-obstacle, room, maze and game-like (cave) maps.

The families of the public multi-agent path-finding benchmark (movingai.com: ``random-32-32-10``,
``room-32-32-4``, ``maze-32-32-2``, game maps), drawn from a seeded generator so that a user can
measure a policy on such maps without downloading them. Each grid is written as a MovingAI
``.map`` file (``to_movingai``) and turned into polygons by the same importer that reads the real
files, so a generated map and its ``.map`` file give the same scene.

Every grid keeps only its largest 4-connected free region (the rest is filled), as the
benchmark's own maps do: an unreachable pocket holds no robot and no target.

Shapes: a grid is (H, W) bool, True = blocked, indexed [row, col] with row 0 at the top (the
file's first map row).
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from stages.config import GridMapsConfig

KINDS = ("random", "rooms", "maze", "game")
_FOUR = ndimage.generate_binary_structure(2, 1)


def draw(kind: str, rng: np.random.Generator, g: GridMapsConfig) -> np.ndarray:
    """One grid of ``kind`` with ``g.cells`` cells per side."""
    grid = {"random": _random, "rooms": _rooms, "maze": _maze, "game": _game}[kind](rng, g)
    return keep_largest_free(grid)


def keep_largest_free(grid: np.ndarray) -> np.ndarray:
    """The grid with every free cell outside its largest 4-connected free region blocked."""
    labels, n = ndimage.label(~grid, structure=_FOUR)
    if n <= 1:
        return grid.copy()
    sizes = np.bincount(labels.ravel())[1:]
    return labels != 1 + int(np.argmax(sizes))


def windows(grid: np.ndarray, size: int, count: int, rng: np.random.Generator, min_free: float = 0.5,
            tries: int = 200) -> list[tuple[int, int, np.ndarray]]:
    """Up to ``count`` benchmark-style scenes cut out of a large grid: ``size`` x ``size`` windows at seeded
    offsets, kept when at least ``min_free`` of their cells are free and connected (free cells outside the
    window's largest 4-connected region are blocked, as ``draw`` does), no two windows overlapping by more
    than a quarter. Shapes: grid (H, W) bool blocked -> (row, col, window (size, size) bool) each."""
    H, W = grid.shape
    out: list[tuple[int, int, np.ndarray]] = []
    if size > min(H, W):
        return out
    for _ in range(tries):
        if len(out) == count:
            break
        r, c = int(rng.integers(0, H - size + 1)), int(rng.integers(0, W - size + 1))
        if any(abs(r - r0) < size / 2 and abs(c - c0) < size / 2 for r0, c0, _ in out):
            continue
        win = keep_largest_free(grid[r:r + size, c:c + size])
        if (~win).mean() >= min_free:
            out.append((r, c, win))
    return out


def to_movingai(grid: np.ndarray) -> str:
    """The MovingAI ``.map`` text of a grid ('@' blocked, '.' free)."""
    h, w = grid.shape
    rows = ["".join("@" if b else "." for b in row) for row in grid]
    return "\n".join(["type octile", f"height {h}", f"width {w}", "map", *rows]) + "\n"


def _random(rng, g: GridMapsConfig) -> np.ndarray:
    """Each cell blocked with probability ``g.blocked`` (the benchmark's random-*-10 / -20 maps)."""
    return rng.random((g.cells, g.cells)) < g.blocked


def _rooms(rng, g: GridMapsConfig) -> np.ndarray:
    """Square rooms of ``g.room`` free cells behind one-cell walls, joined by ``g.door``-cell doors.

    The doors of a random spanning tree of the rooms are always open, so every room is reachable;
    each other wall between two rooms gets a door with probability ``g.extra_doors``.
    """
    c, r, pitch = g.cells, g.room, g.room + 1
    n = max(1, (c + 1) // pitch)  # rooms per side; the last wall may be the map border
    grid = np.zeros((c, c), bool)
    for k in range(1, n + 1):
        if k * pitch - 1 < c:
            grid[k * pitch - 1, :] = True
            grid[:, k * pitch - 1] = True
    grid[n * pitch:, :] = True
    grid[:, n * pitch:] = True
    walls = [((a, b), (a, b + 1)) for a in range(n) for b in range(n - 1)] + [((a, b), (a + 1, b)) for a in range(n - 1) for b in range(n)]
    tree = _spanning_tree(rng, n)
    for wall in walls:
        if wall in tree or rng.random() < g.extra_doors:
            _open_door(grid, wall, r, pitch, min(g.door, r), rng)
    return grid


def _open_door(grid, wall, r: int, pitch: int, width: int, rng) -> None:
    (a0, b0), (a1, b1) = wall
    at = int(rng.integers(0, r - width + 1))
    if a0 == a1:  # rooms side by side: the wall is a column
        col = (b0 + 1) * pitch - 1
        grid[a0 * pitch + at:a0 * pitch + at + width, col] = False
    else:
        row = (a0 + 1) * pitch - 1
        grid[row, b0 * pitch + at:b0 * pitch + at + width] = False


def _spanning_tree(rng, n: int) -> set:
    """The edges, as ((a, b), (a', b')) with the smaller cell first, of a random depth-first tree over an n x n lattice."""
    seen, stack, tree = {(0, 0)}, [(0, 0)], set()
    while stack:
        a, b = stack[-1]
        nxt = [(a + da, b + db) for da, db in ((0, 1), (1, 0), (0, -1), (-1, 0))
               if 0 <= a + da < n and 0 <= b + db < n and (a + da, b + db) not in seen]
        if not nxt:
            stack.pop()
            continue
        cell = nxt[int(rng.integers(len(nxt)))]
        seen.add(cell)
        stack.append(cell)
        tree.add(tuple(sorted([(a, b), cell])))
    return tree


def _maze(rng, g: GridMapsConfig) -> np.ndarray:
    """A perfect maze (depth-first backtracker) with ``g.corridor``-cell corridors and one-cell walls."""
    c, w, pitch = g.cells, g.corridor, g.corridor + 1
    n = max(1, (c - 1) // pitch)
    grid = np.ones((c, c), bool)
    for a in range(n):
        for b in range(n):
            grid[1 + a * pitch:1 + a * pitch + w, 1 + b * pitch:1 + b * pitch + w] = False
    for (a0, b0), (a1, b1) in _spanning_tree(rng, n):
        if a0 == a1:
            grid[1 + a0 * pitch:1 + a0 * pitch + w, (b0 + 1) * pitch] = False
        else:
            grid[(a0 + 1) * pitch, 1 + b0 * pitch:1 + b0 * pitch + w] = False
    return grid


def _game(rng, g: GridMapsConfig) -> np.ndarray:
    """Caves from a cellular automaton (the 4-5 rule), like the open, irregular game maps of the benchmark.

    Cells start blocked with probability ``g.cave_fill``; each of ``g.cave_steps`` steps blocks a
    cell when at least 5 of the 9 cells of its 3 x 3 block are blocked (outside the map counts as
    blocked).
    """
    grid = rng.random((g.cells, g.cells)) < g.cave_fill
    for _ in range(g.cave_steps):
        count = ndimage.convolve(grid.astype(np.int8), np.ones((3, 3), np.int8), mode="constant", cval=1)
        grid = count >= 5
    return grid
