"""Point sets in a free space: seeded dart throwing, and who stands on a target.

Shapes: points (n, 2) float64.
"""

from __future__ import annotations

import numpy as np
import shapely
from shapely.geometry import Polygon


def pack_points(space: Polygon, n: int, sep: float, rng: np.random.Generator, tries: int = 40) -> np.ndarray:
    """Greedy dart throwing: up to ``n`` points in ``space`` pairwise >= ``sep`` apart.

    Shapes: returns (k, 2) with k <= n.
    """
    x0, y0, x1, y1 = space.bounds
    cand = rng.uniform((x0, y0), (x1, y1), size=(tries * n, 2))
    cand = cand[shapely.contains_xy(space, cand[:, 0], cand[:, 1])]
    chosen: list[np.ndarray] = []
    for p in cand:
        if not chosen or np.min(np.linalg.norm(np.asarray(chosen) - p, axis=1)) >= sep:
            chosen.append(p)
            if len(chosen) == n:
                break
    return np.asarray(chosen).reshape(-1, 2)


def reached(x: np.ndarray, targets: np.ndarray, tol: float) -> np.ndarray:
    """I_reach of section VI: robot within ``tol`` (d_s / 8) of some target. Shapes: (N, 2) -> (N,)."""
    return np.linalg.norm(x[:, None] - targets[None], axis=-1).min(axis=1) < tol


def clip_norm(v: np.ndarray, vmax: float) -> np.ndarray:
    """Vectors (..., 2) scaled down to length ``vmax`` where longer: the one speed limit of every policy and robot."""
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return np.where(n > vmax, v * (vmax / np.maximum(n, 1e-12)), v)
