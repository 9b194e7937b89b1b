import dataclasses
import json
import itertools

import h5py
import networkx as nx
import numpy as np
import pytest
import shapely

from stages.scenes import maps as M
from stages.sim import rollout as RO
from stages.scenes import routers as R
from stages.artefacts import read_rollouts, write_maps
from stages.policies.expert import CaptParams, ExpertBatch, ExpertPolicy
from stages.scenes.plan import plan_map
from stages.geometry.polygons import configuration_space, free_space
from stages.sim.instances import sample_instance


@pytest.fixture(scope="module")
def scene():
    from stages.config import Config

    cfg = Config()
    m = M.generate(cfg, "grid", 1, 8)[0]
    g = R.build(m, cfg)
    return cfg, m, g


def instance(scene, n, seed):
    cfg, m, g = scene
    space, _ = configuration_space(m.width, m.height, m.obstacles, cfg)
    return sample_instance(space, n, cfg.robot.radius, cfg.robot.margin, np.random.default_rng(seed))


def test_assignment_equals_brute_force(scene):
    cfg, m, g = scene
    plan = plan_map(m, g, cfg.robot.radius, cfg.orca.buffer)
    for seed in range(4):
        x, t = instance(scene, 5, seed)
        ex = ExpertBatch([plan], t[None], CaptParams(speed=cfg.sim.speed))
        cost, a = ex.distances(x[None])[0][0], ex.controls(x[None])[1][0]
        best = min(sum(cost[i, p[i]] for i in range(5)) for p in itertools.permutations(range(5)))
        assert sorted(a.tolist()) == list(range(5))
        assert sum(cost[i, a[i]] for i in range(5)) == pytest.approx(best, rel=1e-12)


@pytest.mark.parametrize("enter_relays", [False, True])
def test_distances_equal_networkx_on_augmented_graph(scene, enter_relays):
    """Independent reference: shapely visibility, networkx Dijkstra, robot i and target j as endpoints;
    with capt.enter_relays the robot also enters at every polyline vertex it sees, not only at routers."""
    cfg, m, g = scene
    plan = plan_map(m, g, cfg.robot.radius, cfg.orca.buffer)
    vis_space = free_space(m.width, m.height, m.obstacles, cfg.robot.radius + cfg.orca.buffer - 0.05)
    x, t = instance(scene, 4, 11)
    p = CaptParams(speed=cfg.sim.speed, enter_relays=enter_relays)
    cost = ExpertBatch([plan], t[None], p).distances(x[None])[0][0]
    base = nx.Graph()
    relays = {}
    for (a, b), path in zip(g.router_edges, g.edge_paths):
        nodes = [("r", int(a))] + [("p", int(a), int(b), k) for k in range(1, len(path) - 1)] + [("r", int(b))]
        relays.update(zip(nodes[1:-1], path[1:-1]))
        for u, v, p0, p1 in zip(nodes[:-1], nodes[1:], path[:-1], path[1:]):
            base.add_edge(u, v, weight=float(np.linalg.norm(p1 - p0)))
    routers = g.router_positions
    assert relays or not enter_relays  # the scene has polyline vertices to enter at

    def seen(p, q):
        return shapely.covers(vis_space, shapely.LineString([p, q]))

    for i in range(4):
        for j in range(4):
            G = base.copy()
            for k, r in enumerate(routers):
                if seen(x[i], r):
                    G.add_edge("robot", ("r", k), weight=float(np.linalg.norm(x[i] - r)))
                if seen(t[j], r):
                    G.add_edge("target", ("r", k), weight=float(np.linalg.norm(t[j] - r)))
            for node, q in relays.items() if enter_relays else ():
                if seen(x[i], q):
                    G.add_edge("robot", node, weight=float(np.linalg.norm(x[i] - q)))
            if seen(x[i], t[j]):
                G.add_edge("robot", "target", weight=float(np.linalg.norm(x[i] - t[j])))
            ref = nx.shortest_path_length(G, "robot", "target", weight="weight")
            assert cost[i, j] == pytest.approx(ref, rel=1e-9)


def test_robot_standing_on_a_router_moves_on(scene):
    cfg, m, g = scene
    plan = plan_map(m, g, cfg.robot.radius, cfg.orca.buffer)
    _, t = instance(scene, 3, 5)
    far = np.argsort(-np.linalg.norm(g.router_positions - t[0], axis=1))[:3]
    x = g.router_positions[far].copy()  # every robot exactly on a router, far from the targets
    u, a = (v[0] for v in ExpertBatch([plan], t[None], CaptParams(speed=cfg.sim.speed)).controls(x[None]))
    assert np.all(np.isfinite(u)) and np.all(np.linalg.norm(u, axis=1) > 0.5 * cfg.sim.speed)


def test_seeded_rollout_is_bit_identical(scene):
    cfg, m, g = scene
    a = RO.run(cfg, [m], {m.map_id: g}, 5, [0, 1, 2], 7, 200, ExpertPolicy())
    b = RO.run(cfg, [m], {m.map_id: g}, 5, [0, 1, 2], 7, 200, ExpertPolicy())
    for x, y in zip(a, b):
        for f in ("positions", "controls", "modulated", "assignment", "targets"):
            assert np.array_equal(getattr(x, f), getattr(y, f))
    c = RO.run(cfg, [m], {m.map_id: g}, 5, [0], 8, 200, ExpertPolicy())
    assert not np.array_equal(a[0].targets, c[0].targets)


def test_episodes_reach_targets_without_collisions(scene):
    cfg, m, g = scene
    eps = RO.run(cfg, [m], {m.map_id: g}, 8, list(range(6)), 3, 500, ExpertPolicy())
    for e in eps:
        assert e.success, e.failure
        assert e.collisions.sum() == 0 and e.reached.all()
        T = len(e.controls)
        assert e.positions.shape == (T + 1, 8, 2) and e.assignment.shape == (T, 8)
        assert np.linalg.norm(e.modulated, axis=-1).max() <= cfg.sim.speed + 1e-9
        # the applied control is what moved the robots
        assert np.allclose(e.positions[1:] - e.positions[:-1], e.modulated * cfg.sim.dt)


def test_cli_rollout_shards_merge_and_metrics(invoke, tmp_path, scene):
    cfg, m, g = scene
    write_maps(tmp_path / "m.h5", [m], "x")
    assert invoke("routers", "build", "--maps", tmp_path / "m.h5", "--out", tmp_path / "r.h5").exit_code == 0
    common = ["expert", "rollout", "--maps", tmp_path / "m.h5", "--routers", tmp_path / "r.h5", "--robots", "3,4", "--episodes", "4", "--seed", "2", "--horizon", "300"]
    r = invoke(*common, "--out", tmp_path / "all.h5")
    assert r.exit_code == 0, r.output
    for i in range(2):
        assert invoke(*common, "--shard", f"{i}/2", "--out", tmp_path / f"s{i}.h5").exit_code == 0
    r = invoke("rollouts", "merge", tmp_path / "s0.h5", tmp_path / "s1.h5", "--out", tmp_path / "merged.h5")
    assert r.exit_code == 0, r.output
    full, _ = read_rollouts(tmp_path / "all.h5")
    merged, root = read_rollouts(tmp_path / "merged.h5")
    assert [e.episode_id for e in full] == sorted(e.episode_id for e in merged) and len(full) == 8
    for a, b in zip(full, merged):
        assert a.episode_id == b.episode_id and np.array_equal(a.positions, b.positions)
    with h5py.File(tmp_path / "merged.h5") as f:
        assert f.attrs["schema"] == "gnnnav/rollouts"
        g0 = f["episodes/n003-000000"]
        assert g0.attrs["policy"] == "expert" and g0.attrs["robot"] == "disk" and g0["positions"].shape[1:] == (3, 2)
    r = invoke("metrics", tmp_path / "merged.h5", "--out", tmp_path / "m.json")
    assert r.exit_code == 0 and "SR" in r.output and (tmp_path / "m.json").exists()
    r = invoke("metrics", tmp_path / "merged.h5", "--maps", tmp_path / "m.h5", "--routers", tmp_path / "r.h5", "--out", tmp_path / "k.json")
    kinds = json.loads((tmp_path / "k.json").read_text())["label_kinds"]
    assert r.exit_code == 0 and "travelling-robot rounds" in r.output and sum(kinds.values()) > 0
    assert invoke("metrics", tmp_path / "merged.h5", "--routers", tmp_path / "r.h5").exit_code == 2
    r = invoke("render", "--maps", tmp_path / "m.h5", "--rollouts", tmp_path / "merged.h5", "--episode", "n004-000001", "--out", tmp_path / "t.png")
    assert r.exit_code == 0 and (tmp_path / "t.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_cli_rollout_bad_inputs(invoke, tmp_path, scene):
    cfg, m, g = scene
    write_maps(tmp_path / "m.h5", [m], "x")
    junk = tmp_path / "r.h5"
    junk.write_bytes(b"garbage" * 50)
    out = tmp_path / "o.h5"
    r = invoke("expert", "rollout", "--maps", tmp_path / "m.h5", "--routers", junk, "--out", out)
    assert r.exit_code == 2 and "not a readable HDF5" in r.output and not out.exists()
    r = invoke("expert", "rollout", "--maps", tmp_path / "m.h5", "--routers", tmp_path / "m.h5", "--out", out)
    assert r.exit_code == 2 and "expected 'gnnnav/routers'" in r.output
    r = invoke("expert", "rollout", "--maps", tmp_path / "m.h5", "--routers", junk, "--robots", "3,x", "--out", out)
    assert r.exit_code == 2 and "--robots" in r.output
    r = invoke("expert", "rollout", "--maps", tmp_path / "m.h5", "--routers", junk, "--shard", "2/2", "--out", out)
    assert r.exit_code == 2 and "--shard" in r.output
    assert not out.exists()


def test_grid_segment_test_matches_linear_scan(scene):
    from stages.geometry.visibility import segment_free, segment_free_grid

    cfg, m, g = scene
    plan = plan_map(m, g, cfg.robot.radius, cfg.orca.buffer)
    rng = np.random.default_rng(0)
    seg = rng.uniform(0, 700, (3000, 4))
    seg[:300, 1] = seg[:300, 3]  # horizontal
    seg[300:600, 0] = seg[300:600, 2]  # vertical
    seg[600:700] = [1.0, 1.0, 699.0, 699.0]  # through grid corners
    gr = plan.grid
    for a in seg:
        assert segment_free(*a, plan.edges) == segment_free_grid(*a, plan.edges, gr.meta, gr.start, gr.items)


def test_memoryless_label_does_not_depend_on_the_history(scene):
    """An expert that rode along two different histories (its own rollout, and the same paths with
    the robots swapped round) and then ``forget``s gives, at one state, the label of a fresh expert."""
    from stages.config import Config

    cfg, m, g = scene
    cfg = Config()  # the shipped capt defaults: switch_margin, via_hold and hand-offs all on
    plan = plan_map(m, g, cfg.robot.radius, cfg.orca.buffer)
    p = CaptParams.from_config(cfg)
    # entering at routers only: with enter_relays the kept state changed no label of these six episodes
    # (their e_ij leave no near-ties for switch_margin and via_hold to keep), so nothing would be tested
    p = dataclasses.replace(p, enter_relays=False)
    remembered = 0
    for seed in range(6):
        ep = RO.run(cfg, [m], {m.map_id: g}, 5, [seed], 3, 120, ExpertPolicy())[0]
        path = ep.positions
        at = path[len(path) // 2]
        labels, stateful = [], []
        for history in (path[: len(path) // 2], np.roll(path[: len(path) // 2], 1, axis=1)):
            ex = ExpertBatch([plan], ep.targets[None], p)
            for x in history:
                ex.controls(x[None])
            keep = ExpertBatch([plan], ep.targets[None], p)
            keep.__dict__.update({k: np.copy(v) if isinstance(v, np.ndarray) else v for k, v in ex.__dict__.items()})
            stateful.append(keep.controls(at[None])[0][0])
            ex.forget()
            labels.append(ex.controls(at[None])[0][0])
        fresh = ExpertBatch([plan], ep.targets[None], p).controls(at[None])[0][0]
        assert np.array_equal(labels[0], fresh) and np.array_equal(labels[1], fresh)
        remembered += not np.array_equal(stateful[0], stateful[1])
    assert remembered > 0  # without forget, the history shows in some label: the test can fail


def test_a_node_within_pass_radius_counts_as_passed_and_stays_passed(scene):
    """capt.pass_radius (cars): the waypoint after a router the robot came close to is the next node,
    and backing away from that router does not bring it back while the assignment holds."""
    cfg, m, g = scene
    plan = plan_map(m, g, cfg.robot.radius, cfg.orca.buffer)
    for seed in range(40):
        x, t = instance(scene, 1, seed)
        ex = ExpertBatch([plan], t[None], CaptParams(speed=cfg.sim.speed))
        ex.controls(x[None])
        w0 = ex.waypoints[0, 0].copy()
        if np.min(np.linalg.norm(g.router_positions - w0, axis=1)) > 1e-9:
            continue  # heads for the target or a polyline vertex: no router to pass
        d = np.linalg.norm(w0 - x[0])
        ex = ExpertBatch([plan], t[None], CaptParams(speed=cfg.sim.speed, pass_radius=d + 1))
        ex.controls(x[None])
        assert not np.allclose(ex.waypoints[0, 0], w0)
        back = w0 + (x[0] - w0) * (d + 3) / d  # now farther than pass_radius from it
        ex.controls(back[None, None])
        assert not np.allclose(ex.waypoints[0, 0], w0)
        fresh = ExpertBatch([plan], t[None], CaptParams(speed=cfg.sim.speed, pass_radius=d + 1))
        fresh.controls(back[None, None])
        assert np.allclose(fresh.waypoints[0, 0], w0)  # a robot that was never that close is sent there
        return
    pytest.fail("no instance whose first waypoint is a router")


def test_with_pass_radius_a_robot_keeps_its_route(scene):
    """capt.pass_radius > 0 (cars): the route chosen at the start is kept while the assignment holds.
    A robot moved to where a fresh expert picks another first router still heads along the route it
    had (the disk expert re-chooses every step, and a turning car swung between two routes)."""
    cfg, m, g = scene
    plan = plan_map(m, g, cfg.robot.radius, cfg.orca.buffer)
    rng = np.random.default_rng(0)
    params = CaptParams(speed=cfg.sim.speed, pass_radius=1.0, via_hold=0.0)  # no hold: only the route is kept
    tried = 0
    for seed in range(40):
        x, t = instance(scene, 1, seed)
        ex = ExpertBatch([plan], t[None], params)
        ex.controls(x[None])
        if ex.first[0, 0] < 0:
            continue  # straight to the target: no route to keep
        route, v = [], ex.first[0, 0]
        while v >= 0:  # the route's nodes from its first router to the target
            route.append(ex.nodes[ex.node_off[0] + v])
            v = ex.next_hop[ex.node_off[0] + v, ex.assignment[0, 0]]
        for _ in range(20):
            y = x[0] + rng.uniform(-40, 40, 2)
            fresh = ExpertBatch([plan], t[None], params)
            fresh.controls(y[None, None])
            kept = ExpertBatch([plan], t[None], params)
            kept.controls(x[None])
            kept.controls(y[None, None])
            def on_route(w):
                return any(np.allclose(w, r) for r in route + [t[0]])

            if fresh.first[0, 0] < 0 or on_route(fresh.waypoints[0, 0]):
                continue  # y sees no router, or from y the best route is (or joins) the one it had
            tried += 1
            assert on_route(kept.waypoints[0, 0])
        if tried >= 5:
            return
    pytest.fail(f"only {tried} moves changed a fresh expert's first router")


def test_with_park_radius_a_robot_near_its_target_stops(scene):
    """capt.park_radius (cars): a robot that close to its assigned target gets u = 0, its waypoint (the
    label) still the target; without it, it keeps driving onto the point."""
    cfg, m, g = scene
    plan = plan_map(m, g, cfg.robot.radius, cfg.orca.buffer)
    from shapely.geometry import Point

    x, t = instance(scene, 2, 0)
    space, _ = configuration_space(m.width, m.height, m.obstacles, cfg)
    ways = [np.array([np.cos(a), np.sin(a)]) for a in np.linspace(0, 2 * np.pi, 16, endpoint=False)]
    x = np.stack([next(t[k] + d * w for w in ways if space.contains(Point(t[k] + d * w))) for k, d in ((0, 3.0), (1, 8.0))])
    parked = ExpertBatch([plan], t[None], CaptParams(speed=cfg.sim.speed, park_radius=5.0))
    u, a = parked.controls(x[None])
    near = np.linalg.norm(t[a[0]] - x, axis=1) < 5
    assert near.tolist() == [True, False]
    assert np.allclose(u[0, 0], 0) and np.linalg.norm(u[0, 1]) > 0
    assert np.allclose(parked.waypoints[0, 0], t[a[0, 0]])
    u0, _ = ExpertBatch([plan], t[None], CaptParams(speed=cfg.sim.speed)).controls(x[None])
    assert np.linalg.norm(u0[0, 0]) > 0


def hidden_routes(scene, params, tries=(60, 30)):
    """Robots whose kept route (chosen at x) has no next node in sight from y, one step after a move to
    y (a random point of the free space nearby): yields (expert, y, the hidden waypoint, free space, targets)."""
    from shapely.geometry import Point

    cfg, m, g = scene
    plan = plan_map(m, g, cfg.robot.radius, cfg.orca.buffer)
    space, _ = configuration_space(m.width, m.height, m.obstacles, cfg)
    rng = np.random.default_rng(1)
    for seed in range(tries[0]):
        x, t = instance(scene, 1, seed)
        for _ in range(tries[1]):
            y = x[0] + rng.uniform(-80, 80, 2)
            if not space.contains(Point(y)):
                continue
            probe = ExpertBatch([plan], t[None], params)
            probe.controls(x[None])
            probe.controls(y[None, None])
            if probe.hidden[0, 0] == 1:  # else y sees some node of the route
                yield probe, y, probe.waypoints[0, 0].copy(), space, t
                break


def test_with_pass_radius_a_route_out_of_sight_is_chosen_afresh(scene):
    """A robot moved to where none of its kept route's next nodes is in sight keeps heading for the
    hidden one for HIDDEN_STEPS - 1 steps (a turning car regains sight), then takes the route a fresh
    expert takes from there."""
    from stages.policies.expert import HIDDEN_STEPS

    cfg, m, g = scene
    plan = plan_map(m, g, cfg.robot.radius, cfg.orca.buffer)
    params = CaptParams(speed=cfg.sim.speed, pass_radius=1.0)
    checked = 0
    for probe, y, hidden, _, t in hidden_routes(scene, params):
        for _ in range(HIDDEN_STEPS - 2):
            probe.controls(y[None, None])
            assert np.allclose(probe.waypoints[0, 0], hidden)
        fresh = ExpertBatch([plan], t[None], params)
        fresh.controls(y[None, None])
        probe.controls(y[None, None])
        probe.controls(y[None, None])
        assert probe.hidden[0, 0] == 0 and np.allclose(probe.waypoints[0, 0], fresh.waypoints[0, 0])
        checked += 1
        if checked >= 3:
            break
    assert checked >= 3


def test_a_stalled_robot_hands_off_only_to_a_parked_robot_in_its_way():
    """capt.handoff_cone (cars: 60): a robot whose cost-to-go stalls swaps targets with a parked robot
    within 4 radii; with the cone, only with one that lies toward its waypoint, not one behind it."""
    from stages.config import Config
    from tests.conftest import room

    cfg = Config()
    m = room([])
    plan = plan_map(m, R.build(m, cfg), cfg.robot.radius, cfg.orca.buffer)

    def hands_off(parked_at, cone):
        t = np.array([parked_at, [250.0, 150.0]])
        x = np.array([parked_at, [150.0, 150.0]])  # robot 1 heads east, for its target; it does not move
        ex = ExpertBatch([plan], t[None], CaptParams(speed=cfg.sim.speed, handoff_after=5, handoff_cone=cone))
        return any(ex.controls(x[None])[1][0].tolist() == [1, 0] for _ in range(8))

    assert hands_off([120.0, 150.0], 180.0) and not hands_off([120.0, 150.0], 60.0)  # parked behind it
    assert hands_off([180.0, 150.0], 60.0)  # parked ahead, in its way


def test_with_handoff_passing_a_stalled_robot_hands_off_to_a_robot_on_its_target():
    """capt.handoff_passing: robot 1 stalls on the way to its target, where robot 0 stands stalled on the way to a
    target of its own (not parked: its own is 67 units on). With the rule they swap, so robot 0 stops where it
    stands and robot 1 heads on; without it neither rule applies (robot 0 is not parked, and they block no cycle).
    With robot 0 moving (not stalled) the rule does not hand off either."""
    from stages.config import Config
    from tests.conftest import room

    cfg = Config()
    m = room([])
    plan = plan_map(m, R.build(m, cfg), cfg.robot.radius, cfg.orca.buffer)
    t = np.array([[250.0, 150.0], [180.0, 150.0]])
    x = np.array([[183.0, 150.0], [150.0, 150.0]])  # robot 0 over robot 1's target; neither moves

    def hands_off(passing):
        ex = ExpertBatch([plan], t[None], CaptParams(speed=cfg.sim.speed, handoff_after=5, unjam=True, handoff_passing=passing))
        first = ex.controls(x[None])[1][0].tolist()
        return first, any(ex.controls(x[None])[1][0].tolist() == [1, 0] for _ in range(8))

    assert hands_off(False) == ([0, 1], False)
    assert hands_off(True) == ([0, 1], True)
    moving = ExpertBatch([plan], t[None], CaptParams(speed=cfg.sim.speed, handoff_after=5, unjam=True, handoff_passing=True))
    steps = [moving.controls(np.array([[181.0 + 0.9 * k, 150.0], [150.0, 150.0]])[None])[1][0].tolist() for k in range(10)]
    assert all(a == [0, 1] for a in steps)


def test_a_route_out_of_sight_is_kept_while_the_robot_comes_nearer(scene):
    """capt.hold_hidden: the count toward HIDDEN_STEPS starts afresh each time the robot has come CLOSER
    nearer to the hidden node: a car turning toward the next leg is not sent back to the node before it."""
    from shapely.geometry import Point

    from stages.policies.expert import CLOSER, HIDDEN_STEPS

    cfg, m, g = scene
    checked = 0
    for probe, y, hidden, space, _ in hidden_routes(scene, CaptParams(speed=cfg.sim.speed, pass_radius=1.0, hold_hidden=True)):
        way = (hidden - y) / np.linalg.norm(hidden - y)
        steps = [y + k * 2 * CLOSER * way for k in range(1, 2 * HIDDEN_STEPS)]
        if not all(space.contains(Point(z)) for z in steps):
            continue
        for z in steps:
            probe.controls(z[None, None])
            if probe.hidden[0, 0] == 0:
                break  # in sight again
            assert probe.hidden[0, 0] == 1 and np.allclose(probe.waypoints[0, 0], hidden)
        else:
            checked += 1
        if checked >= 3:
            break
    assert checked >= 3


def test_with_hold_ahead_a_robot_is_not_sent_back_for_a_point_gone_out_of_sight(scene):
    """capt.hold_ahead: a robot heading for a point further on its path (x), one step later out of sight of it
    (y), where the expert without it sends the robot back to a node behind it: it keeps heading for the
    point while it comes CLOSER nearer, for HIDDEN_STEPS - 1 steps without, then goes where the plain
    expert sends it. Such steps are found from the seeded instances' starts to a ring of offsets around them."""
    from shapely.geometry import Point

    from stages.policies.expert import CLOSER, HIDDEN_STEPS

    cfg, m, g = scene
    plan = plan_map(m, g, cfg.robot.radius, cfg.orca.buffer)
    space, _ = configuration_space(m.width, m.height, m.obstacles, cfg)
    ring = [r * np.array([np.cos(a), np.sin(a)]) for r in (3.0, 6.0, 9.0, 12.0) for a in np.linspace(0, 2 * np.pi, 24, endpoint=False)]

    def expert(t, hold):
        return ExpertBatch([plan], t[None], CaptParams(speed=cfg.sim.speed, hold_ahead=hold))

    checked = 0
    for seed in range(60):
        x, t = instance(scene, 1, seed)
        for y in (x[0] + d for d in ring):
            if not space.contains(Point(y)):
                continue
            held, plain = expert(t, True), expert(t, False)
            for e in (held, plain):
                e.controls(x[None])
            w = held.waypoints[0, 0].copy()
            held.controls(y[None, None])
            if held.hidden[0, 0] != 1:
                continue
            plain.controls(y[None, None])
            back = plain.waypoints[0, 0].copy()
            assert (back - y) @ (w - y) < 0  # the plain expert turns it round
            assert np.allclose(held.waypoints[0, 0], w)
            near = [y + k * 2 * CLOSER * (w - y) / np.linalg.norm(w - y) for k in range(1, 2 * HIDDEN_STEPS)]
            if all(space.contains(Point(z)) for z in near):
                nearing = expert(t, True)
                nearing.controls(x[None])
                for z in [y] + near:
                    nearing.controls(z[None, None])
                    if nearing.hidden[0, 0] == 0:
                        break  # in sight again
                    assert np.allclose(nearing.waypoints[0, 0], w)
            for _ in range(HIDDEN_STEPS - 2):  # standing still
                held.controls(y[None, None])
                assert np.allclose(held.waypoints[0, 0], w)
            held.controls(y[None, None])
            assert np.allclose(held.waypoints[0, 0], back)
            checked += 1
            break
    assert checked >= 2


def test_a_robot_in_the_margin_of_an_obstacle_plans_from_the_nearest_point_in_view(scene):
    """A centre inside the grown obstacles sees no router (a car's rectangle may go nearer a wall than its
    planning disk): the expert plans from INTO_VIEW past the nearest point of the visibility space, so the
    robot is sent where a robot standing there would be, not left with u = 0 (a car was, for good)."""
    from shapely.ops import nearest_points

    from stages.policies.expert import INTO_VIEW

    cfg, m, g = scene
    plan = plan_map(m, g, cfg.robot.radius, cfg.orca.buffer)
    view = free_space(m.width, m.height, m.obstacles, cfg.robot.radius + cfg.orca.buffer - 0.05)
    solid = shapely.union_all([shapely.Polygon(o) for o in m.obstacles])
    x, t = instance(scene, 2, 0)
    checked = 0
    for o in m.obstacles:
        ring = shapely.Polygon(o).buffer(cfg.robot.radius + cfg.orca.buffer - 3.0).exterior
        for s in np.linspace(0, 1, 7, endpoint=False):
            y = np.array(ring.interpolate(s, normalized=True).coords[0])
            if not (0 < y[0] < m.width and 0 < y[1] < m.height) or solid.contains(shapely.Point(y)):
                continue
            x[0] = y
            ex = ExpertBatch([plan], t[None], CaptParams(speed=cfg.sim.speed))
            if np.isfinite(ex.distances(x[None])[0][0, 0]).any():
                continue  # y sees something after all
            u, _ = ex.controls(x[None])
            q = np.array(nearest_points(view.boundary, shapely.Point(y))[0].coords[0])
            z = q + INTO_VIEW * (q - y) / np.linalg.norm(q - y)
            assert view.contains(shapely.Point(z))
            there = ExpertBatch([plan], t[None], CaptParams(speed=cfg.sim.speed))
            if not np.isfinite(there.distances(np.stack([z, x[1]])[None])[0][0, 0]).any():
                continue  # z lies in a sliver of the visibility space between two obstacles' margins
            there.controls(np.stack([z, x[1]])[None])
            assert np.linalg.norm(u[0, 0]) > 0
            assert np.allclose(ex.waypoints[0, 0], there.waypoints[0, 0])
            checked += 1
    assert checked >= 3


def test_carry_costs_bounds_each_cost_by_the_last_plus_the_distance_moved(scene):
    """capt.carry_costs (cars): e_ij after a move is min(fresh, last + |move|), a bound on the true
    distance (back, then on along the old path). Where a router goes out of sight the fresh e_ij jumps
    by more than the move; ``forget`` drops the bound with the rest of the episode's memory."""
    from shapely.geometry import Point

    cfg, m, g = scene
    plan = plan_map(m, g, cfg.robot.radius, cfg.orca.buffer)
    space, _ = configuration_space(m.width, m.height, m.obstacles, cfg)
    params = CaptParams(speed=cfg.sim.speed, carry_costs=True)
    rng = np.random.default_rng(2)
    jumps = 0
    for seed in range(40):
        x, t = instance(scene, 2, seed)
        for _ in range(10):
            y = x.copy()
            y[0] += rng.uniform(-6, 6, 2)
            if not space.contains(Point(y[0])):
                continue
            fresh = [ExpertBatch([plan], t[None], CaptParams(speed=cfg.sim.speed)).distances(z[None])[0][0] for z in (x, y)]
            ex = ExpertBatch([plan], t[None], params)
            ex.controls(x[None])
            ex.controls(y[None])
            bound = fresh[0] + np.linalg.norm(y - x, axis=1)[:, None]
            assert np.allclose(ex.carried[1][0], np.minimum(fresh[1], bound))
            jumps += int(np.any(fresh[1] > bound + 1.0))
            ex.forget()
            ex.controls(y[None])
            assert np.allclose(ex.carried[1][0], fresh[1])
    assert jumps >= 1


# --- crowds (issue 32): candidates from a grid, sparse costs, sparse assignment ---------------------------------------

def _dense_optimum(c):
    from scipy.optimize import linear_sum_assignment

    r, a = linear_sum_assignment(c)
    return c[r, a].sum()


def test_sparse_assignment_equals_the_dense_one_where_both_apply():
    from stages.policies.expert import _sparse_assign

    rng = np.random.default_rng(0)
    for n in (5, 40, 120):
        c = rng.uniform(0, 100, (n, n))
        full = np.tile(np.arange(n), (n, 1))
        match, v = np.full(n, -1), np.zeros(n)
        status, total, _ = _sparse_assign(full, c.copy(), v, match, np.zeros(n, np.int64), False, 0.05)
        assert status == 1 and sorted(match) == list(range(n)) and np.isclose(total, _dense_optimum(c), rtol=0, atol=1e-9)
        assert np.isclose(c[np.arange(n), match].sum(), total)
        # a sparse set holding the dense optimum and a few others: the same optimum
        from scipy.optimize import linear_sum_assignment
        opt = linear_sum_assignment(c)[1]
        cand = np.concatenate([opt[:, None], rng.integers(0, n, (n, 4))], axis=1)
        cand = np.array([list(dict.fromkeys(r)) + [-1] * (5 - len(set(r))) for r in cand])
        w = np.where(cand >= 0, c[np.arange(n)[:, None], np.maximum(cand, 0)], 0.0)
        status, total, _ = _sparse_assign(cand, w, np.zeros(n), np.full(n, -1), np.zeros(n, np.int64), False, 0.05)
        assert status == 1 and np.isclose(total, _dense_optimum(c), atol=1e-9)


def test_sparse_assignment_warm_start_bound_and_infeasible():
    from stages.policies.expert import _sparse_assign

    rng = np.random.default_rng(1)
    n = 60
    c = rng.uniform(0, 100, (n, n))
    full = np.tile(np.arange(n), (n, 1))
    v, match = np.zeros(n), np.full(n, -1)
    _sparse_assign(full, c, v, match, np.zeros(n, np.int64), False, 0.05)
    cur = match.copy()
    # the current assignment is optimal: the bound from the kept potentials skips the solve
    assert _sparse_assign(full, c, v, match, cur, True, 0.05)[0] == 0
    # costs moved: the warm-started solve (kept potentials and matching) finds the new optimum
    c2 = c + rng.uniform(-5, 5, c.shape)
    status, total, cur_cost = _sparse_assign(full, c2, v, match, cur, True, 0.0)
    assert status == 1 and np.isclose(total, _dense_optimum(c2), atol=1e-9) and np.isclose(cur_cost, c2[np.arange(n), cur].sum())
    # two rows that can take only the same column: no full matching
    cand = np.array([[0, -1], [0, -1], [1, 2]])
    assert _sparse_assign(cand, np.ones((3, 2)), np.zeros(3), np.full(3, -1), np.zeros(3, np.int64), False, 0.0)[0] == -1


def test_candidate_targets_come_from_the_grid():
    from stages.geometry.spatial import knn_points, point_grid

    rng = np.random.default_rng(2)
    p = np.round(rng.uniform(0, 500, (300, 2)))  # rounded: ties, broken by index
    meta, start, items = point_grid(p, np.ones(len(p), bool), 1.0)
    ids, dd = np.empty(16, np.int64), np.empty(16)
    for q in np.concatenate([rng.uniform(-50, 550, (50, 2)), p[:5]]):
        m = knn_points(meta, start, items, p, q[0], q[1], 16, -1, ids, dd)
        d = ((p - q) ** 2).sum(axis=1)
        assert m == 16 and list(ids) == list(np.lexsort((np.arange(len(p)), d))[:16])


@pytest.mark.parametrize("enter_relays", [False, True])
def test_crowd_costs_equal_the_dense_ones_on_the_candidates(scene, monkeypatch, enter_relays):
    import stages.policies.expert as E

    cfg, m, g = scene
    plan = plan_map(m, g, cfg.robot.radius, cfg.orca.buffer)
    x, t = instance(scene, 80, 5)
    p = CaptParams(speed=cfg.sim.speed, enter_relays=enter_relays)
    dense = ExpertBatch([plan], t[None], p)
    cost, via = dense.distances(x[None])
    crowd = ExpertBatch([plan], t[None], p)
    assert crowd.crowd and not ExpertBatch([plan], t[None, :E.CROWD_FROM - 1], CaptParams(speed=cfg.sim.speed)).crowd
    u, a = crowd.controls(x[None])
    st = crowd._crowd
    cand = st["cand"][0]
    near = np.argsort(((x[:, None] - t[None]) ** 2).sum(-1), axis=1, kind="stable")[:, :E.CANDIDATES]
    for i in range(len(x)):
        k = cand[i] >= 0
        assert set(near[i]) <= set(cand[i][k])
        assert np.array_equal(st["cost"][0, i, k], cost[0, i, cand[i][k]])
    # every robot gets a target of its candidates, each target one robot
    assert sorted(a[0].tolist()) == list(range(len(x)))
    assert all(a[0, i] in cand[i] for i in range(len(x)))
    assert np.isfinite(u).all()


def test_crowd_costs_between_exact_searches_are_paths_and_exact_past_the_refresh(scene):
    """A crowd robot that moved less than CROWD_REFRESH radii keeps its candidates and first routers: its
    e_ij are the lengths of paths through routers it still sees (never below the exact ones, equal where
    straight); one that moved farther, or has made no progress for STALLED_EXACT steps, is searched
    exactly again."""
    import stages.policies.expert as E
    from stages.geometry.visibility import segment_free

    cfg, m, g = scene
    plan = plan_map(m, g, cfg.robot.radius, cfg.orca.buffer)
    x, t = instance(scene, 80, 5)
    p = CaptParams(speed=cfg.sim.speed)
    crowd = ExpertBatch([plan], t[None], p)
    crowd.controls(x[None])
    st, rng = crowd._crowd, np.random.default_rng(3)
    edges = crowd.edges[crowd.edge_off[0]:crowd.edge_off[1]]
    for reach, cached, stalled in ((0.3, True, 0), (E.CROWD_REFRESH + 0.5, False, 0), (0.3, False, E.STALLED_EXACT)):
        crowd.stalled[:] = stalled
        ang = rng.uniform(0, 2 * np.pi, len(x))
        y = x + reach * p.radius * np.stack([np.cos(ang), np.sin(ang)], axis=1)
        free = np.array([segment_free(a[0], a[1], b[0], b[1], edges) for a, b in zip(x, y)])
        y[~free] = x[~free]  # stay in the free space
        moved = np.any(y != x, axis=1)
        before = st["exact"]
        crowd._crowd_rows(y[None], np.ones(1, bool), moved[None], crowd.assignment, cached=True)
        exact = ExpertBatch([plan], t[None], p).distances(y[None])[0][0]
        cand, cost, via = st["cand"][0], st["cost"][0], st["via"][0]
        k = cand >= 0
        rows, cols = np.nonzero(k)
        assert np.all(cost[k] >= exact[rows, cand[k]] - 1e-9)
        if cached:
            assert st["exact"] - before < moved.sum()  # some kept their paths
            straight = via[k] == -1
            assert np.allclose(cost[k][straight], exact[rows, cand[k]][straight])
            for i, q in zip(rows[via[k] >= 0], cols[via[k] >= 0]):  # the router is in sight, the length its path's
                a = plan.nodes[via[i, q]]
                assert segment_free(y[i, 0], y[i, 1], a[0], a[1], edges)
                assert np.isclose(cost[i, q], np.linalg.norm(y[i] - a) + crowd.to_target[via[i, q], cand[i, q]])
        else:
            assert st["exact"] - before == moved.sum()
            assert np.array_equal(cost[k][moved[rows]], exact[rows, cand[k]][moved[rows]])
        x = y


def _stalled_pair(x, t, waypoints, cost, unjam=True, moving=()):
    """An expert on an open room whose robots at x (N, 2) have stalled for longer than handoff_after, each
    heading for its waypoint, but the ``moving`` ones; ``cost`` (N, N): the e_ij its unjam rule reads.
    Returns the expert after one ``_handoff`` call."""
    from stages.config import Config
    from tests.conftest import room

    cfg = Config()
    m = room([])
    plan = plan_map(m, R.build(m, cfg), cfg.robot.radius, cfg.orca.buffer)
    p = CaptParams(speed=cfg.sim.speed, handoff_after=5, unjam=unjam)
    ex = ExpertBatch([plan], t[None], p)
    N = len(x)
    ex.assignment[0] = np.arange(N)
    ex.started[0] = True
    ex.waypoints = np.asarray(waypoints, float)[None]
    ex.stalled[:] = 6
    ex.best_togo[:] = 1.0
    ex.best_togo[0, list(moving)] = np.inf  # these make progress this step
    ex._handoff(x[None], np.ones((1, N)), np.ones(1, bool), lambda b, i, j: cost[i, j])  # no progress on best_togo
    return ex


def test_a_parked_robot_on_the_way_hands_off_and_the_robot_taking_its_place_backs_off():
    """capt.unjam: a stalled robot hands off to a parked robot that stands on its straight way to its waypoint
    beyond the 4 radii (here 45 units: one parked in the mouth of a one-cell door), not to one as far beside the
    way, nor without unjam; and it backs away from the parked one for YIELD_STEPS steps, so that one can leave."""
    from stages.policies.expert import YIELD_STEPS

    def expert(parked_at, unjam=True):
        x = np.array([[100.0, 150.0], parked_at])
        t = np.array([[250.0, 150.0], parked_at])  # robot 1 on its target
        return _stalled_pair(x, t, [[250.0, 150.0], parked_at], np.full((2, 2), 100.0), unjam=unjam)

    ex = expert([145.0, 150.0])
    assert ex.assignment[0].tolist() == [1, 0]
    assert ex.yield_until[0].tolist() == [ex.steps + YIELD_STEPS, 0] and ex.yield_to[0, 0] == 1
    assert expert([145.0, 150.0], unjam=False).assignment[0].tolist() == [0, 1]
    assert expert([130.0, 185.0]).assignment[0].tolist() == [0, 1]  # 46 away, 35 beside the way
    assert expert([190.0, 150.0]).assignment[0].tolist() == [0, 1]  # on the way, but 90 away


def test_robots_head_on_pass_their_targets_round():
    """capt.unjam: two stalled robots each with the other ahead, toward its waypoint (head-on in a one-lane
    corridor), swap targets; three in a cycle rotate them, each taking its blocker's; the swap is made whatever
    Eq. 1 says (e_ij ties here), and no robot backs away, for each now drives away from its blocker."""
    x = np.array([[100.0, 150.0], [121.0, 150.0]])
    t = np.array([[250.0, 150.0], [20.0, 150.0]])  # robot 0 east past robot 1, robot 1 west past robot 0
    cost = np.full((2, 2), 100.0)
    ex = _stalled_pair(x, t, t, cost)
    assert ex.assignment[0].tolist() == [1, 0] and not (ex.yield_until > ex.steps).any()
    assert ex.frozen_until[0] > ex.steps and (ex.stalled == 0).all()
    assert _stalled_pair(x, t, t, cost, unjam=False).assignment[0].tolist() == [0, 1]
    # each takes the target of its blocker, the next round the cycle; a robot nobody blocks is left alone
    x3 = np.array([[100.0, 150.0], [122.0, 150.0], [111.0, 169.0], [200.0, 250.0]])  # a triangle, and one apart
    way = np.array([[128.0, 122.0], [140.0, 185.0], [71.0, 157.0], [250.0, 250.0]])  # each has the next only ahead
    t3 = np.array([[250.0, 150.0], [120.0, 280.0], [20.0, 100.0], [280.0, 250.0]])
    ex = _stalled_pair(x3, t3, way, np.full((4, 4), 100.0))
    assert ex.assignment[0].tolist() == [1, 2, 0, 3]


def test_a_robot_behind_its_blocker_on_both_ways_backs_away():
    """capt.unjam: where the blocker is nearer than the robot to both targets (the one behind cutting a
    corner into the one ahead), the targets still go round and the robot behind backs away from its blocker
    for YIELD_STEPS steps at full speed; its waypoint, the label, stays the path's."""
    from stages.policies.expert import YIELD_STEPS

    x = np.array([[100.0, 150.0], [121.0, 150.0]])
    t = np.array([[250.0, 150.0], [260.0, 150.0]])
    way = np.array([[121.0, 150.0], [100.0, 160.0]])  # each heads into the other
    cost = np.array([[150.0, 160.0], [129.0, 139.0]])  # robot 1 is ahead on both ways
    ex = _stalled_pair(x, t, way, cost)
    assert ex.yield_until[0].tolist() == [ex.steps + YIELD_STEPS, 0] and ex.yield_to[0, 0] == 1
    assert ex.assignment[0].tolist() == [1, 0]
    for _ in range(YIELD_STEPS):
        u, _ = ex._step(x[None], x[None], ex.assignment.copy(), np.zeros((1, 2)), np.full((1, 2), -1), np.ones(1, bool))
        assert np.allclose(u[0, 0], [-ex.p.speed, 0.0])  # straight away from robot 1
        assert not np.allclose(ex.waypoints[0, 0], x[0] + u[0, 0])
    u, _ = ex._step(x[None], x[None], ex.assignment.copy(), np.zeros((1, 2)), np.full((1, 2), -1), np.ones(1, bool))
    assert u[0, 0, 0] > 0  # done: back on its way (east, to its target)


def test_with_spare_stuck_a_robot_that_could_not_back_away_is_spared_and_its_blocker_backs_away():
    """capt.spare_stuck: the robot behind its blocker backed away and did not move (a wall behind it: two robots
    stood 1 900 steps of a 300-robot episode so); the next time the pair jams, its blocker backs away from it
    instead. Without the rule, or when the robot did move, it backs away again."""
    from dataclasses import replace

    from stages.policies.expert import YIELD_STEPS

    x = np.array([[100.0, 150.0], [121.0, 150.0]])
    t = np.array([[250.0, 150.0], [260.0, 150.0]])
    way = np.array([[121.0, 150.0], [100.0, 160.0]])  # each heads into the other
    cost = np.array([[150.0, 160.0], [129.0, 139.0]])  # robot 1 is ahead of robot 0 on both ways

    def jam_again(spare: bool, moved: float):
        ex = _stalled_pair(x, t, way, cost)
        assert ex.yield_until[0].tolist() == [ex.steps + YIELD_STEPS, 0]  # the first time robot 0 backs away
        ex.p = replace(ex.p, spare_stuck=spare)
        ex.steps = int(max(ex.frozen_until[0], ex.yield_until[0].max())) + 1
        ex.assignment[0], ex.stalled[:], ex.best_togo[:] = [0, 1], 6, 1.0  # stalled again, as before the swap
        now = x + [[-moved, 0.0], [0.0, 0.0]]
        ex._handoff(now[None], np.ones((1, 2)), np.ones(1, bool), lambda b, i, j: cost[i, j])
        giving = ex.yield_until[0] > ex.steps
        return giving.tolist(), ex.yield_to[0, giving].tolist()

    assert jam_again(True, 0.5) == ([False, True], [0])  # robot 1 backs away from robot 0
    assert jam_again(False, 0.5) == ([True, False], [1])
    assert jam_again(True, 5.0) == ([True, False], [1])  # robot 0 did move: it is asked again


def test_with_count_after_yield_a_robot_backing_away_after_a_hand_off_is_not_stalled():
    """capt.count_after_yield: a robot backing away after taking a parked robot's target (farther from its target
    each step) does not count as stalled, and when it is done its count starts from where it stands. Without the
    rule the steps backing away counted: in a 1000-robot episode such a robot, on its way back, was counted stalled
    again before it could get nearer than where it started, and the two passed two targets back and forth every
    22 steps for 2 000 steps."""
    from dataclasses import replace

    from stages.policies.expert import YIELD_STEPS

    x = np.array([[100.0, 150.0], [145.0, 150.0]])
    t = np.array([[250.0, 150.0], [145.0, 150.0]])  # robot 1 parked on its target, on robot 0's way

    def counts(rule: bool):
        ex = _stalled_pair(x, t, [[250.0, 150.0], [145.0, 150.0]], np.full((2, 2), 100.0))
        assert ex.yield_until[0, 0] == ex.steps + YIELD_STEPS  # robot 0 took robot 1's target and backs away
        ex.p = replace(ex.p, count_after_yield=rule)
        out = []
        for s in range(YIELD_STEPS + 3):
            ex.steps += 1
            ex._handoff(x[None], np.array([[50.0 + s, 1.0]]), np.ones(1, bool), lambda b, i, j: 100.0)
            out.append(int(ex.stalled[0, 0]))
        return out

    assert counts(True) == [0] * YIELD_STEPS + [1, 2, 3]
    assert counts(False) == list(range(YIELD_STEPS + 3))
    # backing away from a blocker ahead on both ways (unjam's give-way, no parked robot) still counts
    x2, t2 = np.array([[100.0, 150.0], [121.0, 150.0]]), np.array([[250.0, 150.0], [260.0, 150.0]])
    ex = _stalled_pair(x2, t2, [[121.0, 150.0], [100.0, 160.0]], np.array([[150.0, 160.0], [129.0, 139.0]]))
    assert ex.yield_until[0, 0] == ex.steps + YIELD_STEPS
    ex.p = replace(ex.p, count_after_yield=True)
    for s in range(3):
        ex.steps += 1
        ex._handoff(x2[None], np.array([[50.0 + s, 1.0]]), np.ones(1, bool), lambda b, i, j: 100.0)
    assert ex.stalled[0, 0] == 2


def test_a_robot_backing_away_makes_the_one_behind_it_back_away_too():
    """capt.unjam: the robot it would back into backs away as well, and the one behind that, but a
    parked robot stays (three in a one-lane corridor: the middle one backing into the third stood still)."""
    x = np.array([[100.0, 150.0], [121.0, 150.0], [79.0, 150.0], [58.0, 150.0], [200.0, 250.0]])
    t = np.array([[250.0, 150.0], [260.0, 150.0], [270.0, 150.0], [58.0, 150.0], [280.0, 250.0]])  # robot 3 on its target
    way = np.array([[121.0, 150.0], [100.0, 160.0], [100.0, 150.0], [58.0, 150.0], [280.0, 250.0]])
    cost = np.full((5, 5), 200.0)
    cost[1, :2] = [129.0, 139.0]
    cost[0, :2] = [150.0, 160.0]  # robot 1 is ahead of robot 0 on both ways
    ex = _stalled_pair(x, t, way, cost, moving=[2])  # robot 2 just came up behind: no hand-off with robot 3
    giving = ex.yield_until[0] > ex.steps
    assert giving.tolist() == [True, False, True, False, False]
    assert ex.yield_to[0, 0] == 1 and ex.yield_to[0, 2] == 0
    u, _ = ex._step(x[None], x[None], ex.assignment.copy(), np.zeros((1, 5)), np.full((1, 5), -1), np.ones(1, bool))
    assert np.allclose(u[0, [0, 2]], [[-ex.p.speed, 0.0]] * 2)
