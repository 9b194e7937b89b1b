import copy
import json

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from stages.artefacts import sha256_file  # noqa: E402
from stages.artefacts.checkpoint import load_checkpoint, save_checkpoint  # noqa: E402
from stages.learn.dagger import betas, collect_round, dagger, round_episodes  # noqa: E402
from stages.learn.dataset import Batch, dataset_attrs, dataset_episode, rounds_of  # noqa: E402
from stages.learn.log import read_log  # noqa: E402
from stages.learn.train import batch_loss, new_model  # noqa: E402
from stages.nn.graphs import comm_edges, edges_of, node_types  # noqa: E402
from stages.nn.model import RoundGraphs, model_from_checkpoint  # noqa: E402
from stages.scenes import maps as M  # noqa: E402
from stages.sim import rollout as RO  # noqa: E402
from stages.scenes import routers as R  # noqa: E402
from stages.artefacts import read_dataset  # noqa: E402
from stages.config import Config  # noqa: E402
from stages.errors import GnnnavError  # noqa: E402
from stages.policies.expert import ExpertPolicy  # noqa: E402
from stages.scenes.plan import plan_map  # noqa: E402


@pytest.fixture(scope="module")
def small():
    c = Config()
    c.learn.pretrain_envs, c.learn.dagger_envs, c.learn.epochs, c.learn.hidden, c.learn.batch = 4, 2, 1, 8, 4
    c.learn.pretrain_epochs, c.learn.val_episodes = 1, 2
    ms = M.generate(c, "grid", 2, 3)
    gs = {m.map_id: R.build(m, c) for m in ms}
    plans = {m.map_id: plan_map(m, gs[m.map_id], c.robot.radius, c.orca.buffer) for m in ms}
    return c, ms, gs, plans


def test_beta_schedule_and_round_episodes():
    assert betas(0.94, 3) == pytest.approx([1.0, 0.94, 0.94**2, 0.94**3])
    c = Config()
    c.learn.pretrain_envs, c.learn.dagger_envs = 5, 2
    rounds = [round_episodes(c, r) for r in range(4)]
    assert rounds[0] == [0, 1, 2, 3, 4] and rounds[1] == [5, 6] and rounds[3] == [9, 10]
    flat = sum(rounds, [])
    assert len(flat) == len(set(flat))  # every round samples new environments


def test_checkpoint_round_trip(tmp_path):
    c = Config()
    c.learn.hidden = 8
    model = new_model(c)
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    save_checkpoint(tmp_path / "c.pt", model, opt, c, 3, 0.5)
    ck = load_checkpoint(tmp_path / "c.pt")  # weights_only=True
    back = model_from_checkpoint(ck)
    assert ck["round"] == 3 and ck["beta"] == 0.5 and ck["config"]["learn"]["hidden"] == 8
    for a, b in zip(model.state_dict().values(), back.state_dict().values()):
        assert torch.equal(a, b)
    (tmp_path / "bad.pt").write_bytes(b"nope")
    with pytest.raises(Exception, match="not a readable checkpoint"):
        load_checkpoint(tmp_path / "bad.pt")


def test_dagger_aggregates_and_resumes(small, tmp_path):
    c, ms, gs, plans = small
    quiet = lambda it, n, d: it
    dagger(c, ms, gs, plans, tmp_path, 1, quiet, lambda s: None)
    first, _ = read_dataset(tmp_path / "dataset.h5")
    assert sorted({e["dagger_round"] for e in first}) == [0, 1] and len(first) == 4 + 2
    dagger(c, ms, gs, plans, tmp_path, 2, quiet, lambda s: None)  # resumes at round 2
    log = read_log(tmp_path / "train_log.jsonl")
    assert [r["round"] for r in log] == [0, 1, 2]
    assert [r["beta"] for r in log] == pytest.approx([1.0, 0.94, 0.94**2])
    data, _ = read_dataset(tmp_path / "dataset.h5")
    assert len(data) == 8
    old = {e["id"]: e for e in first}
    for e in data:  # appending never rewrites earlier episodes
        if e["id"] in old:
            assert np.array_equal(e["positions"], old[e["id"]]["positions"])
    R_ = rounds_of(c)
    assert data[0]["positions"].shape == (R_, 5, 2) and data[0]["labels"].shape == (R_, 5, 2)
    assert np.linalg.norm(data[0]["labels"], axis=-1).max() <= 1 + 1e-6
    assert (tmp_path / "loss.png").exists() and (tmp_path / "checkpoint.pt").exists()
    log = read_log(tmp_path / "train_log.jsonl")
    assert all(0 <= r["val_success_rate"] <= 1 and 0 <= r["val_reach_rate"] <= 1 for r in log)
    best = max(log, key=lambda r: (r["val_success_rate"], r["val_reach_rate"]))
    assert load_checkpoint(tmp_path / "best.pt")["round"] == best["round"]  # the first of the best rounds


def test_cli_dagger_rollout_dataset_and_train(invoke, tmp_path, small):
    c, ms, gs, plans = small
    from stages.artefacts import read_rollouts, write_maps

    write_maps(tmp_path / "m.h5", ms, "x")
    assert invoke("routers", "build", "--maps", tmp_path / "m.h5", "--out", tmp_path / "r.h5").exit_code == 0
    cfg = tmp_path / "c.yaml"
    cfg.write_text("learn: {pretrain_envs: 2, dagger_envs: 1, rounds: 1, epochs: 1, pretrain_epochs: 1, hidden: 8, batch: 2, val_episodes: 2,"
                   " val_robots: [2, 3]}\n")
    r = invoke("dagger", "--config", cfg, "--maps", tmp_path / "m.h5", "--routers", tmp_path / "r.h5", "--out", tmp_path / "run")
    assert r.exit_code == 0, r.output
    assert "round 1" in r.output and (tmp_path / "run" / "checkpoint.pt").exists()
    assert "(2 episodes, 2/3 robots; 2 robots SR" in r.output, r.output  # a validation episode at each count
    assert all(set(row["val_by_robots"]) == {"2", "3"} for row in read_log(tmp_path / "run" / "train_log.jsonl"))
    assert "(SR at 2 robots " in invoke("inspect", tmp_path / "run" / "best.pt").output
    tune = ["dagger", "--config", cfg, "--maps", tmp_path / "m.h5", "--routers", tmp_path / "r.h5", "--rounds", "0",
            "--from", tmp_path / "run" / "checkpoint.pt"]
    r = invoke(*tune, "--out", tmp_path / "tuned")
    assert r.exit_code == 0 and "starts from the weights of" in r.output, r.output
    r = invoke(*tune, "--out", tmp_path / "tuned")
    assert r.exit_code == 2 and "already holds a run" in r.output
    common = ["--maps", tmp_path / "m.h5", "--routers", tmp_path / "r.h5", "--robots", "3", "--episodes", "2", "--horizon", "60"]
    r = invoke("rollout", "--policy", "gnn", "--checkpoint", tmp_path / "run" / "checkpoint.pt", *common, "--out", tmp_path / "g.h5")
    assert r.exit_code == 0, r.output
    r = invoke("rollout", "--policy", "expert", *common, "--out", tmp_path / "e.h5")
    assert r.exit_code == 0, r.output
    g, _ = read_rollouts(tmp_path / "g.h5")
    e, _ = read_rollouts(tmp_path / "e.h5")
    assert [x.policy for x in g] == ["gnn", "gnn"] and [x.episode_id for x in g] == [x.episode_id for x in e]
    for a, b in zip(g, e):  # same seeded instances for both policies
        assert np.array_equal(a.targets, b.targets) and np.array_equal(a.positions[0], b.positions[0])
    r = invoke("dataset", "build", "--rollouts", tmp_path / "e.h5", *common[:4], "--out", tmp_path / "d.h5")
    assert r.exit_code == 0, r.output
    r = invoke("train", "--config", cfg, "--dataset", tmp_path / "d.h5", "--epochs", "2", "--out", tmp_path / "t.pt")
    assert r.exit_code == 0 and "loss per epoch" in r.output
    r = invoke("rollout", "--policy", "gnn", *common, "--out", tmp_path / "default.h5")  # no --checkpoint: the default model
    assert r.exit_code == 0 and "--checkpoint not given: the default disk model models/point-assign.pt" in r.output, r.output
    assert json.loads(read_rollouts(tmp_path / "default.h5")[1]["inputs"])["checkpoint"] == sha256_file("models/point-assign.pt")
    r = invoke("rollout", "--policy", "gnn", "--checkpoint", tmp_path / "m.h5", *common, "--out", tmp_path / "x.h5")
    assert r.exit_code == 2 and "not a readable checkpoint" in r.output and not (tmp_path / "x.h5").exists()
    r = invoke("dataset", "build", "--rollouts", tmp_path / "g.h5", *common[:4], "--out", tmp_path / "d2.h5")
    assert r.exit_code == 2 and "no expert_waypoints" in r.output


def test_dagger_rebuilds_a_missing_dataset(small, tmp_path):
    """A checkpoint without its dataset (it was committed, the data was not) resumes on rebuilt data."""
    c, ms, gs, plans = small
    quiet = lambda it, n, d: it
    said = []
    dagger(c, ms, gs, plans, tmp_path, 1, quiet, said.append)
    first, _ = read_dataset(tmp_path / "dataset.h5")
    (tmp_path / "dataset.h5").unlink()
    assert dagger(c, ms, gs, plans, tmp_path, 1, quiet, said.append) == 0  # trained through round 1: nothing to rebuild for
    assert not (tmp_path / "dataset.h5").exists() and said[-1] == "already trained through round 1"
    dagger(c, ms, gs, plans, tmp_path, 2, quiet, said.append)
    assert any("rebuilding rounds 0..1" in s for s in said)
    data, _ = read_dataset(tmp_path / "dataset.h5")
    assert [e["id"] for e in data[:len(first)]] == [e["id"] for e in first] and len(data) == 8
    for a, b in zip(data, first):
        if a["dagger_round"] == 0:  # the expert's round comes back exactly
            assert np.array_equal(a["positions"], b["positions"]) and np.array_equal(a["labels"], b["labels"])
    assert [r["round"] for r in read_log(tmp_path / "train_log.jsonl")] == [0, 1, 2]


def test_dagger_from_a_checkpoint_starts_round_0_from_its_weights(small, tmp_path):
    c, ms, gs, plans = small
    quiet = lambda it, n, d: it
    c = copy.deepcopy(c)
    c.learn.pretrain_epochs = 20
    dagger(c, ms, gs, plans, tmp_path / "a", 0, quiet, lambda s: None)
    c.learn.pretrain_epochs = 1
    said = []
    dagger(c, ms, gs, plans, tmp_path / "b", 0, quiet, said.append, start_from=tmp_path / "a" / "checkpoint.pt")
    a, b = (read_log(tmp_path / d / "train_log.jsonl")[0]["epoch_losses"] for d in "ab")
    # Fresh weights (the same seed) would repeat a's first epoch exactly; b starts near where a ended.
    assert b[0] < a[0] - 0.5 * (a[0] - a[-1])
    ck = load_checkpoint(tmp_path / "b" / "checkpoint.pt")
    assert ck["start_from"].endswith("checkpoint.pt") and len(ck["start_from_sha256"]) == 64
    from stages.evaluate.inspect import summarize_checkpoint

    assert ("started from", f"checkpoint.pt (sha256 {ck['start_from_sha256'][:12]})") in summarize_checkpoint(tmp_path / "b" / "checkpoint.pt")
    assert any("starts from the weights of" in s for s in said)
    with pytest.raises(GnnnavError, match="already holds a run"):
        dagger(c, ms, gs, plans, tmp_path / "b", 0, quiet, said.append, start_from=tmp_path / "a" / "checkpoint.pt")
    c.learn.hidden = 12
    with pytest.raises(GnnnavError, match="does not fit the learn: section"):
        dagger(c, ms, gs, plans, tmp_path / "c", 0, quiet, said.append, start_from=tmp_path / "a" / "checkpoint.pt")


def test_dagger_from_a_checkpoint_with_no_pretraining_keeps_its_weights_through_round_0(small, tmp_path):
    # More DAgger rounds for a finished model whose run folder is gone: round 0 only rebuilds the aggregate.
    c, ms, gs, plans = small
    quiet = lambda it, n, d: it
    c = copy.deepcopy(c)
    dagger(c, ms, gs, plans, tmp_path / "a", 0, quiet, lambda s: None)
    c.learn.pretrain_epochs = 0
    said = []
    dagger(c, ms, gs, plans, tmp_path / "b", 0, quiet, said.append, start_from=tmp_path / "a" / "checkpoint.pt")
    a, b = (load_checkpoint(tmp_path / d / "checkpoint.pt") for d in "ab")
    policy = a.get("ema_state_dict", a["state_dict"])
    assert all(torch.equal(b["state_dict"][k], policy[k]) for k in policy)
    assert any("not trained (0 epochs)" in s for s in said)
    dagger(c, ms, gs, plans, tmp_path / "b", 1, quiet, said.append)  # and the run goes on
    log = read_log(tmp_path / "b" / "train_log.jsonl")
    assert log[0]["epoch_losses"] == [] and log[0]["loss"] is None and len(log[1]["epoch_losses"]) == c.learn.epochs


def test_dagger_from_a_checkpoint_without_the_route_field_widens_its_head_and_trains_it(small, tmp_path):
    c, ms, gs, plans = small
    quiet = lambda it, n, d: it
    c = copy.deepcopy(c)
    dagger(c, ms, gs, plans, tmp_path / "a", 0, quiet, lambda s: None)
    c.learn.route_passes, c.learn.route_prior, c.learn.pretrain_epochs = 16, -2.0, 0
    dagger(c, ms, gs, plans, tmp_path / "b", 0, quiet, lambda s: None, start_from=tmp_path / "a" / "checkpoint.pt")
    a, b = (load_checkpoint(tmp_path / d / "checkpoint.pt") for d in "ab")
    old, new = a.get("ema_state_dict", a["state_dict"]), b["state_dict"]
    key = "head.score.0.weight"
    assert torch.equal(new[key][:, :-2], old[key]) and not new[key][:, -2:].any()
    assert float(new["head.route_prior"]) == -2.0
    assert all(torch.equal(new[k], old[k]) for k in old if k != key)
    c.learn.pretrain_epochs = 1
    dagger(c, ms, gs, plans, tmp_path / "c", 0, quiet, lambda s: None, start_from=tmp_path / "a" / "checkpoint.pt")
    trained = load_checkpoint(tmp_path / "c" / "checkpoint.pt")["state_dict"][key][:, -2:]
    assert trained.any() and bool(torch.isfinite(trained).all())  # the route inputs get gradient


def test_dagger_resumes_after_a_stop_between_dataset_append_and_checkpoint(small, tmp_path):
    from stages.artefacts import dataset_rounds, sha256_json, write_dataset

    c, ms, gs, plans = small
    quiet = lambda it, n, d: it
    dagger(c, ms, gs, plans, tmp_path, 1, quiet, lambda s: None)
    model = model_from_checkpoint(load_checkpoint(tmp_path / "checkpoint.pt"))
    new, _ = collect_round(c, ms, gs, plans, model, 2, 0.94**2, quiet)  # round 2 appended, then the process died
    write_dataset(tmp_path / "dataset.h5", new, sha256_json(c.sections("learn")), {}, dataset_attrs(c), append=True)
    said = []
    dagger(c, ms, gs, plans, tmp_path, 2, quiet, said.append)
    assert any("dropping the episodes of unfinished round 2" in s for s in said)
    assert sorted(dataset_rounds(tmp_path / "dataset.h5")) == [0] * 4 + [1] * 2 + [2] * 2
    assert [r["round"] for r in read_log(tmp_path / "train_log.jsonl")] == [0, 1, 2]


def test_comm_edges_test_range_before_visibility(small):
    """Same edges as visibility on every pair masked by range afterwards (points in the visibility space)."""
    from stages.geometry.visibility import into_space, visibility_matrix

    c, ms, gs, plans = small
    plan = plans[ms[0].map_id]
    rng = np.random.default_rng(3)
    pts = rng.uniform(0, 700, (80, 2))
    pts = pts[(into_space(pts, plan.edges, plan.radius) == pts).all(axis=1)][:40]
    routers = plan.nodes[: plan.n_routers]
    full = visibility_matrix(pts, np.ascontiguousarray(routers, np.float64), plan.edges)
    for d in (0.0, 80.0, 300.0, 700.0):
        near = np.linalg.norm(pts[:, None] - routers[None], axis=-1) <= d
        assert np.array_equal(comm_edges(plan, pts, d), full & near if d > 0 else np.zeros_like(full))


def test_robots_hear_targets_within_the_sensing_range_but_never_beyond_d_l(small):
    from stages.geometry.visibility import visibility_matrix
    from stages.nn.graphs import robot_edges

    c, ms, gs, plans = small
    plan = plans[ms[0].map_id]
    pts = plan.nodes[: plan.n_routers]  # routers stand in the visibility space
    targets = plan.nodes[plan.n_routers:][:6] if len(plan.nodes) > plan.n_routers + 6 else pts[::-1]
    seen = visibility_matrix(np.ascontiguousarray(pts, np.float64), np.ascontiguousarray(targets, np.float64), plan.edges)
    dist = np.linalg.norm(pts[:, None] - targets[None], axis=-1)
    for sense, comm in ((700.0, 700.0), (700.0, 200.0), (80.0, 700.0)):
        _, rt = robot_edges(plan, pts, comm, sense, targets)
        assert np.array_equal(rt, seen & (dist <= min(sense, comm)))
    assert (seen & (dist > 200) & (dist <= 700)).any()  # the cut removes real edges here


def test_loss_ignores_rounds_after_an_episode_ended(small):
    c, ms, gs, plans = small
    eps = RO.run(c, ms, gs, 3, [0, 1], 0, c.scenario.horizon_train, ExpertPolicy())
    data = [dataset_episode(e, plans[e.map_id], gs[e.map_id], c, 0) for e in eps]
    for d, e in zip(data, eps):
        assert d["live_rounds"] == min(rounds_of(c), -(-len(e.controls) // c.scenario.comm_interval) + 1)
    data[0]["live_rounds"], data[1]["live_rounds"] = 2, 4
    model = new_model(c)
    loss = lambda ds: float(batch_loss(model, Batch(ds), model.position_scale).detach())
    base = loss(data)
    assert len(Batch(data).pos) == 4  # the unroll stops after the longest live episode
    dead = [dict(d, labels=d["labels"].copy()) for d in data]
    dead[0]["labels"][2:] += 0.5  # rounds 2.. of episode 0 are past its end
    assert loss(dead) == pytest.approx(base)
    dead[0]["labels"][1] += 0.5
    assert loss(dead) != pytest.approx(base)


@pytest.mark.parametrize("aggregate", ["sum", "sum+max"])
def test_training_unroll_is_the_rollouts_round_by_round(small, aggregate):
    """A Batch unrolled at once (all rounds and environments, an episode's edges only while it is
    live) gives every live output that ``step`` gives one environment and round at a time."""
    import torch

    c, ms, gs, plans = small
    eps = RO.run(c, ms, gs, 3, [0, 1, 2], 0, c.scenario.horizon_train, ExpertPolicy())
    data = [dataset_episode(e, plans[e.map_id], gs[e.map_id], c, 0) for e in eps]
    c = copy.deepcopy(c)
    c.learn.aggregate = aggregate
    model = new_model(c)
    b = Batch(data)
    assert len({d["live_rounds"] for d in data}) > 1  # some episode ends before the unroll does
    with torch.no_grad():
        g = RoundGraphs.build(b.pos, b.types, b.is_robot, b.edges, model.position_scale)
        _, out = model.unroll(model.initial_state(b.n_nodes), g, model.warmup_passes)
        row = 0
        for d in data:
            N, M = len(d["targets"]), len(d["routers"])
            h, is_robot = model.initial_state(2 * N + M), torch.from_numpy(np.r_[np.ones(N, bool), np.zeros(M + N, bool)])
            for k in range(d["live_rounds"]):
                pos = np.concatenate([d["positions"][k], d["routers"], d["targets"]]).astype(np.float32)
                types = node_types(N, M, d["robot_reached"][k], d["target_reached"][k])
                e = edges_of(N, M, d["router_edges"], d["robot_router"][k], d["target_router"], d["robot_target"][k])
                h, o = model.step(h, torch.from_numpy(pos), torch.from_numpy(types), is_robot, torch.from_numpy(e),
                                  model.position_scale, model.warmup_passes if k == 0 else None)
                assert torch.allclose(o[:N], out[k, row:row + N], atol=1e-5)
            row += N


def test_policy_is_the_moving_average_and_old_checkpoints_resume(small, tmp_path):
    import torch

    c, ms, gs, plans = small
    quiet = lambda it, n, d: it
    dagger(c, ms, gs, plans, tmp_path, 0, quiet, lambda s: None)
    ck = load_checkpoint(tmp_path / "checkpoint.pt")
    policy = model_from_checkpoint(ck)
    raw, avg = ck["state_dict"], ck["ema_state_dict"]
    assert all(torch.equal(p, avg[k]) for k, p in policy.state_dict().items())
    assert any(not torch.equal(raw[k], avg[k]) for k in raw)
    # With the warm-up a short run's average moved away from the random start, though less than the weights.
    start = new_model(c).state_dict()
    k = next(k for k in raw if k.endswith("weight"))
    assert 0.3 * (raw[k] - start[k]).norm() < (avg[k] - start[k]).norm() < (raw[k] - start[k]).norm()
    del ck["config"]["learn"]["ema_decay"]  # a checkpoint written before learn.ema_decay existed
    del ck["config"]["learn"]["aggregate"]  # ... and before learn.aggregate: it was built with "sum"
    torch.save(ck, tmp_path / "checkpoint.pt")
    assert model_from_checkpoint(ck).conv.aggr == "sum"
    c2 = copy.deepcopy(c)
    c2.learn.aggregate = "sum+max"
    with pytest.raises(GnnnavError, match="other learn settings"):
        dagger(c2, ms, gs, plans, tmp_path, 1, quiet, lambda s: None)
    dagger(c, ms, gs, plans, tmp_path, 1, quiet, lambda s: None)
    assert [r["round"] for r in read_log(tmp_path / "train_log.jsonl")] == [0, 1]
    # The schedule of the rounds still to come may change: here to the learner driving alone.
    c3 = copy.deepcopy(c)
    c3.learn.dagger_envs, c3.learn.gamma, c3.learn.dagger_policy = 3, 0.0, "learner"
    dagger(c3, ms, gs, plans, tmp_path, 2, quiet, lambda s: None)
    log = read_log(tmp_path / "train_log.jsonl")
    assert [r["round"] for r in log] == [0, 1, 2] and log[2]["beta"] == 0.0 and log[2]["new_episodes"] == 3


def test_cli_inspect_summarizes_a_checkpoint(small, tmp_path, invoke):
    c, ms, gs, plans = small
    dagger(c, ms, gs, plans, tmp_path, 0, lambda it, n, d: it, lambda s: None)
    r = invoke("inspect", tmp_path / "checkpoint.pt")
    assert r.exit_code == 0, r.output
    assert "round                      0 (beta 1.000)" in r.output and f"aggregate {c.learn.aggregate}" in r.output
    assert f"D = {c.learn.pretrain_envs}" in r.output
    assert "validation                 SR" in invoke("inspect", tmp_path / "best.pt").output  # best.pt keeps its figures
    r = invoke("inspect", tmp_path / "missing.pt")
    assert r.exit_code == 2 and "no such checkpoint" in r.output and "missing.pt\n" not in r.output


def test_cli_reread_copies_a_checkpoint_with_other_read_settings_and_refuses_weight_keys(small, tmp_path, invoke):
    import torch

    from stages.policies.gnn import GNNPolicy

    c, ms, gs, plans = small
    dagger(c, ms, gs, plans, tmp_path, 0, lambda it, n, d: it, lambda s: None)
    src, out = tmp_path / "checkpoint.pt", tmp_path / "bounded.pt"
    r = invoke("reread", src, "--out", out, "--set", "sense_k=4", "--set", "learn.router_k=3")
    assert r.exit_code == 0, r.output
    a, b = torch.load(src, weights_only=True), torch.load(out, weights_only=True)
    assert all(torch.equal(a["state_dict"][k], b["state_dict"][k]) for k in a["state_dict"])
    model = GNNPolicy.from_checkpoint(out).model
    assert (model.locality.targets, model.locality.routers) == (4, 3) and b["start_from_sha256"] == sha256_file(src)
    assert "sense_k 4, router_k 3" in invoke("inspect", out).output
    for bad, says in ((["hidden=8"], "learn.hidden: not a key a checkpoint can be reread with"),
                      (["route_target=auction"], "learn.route_target: expected nearest unless route_passes > 0"),
                      (["route_routers=4"], "learn.route_routers: expected 0 unless route_passes > 0"),
                      (["sense_k=-1"], "learn.sense_k: expected 0 or more, got -1"),
                      (["sense_k"], "expected learn.KEY=VALUE")):
        r = invoke("reread", src, "--out", tmp_path / "no.pt", *[x for v in bad for x in ("--set", v)])
        assert r.exit_code == 2 and says in r.output and not (tmp_path / "no.pt").exists(), r.output
    assert invoke("reread", src, "--out", src, "--set", "sense_k=4").exit_code == 2  # never over its input
    crowd = tmp_path / "crowd.pt"  # the shipped model with the bounded auction field
    assert invoke("reread", "models/point-assign.pt", "--out", crowd, "--set", "route_target=auction",
                  "--set", "route_routers=16").exit_code == 0
    model = GNNPolicy.from_checkpoint(crowd).model
    assert model.route_target == "auction" and model.locality.route_routers == 16


def test_label_kinds_sort_the_expert_waypoints_by_what_the_robot_can_name():
    """An empty room: one robot's waypoint is a far visible target, one a router, one sits on its target."""
    from stages.artefacts import Episode
    from stages.learn.labels import label_kinds
    from tests.conftest import room

    c = Config()
    m = room([])
    g = R.build(m, c)
    plan = plan_map(m, g, c.robot.radius, c.orca.buffer)
    targets = np.array([[250.0, 250.0], [60.0, 250.0], [150.0, 40.0]])
    x = np.array([[50.0, 50.0], [40.0, 200.0], [150.0, 40.0]])
    w = np.stack([targets[0], g.router_positions[0], targets[2]])
    T = 1
    ep = Episode("n003-000000", m.map_id, "disk", 10.0, 1.0, 10, 10.0, "expert", targets, np.stack([x, x]),
                 np.zeros((T, 3, 2)), np.zeros((T, 3, 2)), np.zeros((T, 3), np.int64), np.zeros((T, 2), np.int64),
                 expert_waypoints=w[None])
    kinds = label_kinds(ep, plan, c)
    assert kinds == {"target seen beyond the sensing range": 1, "router with an edge": 1}  # the third robot is not travelling


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["grid", "irregular"])
def test_every_expert_label_is_nameable_with_relays_and_targets_heard_within_d_l(kind):
    """With ``learn.relays`` and ``sense_range`` = d_l every waypoint of the expert on random instances is
    a sender the robot has an edge to; without relays the polyline vertices are not."""
    from stages.learn.labels import KINDS, rollout_label_kinds

    c = Config()
    c.learn.relays, c.learn.sense_range = True, c.scenario.comm_range
    ms = M.generate(c, kind, 4, 11)
    gs = {m.map_id: R.build(m, c) for m in ms}
    eps = RO.run(c, ms, gs, 6, list(range(12)), 5, 300, ExpertPolicy())
    kinds = rollout_label_kinds(eps, {m.map_id: m for m in ms}, gs, c)
    assert sum(kinds.values()) > 200
    assert {k for k, n in kinds.items() if n} <= {KINDS[0], KINDS[2]}  # routers with an edge, sensed targets
    c.learn.relays = False
    assert rollout_label_kinds(eps, {m.map_id: m for m in ms}, gs, c)[KINDS[5]] > 0  # polyline interior points


def test_relays_give_the_gnn_every_polyline_vertex_as_a_router(small):
    """Router edges that bend round obstacles: with relays each polyline is a chain of straight links."""
    from stages.nn.graphs import gnn_routers

    c, ms, gs, plans = small
    g, plan = max(((gs[m.map_id], plans[m.map_id]) for m in ms), key=lambda gp: sum(len(p) for p in gp[0].edge_paths))
    routers, edges = gnn_routers(plan, g, relays=False)
    assert routers is g.router_positions and edges is g.router_edges
    routers, edges = gnn_routers(plan, g, relays=True)
    inner = sum(len(p) - 2 for p in g.edge_paths)
    assert inner > 0 and len(routers) == len(g.router_positions) + inner and len(edges) == len(g.router_edges) + inner
    assert np.array_equal(routers[: len(g.router_positions)], g.router_positions)
    for a, b in edges:  # each chain link is a straight drivable segment of some polyline
        assert any(np.allclose(routers[[a, b]], p[k:k + 2]) or np.allclose(routers[[b, a]], p[k:k + 2])
                   for p in g.edge_paths for k in range(len(p) - 1))


def test_sender_loss_is_a_classification_over_senders_and_the_free_point():
    """Two robots; robot 0 hears senders at (+100, 0) and (0, +30), robot 1 one at (0, -100). Robot 0's
    label is its first sender (clipped to the reach), robot 1's a point no sender names."""
    from stages.learn.train import sender_loss
    from stages.nn.model import PointerHead, waypoint_label

    reach = 60.0
    dst = torch.tensor([0, 0, 1])
    rel = torch.tensor([[100.0, 0.0], [0.0, 30.0], [0.0, -100.0]])
    labels = torch.from_numpy(waypoint_label(np.array([[100.0, 0.0], [20.0, 20.0]]), np.zeros((2, 2)), reach))
    free = torch.tensor([[0.0, 0.3, 0.3], [0.0, 0.0, 0.0]], requires_grad=True)
    logit = torch.tensor([0.0, 0.0, 0.0], requires_grad=True)
    loss = sender_loss(logit, free, dst, rel, labels, reach)
    value = loss.detach()
    assert float(value[0]) == pytest.approx(np.log(3.0))  # three equal scores, one of them right
    free_err = float(((torch.from_numpy(waypoint_label(np.array([[0.0, 0.0]]), np.zeros((1, 2)), reach)) - labels[1]) ** 2).sum())
    assert float(value[1]) == pytest.approx(np.log(2.0) + free_err, rel=1e-5)  # the free point is right, and regressed
    loss.sum().backward()
    assert logit.grad[0] < 0 < logit.grad[1] and logit.grad[2] > 0 and free.grad[1, 0] < 0
    assert free.grad[0, 1:].abs().sum() == 0  # a robot whose label is named does not train its free point
    head = PointerHead(8, 2, reach, choice="hard")
    out = head.pick(torch.tensor([2.0, 1.0, -1.0]), free.detach(), dst, rel)
    assert torch.allclose(out, torch.stack([labels[0], torch.zeros(2)]), atol=1e-6)  # robot 1: its free point (0, 0)


def test_ce_loss_trains_and_drives_by_the_argmax(small, tmp_path):
    c, ms, gs, plans = small
    c = copy.deepcopy(c)
    c.learn.loss, c.learn.hidden, c.learn.batch = "ce", 16, 1
    eps = RO.run(c, ms, gs, 3, [0, 1, 2, 3], 0, c.scenario.horizon_train, ExpertPolicy())
    data = [dataset_episode(e, plans[e.map_id], gs[e.map_id], c, 0) for e in eps]
    from stages.learn.train import train

    model, opt, losses = train(c, data, 20)
    assert losses[-1] < 0.8 * losses[0]
    assert model.head.choice == "hard"
    save_checkpoint(tmp_path / "ce.pt", model, opt, c, 0, 1.0)
    assert model_from_checkpoint(load_checkpoint(tmp_path / "ce.pt")).head.choice == "hard"


def test_learner_policy_drives_like_the_gnn_and_labels_like_a_fresh_expert(small):
    from stages.policies.expert import CaptParams, ExpertBatch
    from stages.policies.gnn import GNNPolicy
    from stages.policies.learner import LearnerPolicy

    c, ms, gs, plans = small
    model = new_model(c)
    alone = RO.run(c, ms, gs, 3, [0, 1], 4, 60, GNNPolicy(model))
    driven = RO.run(c, ms, gs, 3, [0, 1], 4, 60, LearnerPolicy(GNNPolicy(model)))
    for a, d in zip(alone, driven):
        assert np.array_equal(a.positions, d.positions) and d.policy == "learner"
        for k in (0, 17, len(d.controls) - 1):
            fresh = ExpertBatch([plans[d.map_id]], d.targets[None], CaptParams.from_config(c))
            fresh.controls(d.positions[k][None])
            assert np.array_equal(d.expert_waypoints[k], fresh.expert_waypoints[0])


def test_keep_parked_leaves_robots_on_targets_and_sends_the_lost_one_to_the_free_target():
    """Three targets on a line at 0, 100, 200; robots parked on the first two and one lost at -50. With
    e + 0.01 e^2 the Hungarian method shifts the chain (the lost robot to target 0, the parked ones on,
    cost 475 against 875); ``keep_parked`` sends the lost robot to the free target instead."""
    from scipy.optimize import linear_sum_assignment

    from stages.policies.expert import _parked_kept

    targets = np.array([[0.0, 0.0], [100.0, 0.0], [200.0, 0.0]])
    x = np.array([[0.0, 0.0], [100.0, 0.0], [-50.0, 0.0]])
    e = np.linalg.norm(x[:, None] - targets[None], axis=-1)
    c = e + 0.01 * e**2
    assert linear_sum_assignment(c)[1].tolist() == [1, 2, 0]
    assert linear_sum_assignment(_parked_kept(c, x, targets, 10.0))[1].tolist() == [0, 1, 2]


def test_learn_dagger_keep_parked_reaches_the_learners_labeller(small):
    from stages.policies.gnn import GNNPolicy
    from stages.policies.learner import LearnerPolicy

    c, ms, gs, plans = small
    c = copy.deepcopy(c)
    m = ms[0]
    targets = np.zeros((1, 3, 2))
    for keep in (False, True):
        c.learn.dagger_keep_parked = keep
        ctl = LearnerPolicy(GNNPolicy(new_model(c))).controller(c, [plans[m.map_id]], targets, [gs[m.map_id]])
        assert ctl.labeller.p.keep_parked is keep


def test_the_8_symmetries_keep_which_sender_each_label_names(small):
    """``learn.augment`` rotates and mirrors positions and labels and keeps the edges: each label still
    names the same senders, so with equal scores the cross-entropy of every (robot, round) is unchanged."""
    from stages.learn.train import SYMMETRIES, sender_loss, symmetric

    c, ms, gs, plans = small
    c = copy.deepcopy(c)
    c.learn.sense_range = c.scenario.comm_range
    eps = RO.run(c, ms, gs, 3, [0, 1], 0, c.scenario.horizon_train, ExpertPolicy())
    data = [dataset_episode(e, plans[e.map_id], gs[e.map_id], c, 0) for e in eps]

    def uniform_loss(episodes):
        b = Batch(episodes)
        g = RoundGraphs.build(b.pos, b.types, b.is_robot, b.edges, 100.0)
        free = torch.zeros(len(g.robot_rows), 3)
        return sender_loss(torch.zeros(len(g.head_dst)), free, g.head_dst, g.head_rel, b.labels.reshape(-1, 2), c.label_reach)

    base = uniform_loss(data)
    assert len(SYMMETRIES) == 8 and len({m.tobytes() for m in SYMMETRIES}) == 8
    for k in range(8):
        assert np.allclose(SYMMETRIES[k] @ SYMMETRIES[k].T, np.eye(2))
        sym = [symmetric(d, k) for d in data]
        assert all(np.array_equal(s["robot_router"], d["robot_router"]) for s, d in zip(sym, data))
        assert torch.allclose(uniform_loss(sym), base, atol=1e-5)
        if k:
            assert not np.allclose(sym[0]["positions"], data[0]["positions"])


TIMING = ("seconds_rollout", "seconds_train", "seconds_validation")


def _dagger_process(tmp_path, out, kill_at=None):
    """``gnnnav dagger`` in its own process (so SIGKILL hits it, not pytest); the return code."""
    import os
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k != "GNNNAV_KILL_AT"} | ({"GNNNAV_KILL_AT": kill_at} if kill_at else {})
    args = ["dagger", "--config", tmp_path / "c.yaml", "--maps", tmp_path / "m.h5", "--routers", tmp_path / "r.h5", "--out", out]
    return subprocess.run([sys.executable, "-c", "from gnnnav_cli.main import app; app()", *map(str, args)], env=env,
                          capture_output=True, text=True).returncode


@pytest.mark.slow
@pytest.mark.parametrize("kill_at", ["stored:0", "trained:0", "best:1", "checkpoint:1", "collected:1"])
def test_dagger_killed_anywhere_resumes_to_the_uninterrupted_result(small, tmp_path, invoke, kill_at):
    """kill -9 at a chosen point (GNNNAV_KILL_AT), rerun: weights, dataset and log as a run never stopped."""
    from stages.artefacts import write_maps

    c, ms, gs, plans = small
    write_maps(tmp_path / "m.h5", ms, "x")
    assert invoke("routers", "build", "--maps", tmp_path / "m.h5", "--out", tmp_path / "r.h5").exit_code == 0
    (tmp_path / "c.yaml").write_text("learn: {pretrain_envs: 3, dagger_envs: 2, rounds: 2, epochs: 1, pretrain_epochs: 2, hidden: 8, "
                                     "batch: 2, val_episodes: 2}\n")
    assert _dagger_process(tmp_path, tmp_path / "whole") == 0
    assert _dagger_process(tmp_path, tmp_path / "cut", kill_at) == -9
    assert _dagger_process(tmp_path, tmp_path / "cut") == 0
    for name in ("checkpoint.pt", "best.pt"):
        a, b = load_checkpoint(tmp_path / "whole" / name), load_checkpoint(tmp_path / "cut" / name)
        assert a["round"] == b["round"] and all(torch.equal(a["state_dict"][k], b["state_dict"][k]) for k in a["state_dict"])
    da, _ = read_dataset(tmp_path / "whole" / "dataset.h5")
    db, _ = read_dataset(tmp_path / "cut" / "dataset.h5")
    assert [e["id"] for e in da] == [e["id"] for e in db]
    assert all(np.array_equal(x["labels"], y["labels"]) for x, y in zip(da, db))
    strip = lambda rows: [{k: v for k, v in r.items() if k not in TIMING} for r in rows]
    assert strip(read_log(tmp_path / "whole" / "train_log.jsonl")) == strip(read_log(tmp_path / "cut" / "train_log.jsonl"))
    assert not list((tmp_path / "cut").glob(".*.tmp"))


def test_a_torn_last_log_line_is_dropped_and_the_log_rewritten_from_the_checkpoint(small, tmp_path):
    c, ms, gs, plans = small
    quiet = lambda it, n, d: it
    dagger(c, ms, gs, plans, tmp_path, 1, quiet, lambda s: None)
    log = tmp_path / "train_log.jsonl"
    whole = read_log(log)
    log.write_text(log.read_text() + '{"round": 2, "beta": 0.88')  # killed while appending (an older gnnnav)
    assert read_log(log) == whole
    log.write_text('{"round": 0\n' + log.read_text())
    with pytest.raises(GnnnavError, match="line 1: not a JSON log row"):
        read_log(log)
    log.write_text("")  # lost entirely: the checkpoint carries the rows
    dagger(c, ms, gs, plans, tmp_path, 2, quiet, lambda s: None)
    assert [r["round"] for r in read_log(log)] == [0, 1, 2] and read_log(log)[:2] == whole


def test_validation_runs_at_learn_val_robots(monkeypatch):
    """learn.val_robots: a model trained on 5 robots is validated (and best.pt chosen) at another count."""
    from types import SimpleNamespace

    import stages.learn.validate as V

    seen = []

    def fake_run(config, maps, graphs, robots, episodes, seed, horizon, policy, progress):
        seen.append(robots)
        return [SimpleNamespace(success=True, reached=np.ones(robots, bool))]
    monkeypatch.setattr(V.ro, "run", fake_run)
    monkeypatch.setattr(V, "GNNPolicy", lambda model: None)
    c = Config()
    c.learn.val_episodes = 1
    for val_robots, want in ((0, c.learn.robots), (15, 15)):
        c.learn.val_robots = val_robots
        out = V.validate(c, [], {}, None, None)
        assert out["val_success_rate"] == 1.0 and seen[-1] == want and "val_by_robots" not in out


def test_a_list_of_val_robots_validates_episode_e_at_its_count_pooled_and_per_count(monkeypatch):
    """learn.val_robots [15, 100]: even episodes at 15 robots, odd at 100 (robot_mix's rule, so interleaved crowd maps
    get the crowds); SR pools every episode and ``val_by_robots`` keeps each count's."""
    from types import SimpleNamespace

    import stages.learn.validate as V

    calls = []

    def fake_run(config, maps, graphs, robots, episodes, seed, horizon, policy, progress):
        calls.append((robots, episodes))
        return [SimpleNamespace(success=robots == 15, reached=np.full(robots, 1.0 if robots == 15 else 0.5)) for _ in episodes]
    monkeypatch.setattr(V.ro, "run", fake_run)
    monkeypatch.setattr(V, "GNNPolicy", lambda model: None)
    c = Config()
    c.learn.val_episodes, c.learn.val_robots = 5, [15, 100]
    out = V.validate(c, [], {}, None, None)
    assert calls == [(15, [0, 2, 4]), (100, [1, 3])]
    assert out["val_success_rate"] == pytest.approx(3 / 5) and out["val_reach_rate"] == pytest.approx(4 / 5)
    assert out["val_by_robots"]["15"]["success_rate"] == 1.0 and out["val_by_robots"]["100"]["success_rate"] == 0.0
    assert out["val_by_robots"]["100"]["reach_rate"] == 0.5


def test_with_park_radius_the_gnn_stops_a_robot_whose_waypoint_is_on_the_target_it_is_at(small):
    """capt.park_radius reaches the GNN too: a robot within it of a target, its output on that target,
    gets u = 0; one whose output points elsewhere, or with park_radius 0, drives on."""
    from stages.policies.gnn import GNNPolicy

    c, ms, gs, plans = small
    c = copy.deepcopy(c)
    c.gnn.hold_parked = False  # robot 0 is within reach of its target: gnn.hold_parked holds it whatever its output
    m = ms[0]
    x = np.array([[[100.0, 100.0], [300.0, 300.0]]])
    targets = np.array([[[103.0, 100.0], [500.0, 300.0]]])
    for park, want in ((5.0, [True, False]), (0.0, [False, False])):
        c.capt.park_radius = park
        ctl = GNNPolicy(new_model(c)).controller(c, [plans[m.map_id]], targets, [gs[m.map_id]])
        ctl.communicate(x)
        ctl.hold = np.array([[[103.0, 100.0], [400.0, 300.0]]])  # the outputs: on robot 0's target, off robot 1's
        ctl.steps = 1
        u, _ = ctl.controls(x, np.ones(1, bool))
        assert (np.linalg.norm(u[0], axis=-1) == 0).tolist() == want
