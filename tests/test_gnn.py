from types import SimpleNamespace

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from stages.nn.graphs import edges_of, node_types
from stages.nn.model import (EntityConv, NavGNN, PointerHead, RoundGraphs, SumMax,  # noqa: E402
                             label_to_displacement, waypoint_label, widen_route_inputs)
from stages.nn.auction import auction_targets, knearest_field  # noqa: E402
from stages.nn.route import assigned_targets, distance_field, matched_targets, route_field, route_inputs  # noqa: E402


def graph(N, M, rng):
    pos = rng.uniform(0, 700, size=(2 * N + M, 2)).astype(np.float32)
    router_edges = np.array([[i, i + 1] for i in range(M - 1)])
    rr = rng.random((N, M)) < 0.6
    tr = rng.random((N, M)) < 0.6
    types = node_types(N, M, rng.random(N) < 0.5, rng.random(N) < 0.5)
    return pos, types, router_edges, rr, tr


def run(model, N, M, pos, types, router_edges, rr, tr, rounds=3):
    e = torch.from_numpy(edges_of(N, M, router_edges, rr, tr))
    is_robot = torch.from_numpy(np.r_[np.ones(N, bool), np.zeros(M + N, bool)])
    h = model.initial_state(2 * N + M)
    with torch.no_grad():
        for _ in range(rounds):
            h, out = model.step(h, torch.from_numpy(pos), torch.from_numpy(types), is_robot, e, 700.0)
    return out[:N].numpy()


@pytest.mark.parametrize("head", ["mlp", "pointer"])
def test_permutation_equivariance_over_robots_and_routers(head):
    rng = np.random.default_rng(0)
    N, M = 4, 6
    pos, types, router_edges, rr, tr = graph(N, M, rng)
    torch.manual_seed(0)
    model = NavGNN(hidden=16, layers=2, head=head)
    base = run(model, N, M, pos, types, router_edges, rr, tr)
    p_rob = rng.permutation(N)
    p_rou = rng.permutation(M)
    inv_rou = np.argsort(p_rou)
    order = np.r_[p_rob, N + p_rou, N + M + np.arange(N)]
    out = run(model, N, M, pos[order], types[order], inv_rou[router_edges], rr[p_rob][:, p_rou], tr[:, p_rou])
    assert np.allclose(out, base[p_rob], atol=1e-5)


@pytest.mark.parametrize("head", ["mlp", "pointer"])
def test_runs_on_more_robots_and_routers_than_trained(head):
    rng = np.random.default_rng(1)
    model = NavGNN(hidden=16, layers=2, head=head)
    for N, M in ((5, 8), (100, 40)):
        out = run(model, N, M, *graph(N, M, rng))
        assert out.shape == (N, 2) and np.all(np.isfinite(out))


def test_message_passing_on_four_nodes_by_hand():
    """One robot (0), two routers (1, 2), one target (3): hand-computed Eq. (2) round."""
    conv = EntityConv(hidden=2, layers=1)
    with torch.no_grad():
        for block, w, b in ((conv.robot_block, 0.5, 0.1), (conv.router_block, -0.25, 0.2)):
            block[0].weight.fill_(w)
            block[0].weight[1] *= -2.0  # the two hidden units differ, so LayerNorm has something to normalize
            block[0].bias.fill_(b)
    pos = np.array([[0, 0], [70, 0], [0, 140], [70, 70]], np.float32)
    types = node_types(1, 2, np.array([False]), np.array([True]))
    h = np.array([[1, 2], [3, 4], [5, 6], [7, 8]], np.float32)
    edge_index = edges_of(1, 2, np.array([[0, 1]]), np.array([[True, False]]), np.array([[True, True]]))
    got = conv(torch.from_numpy(h), torch.from_numpy(pos), torch.from_numpy(types),
               torch.tensor([True, False, False, False]), torch.from_numpy(edge_index), 70.0).detach().numpy()

    def msg(src, dst):
        z = np.concatenate([h[src], (pos[src] - pos[dst]) / 70.0, types[src]])
        w, b = (0.5, 0.1) if src == 0 else (-0.25, 0.2)
        return np.array([w * z.sum() + b, -2 * w * z.sum() + b])

    def update(a):  # ReLU(LayerNorm(a)) with unit weight, zero bias, eps 1e-5
        return np.maximum((a - a.mean()) / np.sqrt(a.var() + 1e-5), 0)

    senders = {0: [0, 1], 1: [1, 0, 2, 3], 2: [2, 1, 3], 3: [3, 1, 2]}  # self loop + edges into each node
    want = np.stack([update(sum(msg(s, d) for s in senders[d])) for d in range(4)])
    assert np.allclose(got, want, atol=1e-6)
    assert "hidden=2" in repr(conv)


def test_sum_max_aggregation_by_hand():
    """aggregate="sum+max": the update sees W [sum; element-wise max] of the incoming messages."""
    conv = EntityConv(hidden=2, layers=1, aggregate="sum+max")
    with torch.no_grad():
        for block in (conv.robot_block, conv.router_block):
            block[0].weight.zero_()
            block[0].weight[0, 0] = 1.0  # message = (h_src[0], -h_src[0])
            block[0].weight[1, 0] = -1.0
            block[0].bias.zero_()
        conv.combine.weight.copy_(torch.tensor([[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]]))  # (sum[0], max[0])
        conv.combine.bias.zero_()
    h = torch.tensor([[1.0, 0], [3, 0], [-2, 0], [5, 0]])
    pos = torch.zeros(4, 2)
    types = torch.from_numpy(node_types(1, 2, np.array([False]), np.array([True])))
    edges = torch.from_numpy(edges_of(1, 2, np.array([[0, 1]]), np.array([[True, False]]), np.array([[True, True]])))
    got = conv(h, pos, types, torch.tensor([True, False, False, False]), edges, 70.0).detach().numpy()
    senders = {0: [0, 1], 1: [1, 0, 2, 3], 2: [2, 1, 3], 3: [3, 1, 2]}
    x = h[:, 0].numpy()

    def update(a):
        return np.maximum((a - a.mean()) / np.sqrt(a.var() + 1e-5), 0)

    want = np.stack([update(np.array([x[senders[d]].sum(), x[senders[d]].max()])) for d in range(4)])
    assert np.allclose(got, want, atol=1e-6)
    assert "sum+max" in repr(conv)


@pytest.mark.parametrize("aggregate", ["sum", "sum+max"])
def test_reordered_round_is_eq_2_per_edge(aggregate):
    """EntityConv's reordering (first Linear split into node and edge parts, edges sorted by sender
    kind, with "sum" the last Linear after the sum) computes Eq. 2's per-edge N_a / N_r, gradients too."""
    rng = np.random.default_rng(2)
    N, M, H = 4, 6, 16
    pos, types, router_edges, rr, tr = graph(N, M, rng)
    torch.manual_seed(0)
    conv = EntityConv(hidden=H, layers=3, aggregate=aggregate)
    is_robot = torch.from_numpy(np.r_[np.ones(N, bool), np.zeros(M + N, bool)])
    edges = torch.from_numpy(edges_of(N, M, router_edges, rr, tr))
    h, p, t = torch.randn(2 * N + M, H), torch.from_numpy(pos), torch.from_numpy(types)
    src, dst = edges
    z = torch.cat([h[src], (p[src] - p[dst]) / 70.0, t[src]], dim=1)
    msg = torch.where(is_robot[src][:, None], conv.robot_block(z), conv.router_block(z))
    want = torch.zeros(len(h), H).index_add(0, dst, msg)
    if aggregate == "sum+max":
        top = torch.zeros(len(h), H).scatter_reduce(0, dst[:, None].expand(-1, H), msg, "amax", include_self=False)
        want = conv.combine(torch.cat([want, top], dim=1))
    want = torch.relu(conv.norm(want))
    got = conv(h, p, t, is_robot, edges, 70.0)
    assert torch.allclose(got, want, atol=1e-5)
    g_want = torch.autograd.grad((want * want).sum(), list(conv.parameters()))
    g_got = torch.autograd.grad((got * got).sum(), list(conv.parameters()))
    assert all(torch.allclose(a, b, atol=1e-5) for a, b in zip(g_got, g_want))


@pytest.mark.parametrize("aggregate,layers", [("sum", 1), ("sum", 3), ("sum+max", 1), ("sum+max", 3)])
def test_an_inference_round_in_edge_chunks_is_the_whole_round_bit_for_bit(monkeypatch, aggregate, layers):
    """Without autograd a round's messages are made and aggregated about EDGE_CHUNK edges at a time (a crowd's
    (E, H) messages took 0.6 GB at once): the same floats as the whole round, with a node that no edge reaches
    (SumMax's zero start); the pieces cover the edges in order, none straddles the robot senders' block and none
    is short."""
    import stages.nn.model as model

    rng = np.random.default_rng(5)
    N, M, H = 12, 20, 16
    pos, types, router_edges, rr, tr = graph(N, M, rng)
    torch.manual_seed(1)
    conv = EntityConv(hidden=H, layers=layers, aggregate=aggregate)
    is_robot = torch.from_numpy(np.r_[np.ones(N, bool), np.zeros(M + N, bool)])
    edges = torch.from_numpy(edges_of(N, M, router_edges, rr, tr))
    edges = edges[:, edges[1] != N + 2]  # router 2 hears nothing
    h, p, t = torch.randn(2 * N + M, H), torch.from_numpy(pos), torch.from_numpy(types)
    with torch.no_grad():
        whole = conv(h, p, t, is_robot, edges, 70.0)
        monkeypatch.setattr(model, "EDGE_CHUNK", 32)
        chunked = conv(h, p, t, is_robot, edges, 70.0)
    assert torch.equal(chunked, whole)
    n, E = int(is_robot[edges[0]].sum()), edges.shape[1]
    pieces = model.edge_chunks(n, E)
    assert len(pieces) > 4 and [lo for lo, _ in pieces[1:]] == [hi for _, hi in pieces[:-1]] and (pieces[0][0], pieces[-1][1]) == (0, E)
    assert all(hi <= n or lo >= n for lo, hi in pieces) and all(16 <= hi - lo < 48 for lo, hi in pieces)
    assert model.edge_chunks(3, 100) == [(0, 3), (3, 35), (35, 67), (67, 100)]


def test_sum_max_is_torch_sum_and_scatter_max_with_its_gradient():
    """Ties share the gradient evenly and a max of exactly 0.0 counts the zero start as a tie, as in torch."""
    torch.manual_seed(1)
    V, H = 7, 5
    msg = torch.randn(60, H).round()  # integers: many ties and exact zeros
    dst = torch.cat([torch.arange(V), torch.randint(0, V, (60 - V,))])
    a, b = msg.clone().requires_grad_(), msg.clone().requires_grad_()
    want = torch.cat([torch.zeros(V, H).index_add(0, dst, a),
                      torch.zeros(V, H).scatter_reduce(0, dst[:, None].expand(-1, H), a, "amax", include_self=False)], dim=1)
    got = SumMax.apply(b, dst, V)
    grad = torch.randn(V, 2 * H)
    want.backward(grad)
    got.backward(grad)
    assert torch.equal(got, want) and torch.equal(b.grad, a.grad)


def test_pointer_head_on_four_nodes_by_hand():
    """Robot 0 hears itself, router 1 and target 3; equal scores average those senders and the free point."""
    head = PointerHead(hidden=2, head_layers=1, reach=60.0)
    with torch.no_grad():
        head.score[0].weight.zero_()
        head.score[0].bias.fill_(0.7)
        head.free[0].weight.zero_()
        head.free[0].bias.copy_(torch.tensor([0.7, 0.5, 0.0]))  # free logit 0.7 (= the others), free point (0.5 L, 0)
    pos = torch.tensor([[0, 0], [40, 0], [0, 140], [0, 20]], dtype=torch.float32)
    types = torch.from_numpy(node_types(1, 2, np.array([False]), np.array([False])))
    edges = torch.from_numpy(edges_of(1, 2, np.array([[0, 1]]), np.array([[True, False]]), np.array([[True, True]]),
                                      np.array([[True]])))
    is_robot = torch.tensor([True, False, False, False])
    out = head(torch.zeros(4, 2), pos, types, is_robot, edges, 70.0).detach().numpy()
    disp = (np.array([0, 0]) + np.array([40, 0]) + np.array([0, 20]) + np.array([30, 0])) / 4  # self, router, target, free
    assert np.allclose(out[0], waypoint_label(disp[None], np.zeros((1, 2)), 60.0)[0], atol=1e-6)
    assert np.all(out[1:] == 0)  # only robots have an output


def test_pointer_head_names_a_sender_exactly():
    """A dominant score on one sender gives that sender's position: the expert's waypoint is such a sender."""
    head = PointerHead(hidden=2, head_layers=1, reach=60.0)
    with torch.no_grad():
        head.score[0].weight.zero_()
        head.score[0].weight[0, 4 + 2 + 2] = 50.0  # type column e3: targets
        head.score[0].bias.zero_()
        head.free[0].weight.zero_()
        head.free[0].bias.copy_(torch.tensor([-50.0, 0.3, 0.3]))
    pos = torch.tensor([[5, 5], [40, 0], [0, 140], [12, 9]], dtype=torch.float32)
    types = torch.from_numpy(node_types(1, 2, np.array([False]), np.array([True])))  # target occupied: type +e3
    edges = torch.from_numpy(edges_of(1, 2, np.array([[0, 1]]), np.array([[True, True]]), np.array([[True, True]]),
                                      np.array([[True]])))
    out = head(torch.zeros(4, 2), pos, types, torch.tensor([True, False, False, False]), edges, 70.0).detach().numpy()
    back = label_to_displacement(out[:1].astype(np.float64), 60.0)[0]
    assert np.allclose(back, [7.0, 4.0], atol=1e-3)


def test_route_field_on_a_hand_built_line():
    """Target 0 (free) - router 1 - router 2 - target 3 (occupied), robot 4 hearing routers 1 and 2 and itself:
    distances 0 / 10 / 30 / 60, and the way through router 2 is 20 longer than through router 1."""
    free = np.array([True, False, False, False, False])
    robot = np.array([False, False, False, False, True])
    pos = np.array([[0, 0], [10, 0], [30, 0], [60, 0], [20, 5]], np.float64)
    src = np.array([0, 1, 1, 2, 2, 3, 1, 2, 4])
    dst = np.array([1, 0, 2, 1, 3, 2, 4, 4, 4])
    rel = (pos[src] - pos[dst]).T
    mesh = slice(0, 6)
    assert np.allclose(distance_field(free, src[mesh], dst[mesh], np.hypot(*rel[:, mesh]), 8), [0, 10, 30, 60, np.inf])
    # One exchange reaches router 1 only: farther nodes do not know a way yet.
    assert np.allclose(distance_field(free, src[mesh], dst[mesh], np.hypot(*rel[:, mesh]), 1), [0, 10, np.inf, np.inf, np.inf])
    into = np.flatnonzero(robot[dst])
    excess, known = route_inputs(free, robot, src, dst, rel, into, 8, 10.0)
    assert np.allclose(excess, [0.0, 2.0, 0.0]) and np.array_equal(known, [1.0, 1.0, 0.0])  # the self edge knows nothing


def test_relax_by_dijkstra_is_the_exchanges_bit_for_bit():
    """route.relax works a column out by Dijkstra from its zeros: on random graphs (repeated edges, zero lengths, several
    zeros a column, unreached nodes) it equals the nodes' exchanges exactly, also where ``passes`` binds (ways of more
    edges than that: those columns are exchanged)."""
    from stages.nn.route import _exchanges, relax

    rng = np.random.default_rng(5)
    bound = 0
    for trial in range(60):
        V, E, K = int(rng.integers(2, 40)), int(rng.integers(0, 120)), int(rng.integers(1, 5))
        src, dst = rng.integers(0, V, E), rng.integers(0, V, E)
        length = np.round(rng.uniform(0, 50, E), 1) * (rng.random(E) > 0.05)  # some zero-length edges
        d = np.where(rng.random((V, K)) < 0.08, 0.0, np.inf)
        for passes in (0, 1, 3, 64):
            want = _exchanges(d.copy(), src, dst, length, passes)
            assert np.array_equal(relax(d, src, dst, length, passes), want)
            bound += passes == 3 and not np.array_equal(want, _exchanges(d.copy(), src, dst, length, 64))
    assert bound  # some graphs had ways longer than 3 edges


def test_next_hops_on_the_hand_built_line():
    """The line above with the robot standing on router 2 (5 units off it): router 1 relays target 0 as its next
    hop, router 2 router 1 (not target 3, occupied), and the free target 0 none (the way ends there), with each
    route_target; the positions are relative to the robot. A robot standing on router 2 that hears only router 2
    goes to router 1."""
    from stages.policies.gnn import best_senders

    free = np.array([True, False, False, False, False])
    robot = np.array([False, False, False, False, True])
    pos = np.array([[0, 0], [10, 0], [30, 0], [60, 0], [30, 5]], np.float64)
    src = np.array([0, 1, 1, 2, 2, 3, 0, 1, 2, 4])
    dst = np.array([1, 0, 2, 1, 3, 2, 4, 4, 4, 4])
    rel = (pos[src] - pos[dst]).T
    into = np.flatnonzero(robot[dst])
    for target in ("nearest", "assigned", "matched"):
        inputs, hops = route_field(free, robot, src, dst, rel, into, 8, 10.0, np.zeros(5, bool), target, hops=100.0)
        assert np.array_equal(inputs, route_inputs(free, robot, src, dst, rel, into, 8, 10.0, np.zeros(5, bool), target))
        assert np.isnan(hops[0]).all() and np.isnan(hops[3]).all()  # the free target; the robot's own edge
        assert np.allclose(hops[1], pos[0] - pos[4]) and np.allclose(hops[2], pos[1] - pos[4])
    assert route_field(free, robot, src, dst, rel, into, 8, 10.0)[1] is None  # built only when asked
    near = route_field(free, robot, src, dst, rel, into, 8, 10.0, hops=6.0)[1]  # of the senders within 6 only
    assert np.allclose(near[2], pos[1] - pos[4]) and np.isnan(near[[0, 1, 3]]).all()

    heard = into[2:3]  # the robot hears router 2 only
    inputs, hops = route_field(free, robot, src, dst, rel, heard, 8, 10.0, hops=6.0)
    g = SimpleNamespace(head_x=torch.from_numpy(inputs.T), head_dst=torch.zeros(1, dtype=torch.int64),  # what it reads of a RoundGraphs
                        head_rel=torch.from_numpy(rel[:, heard].T), head_next=hops)
    assert np.allclose(best_senders(g, pos[4][None, None], 6.0)[0, 0], pos[1])
    g.head_next = None  # without next hops the router it stands on leads nowhere
    assert np.isnan(best_senders(g, pos[4][None, None], 6.0)).all()


def test_widened_weights_give_the_same_policy():
    """``--from`` a checkpoint without the route field: zero columns for its inputs reproduce that policy exactly."""
    rng = np.random.default_rng(3)
    N, M = 3, 7
    pos, types, router_edges, rr, tr = graph(N, M, rng)
    torch.manual_seed(0)
    old = NavGNN(hidden=16, layers=2, head="pointer", choice="hard")
    new = NavGNN(hidden=16, layers=2, head="pointer", choice="hard", route_passes=16)
    new.load_state_dict(widen_route_inputs(old.state_dict(), new))
    assert np.array_equal(run(old, N, M, pos, types, router_edges, rr, tr), run(new, N, M, pos, types, router_edges, rr, tr))


def two_targets(free_target: int):
    """Targets at x = 0 and x = 60, routers at 10 and 30 between them; robot 0 at (20, 5) hears both routers,
    robot 1 parks on the other target. -> pos, types, edges, is_robot (tensors)."""
    targets = np.array([[0, 0], [60, 0]], np.float32)
    robots = np.array([[20, 5], targets[1 - free_target]], np.float32)
    pos = torch.from_numpy(np.concatenate([robots, [[10, 0], [30, 0]], targets]).astype(np.float32))
    types = torch.from_numpy(node_types(2, 2, np.array([False, True]), np.arange(2) != free_target))
    edges = torch.from_numpy(edges_of(2, 2, np.array([[0, 1]]), np.array([[True, True], [False, True]]),
                                      np.array([[True, False], [False, True]])))
    return pos, types, edges, torch.tensor([True, True, False, False, False, False])


@pytest.mark.parametrize("free_target, way", [(0, 0), (1, 1)])
def test_a_head_that_trusts_the_route_field_takes_the_way_to_the_free_target(free_target, way):
    """``two_targets``: scoring only the route inputs, robot 0 names the router on the way to the free target."""
    head = PointerHead(hidden=2, head_layers=1, reach=60.0, choice="hard", route_passes=8)
    with torch.no_grad():
        head.score[0].weight.zero_()
        head.score[0].weight[0, -2:] = torch.tensor([-50.0, 50.0])  # [excess, known]
        head.score[0].bias.zero_()
        head.free[0].weight.zero_()
        head.free[0].bias.copy_(torch.tensor([-50.0, 0.0, 0.0]))
    pos, types, edges, is_robot = two_targets(free_target)
    out = head(torch.zeros(6, 2), pos, types, is_robot, edges, 10.0)
    back = label_to_displacement(out[:1].detach().numpy().astype(np.float64), 60.0)[0]
    assert np.allclose(back, (pos[2 + way] - pos[0]).numpy(), atol=1e-3)


def test_the_route_prior_steers_travelling_robots_only():
    """``two_targets`` with N_p zeroed: a route prior alone sends robot 0 toward the free target and leaves
    the logits of robot 1, parked on the other target, as they were."""
    pos, types, edges, is_robot = two_targets(0)
    logits = []
    for prior in (0.0, -50.0):
        head = PointerHead(hidden=2, head_layers=1, reach=60.0, choice="hard", route_passes=8, route_prior=prior)
        with torch.no_grad():
            for p in head.parameters():
                p.zero_()
            head.route_prior.fill_(prior)
            head.free[0].bias.copy_(torch.tensor([-50.0, 0.0, 0.0]))
        g = RoundGraphs.build(pos[None].numpy(), types[None].numpy(), is_robot.numpy(), edges.numpy(), 10.0, 8)
        logits.append((head.scores(torch.zeros(6, 2), g)[0].detach(), g.head_dst))
        out = head(torch.zeros(6, 2), pos, types, is_robot, edges, 10.0)
    back = label_to_displacement(out[:1].detach().numpy().astype(np.float64), 60.0)[0]
    assert np.allclose(back, [-10.0, -5.0], atol=1e-3)  # router 1, on the way to the free target at x = 0
    (plain, dst), (steered, _) = logits
    parked = dst == 1
    assert torch.equal(plain[parked], steered[parked]) and not torch.equal(plain[~parked], steered[~parked])


def corridor(copies: int = 1):
    """A corridor on the x axis: targets at 0 and 100, routers at 20, 50 and 80 between them; robot 0 at 40
    hears routers 20 and 50, robot 1 at 10 hears router 20 and the target at 0. Both travel, and both have
    the target at 0 nearest; the least total route length sends robot 0 to 100 (10 + 60 < 40 + 90).
    ``copies`` disjoint copies side by side (nodes of copy c offset by 7 c). -> free, robot, reached,
    src, dst, rel (2, E), into_robot."""
    x = np.array([40, 10, 20, 50, 80, 0, 100], np.float64)
    pairs = [(5, 2), (2, 3), (3, 4), (4, 6)]
    mesh = pairs + [(b, a) for a, b in pairs]
    heard = [(2, 0), (3, 0), (2, 1), (5, 1), (0, 0), (1, 1)]  # sender -> robot, the robots' own edges too
    src, dst = (np.array([e[k] + 7 * c for c in range(copies) for e in mesh + heard]) for k in (0, 1))
    xs = np.tile(x, copies)
    rel = np.stack([xs[src] - xs[dst], np.zeros(len(src))])
    robot = np.tile(np.arange(7) < 2, copies)
    free = np.tile(np.arange(7) >= 5, copies)
    return free, robot, np.zeros(7 * copies, bool), src, dst, rel, np.flatnonzero(robot[dst])


def test_the_assignment_sends_robots_to_different_targets_where_the_nearest_would_not():
    """``corridor``: the nearest-target field leads both robots to x = 0; the assigned one leads robot 0
    toward x = 100 (its router at 50 is on that way, the one at 20 is 40 longer) and robot 1 to x = 0."""
    free, robot, reached, src, dst, rel, into = corridor()
    length = np.abs(rel[0])
    mesh = ~robot[src] & ~robot[dst] & (src != dst)
    D, claim = assigned_targets(free, robot, reached, src, dst, length, mesh, into, 8)
    assert np.allclose(D[2], [20, 80]) and claim.tolist() == [1, 0, -1, -1, -1, -1, -1]
    near = route_inputs(free, robot, src, dst, rel, into, 8, 10.0)
    assigned = route_inputs(free, robot, src, dst, rel, into, 8, 10.0, reached, "assigned")
    r0 = [np.flatnonzero((dst[into] == 0) & (src[into] == s))[0] for s in (2, 3)]  # robot 0's edges from 20 and 50
    assert np.allclose(near[0, r0], [0.0, 2.0]) and np.allclose(assigned[0, r0], [4.0, 0.0])
    r1 = dst[into] == 1
    assert np.array_equal(near[:, r1], assigned[:, r1])  # robot 1's assigned target is also its nearest


def test_proposal_rounds_match_the_corridor_as_the_assignment_does():
    """``corridor`` with ``route_target: matched``: in round 0 both robots propose to x = 0 and it accepts
    robot 1 (10 away, robot 0 is 40); in round 1 robot 0 proposes to x = 100 and wins it. Its inputs are
    the assignment's (through router 50 the way to x = 100 is 40 shorter); robot 1's the nearest field's."""
    free, robot, reached, src, dst, rel, into = corridor()
    length = np.abs(rel[0])
    mesh = ~robot[src] & ~robot[dst] & (src != dst)
    fields, claim, won = matched_targets(free, robot, reached, src, dst, length, mesh, into, 8, 4)
    assert claim[:2].tolist() == [6, 5] and won[:2].tolist() == [1, 0] and (claim[2:] == -1).all()
    D0, L0 = fields[0]
    assert np.allclose(D0[2:5], [20, 50, 20]) and L0[2:7].tolist() == [5, 5, 6, 5, 6]  # one pair per node
    matched = route_inputs(free, robot, src, dst, rel, into, 8, 10.0, reached, "matched")
    assert np.array_equal(matched, route_inputs(free, robot, src, dst, rel, into, 8, 10.0, reached, "assigned"))
    # with one round robot 0 is left unmatched and follows the field of the targets left open: the same way
    assert np.array_equal(matched, route_inputs(free, robot, src, dst, rel, into, 8, 10.0, reached, "matched", 1))
    # with none every robot follows the nearest free target
    assert np.array_equal(route_inputs(free, robot, src, dst, rel, into, 8, 10.0, reached, "matched", 0),
                          route_inputs(free, robot, src, dst, rel, into, 8, 10.0))


def test_proposal_rounds_match_each_environment_on_its_own():
    one, two = (route_inputs(f, r, s, d, rel, into, 8, 10.0, re, "matched")
                for f, r, re, s, d, rel, into in (corridor(1), corridor(2)))
    assert np.array_equal(two, np.concatenate([one, one], axis=1))


def test_a_matched_robot_hears_no_way_through_a_sender_leading_to_another_target():
    """Robot 0 at 40 between router 20 (target C at -50 is its nearest: 70) and router 50 (target A at 100: 50).
    It proposes to A (60 through router 50, C is 90 through router 20) and wins. Router 20 leads to C, so the
    robot hears no way to A through it (ROUTE_CAP, known 0); the nearest field grades it (3.0, known)."""
    from stages.nn.route import ROUTE_CAP

    x = np.array([40, 20, 50, -50, 100], np.float64)  # robot 0, routers 1 and 2, targets C (3) and A (4)
    pairs = [(3, 1), (1, 2), (2, 4)]
    edges = pairs + [(b, a) for a, b in pairs] + [(1, 0), (2, 0), (0, 0)]
    src, dst = (np.array([e[k] for e in edges]) for k in (0, 1))
    rel = np.stack([x[src] - x[dst], np.zeros(len(src))])
    robot, reached, free = np.arange(5) < 1, np.zeros(5, bool), np.arange(5) >= 3
    into = np.flatnonzero(robot[dst])
    fields, claim, won = matched_targets(free, robot, reached, src, dst, np.abs(rel[0]),
                                         ~robot[src] & ~robot[dst] & (src != dst), into, 8, 4)
    assert claim[0] == 4 and won[0] == 0 and fields[0][1][1:3].tolist() == [3, 4]
    matched = route_inputs(free, robot, src, dst, rel, into, 8, 10.0, reached, "matched")
    near = route_inputs(free, robot, src, dst, rel, into, 8, 10.0)
    assert np.allclose(matched, [[ROUTE_CAP, 0.0, 0.0], [0.0, 1.0, 0.0]])  # edges from router 20, router 50, itself
    assert np.allclose(near, [[3.0, 0.0, 0.0], [1.0, 1.0, 0.0]])


def _k_best_by_exchanges(free, src, dst, length, passes, k):
    """knearest_field as written in its docstring, exchange by exchange over plain Python lists (the reference)."""
    lists = [[(0.0, v)] if free[v] else [] for v in range(len(free))]
    for _ in range(passes):
        new = []
        for v in range(len(free)):
            offers = lists[v] + [(d + w, t) for u, w in zip(src[dst == v], length[dst == v]) for d, t in lists[u]]
            best = {}
            for d, t in offers:
                best[t] = min(best.get(t, np.inf), d)
            new.append(sorted((d, t) for t, d in best.items())[:k])
        if new == lists:
            break
        lists = new
    return lists


@pytest.mark.parametrize("passes", [1, 2, 3, 64])
def test_the_k_nearest_field_is_the_exchanges_and_converged_each_node_s_k_nearest_free_targets(passes):
    """On random graphs (repeated edges, several components): ``knearest_field`` (which offers only changed lists
    again) equals the plain exchange, also where ``passes`` binds; converged, every node holds its K nearest free
    targets by Dijkstra from each one."""
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import dijkstra

    rng = np.random.default_rng(3)
    for _ in range(20):
        V, E, k = int(rng.integers(5, 30)), int(rng.integers(5, 90)), int(rng.integers(1, 5))
        src, dst = rng.integers(0, V, E), rng.integers(0, V, E)
        length = rng.uniform(1.0, 20.0, E)
        free = rng.random(V) < 0.3
        D, L, H = knearest_field(free, src, dst, length, passes, k)
        ref = _k_best_by_exchanges(free, src, dst, length, passes, k)
        for v in range(V):
            got = [(D[v, j], L[v, j]) for j in range(k) if L[v, j] >= 0]
            assert [t for _, t in got] == [t for _, t in ref[v]] and np.allclose([d for d, _ in got], [d for d, _ in ref[v]])
            for j, (d, t) in enumerate(got):  # the edge it came by (converged: the sender's pair plus the edge's length)
                e = H[v, j]
                assert (e < 0) == (t == v) and (e < 0 or dst[e] == v)
                assert passes < 64 or e < 0 or np.isclose(D[src[e]][L[src[e]] == t][0] + length[e], d)
        if passes == 64 and free.any():
            w = {}
            for a, b, x in zip(src, dst, length):
                w[a, b] = min(w.get((a, b), np.inf), x)
            g = csr_matrix((list(w.values()), tuple(np.array(list(w.keys())).T)), shape=(V, V))
            far = dijkstra(g, indices=np.flatnonzero(free))  # (targets, V)
            for v in range(V):
                want = sorted((d, t) for d, t in zip(far[:, v], np.flatnonzero(free)) if np.isfinite(d))[:k]
                assert L[v][L[v] >= 0].tolist() == [t for _, t in want]


def test_the_auction_gives_the_corridor_the_assignment_s_targets_and_next_hops():
    """``corridor`` with ``route_target: auction``: robot 1 takes x = 0 (10 away; robot 0 is 40), robot 0 x = 100,
    the assignment's targets; every input and next hop is the assignment's."""
    free, robot, reached, src, dst, rel, into = corridor()
    length = np.abs(rel[0])
    mesh = ~robot[src] & ~robot[dst] & (src != dst)
    (D, L, H), claim, open_ = auction_targets(free, robot, reached, src, dst, length, mesh, into, 8, 8, 4, 10.0)
    assert claim.tolist() == [6, 5, -1, -1, -1, -1, -1] and not open_.any()
    assert L[3].tolist()[:2] == [5, 6] and np.allclose(D[3, :2], [50, 50])  # router 50: both 50 away, the lower index first
    for k in (8, 1):  # with one pair a node, robot 0's only candidate (x = 0) goes to robot 1: it follows the open field
        auction = route_field(free, robot, src, dst, rel, into, 8, 10.0, reached, "auction", 4, 100.0, route_k=k)
        assigned = route_field(free, robot, src, dst, rel, into, 8, 10.0, reached, "assigned", 4, 100.0)
        assert np.array_equal(auction[0], assigned[0]) and np.array_equal(auction[1], assigned[1], equal_nan=True)


def test_an_auction_robot_hears_no_way_through_a_sender_that_does_not_relay_its_target():
    """Robot 0 at 40 between router 20 (its two nearest: C at -50 and B at -55) and router 50 (A at 100): with
    route_k 2 it wins A (60 through router 50, C is 90) and router 20 relays only C and B, so it knows no way to A
    (ROUTE_CAP, known 0); the assignment, which relays every target, grades router 20 (4.0, known)."""
    from stages.nn.route import ROUTE_CAP

    x = np.array([40, 20, 50, -50, 100, -55], np.float64)  # robot 0, routers 1 and 2, targets C (3), A (4), B (5)
    pairs = [(3, 1), (5, 1), (1, 2), (2, 4)]
    edges = pairs + [(b, a) for a, b in pairs] + [(1, 0), (2, 0), (0, 0)]
    src, dst = (np.array([e[k] for e in edges]) for k in (0, 1))
    rel = np.stack([x[src] - x[dst], np.zeros(len(src))])
    robot, reached, free = np.arange(6) < 1, np.zeros(6, bool), np.arange(6) >= 3
    into = np.flatnonzero(robot[dst])
    auction = route_inputs(free, robot, src, dst, rel, into, 8, 10.0, reached, "auction", 4, route_k=2)
    assigned = route_inputs(free, robot, src, dst, rel, into, 8, 10.0, reached, "assigned")
    assert np.allclose(auction, [[ROUTE_CAP, 0.0, 0.0], [0.0, 1.0, 0.0]])  # edges from router 20, router 50, itself
    assert np.allclose(assigned, [[4.0, 0.0, 0.0], [1.0, 1.0, 0.0]])


def test_the_auction_matches_each_environment_on_its_own_and_leaves_parked_robots_out():
    one, two = (route_inputs(f, r, s, d, rel, into, 8, 10.0, re, "auction")
                for f, r, re, s, d, rel, into in (corridor(1), corridor(2)))
    assert np.array_equal(two, np.concatenate([one, one], axis=1))
    free, robot, reached, src, dst, rel, into = corridor()
    reached[1] = True  # robot 1 parked: robot 0 alone bids, and takes the nearer free target (x = 0)
    assert np.array_equal(route_inputs(free, robot, src, dst, rel, into, 8, 10.0, reached, "auction"),
                          route_inputs(free, robot, src, dst, rel, into, 8, 10.0))


def test_auction_bidding_on_a_crowd_gives_each_target_one_robot_at_least_the_assignment_s_count():
    """Random crowds on a random router mesh: no two robots hold one target, a robot holds only a candidate its senders
    relay, and with enough bidding rounds and pairs as many robots hold a target as the exact assignment serves."""
    rng = np.random.default_rng(5)
    for trial in range(10):
        n_r, n_m, n_t = 12, 20, 10
        V = n_r + n_m + n_t
        robot = np.arange(V) < n_r
        free = np.arange(V) >= n_r + n_m
        pos = rng.uniform(0, 100, (V, 2))
        mesh_pairs = {(a, b) for a in range(n_r, V) for b in range(n_r, V) if a != b and rng.random() < 0.15}
        heard = [(s, r) for r in range(n_r) for s in range(n_r, V) if rng.random() < 0.2] + [(r, r) for r in range(n_r)]
        src, dst = (np.array([e[k] for e in sorted(mesh_pairs) + heard]) for k in (0, 1))
        rel = (pos[src] - pos[dst]).T
        length = np.hypot(*rel)
        mesh = ~robot[src] & ~robot[dst] & (src != dst)
        into = np.flatnonzero(robot[dst])
        reached = np.zeros(V, bool)
        (D, L, H), claim, open_ = auction_targets(free, robot, reached, src, dst, length, mesh, into, 64, n_t, 200, 10.0)
        held = claim[claim >= 0]
        assert len(held) == len(set(held.tolist())) and set(held.tolist()).isdisjoint(np.flatnonzero(open_).tolist())
        for r in np.flatnonzero(claim >= 0):
            senders = src[into][(dst[into] == r) & ~robot[src[into]]]
            assert np.isin(claim[r], L[senders]).all()
        _, exact = assigned_targets(free, robot, reached, src, dst, length, mesh, into, 64)
        assert (claim >= 0).sum() >= (exact >= 0).sum(), trial


def test_targets_keep_prices_and_holders_between_rounds_and_the_bidding_goes_on_where_it_stopped():
    """A random crowd with 2 bidding rounds a communication round: from prices at 0 robots are left without a target;
    with the targets' state kept (AuctionState) every robot holds one within a few rounds, and a settled auction
    keeps its holders. A holder on a target is released, its target back at price 0."""
    from stages.nn.auction import AuctionState

    rng = np.random.default_rng(11)
    n_r, n_m = 10, 25
    V = 2 * n_r + n_m
    robot, free = np.arange(V) < n_r, np.arange(V) >= n_r + n_m
    pos = rng.uniform(0, 100, (V, 2))
    near = [(a, b) for a in range(n_r, V) for b in range(n_r, V) if a != b and np.hypot(*(pos[a] - pos[b])) < 40]
    heard = [(s_, r) for r in range(n_r) for s_ in range(n_r, V) if np.hypot(*(pos[s_] - pos[r])) < 40] + [(r, r) for r in range(n_r)]
    src, dst = (np.array([e[k] for e in near + heard]) for k in (0, 1))
    length = np.hypot(*(pos[src] - pos[dst]).T)
    mesh, into, reached = ~robot[src] & ~robot[dst], np.flatnonzero(robot[dst]), np.zeros(V, bool)
    args = (free, robot, reached, src, dst, length, mesh, into, 64, n_r, 2, 10.0)
    _, cold, _ = auction_targets(*args)
    assert (cold[:n_r] < 0).any()  # two rounds from 0 do not settle it
    state, claims = AuctionState(), []
    for _ in range(40):
        _, claim, open_ = auction_targets(*args, state)
        claims.append(claim[:n_r].copy())
    assert (claims[-1] >= 0).all() and len(set(claims[-1].tolist())) == n_r and np.array_equal(claims[-1], claims[-2])
    held = claims[-1][0]
    reached[0] = True  # robot 0 on a target: it bids no more and its target starts again
    _, claim, open_ = auction_targets(*args, state)
    assert claim[0] == -1 and (state.holder[held] != 0) and (state.holder[held] >= 0 or state.price[held] == 0.0)


def test_a_robot_on_a_target_keeps_the_nearest_field_and_leaves_the_assignment():
    """``corridor`` with robot 1 counted as parked: robot 0 alone takes the nearer free target (x = 0)."""
    free, robot, reached, src, dst, rel, into = corridor()
    reached[1] = True
    assigned = route_inputs(free, robot, src, dst, rel, into, 8, 10.0, reached, "assigned")
    assert np.array_equal(assigned, route_inputs(free, robot, src, dst, rel, into, 8, 10.0))


def test_each_environment_is_assigned_on_its_own():
    """Two copies of ``corridor`` in one graph (a batch): each copy's inputs are those of the copy alone."""
    one, two = (route_inputs(f, r, s, d, rel, into, 8, 10.0, re, "assigned")
                for f, r, re, s, d, rel, into in (corridor(1), corridor(2)))
    assert np.array_equal(two, np.concatenate([one, one], axis=1))


def test_with_one_free_target_the_assigned_field_is_the_nearest_one():
    """``two_targets`` stacked as two rounds of a training unroll: one free target, so the assignment
    can only name it, and the head inputs match the nearest-target field's in both rounds."""
    pos, types, edges, is_robot = two_targets(0)
    both = np.concatenate([edges.numpy(), edges.numpy() + 6], axis=1)
    near, assigned = (RoundGraphs.build(np.stack([pos.numpy()] * 2), np.stack([types.numpy()] * 2), is_robot.numpy(),
                                        both, 10.0, 8, target).head_x for target in ("nearest", "assigned"))
    assert near.shape[1] == 7 and torch.equal(near, assigned)


def test_sensed_targets_add_target_to_robot_edges_only():
    base = edges_of(2, 1, np.zeros((0, 2), int), np.zeros((2, 1), bool), np.zeros((2, 1), bool))
    sensed = edges_of(2, 1, np.zeros((0, 2), int), np.zeros((2, 1), bool), np.zeros((2, 1), bool),
                      np.array([[False, True], [False, False]]))
    extra = {tuple(e) for e in sensed.T.tolist()} - {tuple(e) for e in base.T.tolist()}
    assert extra == {(4, 0)}  # target 1 (node 2 + 1 + 1) -> robot 0, and nothing back


def test_label_round_trip_and_clipping():
    x = np.zeros((3, 2))
    w = np.array([[6.0, 8.0], [0.0, 15.0], [300.0, 400.0]])
    lab = waypoint_label(w, x, 60.0)
    assert np.all(np.linalg.norm(lab, axis=1) <= 1 + 1e-6)
    assert np.linalg.norm(lab[1]) == pytest.approx(0.5)  # 15 of 60: radius sqrt(1/4)
    back = label_to_displacement(lab.astype(np.float64), 60.0)
    assert np.allclose(back[:2], w[:2], atol=1e-4) and np.allclose(back[2], [36.0, 48.0], atol=1e-4)  # clipped to 60


def test_a_robot_pressed_into_a_convex_corner_keeps_its_router_edges():
    """ORCA keeps a robot r + buffer from an obstacle's corner (a round corner); the mitred visibility
    space reaches further out there, so judged from where it stands the robot would see nothing."""
    from stages.config import Config
    from stages.geometry.visibility import into_space, visibility_where
    from stages.nn.graphs import comm_edges
    from stages.scenes import routers as R
    from stages.scenes.plan import plan_map
    from tests.conftest import box_ring, room

    c = Config()
    m = room([box_ring(100, 100, 200, 200)])
    g = R.build(m, c)
    plan = plan_map(m, g, c.robot.radius, c.orca.buffer)
    r = c.robot.radius + c.orca.buffer
    corner = np.array([[200 + r / np.sqrt(2), 200 + r / np.sqrt(2)]])  # touching the round corner, diagonally
    routers = plan.nodes[: plan.n_routers]
    near = np.ones((1, len(routers)), bool)
    assert not visibility_where(corner, routers, near, plan.edges).any()  # from the point itself: blind
    assert comm_edges(plan, corner, c.scenario.comm_range).sum() >= 1
    inside = np.array([[50.0, 50.0]])
    assert np.array_equal(into_space(inside, plan.edges, plan.radius), inside)
    moved = into_space(corner, plan.edges, plan.radius)
    assert 0 < np.linalg.norm(moved - corner) < r


def crowd_scene(n: int, side: float = 2400.0):
    """A side x side room with four boxes, n robots and n targets on two lattices. Shapes: x, targets (n, 2)."""
    from stages.config import Config
    from stages.scenes import routers as R
    from stages.scenes.plan import plan_map
    from tests.conftest import box_ring, room

    c = Config()
    q = side / 4
    m = room([box_ring(q - 60, q - 60, q + 60, q + 60), box_ring(3 * q - 60, q - 60, 3 * q + 60, q + 60),
              box_ring(q - 60, 3 * q - 60, q + 60, 3 * q + 60), box_ring(3 * q - 60, 3 * q - 60, 3 * q + 60, 3 * q + 60)], side, side)
    g = R.build(m, c)
    side_n = int(np.ceil(np.sqrt(1.2 * n)))  # the lattice points in the boxes' margins drop out
    grid = np.stack(np.meshgrid(np.linspace(40, side - 40, side_n), np.linspace(40, side - 40, side_n)), -1).reshape(-1, 2)
    free = [p for p in grid if all(not (b[0] - 75 < p[0] < b[2] + 75 and b[1] - 75 < p[1] < b[3] + 75)
                                   for b in ((q - 60, q - 60, q + 60, q + 60), (3 * q - 60, q - 60, 3 * q + 60, q + 60),
                                             (q - 60, 3 * q - 60, q + 60, 3 * q + 60), (3 * q - 60, 3 * q - 60, 3 * q + 60, 3 * q + 60)))]
    x = np.array(free[:n])
    return c, m, g, plan_map(m, g, c.robot.radius, c.orca.buffer), x, x + np.array([7.0, 9.0])


def test_bounded_locality_caps_what_every_robot_and_router_hears_at_1000_robots():
    """Per-robot input and per-router robot edges equal the config's constants at 1000 robots, whatever
    the density; the kept edges are the nearest of the unbounded ones, found through a k-d tree."""
    from stages.nn.graphs import Locality, robot_edges

    c, m, g, plan, x, targets = crowd_scene(1000)
    assert len(x) == 1000
    loc = Locality(targets=8, routers=6, robots_per_router=16)
    rr, rt = robot_edges(plan, x, c.scenario.comm_range, 700.0, targets, None, loc)
    full_rr, full_rt = robot_edges(plan, x, c.scenario.comm_range, 700.0, targets)
    routers = plan.nodes[: plan.n_routers]
    assert (rt.sum(axis=1) == 8).all() and (full_rt.sum(axis=1) > 80).all()  # unbounded, every robot hears 80 to 170
    assert rr.sum(axis=1).max() <= 6 and rr.sum(axis=0).max() == 16 < full_rr.sum(axis=0).max()
    assert not (rt & ~full_rt).any() and not (rr & ~full_rr).any()  # only edges the unbounded graph has
    d = np.linalg.norm(x[:, None] - targets[None], axis=-1)
    for i in range(0, 1000, 97):  # the kept targets are the nearest ones in sight
        kept, seen = np.nonzero(rt[i])[0], np.nonzero(full_rt[i])[0]
        assert np.allclose(np.sort(d[i, kept]), np.sort(d[i, seen])[:8])
    dr = np.linalg.norm(x[:, None] - routers[None], axis=-1)
    chose, _ = robot_edges(plan, x, c.scenario.comm_range, 700.0, targets, None, Locality(routers=6))
    full = np.nonzero(rr.sum(axis=0) == 16)[0]
    assert len(full) and (chose.sum(axis=0)[full] > 16).any()
    for mm in full:  # a full router keeps the nearest of the robots that chose it
        assert np.allclose(np.sort(dr[rr[:, mm], mm]), np.sort(dr[chose[:, mm], mm])[:16])


def test_the_robots_sense_k_targets_through_the_targets_sight_fans_are_the_k_d_tree_s():
    """With the targets' sight fans (the controller's, built once an episode and not kept by the plan) a robot's
    ``sense_k`` targets come from a grid and the fans (``nearest_visible_per_row``): the same pairs, in the same
    order, as from the k-d tree, at 1000 robots off the lattice (no two targets at one distance)."""
    from stages.nn.graphs import Locality, robot_edge_pairs

    c, m, g, plan, x, targets = crowd_scene(1000)
    rng = np.random.default_rng(3)
    x, targets = x + rng.uniform(-20, 20, x.shape), targets + rng.uniform(-20, 20, x.shape)
    routers = plan.nodes[: plan.n_routers]
    fans = plan.fans(targets, 700.0, keep=False)
    assert len(plan._fans) == 0
    for k in (2, 8):
        loc = Locality(targets=k)
        kd = robot_edge_pairs(plan, x, c.scenario.comm_range, 700.0, targets, routers, loc)[1]
        fan = robot_edge_pairs(plan, x, c.scenario.comm_range, 700.0, targets, routers, loc, fans)[1]
        assert len(kd[0]) > 1000 and np.bincount(kd[0]).max() == k
        assert np.array_equal(kd[0], fan[0]) and np.array_equal(kd[1], fan[1])


def test_unbounded_visibility_in_crowds_from_a_k_d_tree_is_the_dense_form_s():
    """From 64 points ``_visible_pairs`` without a bound takes its candidates from a k-d tree and tests them through
    the edge grid: the same pairs, in the same order, as the dense (K, M) form, for robots to routers and to targets."""
    from stages.nn import graphs as G

    c, m, g, plan, x, targets = crowd_scene(1000)
    seen = G._seen_from(plan, x)
    for others, reach in ((plan.nodes[: plan.n_routers], c.scenario.comm_range), (targets, 700.0), (targets, 80.0)):
        rows, cols = G._visible_pairs(plan, x, seen, others, reach)
        dense = np.nonzero(G._visible(plan, x, seen, others, reach))
        assert len(rows) > 500 and np.array_equal(rows, dense[0]) and np.array_equal(cols, dense[1])


def test_a_router_s_nearest_robots_tested_nearest_first_are_those_of_testing_every_pair():
    """With a bound on the routers' side only (``router_robots``, ``router_targets``), from 64 points each router's
    candidates are tested nearest first until it has its k (``nearest_visible_per_column``): the same pairs in the
    same order as testing every pair in range and then keeping each router's k nearest, robots that stand on
    the same point (equal distances: the lower index first) included."""
    from stages.nn import graphs as G

    c, m, g, plan, x, targets = crowd_scene(1000)
    x = x.copy()
    x[1::50] = x[::50][: len(x[1::50])]  # pairs of robots on one point
    _, _, _, _, routers, _ = crowd_scene(300)  # 300 router nodes spread over the room (relays, say)
    for points in (x, targets):
        seen = G._seen_from(plan, points)
        for k in (1, 4, 16, 10_000):
            every = G._nearest_per_column(points, routers, *G._visible_pairs(plan, points, seen, routers, 700.0), k)
            rows, cols = G._capped(plan, points, seen, routers, 700.0, 0, k)
            assert len(rows) > 200 and np.array_equal(rows, every[0]) and np.array_equal(cols, every[1])
            counts = np.bincount(cols)
            assert counts.max() <= k and (k > 16 or counts.max() == k)  # the small bounds bind


def test_bounded_locality_caps_the_target_router_edges_at_1000_robots():
    """``learn.target_k`` / ``router_targets``: every target talks to at most 8 routers, the nearest it sees, and
    every router to at most 16 targets; unbounded, targets talk to dozens of routers and routers to dozens of targets."""
    from stages.nn.graphs import Locality, comm_edges, target_edges

    c, m, g, plan, x, targets = crowd_scene(1000)
    _, _, _, _, routers, _ = crowd_scene(300)  # 300 router nodes spread over the room (relays, say)
    full = comm_edges(plan, targets, c.scenario.comm_range, routers)
    near = target_edges(plan, targets, c.scenario.comm_range, routers, Locality(target_routers=8))
    both = target_edges(plan, targets, c.scenario.comm_range, routers, Locality(target_routers=8, targets_per_router=16))
    assert np.array_equal(full, target_edges(plan, targets, c.scenario.comm_range, routers))
    assert (near.sum(axis=1) == 8).all() and full.sum(axis=1).min() > 8 and full.sum(axis=0).max() > 16
    assert both.sum(axis=1).max() <= 8 and both.sum(axis=0).max() == 16
    assert not (near & ~full).any() and not (both & ~near).any()
    d = np.linalg.norm(targets[:, None] - routers[None], axis=-1)
    for i in range(0, 1000, 97):  # a target keeps the nearest routers it sees
        assert np.allclose(np.sort(d[i, near[i]]), np.sort(d[i, full[i]])[:8])


def test_at_1000_robots_the_auction_field_relays_route_k_pairs_a_node_and_the_targets_keep_one_holder_each():
    """The GNN controller with ``route_target: auction`` and the N-bounds at 1000 robots: every node's field holds at
    most route_k pairs, a robot receives a bounded number of bytes (its senders x ``sender_bytes``), and between
    rounds each target keeps one travelling holder (AuctionState)."""
    from stages.nn import auction as A
    from stages.nn.graphs import Locality
    from stages.policies.gnn import GNNController

    c, m, g, plan, x, targets = crowd_scene(1000)
    model = NavGNN(16, 1, 1, 1, 100.0, 700.0, 1, "pointer", c.label_reach, route_passes=16, route_target="auction",
                   locality=Locality(8, 0, 16, 0, 16), route_rounds=8, route_k=4)
    ctl = GNNController(model, c, [plan], targets[None], [g])
    sizes = []
    field = A.knearest_field
    A.knearest_field = lambda *a: (lambda out: sizes.append((out[1] >= 0).sum(axis=1).max()) or out)(field(*a))
    try:
        ctl.communicate(x[None])
        ctl.communicate(x[None])
    finally:
        A.knearest_field = field
    assert sizes == [4, 4]
    seconds, top, mean, (most, avg) = ctl.costs[1]
    assert top <= 8 + len(ctl.routers[0][0]) + 1 and model.sender_bytes() == 4 * 16 + 12 * 4 and model.robot_bytes() == 12 * 4 * 8
    assert most == top * model.sender_bytes() + model.robot_bytes() and np.isclose(avg, mean * model.sender_bytes() + model.robot_bytes())
    holders = ctl.auction.holder[ctl.auction.holder >= 0]
    assert len(holders) > 900 and len(set(holders.tolist())) == len(holders) and (holders < 1000).all()  # robots' rows


def test_the_controller_s_edge_pairs_are_the_matrices_edge_list():
    """The GNN controller builds a round from index pairs (``robot_edge_pairs``, ``pair_edges``): the same
    edges in the same order as ``edges_of`` of the matrices, bounded or not; grid-walked visibility
    (``visibility_pairs_grid``) answers as the sorted scan does."""
    from stages.geometry.visibility import visibility_pairs, visibility_pairs_grid
    from stages.nn.graphs import Locality, pair_edges, robot_edge_pairs, robot_edges, target_edges

    c, m, g, plan, x, targets = crowd_scene(300, 1400.0)
    _, _, _, _, routers, _ = crowd_scene(120, 1400.0)
    for loc in (Locality(), Locality(8, 6, 12, 5, 9)):
        rr, rt = robot_edges(plan, x, c.scenario.comm_range, 700.0, targets, routers, loc)
        pr, pt = robot_edge_pairs(plan, x, c.scenario.comm_range, 700.0, targets, routers, loc)
        assert all(np.array_equal(a, b) for a, b in zip(pr + pt, np.nonzero(rr) + np.nonzero(rt)))
        tr = target_edges(plan, targets, c.scenario.comm_range, routers, loc)
        edges = np.array([[0, 1], [1, 2], [5, 9]])
        assert np.array_equal(pair_edges(300, 120, edges, pr, np.nonzero(tr), pt), edges_of(300, 120, edges, rr, tr, rt))
    rng = np.random.default_rng(0)
    p, q = rng.uniform(0, 1400, (400, 2)), rng.uniform(0, 1400, (50, 2))
    rows, cols = rng.integers(0, 400, 5000), rng.integers(0, 50, 5000)
    grid = visibility_pairs_grid(p, q, rows, cols, plan.edges, plan.grid.meta, plan.grid.start, plan.grid.items)
    assert np.array_equal(grid, visibility_pairs(p, q, rows, cols, plan.edges)) and 0 < grid.mean() < 1


def test_a_crowd_round_keeps_its_costs_and_no_dense_trace():
    """From TRACE_ROBOTS robots a rollout records no (R, N, M) trace; every round records its seconds and the
    robots' in-degree, which the bounds cap (sense_k + router_k + the robot itself), and a sender's bytes
    are the state per exchange plus the route field's numbers."""
    from stages.nn.graphs import Locality
    from stages.policies.gnn import TRACE_ROBOTS, GNNController

    c, m, g, plan, x, targets = crowd_scene(TRACE_ROBOTS + 6, 1400.0)
    model = NavGNN(16, 1, 1, 1, 100.0, 700.0, 1, "pointer", c.label_reach, locality=Locality(4, 3, 8, 2, 6))
    ctl = GNNController(model, c, [plan], targets[None], [g])
    ctl.communicate(x[None])
    ctl.communicate(x[None])
    assert ctl.trace(0, 40) == {} and len(ctl.costs) == 2
    seconds, top, mean, (most, _) = ctl.costs[1]
    assert seconds > 0 and top <= 4 + 3 + 1 and 1 <= mean <= top and most == top * 4 * 16
    assert model.sender_bytes() == 4 * 16
    routed = NavGNN(16, 1, 1, 2, 100.0, 700.0, 1, "pointer", c.label_reach, route_passes=8, route_target="matched", route_rounds=3)
    assert routed.sender_bytes() == 4 * 16 * 2 + 12 * 4
    assert NavGNN(16, 1, 1, 1, 100.0, 700.0, 1, "pointer", c.label_reach, route_passes=8, route_target="assigned").sender_bytes() is None
    auction = NavGNN(16, 1, 1, 1, 100.0, 700.0, 1, "pointer", c.label_reach, route_passes=8, route_target="auction",
                     route_rounds=16, route_k=8)
    assert auction.sender_bytes() == 4 * 16 + 12 * 8  # the K-list from every sender
    assert auction.robot_bytes() == 12 * 8 * 16 and routed.robot_bytes() == 0  # K prices and holders per bidding round


def test_gnn_round_interval_sets_how_often_the_controller_communicates_and_outputs_keep_the_model_s_reach():
    """gnn.round_interval 10 under H0 = 20: a round at steps 0, 10, 20, ...; a robot's waypoint is decoded at the
    label reach the model was trained with (its ``reach``), so it is the same point whatever the interval."""
    from stages.policies.gnn import GNNController

    c, m, g, plan, x, targets = crowd_scene(8, 1400.0)
    torch.manual_seed(0)
    model = NavGNN(16, 1, 1, 1, 100.0, 700.0, 1, "pointer", c.label_reach)
    holds = {}
    for interval in (0, 10):
        c.gnn.round_interval = interval
        ctl = GNNController(model, c, [plan], targets[None], [g])
        rounds = []
        for step in range(40):
            before = len(ctl.costs)
            ctl.controls(x[None], np.ones(1, bool))
            rounds += [step] if len(ctl.costs) > before else []
        holds[interval] = ctl.rounds[0][0][2]
        assert rounds == list(range(0, 40, interval or c.scenario.comm_interval))
    assert c.scenario.comm_interval == 20 and np.array_equal(holds[0], holds[10])


def test_hold_parked_keeps_each_target_s_nearest_robot_within_reach_on_it():
    """gnn.hold_parked: a robot within reach of a target that no other robot is nearer to stands still whatever the
    network says; a second robot within reach of the same target, and robots on none, drive as told."""
    from stages.policies.gnn import GNNController

    c, m, g, plan, x, targets = crowd_scene(8, 1400.0)
    x = x.copy()
    x[:3] = targets[:3]
    x[3] = targets[0] + np.array([0.0, 8.0])  # within reach of target 0 too, but robot 0 is nearer
    assert np.linalg.norm(x[4:, None] - targets[None], axis=-1).min() > c.reach_tolerance
    torch.manual_seed(0)
    model = NavGNN(16, 1, 1, 1, 100.0, 700.0, 1, "pointer", c.label_reach)
    moves = {}
    for hold in (False, True):
        c.gnn.hold_parked, c.gnn.give_way = hold, False
        u, _ = GNNController(model, c, [plan], targets[None], [g]).controls(x[None], np.ones(1, bool))
        moves[hold] = np.linalg.norm(u[0], axis=1) > 0
    assert moves[False][:3].any()  # the untrained network sends robots off their targets
    assert not moves[True][:3].any() and np.array_equal(moves[True][3:], moves[False][3:])


def test_with_bounded_locality_a_robot_s_output_ignores_a_target_outside_its_neighbourhood():
    """One round from the initial state: a robot's output depends on the nodes it hears (its k nearest
    targets, its routers). Moving a target it does not hear leaves it unchanged; unbounded, the robot
    heard that target and its output moves."""
    from stages.nn.graphs import Locality
    from stages.policies.gnn import GNNController

    c, m, g, plan, x, targets = crowd_scene(60, 1400.0)
    c.learn.sense_range = 700.0
    torch.manual_seed(0)
    model = NavGNN(16, 1, 1, 1, 100.0, 700.0, 1, "pointer", c.label_reach)
    outs = {}
    for name, loc in (("bounded", Locality(targets=4, routers=4, robots_per_router=8)), ("unbounded", Locality())):
        model.locality = loc
        for moved in (False, True):
            t = targets.copy()[None]
            far = int(np.argmax(np.linalg.norm(targets - x[0], axis=1) * (np.linalg.norm(targets - x[0], axis=1) < 600)))
            if moved:
                t[0, far] += np.array([0.0, 15.0])
            ctl = GNNController(model, c, [plan], t, [g])
            ctl.communicate(x[None])
            outs[name, moved] = ctl.hold[0, 0].copy()
    assert np.array_equal(outs["bounded", False], outs["bounded", True])
    assert not np.array_equal(outs["unbounded", False], outs["unbounded", True])


def test_route_picked_keeps_each_robot_s_best_routes_and_nearest_routers_and_drops_the_rest_both_ways():
    """``learn.route_routers``: of a robot's router senders the ``best`` of least route excess that know a way (ties:
    the nearer) and the ``nearest`` stay; a dropped router loses both edges of its pair; target, self and router
    edges stay."""
    from stages.nn.graphs import route_picked

    # nodes: robot 0, routers 1-5, target 6; router r is 10 r from the robot
    src = np.array([1, 2, 3, 4, 5, 6, 0, 0, 0, 0, 0, 0, 1])
    dst = np.array([0, 0, 0, 0, 0, 0, 0, 1, 2, 3, 4, 5, 2])
    pos = np.array([[0.0, 0.0], [10, 0], [20, 0], [30, 0], [40, 0], [50, 0], [0, 5]])
    rel = (pos[src] - pos[dst]).T
    # the route field's [excess, known] per edge into the robot (edge order): router 3 best, 2 and 4 tie, 5 knows no way
    field = np.array([[3.0, 0.5, 0.0, 0.5, 0.0, 1.0, 0.0], [1, 1, 1, 1, 0, 1, 0]])
    robot, router = np.arange(7) == 0, (np.arange(7) >= 1) & (np.arange(7) <= 5)
    keep = route_picked(src, dst, rel, field, robot, router, nearest=1, best=2)
    kept = {(int(a), int(b)) for a, b in zip(src[keep], dst[keep])}
    assert kept == {(1, 0), (2, 0), (3, 0), (6, 0), (0, 0), (0, 1), (0, 2), (0, 3), (1, 2)}
    assert route_picked(src, dst, rel, field, robot, router, nearest=0, best=10).sum() == len(src) - 2  # router 5 only


def test_with_route_routers_a_round_s_messages_come_from_the_best_and_nearest_routers_with_the_full_field():
    """``RoundGraphs.build`` with ``route_routers``: the route field runs on every robot-router pair in sight and the
    messages on the picked ones: each robot hears at most ``router_k`` + ``route_routers`` routers, among them its
    least-excess sender of the full graph, and every kept edge carries the full graph's field inputs."""
    from stages.nn.graphs import Locality, node_types, pair_edges, reach_flags, robot_edge_pairs
    from stages.nn.model import RoundGraphs
    from stages.policies.gnn import GNNController

    c, m, g, plan, x, targets = crowd_scene(80, 1400.0)
    lattice = np.stack(np.meshgrid(np.arange(50.0, 1400, 100), np.arange(50.0, 1400, 100)), -1).reshape(-1, 2)
    free = ~np.any([(np.abs(lattice - q).max(axis=1) < 90) for q in ((350, 350), (1050, 350), (350, 1050), (1050, 1050))], axis=0)
    idx = -np.ones(len(lattice), np.int64)
    idx[free] = np.arange(free.sum())
    grid = idx.reshape(14, 14)
    pairs = [(a, b) for u, v in ((grid[:, :-1], grid[:, 1:]), (grid[:-1], grid[1:])) for a, b in zip(u.ravel(), v.ravel()) if a >= 0 and b >= 0]
    g = SimpleNamespace(router_positions=lattice[free], router_edges=np.array(pairs))  # 180 routers on a lattice
    loc = Locality(routers=2, route_routers=3)
    model = NavGNN(16, 1, 1, 1, 100.0, 700.0, 1, "pointer", c.label_reach, route_passes=8, route_prior=-4.0, locality=loc)
    ctl = GNNController(model, c, [plan], targets[None], [g])
    (routers, router_edges), N = ctl.routers[0], len(x)
    rr, rt = robot_edge_pairs(plan, x, c.scenario.comm_range, model.sense_range, targets, routers, loc)
    assert np.array_equal(np.concatenate(rr), np.concatenate(robot_edge_pairs(plan, x, c.scenario.comm_range, 700.0, targets,
                                                                              routers)[0]))  # no nearest cap in sight
    rf, tf = reach_flags(x, targets, c.reach_tolerance)
    args = (np.concatenate([x, routers, targets]).astype(np.float32)[None], node_types(N, len(routers), rf, tf)[None],
            ctl.is_robot.numpy(), pair_edges(N, len(routers), router_edges, rr, ctl.target_pairs[0], rt), 100.0, 8)
    full, picked = RoundGraphs.build(*args), RoundGraphs.build(*args, locality=loc)
    rows = {}
    for name, gr in (("full", full), ("picked", picked)):
        assert torch.equal(gr.head_len, gr.head_rel.norm(dim=1))  # the floats PointerHead.blocked compared before
        router_src = (gr.head_src >= N) & (gr.head_src < N + len(routers))
        rows[name] = {(int(s), int(d)): tuple(v) for s, d, v, r in zip(gr.head_src, gr.head_dst, gr.head_x[:, 5:].tolist(), router_src) if r}
    per_robot = np.bincount([d for _, d in rows["picked"]], minlength=N)
    assert 3 <= per_robot.min() and 3 < per_robot.max() <= 5 and np.bincount([d for _, d in rows["full"]]).min() > 20
    assert all(rows["full"][k] == v for k, v in rows["picked"].items())
    for d in range(N):  # the least-excess router of the full graph stays
        heard = [(v[0], k[0]) for k, v in rows["full"].items() if k[1] == d and v[1] > 0]
        assert not heard or (min(heard)[1], d) in rows["picked"]
    dropped = len(rows["full"]) - len(rows["picked"])  # pairs, each with its robot -> router edge
    assert sum(len(e) for e in picked.dst) == sum(len(e) for e in full.dst) - 2 * dropped
    heard = np.bincount(rr[0], minlength=N) + np.bincount(rt[0], minlength=N) + 1
    ctl.communicate(x[None])
    _, top, _, (most, avg) = ctl.costs[0]  # every router in sight sends its field, the picked ones their states too
    got = model.received_bytes(heard, np.bincount(picked.head_dst.numpy(), minlength=N))
    assert top == heard.max() and most == got.max() and np.isclose(avg, got.mean()) and most < top * model.sender_bytes()


def test_a_checkpoint_carries_its_locality_and_older_ones_are_unbounded(tmp_path):
    from stages.artefacts.checkpoint import load_checkpoint, save_checkpoint
    from stages.config import Config
    from stages.learn.train import new_model
    from stages.nn.graphs import Locality
    from stages.nn.model import model_from_checkpoint

    c = Config()
    c.learn.hidden, c.learn.sense_k, c.learn.router_k, c.learn.router_robots = 8, 6, 5, 12
    model = new_model(c)
    assert model.locality == Locality(6, 5, 12)
    save_checkpoint(tmp_path / "c.pt", model, torch.optim.Adam(model.parameters()), c, 0, 1.0)
    assert model_from_checkpoint(load_checkpoint(tmp_path / "c.pt")).locality == Locality(6, 5, 12)
    assert model_from_checkpoint(load_checkpoint("models/point-paper.pt")).locality == Locality()  # predates the keys


def test_the_compiled_even_odd_test_is_the_array_one():
    """``visibility._outside`` (into_space's inside / outside test, compiled) answers as the (n, K) array form did."""
    from stages.geometry.visibility import _outside

    c, m, g, plan, x, targets = crowd_scene(200)
    pts = np.concatenate([x, np.random.default_rng(1).uniform(-50, 2450, (3000, 2))])
    a, b = plan.edges[:, :2], plan.edges[:, 2:]
    px, py = pts[:, :1], pts[:, 1:]
    with np.errstate(divide="ignore", invalid="ignore"):
        x_cross = a[:, 0] + (py - a[:, 1]) * (b[:, 0] - a[:, 0]) / (b[:, 1] - a[:, 1])
    expected = (((a[:, 1] > py) != (b[:, 1] > py)) & (px < x_cross)).sum(axis=1) % 2 == 0
    got = _outside(pts, np.ascontiguousarray(plan.edges))
    assert np.array_equal(got, expected) and got.any() and not got.all()


def test_give_way_a_parked_robot_moves_on_and_head_on_the_lower_index_backs_away():
    """gnn.give_way: after ``after`` steps standing, a robot with a parked robot ahead within 4 radii has it
    back away from it at full speed; of two stalled robots each ahead of the other, the lower index backs
    away, unless it gave way before and could not move (then the other); a robot beside a stalled one (not
    toward its waypoint), or a moving one, asks nothing."""
    from stages.policies.giveway import GiveWay

    x = np.array([[[100.0, 150.0], [121.0, 150.0], [300.0, 150.0], [300.0, 171.0], [500.0, 150.0], [521.0, 150.0]]])
    way = np.array([[[200.0, 150.0], [20.0, 150.0], [400.0, 150.0], [300.0, 300.0], [600.0, 150.0], [400.0, 150.0]]])
    parked = np.array([[False, False, False, False, False, True]])
    on = np.ones(1, bool)

    def run(steps, xs):
        g = GiveWay(1, 6, after=5, steps=3, radius=10.0, speed=3.0)
        for k in range(steps):
            u = np.full((1, 6, 2), 0.5)
            g.apply(u, xs(k), way, parked, on)
        return u

    u = run(6, lambda k: x)
    assert np.allclose(u[0, 0], [-3.0, 0.0]) and np.allclose(u[0, 1], 0.5)  # 0 and 1 head-on: 0 backs away
    assert np.allclose(u[0, 5], [3.0, 0.0]) and np.allclose(u[0, 4], 0.5)  # 5 parked ahead of 4 moves on
    assert np.allclose(u[0, 2:4], 0.5)  # 3 is beside 2's way, and 3's way has nobody ahead
    assert np.allclose(run(5, lambda k: x), 0.5)  # not yet standing long enough
    moving = np.array([[1.0, 0.0]] * 6)
    assert np.allclose(run(6, lambda k: x + k * moving), 0.5)
    again = run(10, lambda k: x)  # still standing after give_way_steps: asked again; robot 0 could not move back
    assert np.allclose(again[0, 1], [3.0, 0.0]) and np.allclose(again[0, 0], 0.5)  # so robot 1 backs away this time
    backed = x.copy()
    backed[0, 0] = [90.0, 150.0]  # robot 0 did back away, and they stand again: robot 0 again
    again = run(13, lambda k: x if k < 6 else backed)
    assert np.allclose(again[0, 0], [-3.0, 0.0]) and np.allclose(again[0, 1], 0.5)
    gone = x.copy()
    gone[0, 1] = [200.0, 150.0]  # robot 1 got past
    assert np.allclose(run(10, lambda k: x if k < 6 else gone)[0, 0], 0.5)  # robot 0 back on its own way


def test_give_way_neighbours_come_from_the_k_d_tree_as_from_a_scan():
    """giveway.near (the k-d tree query give_way's work is bounded by) returns exactly the robots closer than
    ``reach``, in index order, as a scan of all N would; and chain gives the same backing robots with a tree
    built once or per call."""
    from scipy.spatial import cKDTree

    from stages.policies.giveway import chain, near

    rng = np.random.default_rng(3)
    x = rng.uniform(0, 300, (400, 2))
    tree = cKDTree(x)
    for i in range(0, 400, 7):
        j, rel, d = near(x, i, 40.0, tree)
        scan = np.flatnonzero(np.linalg.norm(x - x[i], axis=1) < 40.0)
        assert np.array_equal(j, scan) and np.allclose(rel, x[scan] - x[i])
        assert np.allclose(d, np.linalg.norm(x[scan] - x[i], axis=1))
    x = np.array([[0.0, 0.0], [21.0, 0.0], [42.0, 0.0], [63.0, 1.0], [30.0, 30.0]])  # a row; 4 is off it
    parked = np.array([False, False, False, False, False])
    assert chain(x, 1, 0, parked, 40.0) == chain(x, 1, 0, parked, 40.0, cKDTree(x)) == [(1, 0), (2, 1), (3, 2)]


def test_best_senders_name_the_router_on_the_way_to_the_free_target():
    """``two_targets``: robot 0's best route field sender (as a position) is the router on the way to the free
    target, whichever of the two is free."""
    from stages.policies.gnn import best_senders

    for free_target, way in ((0, 0), (1, 1)):
        pos, types, edges, is_robot = two_targets(free_target)
        g = RoundGraphs.build(pos[None].numpy(), types[None].numpy(), is_robot.numpy(), edges.numpy(), 10.0, 8)
        best = best_senders(g, pos[:2].numpy()[None].astype(np.float64), 1.0)
        assert np.allclose(best[0, 0], pos[2 + way].numpy())
    # a sender nearer than min_distance leads nowhere: robot 0 is 11.2 from either router (the occupied target it
    # hears has no router edge here, so it knows no way)
    assert np.isnan(best_senders(g, pos[:2].numpy()[None].astype(np.float64), 12.0)[0, 0]).all()


def test_a_lost_robot_follows_the_field_for_follow_rounds_and_a_moving_or_parked_one_never():
    """gnn.follow_field: a travelling robot whose round starts stayed within LOST_RADIUS for lost_rounds rounds
    takes its best sender as its waypoint for follow_rounds rounds, and for as long as it gets closer to it, then the
    network's again; a robot that moves, one on a target, and one whose senders know no way keep the network's
    waypoint."""
    from stages.policies.lost import FieldFallback

    x = np.zeros((1, 4, 2))
    hold = np.full((1, 4, 2), 5.0)
    best = np.full((1, 4, 2), 100.0)
    best[0, 3] = np.nan
    travelling = np.array([[True, True, False, True]])
    ff = FieldFallback(1, 4, lost_rounds=3, follow_rounds=2)
    moving = np.array([0.0, 30.0, 0.0, 0.0])[None, :, None]
    followed = [0.0, 0.0, 0.0, 0.0, 30.0, 60.0, 60.0, 60.0, 60.0]  # robot 0 moves while it follows, then stands again
    got = []
    for k, at in enumerate(followed):
        xk = x + k * moving
        xk[0, 0] = at
        got.append(ff.update(xk, hold, best, travelling))
    assert all(np.array_equal(g[0, 1:], hold[0, 1:]) for g in got)  # moving, parked, no way known
    # lost at the 4th round start; follows while it gets closer to the sender (rounds 5 and 6, past follow_rounds),
    # chooses afresh once it stops (round 7), then the network's; judged afresh: lost again 3 rounds after it stopped
    assert [bool(np.array_equal(g[0, 0], best[0, 0])) for g in got] == [False, False, False, True, True, True, True,
                                                                          False, True]


def test_a_robot_in_a_cycle_is_lost_too():
    """gnn.follow_field: a robot going 60 units out and back every round, or out to one of two places and back, is
    lost once each of its last lost_rounds round starts is back within 2 radii of the one 2 or 4 rounds before; one going on
    in a line, turning back once, or creeping on 10 units a round is not."""
    from stages.policies.lost import FieldFallback

    paths = {"out and back": [0, 60] * 4, "to one of two places": [0, 60, 0, -60] * 2, "in a line": [60 * k for k in range(8)],
             "turning back once": [0, 60, 120, 180, 120, 60, 0, -60], "creeping on": [10 * k for k in range(8)]}
    hold, best = np.full((1, len(paths), 2), 5.0), np.full((1, len(paths), 2), 100.0)
    travelling = np.ones((1, len(paths)), bool)
    ff = FieldFallback(1, len(paths), lost_rounds=3, follow_rounds=2)
    got = []
    for k in range(8):
        x = np.zeros((1, len(paths), 2))
        x[0, :, 0] = [p[k] for p in paths.values()]
        got.append([bool(np.array_equal(g, best[0, 0])) for g in ff.update(x, hold, best, travelling)[0]])
    followed = dict(zip(paths, np.array(got).T.tolist()))
    assert followed["out and back"].index(True) == followed["to one of two places"].index(True) == 6  # 3 + 4 round starts
    assert not any(followed["in a line"] + followed["turning back once"] + followed["creeping on"])


def test_nearest_in_each_is_the_k_d_tree_s_below_and_from_crowd():
    """``spatial.nearest_in_each`` (the GNN controller's nearest target per robot and nearest robot per target, every
    step): dense below CROWD others, k-d trees from it; either way the distances and indices of a k-d tree per
    environment."""
    from scipy.spatial import cKDTree

    from stages.geometry.spatial import CROWD, nearest_in_each

    rng = np.random.default_rng(5)
    for m in (1, 15, CROWD - 1, CROWD, 200):
        points, others = rng.uniform(0, 700, (3, 40, 2)), rng.uniform(0, 700, (3, m, 2))
        d, i = nearest_in_each(points, others)
        for b in range(3):
            want_d, want_i = cKDTree(others[b]).query(points[b])
            assert np.array_equal(d[b], want_d) and np.array_equal(i[b], want_i)
        assert i.dtype == np.int64 and d.shape == i.shape == (3, 40)
