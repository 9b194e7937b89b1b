import json

import numpy as np
import pytest

from stages.artefacts import Episode
from stages.evaluate.evaluate import compare, table, trajectory_optimality
from stages.policies.greedy import GreedyController


def episode(eid, positions, targets, policy, failure="", collisions=None):
    positions = np.asarray(positions, float)
    T, n = len(positions) - 1, positions.shape[1]
    return Episode(
        eid, "000000", "disk", 10.0, 1.0, 600, 10.0, policy, np.asarray(targets, float), positions,
        np.zeros((T, n, 2)), np.zeros((T, n, 2)), np.zeros((T, n), np.int64),
        np.zeros((T, 2), np.int64) if collisions is None else np.asarray(collisions), failure=failure,
    )


T2 = [[0, 0], [100, 0]]


def hand_runs():
    """Three instances a, b, c of two robots; the expert solves all three with paths 30 and 40 (mean 35)."""
    expert = [episode(i, [[[0, 30], [100, 40]], [[0, 0], [100, 0]]], T2, "expert") for i in "abc"]
    gnn = [
        episode("a", [[[0, 30], [100, 40]], [[0, 60], [100, 60]], [[0, 0], [100, 0]]], T2, "gnn"),  # solved, paths 90 and 80
        episode("b", [[[0, 30], [100, 40]], [[0, 0], [100, 40]]], T2, "gnn", failure="timeout"),  # one of two reached
        episode("c", [[[0, 30], [100, 40]], [[0, 0], [100, 0]]], T2, "gnn", failure="collision", collisions=[[1, 0]]),
    ]
    return {"gnn": gnn, "expert": expert}


def test_known_sr_rr_to_with_a_collision_and_a_timeout():
    res = compare(hand_runs())
    g, e = res["gnn"][2], res["expert"][2]
    assert g["success_rate"] == pytest.approx(1 / 3)
    assert g["reach_rate"] == pytest.approx((1.0 + 0.5) / 2)  # the collided episode is left out of RR
    assert g["trajectory_optimality"] == pytest.approx(85.0 / 35.0) and g["both_solved"] == 1  # only "a" solved by both
    assert g["collision_rate"] == pytest.approx(1 / 3)
    assert g["failures"] == {"timeout": 1, "deadlock": 0, "collision": 1}
    assert e["success_rate"] == 1.0 and e["trajectory_optimality"] == pytest.approx(1.0) and e["collision_rate"] == 0
    text = table(res)
    assert "gnn" in text and "2.429" in text


def test_trajectory_optimality_needs_the_same_instances():
    runs = hand_runs()
    with pytest.raises(ValueError, match="no expert episode"):
        trajectory_optimality([episode("zz", [[[0, 0], [100, 0]]], T2, "gnn")], runs["expert"])
    assert np.isnan(trajectory_optimality(runs["gnn"][1:], runs["expert"])[2]["trajectory_optimality"])  # none solved by both


def test_greedy_heads_to_the_nearest_visible_target():
    from stages.config import Config
    from stages.scenes.plan import plan_map
    from stages.scenes.routers import build
    from tests.conftest import box_ring, room

    c = Config()
    m = room([box_ring(140, 0, 160, 250)])  # a wall from the floor: x < 140 and x > 160 see each other only above 250
    g = build(m, c)
    plan = plan_map(m, g, c.robot.radius, c.orca.buffer)
    targets = np.array([[[180.0, 50.0], [60.0, 280.0]]])
    x = np.array([[[100.0, 50.0], [60.0, 200.0]]])  # robot 0: nearest target (80 px) is behind the wall
    ctl = GreedyController(c, [plan], targets, [g])
    u, choice = ctl.controls(x, np.array([True]))
    assert choice.tolist() == [[1, 1]]  # both pick the target they see, no coordination
    assert np.allclose(np.linalg.norm(u, axis=-1), c.step_length)
    u, choice = ctl.controls(x, np.array([False]))
    assert np.all(u == 0)


def test_greedy_in_a_crowd_picks_what_the_dense_form_picks():
    """From CROWD robots greedy tests each robot's nearest targets first (k-d tree), more while it sees none: the same
    choices as the (N, M) form, robots whose nearest targets are all hidden and ones that see no target included
    (a closed box: they take the nearest)."""
    from scipy.spatial import cKDTree

    from stages.config import Config
    from stages.geometry.spatial import CROWD
    from stages.policies import greedy as G
    from stages.scenes.plan import plan_map
    from stages.scenes.routers import build
    from tests.conftest import box_ring, room

    c = Config()
    m = room([box_ring(140, 0, 160, 250), box_ring(200, 200, 260, 210), box_ring(40, 40, 80, 80)])
    plan = plan_map(m, build(m, c), c.robot.radius, c.orca.buffer)
    rng = np.random.default_rng(3)
    free = lambda n: np.array([p for p in rng.uniform(5, 295, (4 * n, 2)) if not (130 < p[0] < 170 and p[1] < 260)
                               and not (p[0] < 170 and p[1] < 100)
                               and not (190 < p[0] < 270 and 190 < p[1] < 220) and not (30 < p[0] < 90 and 30 < p[1] < 90)][:n])
    for n in (CROWD, 90):
        x, t = free(n), free(n)
        x[0] = [60.0, 60.0]  # inside the closed box: sees no target
        x[1:4] = [[118.0, 20.0], [118.0, 30.0], [118.0, 12.0]]  # beside the wall, more hidden targets nearest than
        t[:12] = np.c_[np.full(12, 182.0), np.linspace(8.0, 60.0, 12)]  # G.NEAREST_FIRST: tested twice as many
        assert all((t[np.linalg.norm(t - x[i], axis=1).argsort()[:G.NEAREST_FIRST], 0] > 160).all() for i in (1, 2, 3))
        dense = G._nearest_seen(plan, x, t)
        assert np.array_equal(G._nearest_seen_crowd(plan, x, t, cKDTree(t)), dense)
        assert (t[dense[1:4], 0] < 140).all() and np.linalg.norm(t - x[0], axis=1).argmin() == dense[0]


def two_maps_and_a_checkpoint(invoke, tmp_path) -> None:
    """m.h5 (2 grid maps), r.h5 (their routers), c.pt (an untrained small GNN) in tmp_path."""
    import torch

    from stages.artefacts.checkpoint import save_checkpoint
    from stages.learn.train import new_model
    from stages.scenes import maps as M
    from stages.artefacts import write_maps
    from stages.config import Config

    c = Config()
    c.learn.hidden = 8
    write_maps(tmp_path / "m.h5", M.generate(c, "grid", 2, 3), "x")
    assert invoke("routers", "build", "--maps", tmp_path / "m.h5", "--out", tmp_path / "r.h5").exit_code == 0
    model = new_model(c)
    save_checkpoint(tmp_path / "c.pt", model, torch.optim.Adam(model.parameters()), c, 0, 1.0)


def test_cli_evaluate_writes_three_rollouts_and_metrics(invoke, tmp_path):
    from stages.artefacts import read_rollouts

    two_maps_and_a_checkpoint(invoke, tmp_path)
    args = ["evaluate", "--checkpoint", tmp_path / "c.pt", "--maps", tmp_path / "m.h5", "--routers", tmp_path / "r.h5",
            "--robots", "3", "--episodes", "2", "--horizon", "40", "--out", tmp_path / "ev"]
    r = invoke(*args)
    assert r.exit_code == 0, r.output
    runs = {p: read_rollouts(tmp_path / "ev" / f"{p}.h5")[0] for p in ("gnn", "expert", "greedy")}
    ids = [e.episode_id for e in runs["expert"]]
    for p, eps in runs.items():
        assert [e.policy for e in eps] == [p, p] and [e.episode_id for e in eps] == ids
        assert all(np.array_equal(a.positions[0], b.positions[0]) for a, b in zip(eps, runs["expert"]))
    summary = json.loads((tmp_path / "ev" / "metrics.json").read_text())
    assert summary["schema"] == "gnnnav/evaluation" and summary["policies"]["expert"]["3"]["episodes"] == 2 and "greedy" in (tmp_path / "ev" / "table.txt").read_text()
    for p, rows in compare(runs).items():  # the metrics of episodes written as they came are those of the files
        assert json.dumps(summary["policies"][p]["3"], sort_keys=True) == json.dumps(rows[3], sort_keys=True)
    for p in ("gnn", "greedy"):  # gnnnav metrics judges the same rollouts the same way
        assert invoke("metrics", tmp_path / "ev" / f"{p}.h5", "--out", tmp_path / f"{p}.json").exit_code == 0
        alone = json.loads((tmp_path / f"{p}.json").read_text())["by_robots"]["3"]
        for key in ("success_rate", "reach_rate", "collision_episodes", "failures"):
            assert alone[key] == summary["policies"][p]["3"][key]
    r = invoke(*args[:2], tmp_path / "m.h5", *args[3:])
    assert r.exit_code == 2 and "not a readable checkpoint" in r.output
    for i in (0, 1):
        assert invoke(*args[:-1], tmp_path / f"sh{i}", "--shard", f"{i}/2").exit_code == 0
    r = invoke("evaluate-merge", tmp_path / "sh0", tmp_path / "sh1", "--out", tmp_path / "merged")
    assert r.exit_code == 0, r.output
    merged = json.loads((tmp_path / "merged" / "metrics.json").read_text())
    assert merged["episodes_per_count"] == 2 and merged["policies"]["expert"] == summary["policies"]["expert"]
    assert [e.episode_id for e in read_rollouts(tmp_path / "merged" / "greedy.h5")[0]] == ids
    r = invoke("evaluate-merge", tmp_path / "sh0", tmp_path / "sh0", "--out", tmp_path / "bad")
    assert r.exit_code == 2 and "more than one shard" in r.output and not (tmp_path / "bad").exists()
    r = invoke("report", "--eval", f"unseen={tmp_path / 'ev'}", "--sweep", tmp_path / "ev", "--out", tmp_path / "rep")
    assert r.exit_code == 0, r.output
    md = (tmp_path / "rep" / "report.md").read_text()
    assert "Table IV" in md and "| 3 | 700 |" in md and (tmp_path / "rep" / "sweep.png").stat().st_size > 0
    assert any(p.suffix == ".gif" for p in (tmp_path / "rep").iterdir())
    assert "GNN failures by kind" in md
    pages = list((tmp_path / "rep").glob("*.html"))  # the untrained GNN fails: its failure GIF has a viewer page, linked
    assert pages and all(f"]({p.name})" in md and p.with_suffix(".gif").exists() for p in pages)
    r = invoke("report", "--eval", str(tmp_path / "ev"), "--out", tmp_path / "rep2")
    assert r.exit_code == 2 and "LABEL=DIR" in r.output and not (tmp_path / "rep2").exists()


def test_an_evaluation_streams_each_policy_s_episodes_as_run_returns_them(invoke, tmp_path):
    """ev.stream (gnnnav evaluate's): (policy, episodes) pairs in the policies' order, each policy's episodes the
    ones ev.run returns, their compare_numbers compare's."""
    from stages.config import Config
    from stages.evaluate import evaluate as ev
    from stages.evaluate.metrics import numbers
    from stages.exec import LocalExecutor
    from stages.policies import PolicySpec

    two_maps_and_a_checkpoint(invoke, tmp_path)
    c, where = Config(), (str(tmp_path / "m.h5"), str(tmp_path / "r.h5"))
    policies = {"gnn": PolicySpec("gnn", str(tmp_path / "c.pt")), "expert": PolicySpec("expert"), "greedy": PolicySpec("greedy")}
    runs = ev.run(LocalExecutor(), c, *where, policies, [2, 3], [0, 1, 2], 4, 30)
    streamed, recs = [], {}
    for name, eps in ev.stream(LocalExecutor(), c, *where, policies, [2, 3], [0, 1, 2], 4, 30):
        eps = list(eps)
        streamed.append(name)
        recs[name] = [numbers(e) for e in eps]
        assert [e.episode_id for e in eps] == [e.episode_id for e in runs[name]] and len(eps) == 6
        assert all(np.array_equal(a.positions, b.positions) for a, b in zip(eps, runs[name]))
    assert streamed == ["gnn", "expert", "greedy"]
    assert json.dumps(ev.compare_numbers(recs), sort_keys=True) == json.dumps(compare(runs), sort_keys=True)


def test_report_tables_put_the_paper_beside_ours():
    from stages.evaluate.report import markdown, paper_value, scenario_table

    runs = hand_runs()
    res = compare(runs)
    summary = {"policies": {p: {str(n): r for n, r in s.items()} for p, s in res.items()}, "episodes_per_count": 3,
               "horizon": 600, "seed": 0}
    text = scenario_table("irregular", summary)
    assert "| SR | paper | 0.830 |" not in text  # the paper has no 2-robot column
    summary5 = {"policies": {p: {"5": s["2"]} for p, s in summary["policies"].items()}, "episodes_per_count": 3}
    text = scenario_table("irregular", summary5)
    assert f"| SR | paper | {paper_value('irregular', 'SR', 5):.3f} |" in text and "| SR | **GNN (ours)** | 0.333 ± 0.333 |" in text
    assert "| TO | **GNN (ours)** | 2.429 |" in text
    kinds = {"irregular": {5: {"collision": 1, "deadlock": 0, "two on one target": 0, "lost, far from a free target": 1,
                               "timeout near a free target": 0}}}
    md = markdown({"irregular": summary5}, "t", [], ["metrics.png", "f.gif"], kinds=kinds, pages={"f.gif": "f.html"})
    assert "Table V" in md and "![metrics.png](metrics.png)" in md and "| 5 | 1 | 0 | 0 | 1 | 0 |" in md
    assert "[f.gif: open in the viewer](f.html)" in md


def test_report_fig7_puts_cars_beside_disks_and_marks_the_paper():
    from stages.evaluate.report import PAPER_CAR_SR, fig7_plot, markdown

    res = compare(hand_runs())
    cars = {"policies": {p: {"5": s[2]} for p, s in res.items()}, "episodes_per_count": 3}
    disks = {"policies": {"gnn": {"5": dict(res["gnn"][2], success_rate=1.0, success_rate_se=0.0)}, "expert": {"5": res["expert"][2]}}}
    md = markdown({"cars": cars, "disks": disks}, "t", [], [])
    assert "## Fig. 7: car-like robots" in md and f"SR {PAPER_CAR_SR}" in md and "![fig7.png](fig7.png)" in md
    assert "| 5 | 0.333 ± 0.333 | " in md and "| 1.000 ± 0.000 |" in md  # cars' GNN SR, then the disks' beside it
    assert "Fig. 7" not in markdown({"unseen": cars}, "t", [], [])
    assert fig7_plot(cars, None)[:8] == b"\x89PNG\r\n\x1a\n"


def test_cli_sweep_runs_the_configured_scenarios(invoke, tmp_path):
    """evaluate.* supplies robots, episodes, seed and the d_l values; report reads the sweep folder."""
    two_maps_and_a_checkpoint(invoke, tmp_path)
    cfg = tmp_path / "c.yaml"
    cfg.write_text("evaluate: {robots: [2], episodes: 1, seed: 4, comm_ranges: [0, 700], sweep_robots: [3]}\n")
    base = ["evaluate", "--config", cfg, "--checkpoint", tmp_path / "c.pt", "--maps", tmp_path / "m.h5",
            "--routers", tmp_path / "r.h5", "--horizon", "30"]
    r = invoke(*base, "--out", tmp_path / "one")
    assert r.exit_code == 0, r.output
    one = json.loads((tmp_path / "one" / "metrics.json").read_text())
    assert one["robots"] == [2] and one["seed"] == 4 and one["episodes_per_count"] == 1
    r = invoke(*base, "--sweep", "--out", tmp_path / "sw")
    assert r.exit_code == 0, r.output
    listing = json.loads((tmp_path / "sw" / "sweep.json").read_text())
    assert listing["folders"] == ["dl0", "dl700"]
    runs = [json.loads((tmp_path / "sw" / f / "metrics.json").read_text()) for f in listing["folders"]]
    assert [s["comm_range"] for s in runs] == [0.0, 700.0] and all(s["robots"] == [3] for s in runs)
    assert runs[0]["policies"]["expert"] == runs[1]["policies"]["expert"]  # only the GNN hears over d_l
    r = invoke(*base, "--robots", "3", "--comm-range", "0", "--out", tmp_path / "d0")  # one d_l alone: the sweep's folder
    assert r.exit_code == 0, r.output
    alone = json.loads((tmp_path / "d0" / "metrics.json").read_text())
    assert alone["comm_range"] == 0.0 and alone["policies"] == runs[0]["policies"]
    r = invoke("report", "--eval", f"unseen={tmp_path / 'one'}", "--sweep", tmp_path / "sw", "--no-gifs", "--out", tmp_path / "rep")
    assert r.exit_code == 0, r.output
    md = (tmp_path / "rep" / "report.md").read_text()
    assert "| 3 | 0 |" in md and "| 3 | 700 |" in md
    r = invoke(*base, "--sweep", "--shard", "0/2", "--out", tmp_path / "bad")
    assert r.exit_code == 2 and "--sweep" in r.output and not (tmp_path / "bad").exists()


def test_generalization_table_gives_the_gap_to_the_expert_per_family():
    from stages.evaluate.report import generalization_table, markdown

    def row(sr, rr=1.0, fails=(0, 0, 0)):
        return {"success_rate": sr, "success_rate_se": 0.01, "reach_rate": rr, "trajectory_optimality": 1.2,
                "failures": dict(zip(("timeout", "deadlock", "collision"), fails))}

    fam = {"maze": {"policies": {"gnn": {"5": row(0.85, 0.97, (3, 1, 0)), "15": row(0.70)},
                                 "expert": {"5": row(1.0), "15": row(0.95)}}},
           "rooms": {"policies": {"gnn": {"5": row(0.95)}, "expert": {"5": row(0.99)}}}}
    text = generalization_table(fam)
    assert "| maze | 5 | 0.850 ± 0.010 | 1.000 ± 0.010 | 0.150 | missed (≤ 0.10) | 0.970 | 1.200 | 3 / 1 / 0 |" in text
    assert "| maze | 15 | 0.700 ± 0.010 | 0.950 ± 0.010 | 0.250 | missed (≤ 0.20) |" in text
    assert "| rooms | 5 | 0.950 ± 0.010 | 0.990 ± 0.010 | 0.040 | met |" in text
    md = markdown(fam, "t", [], [], generalization=True)
    assert md.index("## Generalization") < md.index("## maze") and "generalization.png" in md
