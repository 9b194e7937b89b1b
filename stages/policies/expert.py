"""Graph-CAPT (Algorithm 2): the centralized expert the GNN imitates.

Each step, for every robot i and target j, the graph distance e_ij is the
shortest path in the router graph augmented with robot-router and
target-router edges for every visible pair (visibility judged in the space the
robots can actually occupy); the Hungarian method solves Eq. (1) on e_ij; each
robot's control u_i heads for the next position on its assigned path, and ORCA
modulates it (M) before the step.

Choices where the paper is silent (all in the ``capt`` config section):
* robot and target nodes are path endpoints, never relays: a path never passes
  through another robot's or target's node (robots move; relaying through them
  would make e_ij depend on where unrelated robots happen to be);
* ``direct_edges``: a robot that sees a target may drive straight to it;
* ``enter_relays``: a robot enters the graph at any node it sees, the routers' polyline vertices
  too, not only at routers. The lookahead heads past the first router for a vertex further on
  when it sees one; moving there, a robot could lose sight of that router, and with routers as
  the only entries its e_ij jumped to another route's (472 -> 675 units in a one-cell corridor of a
  random grid), sending it back: it rocked between the two for good. Entering at the vertex it
  heads for keeps its e_ij. On the paper's test maps it raised the expert's SR from 0.993 / 0.990
  to 1.000 / 1.000 at 5 / 15 robots (300 episodes), and it lowers about half of all e_ij there;
* ``lookahead``: the robot heads for the farthest of the next nodes on its path
  that it sees (string pulling, also past a node it does not see); this also moves a robot standing exactly on a
  router on to the next one instead of "heading" to its own position;
* ``reassign_every``: the assignment is recomputed every k steps (paper: 1);
* ``square_weight`` w: the Hungarian method minimizes sum(e + w e^2). With
  plain sums (w = 0, Eq. 1) a robot whose path runs past a robot parked on a
  target ties with handing that target over (the parked robot moving on), and
  the parked robot blocks a narrow passage for good; a small square term (the
  kind C-CAPT's e_k uses) breaks such ties toward the hand-off;
* ``switch_margin``: a new optimum replaces the current assignment only when it
  is that fraction cheaper, so near-ties do not flip every step;
* ``via_hold``: a robot keeps heading for its current router while the path
  through it is at most that much longer than the best one;
* ``pass_radius`` (an extension for cars, 0 disables it): a path node within that distance
  counts as passed, so the waypoint is the node after it; so does a node once a node after it was
  in sight. A car backing off a route corner it must turn at would otherwise be sent back to the
  corner (the leg after it is hidden from there) and undo its turn. With it the route is also
  kept while the assignment holds (no re-choice of the first router each step): a turning car
  swung between two routes. A kept route none of whose next nodes (nor the target after them) has
  been in sight for HIDDEN_STEPS steps is chosen afresh: a car that swung wide past a node was sent
  into the obstacle between. With ``hold_hidden`` the count starts again each time the car has come
  CLOSER nearer to the hidden node (a car turning toward the next leg loses sight of it for a while:
  one rocked at a corner, sent back and forth between a node and the next). Its labels taught the car
  GNN less (README, Car-like robots), so recipes/finetune-car.yaml leaves it off. A car whose centre
  strayed into an obstacle's margin (it sees nothing from there) plans from just outside it
  (``_into_view``);
* ``park_radius`` (an extension for cars, 0 disables it): a robot that close to its assigned
  target stops (u = 0; the waypoint, the label, stays the target). A car cannot drive onto a point
  off its axis: it circled its target within a few units, on it and off it again;
* ``carry_costs`` (an extension for cars): each e_ij is at most the one of the step before plus the
  distance the robot moved since (back to where it was, then on along that path: a bound on the
  true distance). Routers are few, and one going out of sight a few units off a corner more than
  doubled a car's e_ij (376 -> 814); two cars swapped targets every three steps that way and never
  arrived. The bound is dropped with the rest of the episode's memory (``forget``);
* ``handoff_after`` (an extension, 0 disables it): a robot whose cost-to-go has
  not dropped for that many steps while a robot parked on its target sits
  within a few radii swaps targets with it. A parked robot in a one-robot-wide
  passage otherwise blocks the robot behind it for good (ORCA cannot pass it,
  and Eq. 1 is indifferent to the swap, which costs the same). ``handoff_cone`` (degrees; 180: anywhere)
  asks the parked robot to lie that close to the direction of the stalled one's waypoint. A car
  turning on the spot stalls beside parked cars that are not in its way: swapped with them, the
  parked car had to leave and turn too, and a few cars passed the far targets round among themselves
  (cars: 60, configs/car.yaml);
* ``unjam`` (an extension, with ``handoff_after``): stalled robots that block one another in a
  cycle pass their targets round it, and one whose blocker is ahead on both ways backs away for
  YIELD_STEPS steps (``_unjam``). In one-lane corridors (one-cell mazes, one-cell doors) two robots
  met head-on at a corner and stood there for good: the graph distance ties the swap that would
  part them, so Eq. 1 never makes it. With it a hand-off also takes a parked robot that stands on the
  stalled one's straight way to its waypoint up to WAY_REACH radii off (one parked in the mouth of a
  one-cell door kept a robot rocking 45 units short of it, outside the few radii, for 6 000 steps), and
  the robot that takes the parked one's target backs away from it for YIELD_STEPS steps (it pressed the
  parked one into the corner of a one-lane maze, 1.5 units too far in to turn into the corridor it had
  to leave by);
* ``hold_ahead`` (an extension, on in configs/scale.yaml): a robot whose waypoint was a path point
  further on (the target, a node past the first) that went out of sight, and which now sees only a
  path node behind it (more than 90 degrees from that point), keeps heading on while it comes
  CLOSER nearer, for HIDDEN_STEPS steps without (as ``hold_hidden`` does for cars). In a crowd two
  such robots rocked for good: each step ORCA's turn from the way it came pushed the robot off a
  line that grazed a corner at the planning radius, the point went out of sight, it was sent back to
  the node behind it, from where it saw the point again (fresh seeds of the scale families: 1 of 64
  episodes at 100 robots, 1 of 32 at 300, 1 of 8 at 1000; docs/scale.md). Off by default: at the paper's sizes the expert does not
  rock, and the shipped models learned its labels without it;
* ``handoff_passing`` (an extension, with ``handoff_after``; on in configs/scale.yaml): a stalled robot hands
  off to a robot that stands stalled on its target on the way to another one, as it would to one parked
  there: they swap, so the one on the target stays and the stalled one heads for the other's target (with
  ``unjam``, backing away from it first). Eq. 1 ties that swap too, and neither other rule applies (the robot
  on the target is not parked, and the two need not block one another in a cycle): at a corridor mouth of a
  1000-robot scene a robot stalled over another's target and that one, just below it, stood still for good.
  Only a stalled one: handing off to robots still passing by, two robots passed two targets back and forth
  for good (1 of 64 episodes at 100 robots);
* ``spare_stuck`` (an extension, with ``unjam``; on in configs/scale.yaml): a robot that backed away from its
  blocker and is still within STILL of where it started (a wall behind it) is spared the next time the two
  jam, and the blocker backs away from it instead, as the GNN's give-way does (``_could_not``). In a 300-robot
  episode a robot pressed into the corner of a wall and an obstacle was told to back away into that corner
  every 22 steps, and the two stood for 1 900 steps;
* ``count_after_yield`` (an extension, with ``unjam``; on in configs/scale.yaml): a robot that took a parked
  robot's target and backs away from it is not stalled while it does, and its stall count starts from where it
  stands when it is done. Counted, those steps made it stalled again on its way back, before it could come nearer
  than where it had started, and it handed off to the other again: in a 1000-robot episode two robots passed two
  targets back and forth every 22 steps for good. Only after that hand-off: not counting every robot's backing
  away (``unjam``'s too) broke a 300-robot episode;

Router-router edges are the routers file's polylines; their interior vertices
join the graph as pass-through nodes, so each hop is a straight drivable segment.

Crowds (N >= CROWD_FROM robots, without ``carry_costs``): no N x N arrays. Each robot's candidate
targets are the CANDIDATES nearest ones (a grid of the targets, stages/geometry/spatial.py) plus the
one it is assigned; e_ij is computed for those only (``_crowd_costs``), exactly when the robot has
moved CROWD_REFRESH radii since its last exact search, every STALLED_EXACT steps while it makes no
progress, and whenever its paths no longer hold; in between, as the lengths of the paths it has,
through the routers it still sees (never shorter than e_ij; equal where straight). Eq. 1 is solved
on that sparse cost matrix by successive shortest paths with potentials kept from step to step
(``_sparse_assign``: exact on the sparse problem; the exact dense solve when it has no full
matching). A step whose lower bound from the kept potentials shows that no assignment can be
``switch_margin`` cheaper than the current one skips the solve: the dense rule would reject it too.
At the paper's sizes (N < CROWD_FROM) the dense path runs, unchanged.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba as nb
import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from stages.geometry.points import clip_norm
from stages.geometry.spatial import CROWD, block_reach, cell_of, keep_nearest, knn_points, point_grid, ring_cells
from stages.geometry.visibility import segment_free_grid, visibility_matrix
from stages.policies.giveway import back_away, chain, could_not_back
from stages.scenes.plan import MapPlan

BIG = 1e12  # finite stand-in for "no path" in the assignment
HIDDEN_STEPS = 10  # steps a kept route's next node may be out of sight before the route is chosen afresh (cars)
INTO_VIEW = 1.0  # how far past the visibility space's boundary a blind car plans from (cars)
CLOSER = 0.1  # what a car must gain on a hidden waypoint for its count to start again (capt.hold_hidden)
PASS_WALK = 64  # path nodes searched ahead of the first router for the passed one (cars, pass_radius > 0)
CROWD_FROM = CROWD  # robots per environment from which the sparse (crowd) assignment runs
CANDIDATES = 16  # nearest targets per robot in a crowd (plus its assigned one)
CROWD_REFRESH = 2.0  # radii a crowd robot moves between exact e_ij; on the way its paths are re-tested (_crowd_costs)
STALLED_EXACT = 5  # and every this many steps while it makes no progress (hand-offs read e_ij; kept paths had a robot
# trade two targets back and forth for 1 800 steps)
SPARSE_BIG = 1e7  # a candidate without a path (its assigned target only; others are left out)
YIELD_STEPS = 10  # steps a robot behind its blocker backs away (capt.unjam)
WAY_REACH = 8  # radii: with capt.unjam a parked robot this near that stands on a stalled robot's way hands off too (d_s = 80)


@dataclass
class CaptParams:
    speed: float  # max step length (speed x dt)
    direct: bool = True
    lookahead: int = 8
    reassign_every: int = 1
    square_weight: float = 0.0
    switch_margin: float = 0.0
    handoff_after: int = 0
    via_hold: float = 0.0
    radius: float = 10.0
    reach: float = 10.0
    pass_radius: float = 0.0
    park_radius: float = 0.0
    # A robot on a target keeps it and the others share the free ones (the learner's labeller with
    # learn.dagger_keep_parked): the Hungarian method would otherwise shift a chain of parked robots
    # on toward a far free target (with square_weight, several short moves beat one long one), a
    # label the GNN cannot follow: it never names an occupied target (PointerHead.blocked).
    keep_parked: bool = False
    handoff_cone: float = 180.0  # degrees (capt.handoff_cone)
    unjam: bool = False  # stalled robots blocking one another in a cycle pass their targets round (capt.unjam)
    enter_relays: bool = False  # a robot may enter the graph at a polyline vertex too (capt.enter_relays)
    carry_costs: bool = False
    hold_hidden: bool = False
    hold_ahead: bool = False  # capt.hold_ahead
    handoff_passing: bool = False  # capt.handoff_passing
    spare_stuck: bool = False  # capt.spare_stuck
    count_after_yield: bool = False  # capt.count_after_yield

    @staticmethod
    def from_config(config) -> "CaptParams":
        e = config.capt
        return CaptParams(config.step_length, e.direct_edges, e.lookahead, e.reassign_every, e.square_weight, e.switch_margin,
                          e.handoff_after, e.via_hold, config.robot.radius, config.reach_tolerance, e.pass_radius,
                          park_radius=e.park_radius, handoff_cone=e.handoff_cone, carry_costs=e.carry_costs,
                          hold_hidden=e.hold_hidden, unjam=e.unjam, enter_relays=e.enter_relays, hold_ahead=e.hold_ahead,
                          handoff_passing=e.handoff_passing, spare_stuck=e.spare_stuck,
                          count_after_yield=e.count_after_yield)


class ExpertBatch:
    """Graph-CAPT for B environments with N robots each, stepped together.

    The geometric work (visibility, e_ij, waypoints) runs in compiled kernels
    over the whole batch; only the Hungarian method is called per environment.
    Shapes: targets (B, N, 2); x (B, N, 2) -> u (B, N, 2), assignment (B, N).
    """

    name = "expert"

    def __init__(self, plans: list[MapPlan], targets: np.ndarray, p: CaptParams):
        self.p = p
        self.targets = np.ascontiguousarray(targets, np.float64)
        B, N = self.targets.shape[:2]
        self.node_off = np.cumsum([0] + [len(pl.nodes) for pl in plans]).astype(np.int64)
        self.edge_off = np.cumsum([0] + [len(pl.edges) for pl in plans]).astype(np.int64)
        self.nodes = np.ascontiguousarray(np.concatenate([pl.nodes for pl in plans]))
        self.edges = np.ascontiguousarray(np.concatenate([pl.edges for pl in plans]))
        # the nodes a robot may enter the graph at: the routers, or (enter_relays) every node, the routers'
        # polyline vertices too (the kernels try the first n_entries nodes)
        self.n_entries = np.array([len(pl.nodes) if p.enter_relays else pl.n_routers for pl in plans], np.int64)
        self.grid_meta = np.stack([pl.grid.meta for pl in plans])
        self.grid_start = np.concatenate([pl.grid.start for pl in plans])
        self.grid_items = np.concatenate([pl.grid.items for pl in plans])
        self.gs_off = np.cumsum([0] + [len(pl.grid.start) for pl in plans]).astype(np.int64)
        self.gi_off = np.cumsum([0] + [len(pl.grid.items) for pl in plans]).astype(np.int64)
        to_target, next_hop = zip(*(_target_trees(pl, t) for pl, t in zip(plans, self.targets)))
        self.to_target = np.ascontiguousarray(np.concatenate(to_target))  # (sum G, N)
        self.next_hop = np.ascontiguousarray(np.concatenate(next_hop))  # (sum G, N): local node, -1 target, -2 none
        self._last = None  # (positions, cost, via) of the previous distances() call
        self.forget()

    def forget(self) -> None:
        """Drop everything the expert remembers of the episode so far: its assignment (``switch_margin``),
        current routers (``via_hold``), stall counters and hand-offs (``handoff_after``). The next
        ``controls`` is what a fresh expert would say at those positions: a memoryless label.
        The cached e_ij stay (they depend on the positions only)."""
        B, N = self.targets.shape[:2]
        self.assignment = np.zeros((B, N), np.int64)
        self.started = np.zeros(B, bool)
        self.first = np.full((B, N), -2, np.int64)
        self.passed = np.full((B, N), -3, np.int64)  # the last path node counted as passed (pass_radius)
        self.hidden = np.zeros((B, N), np.int64)  # steps the kept route's next node has been out of sight (pass_radius)
        self.closest = np.full((B, N), np.inf)  # how near the car was to that hidden node when the count last started
        self.waypoints = None
        self.best_togo = np.full((B, N), np.inf)
        self.stalled = np.zeros((B, N), np.int64)
        self.frozen_until = np.zeros(B, np.int64)  # a hand-off holds the assignment for a while
        self.yield_until = np.zeros((B, N), np.int64)  # a robot backs away from yield_to until then (unjam)
        self.yield_to = np.zeros((B, N), np.int64)
        self.backed_from = np.full((B, N, 2), np.nan)  # where each robot stood when it last started backing away
        self.handed = np.zeros((B, N), bool)  # backing away after taking a parked robot's target (count_after_yield)
        self.carried = None  # (positions, e_ij) of the last step (carry_costs)
        self.steps = 0
        if not hasattr(self, "_crowd"):
            self._crowd = self._crowd_state() if self.crowd else None

    @property
    def crowd(self) -> bool:
        """The sparse path (module docstring): N >= CROWD_FROM robots, without ``carry_costs``."""
        return self.targets.shape[1] >= CROWD_FROM and not self.p.carry_costs

    def _crowd_state(self) -> dict:
        """What the crowd path keeps: target grids, each robot's candidates and their e_ij and first
        routers at its last position, and the solver's potentials and last matching (only hints: the
        optimum does not depend on them, so ``forget`` keeps them)."""
        B, N = self.targets.shape[:2]
        on = np.ones(N, np.bool_)
        K = min(CANDIDATES, N)
        entries = [self.nodes[self.node_off[b]:self.node_off[b] + self.n_entries[b]] for b in range(B)]
        return {"grids": [point_grid(self.targets[b], on, 1.0) for b in range(B)],
                "entry_grids": [point_grid(p, np.ones(len(p), np.bool_), 1.0) if len(p) else None for p in entries],
                "x": np.full((B, N, 2), np.nan), "x_exact": np.full((B, N, 2), np.nan), "cand": np.full((B, N, K + 1), -1, np.int64),
                "cost": np.full((B, N, K + 1), np.inf), "via": np.full((B, N, K + 1), -2, np.int64),
                "v": np.zeros((B, N)), "match": np.full((B, N), -1, np.int64), "solves": 0, "skips": 0, "dense": 0, "exact": 0}

    def distances(self, x: np.ndarray, active: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Graph distances e_ij (B, N, N) robot -> target, and each path's first router (-1: straight to the target).

        A robot exactly where it was at the previous call (parked on a target,
        or held still) keeps its row: e_ij depends only on its position.
        """
        B, N = x.shape[:2]
        x = np.ascontiguousarray(x, np.float64)
        active = np.ones(B, np.bool_) if active is None else active
        if self._last is None:
            self._last = (np.full_like(x, np.nan), np.full((B, N, N), np.inf), np.full((B, N, N), -2, np.int64))
        last_x, cost, via = self._last
        moved = np.any(x != last_x, axis=-1)
        cost[moved] = np.inf
        via[moved] = -2
        _batch_costs(x, self.targets, self.nodes, self.node_off, self.n_entries, self.edges, self.edge_off, self.grids(),
                     self.to_target, self.p.direct, active, moved, cost, via)
        self._last = (x.copy(), cost, via)
        return cost.copy(), via.copy()

    def controls(self, x: np.ndarray, active: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Unmodulated controls u (B, N, 2) and the assignment (B, N) for the active environments."""
        p = self.p
        B, N = x.shape[:2]
        active = np.ones(B, np.bool_) if active is None else np.asarray(active, np.bool_)
        if self.crowd:
            return self._crowd_controls(x, active)
        cost, via = self.distances(x, active)
        seen = np.ascontiguousarray(x, np.float64)  # where each robot plans from
        blind = active[:, None] & np.all(via == -2, axis=2)
        if blind.any():
            # a car's centre can stray into the margin around an obstacle, from where it sees no router:
            # it plans from the nearest point in view (it kept heading for a hidden node far off, into the obstacle)
            seen = seen.copy()
            _into_view(seen, blind, self.edges, self.edge_off)
            cost, via = self.distances(seen, active)
        if p.carry_costs:
            cost = self._carry(seen, cost, active)
        before = self.assignment.copy()
        rows = np.arange(N)
        todo = [b for b in np.flatnonzero(active)
                if not self.started[b] or (self.steps % p.reassign_every == 0 and self.steps >= self.frozen_until[b])]
        with np.errstate(invalid="ignore", over="ignore"):  # inf entries are replaced by BIG
            costs = np.where(np.isfinite(cost), cost + p.square_weight * cost ** 2, BIG) if todo else None
        for b in todo:
            c = costs[b] if not p.keep_parked else _parked_kept(costs[b], x[b], self.targets[b], p.reach)
            _, cols = linear_sum_assignment(c)
            if not self.started[b] or c[rows, cols].sum() < (1 - p.switch_margin) * c[rows, self.assignment[b]].sum():
                self.assignment[b] = cols
                self.started[b] = True
        self.best_togo[self.assignment != before] = np.inf
        if p.handoff_after > 0:
            self._handoff(x, np.take_along_axis(cost, self.assignment[:, :, None], axis=2)[:, :, 0], active,
                          lambda b, i, j: cost[b, i, j])
        a = self.assignment[:, :, None]
        return self._step(x, seen, before, np.take_along_axis(cost, a, axis=2)[:, :, 0], np.take_along_axis(via, a, axis=2)[:, :, 0], active)

    def _step(self, x, seen, before, togo, first_via, active):
        """Waypoints and controls from the assignment, each robot's e_ij to its assigned target
        (``togo``) and that path's first router (``first_via``), both (B, N)."""
        p = self.p
        if self.waypoints is None:
            self.waypoints = np.array(x, np.float64)
        same = self.assignment == before
        keep = same & (self.first >= 0)
        self.passed[~keep] = -3
        self.closest[~keep] = np.inf
        _batch_waypoints(seen, self.targets, self.assignment, same, keep, togo, first_via, self.first,
                         self.nodes, self.node_off, self.edges, self.edge_off, self.grids(), self.to_target, self.next_hop,
                         p.lookahead, p.via_hold, p.pass_radius, CLOSER if p.hold_hidden else np.inf, p.hold_ahead,
                         self.passed, self.hidden, self.closest, active, self.waypoints)
        self.steps += 1
        u = clip_norm(self.waypoints - x, p.speed)
        back_away(u, x, self.yield_until, self.yield_to, self.steps, p.speed, active)  # the waypoint, the label, stays the path's
        if p.park_radius > 0:
            u[np.linalg.norm(np.take_along_axis(self.targets, self.assignment[..., None], axis=1) - x, axis=-1) < p.park_radius] = 0.0
        u[~active] = 0.0
        return u, self.assignment.copy()

    def _crowd_controls(self, x: np.ndarray, active: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``controls`` for crowds (module docstring): candidate targets, sparse costs, sparse assignment."""
        p, st = self.p, self._crowd
        B, N = x.shape[:2]
        x = np.ascontiguousarray(x, np.float64)
        forced = np.where(self.started[:, None], self.assignment, st["match"])
        self._crowd_rows(x, active, np.any(x != st["x"], axis=-1), forced, cached=True)
        seen = x
        blind = active[:, None] & np.all(st["via"] == -2, axis=2)
        if blind.any():
            seen = x.copy()
            _into_view(seen, blind, self.edges, self.edge_off)
            self._crowd_rows(seen, active, blind, forced)
        before = self.assignment.copy()
        todo = [b for b in np.flatnonzero(active)
                if not self.started[b] or (self.steps % p.reassign_every == 0 and self.steps >= self.frozen_until[b])]
        for b in todo:
            cand, w = self._crowd_problem(b, x[b], forced[b])
            status, new, cur = _sparse_assign(cand, w, st["v"][b], st["match"][b], self.assignment[b], bool(self.started[b]),
                                              p.switch_margin)
            if status == 0:
                st["skips"] += 1
                continue
            if status < 0:  # no full matching among the candidates: the exact dense solve
                st["dense"] += 1
                cost, _ = self.distances(seen, active)
                with np.errstate(invalid="ignore", over="ignore"):
                    c = np.where(np.isfinite(cost[b]), cost[b] + p.square_weight * cost[b] ** 2, BIG)
                c = c if not p.keep_parked else _parked_kept(c, x[b], self.targets[b], p.reach)
                _, cols = linear_sum_assignment(c)
                rows = np.arange(N)
                new, cur = c[rows, cols].sum(), c[rows, self.assignment[b]].sum()
                st["match"][b] = cols
            else:
                st["solves"] += 1
                cols = st["match"][b]
            if not self.started[b] or new < (1 - p.switch_margin) * cur:
                self.assignment[b] = cols
                self.started[b] = True
        self.best_togo[self.assignment != before] = np.inf
        if p.handoff_after > 0:
            self._handoff(x, self._crowd_pick(seen, active)[0], active, self._crowd_cost)
        togo, fvia = self._crowd_pick(seen, active)
        return self._step(x, seen, before, togo, fvia, active)

    def _crowd_rows(self, x: np.ndarray, active: np.ndarray, rows: np.ndarray, forced: np.ndarray, cached: bool = False) -> None:
        """Recompute the candidates of the ``rows`` (B, N) robots at x and their e_ij; ``forced`` (B, N):
        a target each robot's candidates must hold (its assigned one; -1 none). ``cached``: a robot that
        holds it keeps its candidates and first routers, re-tested (``_crowd_costs``), until it is
        CROWD_REFRESH radii from where they were last computed exactly, or has made no progress for a
        multiple of STALLED_EXACT steps."""
        st = self._crowd
        missing = (forced >= 0) & ~np.any(st["cand"] == forced[:, :, None], axis=2)
        rows = (rows | missing) & active[:, None]
        with np.errstate(invalid="ignore"):  # never computed: nan, exact
            far = ~(np.linalg.norm(x - st["x_exact"], axis=-1) <= CROWD_REFRESH * self.p.radius)
        exact = missing | (not cached) | far | ((self.stalled > 0) & (self.stalled % STALLED_EXACT == 0))
        exact &= rows
        for b in np.flatnonzero(rows.any(axis=1)):
            e, meta, gs, gi = _environment(b, self.edges, self.edge_off, self.grids())
            o, G = self.node_off[b], self.node_off[b + 1]
            tm, ts, ti = st["grids"][b]
            nm, ns, ni = st["entry_grids"][b] or (np.zeros(5), np.zeros(1, np.int64), np.zeros(0, np.int64))
            _crowd_costs(x[b], self.targets[b], tm, ts, ti, forced[b], rows[b], exact[b], self.nodes[o:G], self.n_entries[b],
                         self.to_target[o:G], e, meta, gs, gi, self.p.direct, st["cand"][b], st["cost"][b], st["via"][b], nm, ns, ni)
            st["x"][b][rows[b]] = x[b][rows[b]]
            st["x_exact"][b][exact[b]] = x[b][exact[b]]
        st["exact"] += int(exact.sum())

    def _crowd_pick(self, seen: np.ndarray, active: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """e_ij and first router (B, N) of each robot's assigned target, from its candidates (recomputed
        for a robot whose target is not among them: a hand-off, or the dense fall-back)."""
        st, a = self._crowd, self.assignment
        missing = active[:, None] & ~np.any(st["cand"] == a[:, :, None], axis=2)
        if missing.any():
            self._crowd_rows(seen, active, missing, np.where(missing, a, -1))
        hit = st["cand"] == a[:, :, None]
        k = np.argmax(hit, axis=2)[:, :, None]
        ok = np.any(hit, axis=2)
        togo = np.where(ok, np.take_along_axis(st["cost"], k, axis=2)[:, :, 0], np.inf)
        fvia = np.where(ok, np.take_along_axis(st["via"], k, axis=2)[:, :, 0], -2)
        return togo, fvia

    def _crowd_problem(self, b: int, x: np.ndarray, forced: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Environment b's sparse problem: candidates (N, K+1) (-1: none) and weights e + w e^2. A candidate
        without a path drops out but for the forced one (SPARSE_BIG); with ``keep_parked`` a robot on a
        target has that one only, at 0, and the others lose it (as ``_parked_kept``)."""
        p, st = self.p, self._crowd
        cand, cost = st["cand"][b].copy(), st["cost"][b]
        with np.errstate(invalid="ignore", over="ignore"):
            w = cost + p.square_weight * cost ** 2
        bad = ~np.isfinite(w)
        is_forced = cand == forced[:, None]
        w = np.where(bad & is_forced, SPARSE_BIG, w)
        cand[bad & ~is_forced] = -1
        if p.keep_parked:
            N = len(x)
            near = cand[:, 0]
            i = np.flatnonzero((near >= 0) & (np.linalg.norm(self.targets[b][np.maximum(near, 0)] - x, axis=1) < p.reach))
            j = near[i]
            j, first = np.unique(j, return_index=True)  # a target two robots are on goes to the first
            i = i[first]
            taken = np.zeros(N, bool)
            taken[j] = True
            drop = taken[np.maximum(cand, 0)] & (cand >= 0)
            w = np.where(drop & is_forced, SPARSE_BIG, w)
            cand[drop & ~is_forced] = -1
            cand[i] = -1
            cand[i, 0] = j
            w[i, 0] = 0.0
        return np.ascontiguousarray(cand), np.ascontiguousarray(w)

    def _carry(self, x: np.ndarray, cost: np.ndarray, active: np.ndarray) -> np.ndarray:
        """e_ij bounded by the last step's plus the distance moved (``carry_costs``); inactive environments
        keep what they had. Shapes: x (B, N, 2), cost (B, N, N)."""
        if self.carried is not None:
            last_x, last = self.carried
            cost = np.where(active[:, None, None], np.minimum(cost, last + np.linalg.norm(x - last_x, axis=-1)[:, :, None]), cost)
        self.carried = (x.copy(), cost)
        return cost

    def grids(self) -> tuple:
        return self.grid_meta, self.grid_start, self.gs_off, self.grid_items, self.gi_off

    @property
    def expert_waypoints(self) -> np.ndarray:
        """(B, N, 2) the next position on each robot's path, as of the last ``controls``."""
        return self.waypoints

    def _crowd_cost(self, b: int, i: int, j: int) -> float:
        """e_ij of environment b from robot i's crowd candidates (inf when j is not among them)."""
        hit = np.flatnonzero(self._crowd["cand"][b, i] == j)
        return float(self._crowd["cost"][b, i, hit[0]]) if len(hit) else np.inf

    def _handoff(self, x: np.ndarray, togo: np.ndarray, active: np.ndarray, pair_cost) -> list:
        """Swaps targets of stalled robots with parked ones in the way (``handoff_after``); ``togo`` (B, N):
        each robot's e_ij to its assigned target; ``pair_cost(b, i, j)``: any e_ij. Returns the (b, i) whose
        target changed."""
        p = self.p
        B, N = x.shape[:2]
        a = self.assignment
        swapped = []
        better = togo < self.best_togo - 0.5
        if p.count_after_yield:  # backing away is no stall: the count starts from where the robot is when done
            self.handed &= self.yield_until >= self.steps
            better |= self.handed
            self.best_togo[self.handed] = np.inf
        self.stalled = np.where(better, 0, self.stalled + 1)
        self.best_togo = np.minimum(self.best_togo, togo)
        parked = np.linalg.norm(x - np.take_along_axis(self.targets, a[:, :, None], axis=1), axis=-1) < p.reach
        for b, i in np.argwhere((self.stalled > p.handoff_after) & ~parked & active[:, None]):
            if parked[b, i]:
                continue
            d = np.linalg.norm(x[b] - x[b, i], axis=1)
            held = parked[b].copy()
            if p.handoff_passing:  # a stalled robot over i's target, on the way to its own, stands as a parked one
                on_it = np.linalg.norm(x[b] - self.targets[b, a[b, i]], axis=1) < p.reach
                held |= on_it & (self.stalled[b] > p.handoff_after)
                held[i] = False
            near = held & (d < 4 * p.radius)
            if self.waypoints is not None:
                way, rel = self.waypoints[b, i] - x[b, i], x[b] - x[b, i]
                if p.unjam:
                    near |= held & _on_the_way(rel, d, way, 2 * p.radius, WAY_REACH * p.radius)
                if p.handoff_cone < 180.0:
                    cos = rel @ way / (d * np.linalg.norm(way) + 1e-9)
                    near &= cos > np.cos(np.radians(p.handoff_cone))
            near = np.flatnonzero(near)
            if len(near) == 0:
                continue
            k = near[np.argmin(d[near])]
            a[b, i], a[b, k] = a[b, k], a[b, i]
            if p.unjam:  # the robot that takes k's place backs off, so that k can leave it (and turn a corner)
                self._give_way(b, i, k, x[b], parked[b])
                self.handed[b, i] = True
            swapped += [(b, i), (b, k)]
            self.frozen_until[b] = self.steps + p.handoff_after
            self.stalled[b, [i, k]] = 0
            self.best_togo[b, [i, k]] = np.inf
            parked[b, [i, k]] = False
        if p.unjam:
            swapped += self._unjam(x, parked, active, pair_cost)
        return swapped

    def _unjam(self, x: np.ndarray, parked: np.ndarray, active: np.ndarray, pair_cost) -> list:
        """Stalled robots that block one another in a cycle pass their targets round it, and a robot whose
        blocker is ahead of it on either way gives way (``unjam``); parked (B, N): robots on their assigned
        target. Returns the (b, i) whose target changed.

        A stalled robot's blocker is the nearest other stalled robot within 4 radii that lies ahead, toward
        its waypoint (cosine > 0). Following blockers from robot to robot either ends or closes a cycle; on
        a cycle each robot takes its blocker's target. Two robots head-on in a one-lane corridor are the
        2-cycle: each then drives away from the other. The graph distance cannot tell them apart (both are
        the same few units from the router between them), so Eq. 1 is indifferent to the swap and never
        makes it. This is the deadlock rule of TSWAP (Okumura and Defago, 2022), unlabeled MAPF's target
        swapping, in continuous space. Where both targets lie beyond the blocker (its e_ij to each is the
        smaller: two robots entering a one-lane corridor at a corner, the one behind cutting the corner
        into the one ahead), no swap helps: the robot behind backs away from its blocker for YIELD_STEPS
        steps (``_step``), so that the one ahead can go on."""
        p, a = self.p, self.assignment
        stalled = (self.stalled > p.handoff_after) & ~parked & active[:, None]
        changed = []
        for b in np.flatnonzero(stalled.sum(axis=1) >= 2):
            ids = np.flatnonzero(stalled[b])
            rel = x[b, ids][None] - x[b, ids][:, None]  # (S, S, 2): from robot s to robot t
            d = np.linalg.norm(rel, axis=-1)
            way = self.waypoints[b, ids] - x[b, ids]
            ahead = np.einsum("std,sd->st", rel, way) > 0
            d = np.where(ahead & (d < 4 * p.radius) & (d > 0), d, np.inf)
            blocker = np.where(np.isfinite(d.min(axis=1)), np.argmin(d, axis=1), -1)
            seen = np.zeros(len(ids), bool)
            for s in range(len(ids)):
                path, k = [], s
                while k >= 0 and not seen[k]:
                    seen[k] = True
                    path.append(k)
                    k = blocker[k]
                if k < 0 or k not in path:
                    continue
                members = np.array(path[path.index(k):])
                cycle, by = ids[members], ids[blocker[members]]
                for i, k in zip(cycle, by):  # before the targets go round: whose blocker is ahead on both ways
                    if all(pair_cost(b, k, j) < pair_cost(b, i, j) for j in (a[b, i], a[b, k])):
                        spare = p.spare_stuck and self._could_not(b, i, x[b]) and not self._could_not(b, k, x[b])
                        self._give_way(b, *((k, i) if spare else (i, k)), x[b], parked[b])
                a[b, cycle] = a[b, by]
                self.frozen_until[b] = self.steps + p.handoff_after
                self.stalled[b, cycle] = 0
                self.best_togo[b, cycle] = np.inf
                changed += [(b, int(i)) for i in cycle]
        return changed

    def _give_way(self, b: int, i: int, k: int, x: np.ndarray, parked: np.ndarray) -> None:
        """Robot i of environment b backs away from robot k for YIELD_STEPS steps, and so does each robot it
        would back into (``giveway.chain``). Shapes: x (N, 2), parked (N,)."""
        for j, frm in chain(x, i, k, parked, 4 * self.p.radius):
            self.yield_until[b, j], self.yield_to[b, j] = self.steps + YIELD_STEPS, frm
            self.backed_from[b, j] = x[j]

    def _could_not(self, b: int, i: int, x: np.ndarray) -> bool:
        """Robot i of environment b backed away before (and is done) and is still within STILL of where it started:
        something (a wall, a robot) stood behind it (``capt.spare_stuck``, the GNN give-way's rule)."""
        return could_not_back(self.yield_until[b, i], self.steps, x[i], self.backed_from[b, i])


def _on_the_way(rel: np.ndarray, d: np.ndarray, way: np.ndarray, width: float, reach: float) -> np.ndarray:
    """(N,) bool: the robots that stand on a robot's straight way to its waypoint, within ``width`` of the segment,
    ahead of it and nearer than ``reach``. Shapes: rel (N, 2) the robots' positions from it, d (N,) their distances,
    way (2,) its waypoint from it."""
    t = np.clip(rel @ way / max(float(way @ way), 1e-9), 0.0, 1.0)
    off = np.linalg.norm(rel - t[:, None] * way, axis=1)
    return (off < width) & (d < reach) & (rel @ way > 0)


def _parked_kept(c: np.ndarray, x: np.ndarray, targets: np.ndarray, reach: float) -> np.ndarray:
    """Assignment costs (N, N) with each robot within ``reach`` of a target tied to it: its row and the
    target's column BIG but for their pair, 0 (``CaptParams.keep_parked``)."""
    d = np.linalg.norm(x[:, None] - targets[None], axis=-1)
    i, j = np.nonzero(d < reach)
    i, first = np.unique(i, return_index=True)  # a robot within reach of two targets keeps the first
    j = j[first]
    j, first = np.unique(j, return_index=True)  # a target two robots are on goes to the first
    i = i[first]
    c = c.copy()
    c[i, :] = BIG
    c[:, j] = BIG
    c[i, j] = 0.0
    return c


def _target_trees(plan: MapPlan, targets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distance from every graph node to every target, and the next node toward it.

    Directed graph: base nodes both ways, target -> router one way, so a search
    from target j never enters (relays through) another target. Base edges are
    symmetric, so the distance from target j to node v is that of v to j and the
    search tree's predecessor of v is v's next node toward j.
    Shapes: returns (G, N) float64 and (G, N) int64 (local node, -1 the target, -2 unreachable).
    """
    G, N, M = len(plan.nodes), len(targets), plan.n_routers
    vis_tr = visibility_matrix(np.ascontiguousarray(targets), plan.nodes[:M], plan.edges)
    t_idx, r_idx = np.nonzero(vis_tr)
    lengths = np.linalg.norm(targets[t_idx] - plan.nodes[r_idx], axis=1)
    base = plan.graph.tocoo()
    rows = np.concatenate([base.row, G + t_idx])
    cols = np.concatenate([base.col, r_idx])
    data = np.concatenate([base.data, lengths])
    full = coo_matrix((data, (rows, cols)), shape=(G + N, G + N)).tocsr()
    dist, pred = dijkstra(full, directed=True, indices=np.arange(G, G + N), return_predecessors=True)
    nxt = pred[:, :G].T.astype(np.int64)
    nxt = np.where(nxt >= G, -1, np.where(nxt < 0, -2, nxt))
    return dist[:, :G].T, nxt


@nb.njit(cache=True, inline="always")
def _environment(b, edges, edge_off, grids):
    """Environment b's slice of the batch's blocking edges and of its edge grid (``ExpertBatch.grids``)."""
    return edges[edge_off[b]:edge_off[b + 1]], grids[0][b], grids[1][grids[2][b]:grids[2][b + 1]], grids[3][grids[4][b]:grids[4][b + 1]]


@nb.njit(cache=True)
def _batch_costs(x, targets, nodes, node_off, n_routers, edges, edge_off, grids, to_target, direct, active, todo, cost, via):
    """e_ij over the augmented graph for every environment; via: first router, -1 straight to the target.

    Routers are tried nearest first and the (costly) visibility test is skipped
    for a router through which no target would get cheaper: same result, far
    fewer segment tests.
    """
    B, N = x.shape[0], x.shape[1]
    for b in range(B):
        if not active[b]:
            continue
        e, meta, st, it = _environment(b, edges, edge_off, grids)
        o = node_off[b]
        M = n_routers[b]
        d = np.empty(M)
        for i in range(N):
            if not todo[b, i]:
                continue
            px, py = x[b, i, 0], x[b, i, 1]
            if direct:
                for j in range(N):
                    tx, ty = targets[b, j, 0], targets[b, j, 1]
                    if segment_free_grid(px, py, tx, ty, e, meta, st, it):
                        cost[b, i, j] = np.sqrt((px - tx) ** 2 + (py - ty) ** 2)
                        via[b, i, j] = -1
            for a in range(M):
                d[a] = np.sqrt((px - nodes[o + a, 0]) ** 2 + (py - nodes[o + a, 1]) ** 2)
            for a in np.argsort(d):
                useful = False
                for j in range(N):
                    if d[a] + to_target[o + a, j] < cost[b, i, j] - 1e-9:
                        useful = True
                        break
                if not useful or not segment_free_grid(px, py, nodes[o + a, 0], nodes[o + a, 1], e, meta, st, it):
                    continue
                for j in range(N):
                    c = d[a] + to_target[o + a, j]
                    if c < cost[b, i, j] - 1e-9:
                        cost[b, i, j] = c
                        via[b, i, j] = a


@nb.njit(cache=True)
def _crowd_costs(x, targets, tmeta, tstart, titems, forced, rows, exact, nodes, M, to_target, e, meta, st, it, direct, cand, cost,
                 via, nmeta, nstart, nitems):
    """One environment's crowd rows: for each robot of ``rows``, its candidates (the K nearest targets,
    nearest first, and ``forced`` when not among them; -1 pads) into cand (N, K+1), their e_ij and
    first routers into cost / via. A robot of ``exact`` gets them as ``_batch_costs`` computes them (the
    same values, ``_exact_row``); another keeps its candidates and first routers, re-tested
    (``_cached_row``), and is computed exactly when they no longer hold: ``exact`` is set for it. The
    exact search starts from the paths re-tested: each candidate kept is already at most that long."""
    N, Kc = cand.shape[0], cand.shape[1]
    ids = np.empty(Kc - 1, np.int64)
    dd = np.empty(Kc - 1)
    ring_ids = np.empty(max(M, 1), np.int64)
    ring_d = np.empty(max(M, 1))
    tx, ty = np.empty(Kc), np.empty(Kc)
    seen_a = np.empty(Kc, np.int64)
    seen_ok = np.empty(Kc, np.bool_)
    kept = np.empty((3, Kc))
    cells = np.empty(4 * int(nmeta[3] + nmeta[4]) + 8, np.int64)
    for i in range(N):
        if not rows[i]:
            continue
        held = _cached_row(i, x[i, 0], x[i, 1], targets, forced[i], nodes, to_target, e, meta, st, it, direct, cand, cost, via, tx, ty,
                           seen_a, seen_ok)
        if exact[i] or not held:
            _exact_row(i, x[i, 0], x[i, 1], targets, tmeta, tstart, titems, forced[i], nodes, M, to_target, e, meta, st, it, direct,
                       cand, cost, via, nmeta, nstart, nitems, ids, dd, ring_ids, ring_d, tx, ty, kept, cells)
            exact[i] = True


@nb.njit(cache=True, inline="always")
def _cached_row(i, px, py, targets, forced, nodes, to_target, e, meta, st, it, direct, cand, cost, via, tx, ty, seen_a, seen_ok):
    """Robot i's e_ij at (px, py) over the candidates and first routers it has (``_crowd_costs``): each
    candidate reached straight still straight, if in sight, each other through its first router, if that is
    in sight, and one whose way is out of sight through another's router in sight, the shortest of
    them: the length of a path, so never below the exact e_ij (and equal to it when straight); inf and
    -2 where none is. False when one has none, or the path to its assigned target goes through a
    router and grew: it has passed that router or been pushed off its way, and the exact search must
    choose again. (A straight line opening to a candidate reached through a router waits for that
    search.)"""
    Kc = cand.shape[1]
    n = 0
    old = np.inf
    for q in range(Kc):
        if cand[i, q] < 0:
            break
        n += 1
        if cand[i, q] == forced:
            old = cost[i, q]
    seen = 0
    held = True
    for q in range(n):
        j = cand[i, q]
        tx[q], ty[q] = targets[j, 0], targets[j, 1]
        best, by = np.inf, -2
        a = via[i, q]
        if direct and a == -1 and segment_free_grid(px, py, tx[q], ty[q], e, meta, st, it):
            best, by = np.sqrt((px - tx[q]) ** 2 + (py - ty[q]) ** 2), -1
        if a >= 0:
            k = 0
            while k < seen and seen_a[k] != a:
                k += 1
            if k == seen:  # a router several candidates share is tested once
                seen_a[k] = a
                seen_ok[k] = segment_free_grid(px, py, nodes[a, 0], nodes[a, 1], e, meta, st, it)
                seen += 1
            if seen_ok[k]:
                c = np.sqrt((px - nodes[a, 0]) ** 2 + (py - nodes[a, 1]) ** 2) + to_target[a, j]
                if c < best - 1e-9:
                    best, by = c, a
        held = held and not (j == forced and by >= 0 and best > old + 1e-9)
        cost[i, q], via[i, q] = best, by
    for q in range(n):  # a path lost: through another candidate's router still in sight
        if cost[i, q] < np.inf:
            continue
        for k in range(seen):
            if seen_ok[k]:
                a = seen_a[k]
                c = np.sqrt((px - nodes[a, 0]) ** 2 + (py - nodes[a, 1]) ** 2) + to_target[a, cand[i, q]]
                if c < cost[i, q] - 1e-9:
                    cost[i, q], via[i, q] = c, a
        held = held and cost[i, q] < np.inf
    return held


@nb.njit(cache=True, inline="always")
def _exact_row(i, px, py, targets, tmeta, tstart, titems, forced, nodes, M, to_target, e, meta, st, it, direct, cand, cost, via,
               nmeta, nstart, nitems, ids, dd, ring_ids, ring_d, tx, ty, kept, cells):
    """Robot i's candidates and exact e_ij at (px, py) (``_crowd_costs``); a candidate it had starts at
    the length of the path it has there (cost / via as ``_cached_row`` leaves them; kept (3, K+1), cells: scratch).

    Entry nodes come from their grid (nmeta, nstart, nitems) ring of cells by ring outward, each ring's
    nodes nearest first, until no node in a ring can improve a candidate (a node da away reaches a
    target at least 2 da - |x - t| along). A node is tried only if the straight line through it could
    still beat a candidate's e_ij (``_try_router``). Why: with ``capt.enter_relays`` a 2400 x 2400 scene
    has ~2 200 entry nodes; sorting every node nearer than the worst candidate (about 1 900 a robot) was
    most of a 60 ms expert step at 1000 robots."""
    Kc = cand.shape[1]
    for q in range(Kc):
        kept[0, q], kept[1, q], kept[2, q] = cand[i, q], cost[i, q], via[i, q]
    n = knn_points(tmeta, tstart, titems, targets, px, py, Kc - 1, -1, ids, dd)
    has = False
    for q in range(n):
        cand[i, q] = ids[q]
        has = has or ids[q] == forced
    if forced >= 0 and not has:
        cand[i, n] = forced
        n += 1
    for q in range(Kc):
        if q >= n:
            cand[i, q] = -1
        else:
            tx[q], ty[q] = targets[cand[i, q], 0], targets[cand[i, q], 1]
        cost[i, q] = np.inf
        via[i, q] = -2
        for k in range(Kc):
            if q < n and kept[0, k] == cand[i, q]:
                cost[i, q], via[i, q] = kept[1, k], int(kept[2, k])
    if direct:
        for q in range(n):
            if via[i, q] != -1 and segment_free_grid(px, py, tx[q], ty[q], e, meta, st, it):
                cost[i, q] = np.sqrt((px - tx[q]) ** 2 + (py - ty[q]) ** 2)
                via[i, q] = -1
    if M == 0:
        return
    cx, cy = cell_of(nmeta, px, py)
    ring = 0
    while True:
        # a node da away reaches candidate q in at least da + (da - |x - t_q|) (the triangle inequality):
        # none farther than half the sum of q's e_ij and |x - t_q| improves it
        worst = 0.0
        for q in range(n):
            worst = max(worst, 0.5 * (cost[i, q] + np.sqrt((px - tx[q]) ** 2 + (py - ty[q]) ** 2)))
        if ring > 0:  # this ring's nodes and those beyond lie outside the block of the rings before it
            reach = block_reach(nmeta, px, py, cx, cy, ring - 1)
            if reach == np.inf or reach >= worst:
                return  # no cell left, or none left can improve a candidate
        m = 0
        for r in range(ring_cells(nmeta, cx, cy, ring, cells)):
            for t in range(nstart[cells[r]], nstart[cells[r] + 1]):
                a = nitems[t]
                da = np.sqrt((px - nodes[a, 0]) ** 2 + (py - nodes[a, 1]) ** 2)
                if da < worst:
                    m = keep_nearest(ring_ids, ring_d, m, len(ring_ids), a, da)
        for r in range(m):
            _try_router(i, ring_ids[r], ring_d[r], px, py, n, tx, ty, nodes, to_target, cand, cost, via, e, meta, st, it)
        ring += 1


@nb.njit(cache=True, inline="always")
def _try_router(i, a, da, px, py, n, tx, ty, nodes, to_target, cand, cost, via, e, meta, st, it):
    """Robot i's candidates through entry node a, da away (``_crowd_costs``); tx, ty: the candidates' positions.
    A candidate is read from the graph distances only where the straight line through a beats its e_ij (the
    graph distance is never shorter), and a is tested for sight only where the graph distance does."""
    ax, ay = nodes[a, 0], nodes[a, 1]
    useful = False
    for q in range(n):
        left = cost[i, q] - 1e-9 - da
        if left > 0 and (ax - tx[q]) ** 2 + (ay - ty[q]) ** 2 < (left + 1e-6) ** 2 and to_target[a, cand[i, q]] < left:
            useful = True
            break
    if useful and segment_free_grid(px, py, ax, ay, e, meta, st, it):
        for q in range(n):
            c = da + to_target[a, cand[i, q]]
            if c < cost[i, q] - 1e-9:
                cost[i, q] = c
                via[i, q] = a


@nb.njit(cache=True, inline="always")
def _relax(j, r, i, dist, pred, touched, nt, hk, hv, size):
    """Dijkstra's relaxation of target j to distance r through row i: the new (touched count, heap size)."""
    if r < dist[j]:
        if dist[j] == np.inf:
            touched[nt] = j
            nt += 1
        dist[j], pred[j] = r, i
        size = _heap_push(hk, hv, size, r, j)
    return nt, size


@nb.njit(cache=True, inline="always")
def _heap_push(hk, hv, size, key, val):
    k = size
    hk[k], hv[k] = key, val
    while k > 0:
        up = (k - 1) // 2
        if hk[up] <= hk[k]:
            break
        hk[up], hk[k] = hk[k], hk[up]
        hv[up], hv[k] = hv[k], hv[up]
        k = up
    return size + 1


@nb.njit(cache=True, inline="always")
def _heap_pop(hk, hv, size):
    key, val = hk[0], hv[0]
    size -= 1
    hk[0], hv[0] = hk[size], hv[size]
    k = 0
    while True:
        l, r, m = 2 * k + 1, 2 * k + 2, k
        if l < size and hk[l] < hk[m]:
            m = l
        if r < size and hk[r] < hk[m]:
            m = r
        if m == k:
            break
        hk[m], hk[k] = hk[k], hk[m]
        hv[m], hv[k] = hv[k], hv[m]
        k = m
    return key, val, size


@nb.njit(cache=True)
def _sparse_assign(cand, w, v, match, cur, started, margin):
    """Eq. 1 on a sparse cost matrix: row i may take the targets cand[i] (>= 0) at cost w[i].

    Lower bound first (``started``): for any column potentials v, sum_j v_j + sum_i min_k (w_ik - v_j)
    bounds every full matching's cost from below; when it is at least (1 - margin) times the cost of
    the current assignment ``cur``, no assignment the switch rule would take exists: returns
    (0, cur cost, cur cost) and changes nothing. Otherwise successive shortest augmenting paths
    (Dijkstra on reduced costs w - u - v >= 0) from the potentials v kept from the last solve and the
    tight edges of the last matching ``match``: an optimal matching into ``match`` and its potentials
    into v; returns (1, its cost, cur's cost), or (-1, ., .) when there is no full matching."""
    N, Kc = cand.shape[0], cand.shape[1]
    s_cur = 0.0
    if started:
        lb = 0.0
        ok = True
        for i in range(N):
            found = False
            best = np.inf
            for k in range(Kc):
                j = cand[i, k]
                if j < 0:
                    continue
                best = min(best, w[i, k] - v[j])
                if j == cur[i]:
                    s_cur += w[i, k]
                    found = True
            ok = ok and found
            lb += best
        for j in range(N):
            lb += v[j]
        if ok and lb >= (1 - margin) * s_cur:
            return 0, s_cur, s_cur
        if not ok:
            s_cur = np.inf
    u = np.empty(N)
    for i in range(N):
        best = np.inf
        for k in range(Kc):
            if cand[i, k] >= 0:
                best = min(best, w[i, k] - v[cand[i, k]])
        if best == np.inf:
            return -1, np.inf, s_cur
        u[i] = best
    col_of = np.full(N, -1, np.int64)
    row_of = np.full(N, -1, np.int64)
    kof = np.full(N, -1, np.int64)
    tight = 1e-9
    for i in range(N):  # the last matching's edges that are still tight
        j = match[i]
        if j < 0 or row_of[j] >= 0:
            continue
        for k in range(Kc):
            if cand[i, k] == j and w[i, k] - v[j] - u[i] <= tight * (1.0 + abs(w[i, k])):
                col_of[i], row_of[j], kof[i] = j, i, k
                break
    for i in range(N):  # free rows onto a free column of zero reduced cost
        if col_of[i] >= 0:
            continue
        for k in range(Kc):
            j = cand[i, k]
            if j >= 0 and row_of[j] < 0 and w[i, k] - v[j] - u[i] <= tight * (1.0 + abs(w[i, k])):
                col_of[i], row_of[j], kof[i] = j, i, k
                break
    dist = np.full(N, np.inf)
    final = np.zeros(N, np.bool_)
    pred = np.full(N, -1, np.int64)
    done = np.empty(N, np.int64)
    touched = np.empty(N, np.int64)
    cap = N * Kc + 1
    hk = np.empty(cap)
    hv = np.empty(cap, np.int64)
    for i0 in range(N):
        if col_of[i0] >= 0:
            continue
        nd, nt, size = 0, 0, 0
        for k in range(Kc):
            j = cand[i0, k]
            if j < 0:
                continue
            nt, size = _relax(j, max(w[i0, k] - u[i0] - v[j], 0.0), i0, dist, pred, touched, nt, hk, hv, size)
        end = -1
        while size > 0:
            dj, j, size = _heap_pop(hk, hv, size)
            if final[j] or dj > dist[j]:
                continue
            final[j] = True
            done[nd] = j
            nd += 1
            if row_of[j] < 0:
                end = j
                break
            i = row_of[j]
            ui = w[i, kof[i]] - v[j]
            for k in range(Kc):
                j2 = cand[i, k]
                if j2 < 0 or final[j2]:
                    continue
                nt, size = _relax(j2, dj + max(w[i, k] - ui - v[j2], 0.0), i, dist, pred, touched, nt, hk, hv, size)
        if end < 0:
            return -1, np.inf, s_cur
        delta = dist[end]
        for q in range(nd):
            v[done[q]] += dist[done[q]] - delta
        u[i0] += delta
        j = end
        while True:
            i = pred[j]
            prev = col_of[i]
            col_of[i], row_of[j] = j, i
            for k in range(Kc):
                if cand[i, k] == j:
                    kof[i] = k
                    break
            if i == i0:
                break
            j = prev
        for q in range(nt):
            dist[touched[q]] = np.inf
            final[touched[q]] = False
            pred[touched[q]] = -1
    total = 0.0
    for i in range(N):
        total += w[i, kof[i]]
        match[i] = col_of[i]
    return 1, total, s_cur


@nb.njit(cache=True)
def _into_view(x, blind, edges, edge_off):
    """Move each blind robot's position (in place) to INTO_VIEW past the nearest point of its environment's
    visibility-space boundary: a centre inside the grown obstacles sees nothing, and the nearest boundary
    point separates it from the free space."""
    for b, i in zip(*np.nonzero(blind)):
        px, py = x[b, i, 0], x[b, i, 1]
        best, qx, qy = np.inf, px, py
        for k in range(edge_off[b], edge_off[b + 1]):
            ax, ay, bx, by = edges[k, 0], edges[k, 1], edges[k, 2], edges[k, 3]
            dx, dy = bx - ax, by - ay
            t = min(max(((px - ax) * dx + (py - ay) * dy) / max(dx * dx + dy * dy, 1e-12), 0.0), 1.0)
            cx, cy = ax + t * dx, ay + t * dy
            d = (px - cx) ** 2 + (py - cy) ** 2
            if d < best:
                best, qx, qy = d, cx, cy
        d = np.sqrt(best)
        if d > 0:
            x[b, i, 0], x[b, i, 1] = qx + INTO_VIEW * (qx - px) / d, qy + INTO_VIEW * (qy - py) / d


@nb.njit(cache=True, inline="always")
def _out_of_sight(b, i, px, py, g, point, kept, closer, first, passed, hidden, closest, waypoints):
    """The kept route's next node (or the target after it), ``kept``, is out of sight, and stays the
    waypoint for now: a car turning toward the next leg loses and regains sight of it. After
    HIDDEN_STEPS steps in a row without coming ``closer`` nearer to it (inf: steps in a row; a car
    that swung wide past a node was sent into the obstacle between) the route is chosen afresh, from
    ``g``, the first router of the best path from here (-1: the target), as the disk expert's is
    every step."""
    d = np.sqrt((px - kept[0]) ** 2 + (py - kept[1]) ** 2)
    if closest[b, i] < np.inf and d < closest[b, i] - closer:
        hidden[b, i] = 1  # came nearer: the count starts afresh
    else:
        hidden[b, i] += 1
    if closest[b, i] == np.inf or hidden[b, i] == 1:
        closest[b, i] = d
    if hidden[b, i] >= HIDDEN_STEPS:
        hidden[b, i] = 0
        closest[b, i] = np.inf
        passed[b, i] = -3
        first[b, i] = g
        waypoints[b, i, 0], waypoints[b, i, 1] = point[0], point[1]
    else:
        waypoints[b, i, 0], waypoints[b, i, 1] = kept[0], kept[1]


@nb.njit(cache=True, inline="always")
def _turned_back(px, py, cx, cy, k, n, last) -> bool:
    """The robot at (px, py) headed for ``last`` last step, a point further on its path than (cx[k], cy[k]), the
    farthest of the next n path points it sees now, and that one lies behind it (more than 90 degrees from last)."""
    ahead = False
    for q in range(k + 1, n):
        if cx[q] == last[0] and cy[q] == last[1]:
            ahead = True
            break
    return ahead and (cx[k] - px) * (last[0] - px) + (cy[k] - py) * (last[1] - py) < 0


@nb.njit(cache=True)
def _batch_waypoints(x, targets, assign, same, keep, togo, fvia, first, nodes, node_off, edges, edge_off, grids, to_target,
                     next_hop, lookahead, via_hold, pass_radius, closer, hold_ahead, passed, hidden, closest, active, waypoints):
    """Next position on each robot's assigned path (Algorithm 2, line 12), with via hold and lookahead;
    togo, fvia (B, N): e_ij to the assigned target and that path's first router; same (B, N): the
    assignment is the previous step's; waypoints (B, N, 2) the previous step's, updated."""
    B, N = x.shape[0], x.shape[1]
    cx = np.empty(lookahead + 1)
    cy = np.empty(lookahead + 1)
    cid = np.empty(lookahead + 1, np.int64)
    for b in range(B):
        if not active[b]:
            continue
        e, meta, st, it = _environment(b, edges, edge_off, grids)
        o = node_off[b]
        for i in range(N):
            px, py = x[b, i, 0], x[b, i, 1]
            j = assign[b, i]
            f = fvia[b, i]
            prev = first[b, i]
            if keep[b, i] and pass_radius > 0 and prev >= 0:
                f = prev  # a car keeps to its route: re-choosing it each step swung a turning car between two
            elif keep[b, i] and f >= 0 and prev != f:
                rx, ry = nodes[o + prev, 0], nodes[o + prev, 1]
                if (np.sqrt((px - rx) ** 2 + (py - ry) ** 2) + to_target[o + prev, j] <= togo[b, i] + via_hold
                        and segment_free_grid(px, py, rx, ry, e, meta, st, it)):
                    f = prev
            if f == -2:
                continue  # sees nothing (not expected inside the free space): keep the last waypoint
            first[b, i] = f
            if pass_radius > 0 and passed[b, i] >= 0:
                # progress along the path is kept: a passed node further on from f sends it on past that node
                # (f, the kept first router, can lag behind it: the loop below may pass several nodes in one
                # step, and a step whose waypoint is the target leaves first where it was)
                v = f
                for _ in range(PASS_WALK):
                    if v < 0:
                        break
                    if v == passed[b, i]:
                        f = next_hop[o + v, j]
                        break
                    v = next_hop[o + v, j]
            # a node within pass_radius counts as passed, and stays passed (until the assignment changes):
            # the path goes on from the node after it
            while f >= 0 and pass_radius > 0 and (f == passed[b, i] or (px - nodes[o + f, 0]) ** 2 + (py - nodes[o + f, 1]) ** 2
                                                  < pass_radius ** 2):
                passed[b, i] = f
                f = next_hop[o + f, j]
            if f == -2:
                continue
            if f == -1:
                tx, ty = targets[b, j, 0], targets[b, j, 1]
                if pass_radius > 0 and fvia[b, i] >= 0 and not segment_free_grid(px, py, tx, ty, e, meta, st, it):
                    _out_of_sight(b, i, px, py, fvia[b, i], nodes[o + fvia[b, i]], targets[b, j], closer, first, passed, hidden,
                                  closest, waypoints)
                else:
                    hidden[b, i] = 0
                    closest[b, i] = np.inf
                    waypoints[b, i, 0], waypoints[b, i, 1] = tx, ty
                continue
            cx[0], cy[0], cid[0] = nodes[o + f, 0], nodes[o + f, 1], f
            n = 1
            v = f
            for _ in range(lookahead):
                v = next_hop[o + v, j]
                if v == -2:
                    break
                if v == -1:
                    cx[n], cy[n], cid[n] = targets[b, j, 0], targets[b, j, 1], -1
                    n += 1
                    break
                cx[n], cy[n], cid[n] = nodes[o + v, 0], nodes[o + v, 1], v
                n += 1
            k = n - 1
            # The farthest visible of the next nodes, even past one it does not
            # see: it lies on the path, so heading there never lengthens it.
            while k > 0 and not segment_free_grid(px, py, cx[k], cy[k], e, meta, st, it):
                k -= 1
            if pass_radius > 0 and k == 0 and fvia[b, i] != -2 and not segment_free_grid(px, py, cx[0], cy[0], e, meta, st, it):
                g = fvia[b, i]
                _out_of_sight(b, i, px, py, g, targets[b, j] if g == -1 else nodes[o + g], nodes[o + f], closer, first, passed,
                              hidden, closest, waypoints)
                continue
            if hold_ahead and same[b, i] and _turned_back(px, py, cx, cy, k, n, waypoints[b, i]):
                # the point further on that it headed for went out of sight and the one it sees lies behind it:
                # it keeps heading on while it comes nearer (module docstring, ``hold_ahead``)
                _out_of_sight(b, i, px, py, f, nodes[o + f], waypoints[b, i], CLOSER, first, passed, hidden, closest,
                              waypoints)
                continue
            hidden[b, i] = 0
            closest[b, i] = np.inf
            waypoints[b, i, 0], waypoints[b, i, 1] = cx[k], cy[k]
            if pass_radius > 0 and k > 0:
                # once a node past a corner has been in sight, the corner counts as passed: a car backing
                # off it to turn would otherwise lose sight of the next leg and be sent back to the corner
                passed[b, i] = cid[k - 1]
            if pass_radius > 0 and cid[k] >= 0:
                first[b, i] = cid[k]


class ExpertPolicy:
    """Graph-CAPT on every environment of a batch (registry name ``expert``)."""

    name = "expert"

    def controller(self, config, plans, targets, graphs) -> ExpertBatch:
        return ExpertBatch(plans, targets, CaptParams.from_config(config))
