"""Pictures of maps and router graphs (matplotlib, headless)."""

from __future__ import annotations

import io
import math

import numpy as np

from stages.artefacts import MapData, RouterGraph
from stages.errors import GnnnavError


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _panels(n: int):
    """A figure with n map panels, three per row; unused panels hidden."""
    plt = _pyplot()
    cols = min(n, 3)
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(5.2 * cols, 5.4 * rows), squeeze=False)
    for ax in axes.flat[n:]:
        ax.axis("off")
    return fig, axes.flat[:n]


def _png(fig, dpi: int) -> bytes:
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    _pyplot().close(fig)
    return buf.getvalue()


def render_maps(maps: list[MapData], graphs: dict[str, RouterGraph] | None = None, dpi: int = 110) -> bytes:
    """PNG bytes with one panel per map: obstacles, configuration free space,
    triangulation, skeleton, routers and router edges (when ``graphs`` is given)."""
    from matplotlib.collections import LineCollection, PolyCollection

    fig, axes = _panels(len(maps))
    for ax, m in zip(axes, maps):
        _draw_map(ax, m)
        g = graphs.get(m.map_id) if graphs else None
        title = f"{m.map_id} ({m.kind}, {len(m.obstacles)} obstacles)"
        if g is not None:
            if len(g.triangles):
                ax.add_collection(PolyCollection(list(g.triangles), facecolors="none", edgecolors="#7aa6d8", lw=0.3))
            for ring in g.free_rings:
                closed = np.vstack([ring, ring[:1]])
                ax.plot(closed[:, 0], closed[:, 1], color="0.3", lw=0.6, ls="--")
            sv, se = g.skeleton_vertices, g.skeleton_edges
            if len(se):
                ax.add_collection(LineCollection(sv[se], colors="#d9534f", lw=0.7, alpha=0.8))
            ax.add_collection(LineCollection(g.edge_paths, colors="black", lw=1.0, alpha=0.7))
            p = g.router_positions
            ax.scatter(p[:, 0], p[:, 1], s=42, c="#f0ad4e", edgecolors="black", zorder=5, lw=0.8)
            title += f": {len(p)} routers, {len(g.router_edges)} edges"
        ax.set_title(title, fontsize=9)
    return _png(fig, dpi)


def _draw_map(ax, m: MapData):
    from matplotlib.collections import PolyCollection

    ax.add_collection(PolyCollection([r for r in m.obstacles], facecolors="0.6", edgecolors="0.4", lw=0.5))
    ax.plot([0, m.width, m.width, 0, 0], [0, 0, m.height, m.height, 0], color="0.2", lw=1.0)
    ax.set_xlim(-0.02 * m.width, 1.02 * m.width)
    ax.set_ylim(-0.02 * m.height, 1.02 * m.height)
    ax.set_aspect("equal")
    ax.tick_params(labelsize=7)


def _draw_graph(ax, g: RouterGraph | None, size: float = 18) -> None:
    """Router edges (their polylines) and routers, under everything else."""
    from matplotlib.collections import LineCollection

    if g is None:
        return
    ax.add_collection(LineCollection(g.edge_paths, colors="#d08c1c", lw=0.8, alpha=0.5, zorder=2))
    p = g.router_positions
    ax.scatter(p[:, 0], p[:, 1], s=size, c="#f0ad4e", edgecolors="black", lw=0.5, zorder=3)


def _status(ep) -> str:
    from stages.evaluate.failures import failure_kind

    return "success" if ep.success else failure_kind(ep)


def render_trajectories(episodes, maps: dict[str, MapData], graphs: dict[str, RouterGraph] | None = None, dpi: int = 110) -> bytes:
    """PNG with one panel per episode: router graph, start (dot), path (line), end (ring), targets (red
    squares, filled when held at the end), and how the episode ended in the title."""
    from matplotlib.patches import Circle
    from matplotlib.patches import Polygon as Patch

    from stages.evaluate.failures import robot_status
    from stages.geometry.rects import corners

    fig, axes = _panels(len(episodes))
    cmap = _pyplot().get_cmap("tab20")
    for ax, ep in zip(axes, episodes):
        m = maps[ep.map_id]
        _draw_map(ax, m)
        _draw_graph(ax, graphs.get(ep.map_id) if graphs else None)
        t = ep.targets
        _, held, _ = robot_status(ep.positions[-1], t, ep.reach_tolerance)
        ax.scatter(t[:, 0], t[:, 1], marker="s", s=22, c=np.where(held, "red", "none"), edgecolors="red", zorder=4)
        car = ep.robot == "car" and ep.headings is not None
        for i in range(ep.positions.shape[1]):
            xy = ep.positions[:, i]
            c = cmap(i % 20)
            ax.plot(xy[:, 0], xy[:, 1], color=c, lw=1.0)
            if car:  # the rectangle at the start (filled) and at the end (outline), front edge dark
                for k, fill in ((0, True), (-1, False)):
                    box = corners(xy[k], ep.headings[k, i], ep.attrs["length"], ep.attrs["width"])
                    ax.add_patch(Patch(box, closed=True, fill=fill, color=c, alpha=0.5 if fill else 1.0, lw=1.2))
                    ax.plot(box[:2, 0], box[:2, 1], color="black", lw=1.5)
            else:
                ax.add_patch(Circle(xy[0], ep.radius, color=c, alpha=0.5))
                ax.add_patch(Circle(xy[-1], ep.radius, fill=False, ec=c, lw=1.2))
        ax.set_title(f"episode {ep.episode_id} on map {ep.map_id}: {ep.policy}, N={len(t)}, {len(ep.controls)} steps, {_status(ep)}", fontsize=8)
    return _png(fig, dpi)


def frame_waypoints(ep) -> np.ndarray | None:
    """(T, N, 2) the point each robot drove toward at each step: the GNN's output (trace, held for H0
    steps) or the expert's waypoint; None when the file holds neither."""
    if ep.trace:
        T = max(len(ep.controls), 1)
        return np.repeat(ep.trace["waypoints"], ep.trace["comm_interval"], axis=0)[:T].astype(float)
    return ep.expert_waypoints


def render_gif(ep, m: MapData, graph: RouterGraph | None = None, every: int = 2, dpi: int = 100, max_frames: int = 200,
               trail: int = 120) -> bytes:
    """Animated GIF of one episode (Pillow writer), 700 x 700 px at the default dpi: the router graph, a
    fading trail of the last ``trail`` steps per robot (one colour each), each robot's waypoint as an
    arrow, targets filled while held, step counter and how the episode ended. One frame every ``every``
    steps, fewer where the episode would need more than ``max_frames`` frames (each frame is a redraw)."""
    import os
    import tempfile

    from matplotlib.animation import FuncAnimation, PillowWriter
    from matplotlib.collections import LineCollection
    from matplotlib.patches import Circle

    from stages.evaluate.failures import robot_status

    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 7))
    fig.subplots_adjust(left=0.07, right=0.98, bottom=0.05, top=0.94)
    _draw_map(ax, m)
    _draw_graph(ax, graph, 24)
    t, P, N = ep.targets, ep.positions, len(ep.targets)
    boxes = ax.scatter(t[:, 0], t[:, 1], marker="s", s=40, c="none", edgecolors="red", lw=1.2, zorder=8)
    cmap = plt.get_cmap("tab20")
    colours = np.array([cmap(i % 20) for i in range(N)])
    trails = ax.add_collection(LineCollection([], lw=1.6, zorder=5))
    arrows = ax.add_collection(LineCollection([], lw=1.0, colors=colours, zorder=6))
    heads = ax.scatter(np.full(N, np.nan), np.full(N, np.nan), marker="x", s=22, c=colours, lw=1.2, zorder=6)
    car = ep.robot == "car" and ep.headings is not None
    if car:  # rectangles with their heading: a dark front edge
        from matplotlib.patches import Polygon as Patch

        from stages.geometry.rects import corners

        box = lambda k: corners(P[k], ep.headings[k], ep.attrs["length"], ep.attrs["width"])  # (N, 4, 2)
        disks = [ax.add_patch(Patch(box(0)[i], closed=True, color=colours[i], alpha=0.9, zorder=7)) for i in range(N)]
        fronts = ax.add_collection(LineCollection(box(0)[:, :2], colors="black", lw=2.0, zorder=7))
    else:
        disks = [ax.add_patch(Circle(P[0, i], ep.radius, color=colours[i], alpha=0.9, zorder=7)) for i in range(N)]
    goal = frame_waypoints(ep)
    title = ax.set_title("", fontsize=10)
    every = max(every, -(-len(P) // max_frames))
    frames = sorted(set(range(0, len(P), every)) | {len(P) - 1})
    end = "success" if ep.success else f"fails: {_status(ep)}"

    def draw(k):
        a = max(0, k - trail)
        seg = np.stack([P[a:k], P[a + 1: k + 1]], axis=2) if k > a else np.zeros((0, N, 2, 2))  # (S, N, 2, 2)
        fade = np.linspace(0.1, 1.0, len(seg))[:, None].repeat(N, 1).reshape(-1)
        rgba = np.tile(colours, (len(seg), 1))
        rgba[:, 3] = fade
        trails.set_segments(seg.reshape(-1, 2, 2))
        trails.set_color(rgba)
        if goal is not None and len(goal):
            w = goal[min(k, len(goal) - 1)]
            arrows.set_segments(np.stack([P[k], w], axis=1))
            heads.set_offsets(w)
        _, held, _ = robot_status(P[k], t, ep.reach_tolerance)
        # over the robots: a held target as a small filled square on its robot, a free one as an outline
        boxes.set_facecolors(np.where(held[:, None], [[1.0, 0, 0, 1.0]], [[0, 0, 0, 0.0]]))
        boxes.set_edgecolors(np.where(held[:, None], [[1.0, 1.0, 1.0, 1.0]], [[1.0, 0, 0, 1.0]]))
        boxes.set_sizes(np.where(held, 18.0, 40.0))
        if car:
            b = box(k)
            for i, d in enumerate(disks):
                d.set_xy(b[i])
            fronts.set_segments(b[:, :2])
        else:
            for i, d in enumerate(disks):
                d.center = P[k, i]
        title.set_text(f"episode {ep.episode_id} ({ep.policy}, N={N}) step {k}/{len(P) - 1}: {end}")
        return disks

    anim = FuncAnimation(fig, draw, frames=frames, blit=False)
    fd, tmp = tempfile.mkstemp(suffix=".gif")
    os.close(fd)
    try:
        anim.save(tmp, writer=PillowWriter(fps=20), dpi=dpi)
        with open(tmp, "rb") as f:
            data = f.read()
    finally:
        os.unlink(tmp)
    plt.close(fig)
    return data


def pick_episodes(eps, maps: list[MapData], episode_ids: list[str] | None, default_count: int, where: str, maps_where: str):
    """The episodes ``render`` draws (those named, else the first ``default_count``) and the maps by id."""
    by_id = {m.map_id: m for m in maps}
    if episode_ids:
        known = {e.episode_id: e for e in eps}
        missing = [i for i in episode_ids if i not in known]
        if missing:
            raise GnnnavError(f"{where}: no episode {missing[0]}")
        eps = [known[i] for i in episode_ids]
    else:
        eps = eps[:default_count]
    absent = [e.map_id for e in eps if e.map_id not in by_id]
    if absent:
        raise GnnnavError(f"{maps_where}: no map {absent[0]}, which the rollouts use; pass the maps file of that run")
    return eps, by_id


def pick_maps(maps: list[MapData], map_ids: list[str] | None, default_count: int, where: str) -> list[MapData]:
    """The maps ``render`` draws: those named, else the first ``default_count``."""
    if not map_ids:
        return maps[:default_count]
    by_id = {m.map_id: m for m in maps}
    missing = [i for i in map_ids if i not in by_id]
    if missing:
        raise GnnnavError(f"{where}: no map with id {missing[0]} (ids run {maps[0].map_id}..{maps[-1].map_id})")
    return [by_id[i] for i in map_ids]
