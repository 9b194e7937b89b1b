"""Oriented rectangles (a car's footprint): corners, and exact overlap tests against another
rectangle and against polygon edges, compiled with numba for the collision judge.

A rectangle is its centre (cx, cy), heading th (radians, along its length) and half extents
(hl along the heading, hw across). Overlap means a shared area deeper than ``tol`` (touching
is not a collision), the same rule as the disk judge.
"""

from __future__ import annotations

import numba as nb
import numpy as np


def corners(center: np.ndarray, heading: np.ndarray, length: float, width: float) -> np.ndarray:
    """Counter-clockwise corners. Shapes: center (..., 2), heading (...) -> (..., 4, 2)."""
    c, s = np.cos(heading)[..., None], np.sin(heading)[..., None]
    along = np.concatenate([c, s], axis=-1) * (length / 2)
    across = np.concatenate([-s, c], axis=-1) * (width / 2)
    center = np.asarray(center, float)
    return np.stack([center + along - across, center + along + across, center - along + across, center - along - across], axis=-2)


@nb.njit(cache=True, inline="always")
def _project(cx, cy, c, s, hl, hw, ax, ay):
    """Centre and half width of a rectangle's projection on the unit axis (ax, ay)."""
    mid = cx * ax + cy * ay
    half = hl * abs(c * ax + s * ay) + hw * abs(-s * ax + c * ay)
    return mid, half


@nb.njit(cache=True)
def rects_overlap(ax_, ay_, ath, bx, by, bth, hl, hw, tol):
    """Two equal rectangles share area deeper than ``tol`` (separating axis theorem on their four axes)."""
    ca, sa, cb, sb = np.cos(ath), np.sin(ath), np.cos(bth), np.sin(bth)
    for k in range(4):
        if k == 0:
            ux, uy = ca, sa
        elif k == 1:
            ux, uy = -sa, ca
        elif k == 2:
            ux, uy = cb, sb
        else:
            ux, uy = -sb, cb
        ma, ha = _project(ax_, ay_, ca, sa, hl, hw, ux, uy)
        mb, hb = _project(bx, by, cb, sb, hl, hw, ux, uy)
        if abs(ma - mb) >= ha + hb - tol:
            return False
    return True


@nb.njit(cache=True)
def rect_hits_segment(cx, cy, c, s, hl, hw, px, py, qx, qy):
    """The segment p-q meets the open rectangle (centre, heading cos/sin, half extents): clip the
    segment in the rectangle's own frame (Liang-Barsky)."""
    x0, y0 = (px - cx) * c + (py - cy) * s, -(px - cx) * s + (py - cy) * c
    x1, y1 = (qx - cx) * c + (qy - cy) * s, -(qx - cx) * s + (qy - cy) * c
    dx, dy = x1 - x0, y1 - y0
    t0, t1 = 0.0, 1.0
    for k in range(4):
        if k == 0:
            p, q = -dx, x0 + hl
        elif k == 1:
            p, q = dx, hl - x0
        elif k == 2:
            p, q = -dy, y0 + hw
        else:
            p, q = dy, hw - y0
        if p == 0.0:
            if q <= 0.0:
                return False
        else:
            r = q / p
            if p < 0.0:
                t0 = max(t0, r)
            else:
                t1 = min(t1, r)
            if t0 >= t1:
                return False
    return True
