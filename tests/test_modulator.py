"""The learned modulator N_M (stages/sim/modulators/learned.py, stages/learn/modulator.py,
`gnnnav modulator`): shapes, decentralization, labels from ORCA, and the commands."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from stages.config import Config
from stages.sim.lidar import Lidar
from stages.sim.modulators.base import Snapshot
from stages.sim.modulators.learned import LearnedModulator, NMNet, features
from stages.sim.modulators.orca import OrcaModulator
from tests.conftest import box_ring, room
from tests.golden import h5_digest


def snapshot(x, v=None):
    B, N = x.shape[:2]
    return Snapshot(x, np.zeros_like(x) if v is None else v, np.zeros((B, N)), np.full((B, N), 10.0), np.ones((B, N), bool))


def net(beams=16):
    torch.manual_seed(0)
    return NMNet(beams, 32, 2)


def test_nm_shapes_and_speed_limit():
    m = room([box_ring(200, 100, 250, 200)])
    mod = LearnedModulator(net(), Lidar([m, m], 16, 80.0, radius=10.0), speed=3.0, radius=10.0, shield=True)
    x = np.array([[[50.0, 50.0], [100.0, 60.0], [150.0, 150.0]]] * 2)
    s = snapshot(x)
    s.active[1, 2] = False
    v = mod.modulate(s, np.full((2, 3, 2), 2.0))
    assert v.shape == (2, 3, 2)
    assert (np.linalg.norm(v, axis=-1) <= 3.0 + 1e-9).all() and (v[1, 2] == 0).all()
    f = features(np.zeros((2, 3, 2)), np.zeros((2, 3, 2)), np.zeros((2, 3)), np.ones((2, 3, 16)), np.ones((2, 3, 16)), 3.0, 80.0)
    assert f.shape == (2, 3, 4 + 2 * 16) and f.dtype == np.float32


def test_a_robot_out_of_sight_does_not_change_an_output():
    m = room([box_ring(140, 0, 160, 300)])  # a wall splits the room: nothing crosses it
    mod = lambda: LearnedModulator(net(), Lidar([m], 16, 80.0, radius=10.0), speed=3.0, radius=10.0, shield=True)
    pref = np.array([[[1.0, 0.5], [0.0, -1.0], [1.0, 1.0]]])
    x = np.array([[[100.0, 150.0], [110.0, 100.0], [200.0, 150.0]]])
    a = mod().modulate(snapshot(x), pref)
    moved = x.copy()
    moved[0, 2] = [260.0, 40.0]  # robot 2 is behind the wall either way
    b = mod().modulate(snapshot(moved), pref)
    assert np.array_equal(a[0, :2], b[0, :2])
    near = x.copy()
    near[0, 1] = [110.0, 140.0]  # robot 1 steps into robot 0's beams: its output may change, and here it does
    c = mod().modulate(snapshot(near), pref)
    assert not np.array_equal(a[0, 0], c[0, 0])


def test_the_recorder_labels_with_orca_from_the_same_snapshot():
    from stages.learn.modulator import Recorder

    m = room([box_ring(120, 120, 180, 180)])
    cfg = Config()
    orca = OrcaModulator.for_maps(cfg, [m])
    store = {k: [] for k in ("preferred", "velocity", "heading", "scan", "previous", "label")}
    rec = Recorder(orca, Lidar([m], 8, 80.0, radius=10.0), np.random.default_rng(0), 0.0, 1.0, cfg.sim.speed, store)
    x = np.array([[[60.0, 150.0], [90.0, 150.0]]])  # head-on, close
    pref = np.array([[[3.0, 0.0], [-3.0, 0.0]]])
    v = rec.modulate(snapshot(x), pref)
    assert np.array_equal(v, orca.modulate(snapshot(x), pref))
    assert np.allclose(store["label"][0], v[0].astype(np.float32)) and np.allclose(store["preferred"][0], pref[0])
    assert store["scan"][0].shape == (2, 8)


def test_a_driving_nm_moves_the_robots_while_orca_labels():
    from stages.learn.modulator import Recorder

    m = room([box_ring(120, 120, 180, 180)])
    cfg = Config()
    orca = OrcaModulator.for_maps(cfg, [m])
    lidar = Lidar([m], 8, 80.0, radius=10.0)
    still = net(8)
    with torch.no_grad():
        for p in still.parameters():
            p.zero_()  # this N_M answers 0 to everything
    store = {k: [] for k in ("preferred", "velocity", "heading", "scan", "previous", "label")}
    rec = Recorder(orca, lidar, np.random.default_rng(0), 0.0, 1.0, cfg.sim.speed, store,
                   LearnedModulator(still, lidar, cfg.sim.speed, 10.0, shield=False))
    x = np.array([[[40.0, 150.0], [90.0, 150.0]]])
    pref = np.array([[[3.0, 0.0], [-3.0, 0.0]]])
    v = rec.modulate(snapshot(x), pref)
    assert (v == 0).all()  # the robots move as the driver says
    assert np.allclose(store["label"][0], orca.modulate(snapshot(x), pref)[0]) and np.abs(store["label"][0]).max() > 1


def test_the_safety_loss_is_the_shields_rule_and_teaches_it():
    from stages.learn.modulator import Excess, train_nm, unsafe_share
    from stages.sim.modulators.learned import allowed_closing

    scan = np.random.default_rng(1).uniform(0, 80, (5, 3, 16))
    wide = allowed_closing(scan, 10.0, clearance=2.5)
    assert (wide >= 0).all() and np.allclose((allowed_closing(scan, 10.0) - wide)[wide > 0], 1.0)  # (2.5 - 0.5) / 2
    # A robot 15 from a wall ahead along beam 0 (allowed (15 - 10.5) / 2 = 2.25), labelled to go at it at 3.
    K, reach, speed = 16, 80.0, 3.0
    free = np.full(K, reach)
    free[0] = 15.0  # beam 0 and, through the neighbours' rule, beams 15 and 1 see it
    f = features(np.array([[[speed, 0.0]]]), np.zeros((1, 1, 2)), np.zeros((1, 1)), free[None, None], free[None, None], speed, reach)
    x, y = torch.from_numpy(f[0]).repeat(64, 1), torch.tensor([[1.0, 0.0]]).repeat(64, 1)
    excess = Excess(K, reach, 10.0, speed)
    assert excess(y[:1], x[:1]).item() == pytest.approx((1 - 0.75) ** 2 + 2 * (np.cos(np.pi / 8) - 0.75) ** 2)
    assert excess(-y[:1], x[:1]).item() == 0  # away from the wall: nothing
    wider = Excess(K, reach, 10.0, speed, clearance=4.5)  # nm.safety_clearance: allowed (15 - 14.5) / 2 along beam 0
    assert wider(y[:1], x[:1]).item() == pytest.approx((1 - 0.25 / 3) ** 2 + 2 * (np.cos(np.pi / 8) - 0.25 / 3) ** 2)
    closing = {}
    for safety in (0.0, 50.0):
        cfg = Config()
        cfg.nm.safety, cfg.nm.batch = safety, 16
        model = net(K)
        train_nm(cfg, x, y, model, torch.optim.Adam(model.parameters(), lr=0.01), excess, 0, 40, lambda it, n, d: it)
        with torch.no_grad():
            closing[safety] = model(x[:1])[0, 0].item() * speed
        assert unsafe_share(model, x, y, excess)[1] == 1.0  # the label itself breaks the rule
    assert closing[0.0] == pytest.approx(3.0, abs=0.1)  # L2 alone: ORCA's 3
    assert 2.25 <= closing[50.0] < 2.4  # with the loss: just within the rule


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A tiny modulator dataset and N_M from the CLI on two generated maps."""
    from typer.testing import CliRunner

    from gnnnav_cli.main import app

    d = tmp_path_factory.mktemp("nm")
    (d / "c.yaml").write_text("seed: 0\nsim:\n  batch: 4\nlidar:\n  beams: 16\nnm:\n  hidden: 16\n  layers: 1\n  epochs: 2\n"
                              "learn:\n  hidden: 8\n  pretrain_envs: 4\n  pretrain_epochs: 1\n  val_episodes: 2\n"
                              "maps:\n  sets:\n    tiny: {kind: grid, count: 2, seed: 5}\n")
    run = lambda *a: CliRunner().invoke(app, [str(x) for x in a] + ["--config", str(d / "c.yaml")])
    assert run("maps", "generate", "--set", "tiny", "--out", d / "m.h5").exit_code == 0
    assert run("routers", "build", "--maps", d / "m.h5", "--out", d / "r.h5").exit_code == 0
    r = run("modulator", "dataset", "--maps", d / "m.h5", "--routers", d / "r.h5", "--samples", "600", "--robots", "3",
            "--out", d / "md.h5")
    assert r.exit_code == 0, r.output
    r = run("modulator", "train", "--dataset", d / "md.h5", "--out", d / "nm.pt")
    assert r.exit_code == 0 and "held-out |N_M - ORCA| median" in r.output, r.output
    return d, run


def test_cli_dataset_is_seeded_and_training_resumes(trained):
    d, run = trained
    assert run("modulator", "dataset", "--maps", d / "m.h5", "--routers", d / "r.h5", "--samples", "600", "--robots", "3",
               "--out", d / "md2.h5").exit_code == 0
    assert h5_digest(d / "md.h5") == h5_digest(d / "md2.h5")
    r = run("modulator", "train", "--dataset", d / "md.h5", "--out", d / "nm.pt", "--epochs", "3")
    assert r.exit_code == 0 and "resuming" in r.output and "after epoch 1" in r.output
    r = run("modulator", "train", "--dataset", d / "md.h5", "--dataset", d / "md2.h5", "--out", d / "nm.pt")
    assert r.exit_code == 2 and "other data" in r.output


def test_cli_rollouts_with_the_learned_modulator(trained):
    from stages.artefacts import read_rollouts

    d, run = trained
    common = ["--maps", d / "m.h5", "--routers", d / "r.h5", "--robots", "3", "--episodes", "2", "--horizon", "40"]
    r = run("expert", "rollout", *common, "--modulator-checkpoint", d / "nm.pt", "--out", d / "e.h5")
    assert r.exit_code == 0, r.output
    eps, root = read_rollouts(d / "e.h5")
    assert len(eps) == 2 and "modulator_checkpoint" in root["inputs"]
    r = run("expert", "rollout", *common, "--modulator", "learned", "--out", d / "bad.h5")
    assert r.exit_code == 2 and "needs --modulator-checkpoint" in r.output and not (d / "bad.h5").exists()
    r = run("expert", "rollout", *common, "--modulator-checkpoint", d / "m.h5", "--out", d / "bad.h5")
    assert r.exit_code == 2 and "not a readable checkpoint" in r.output
    r = run("expert", "rollout", *common, "--modulator", "rvo", "--out", d / "bad.h5")
    assert r.exit_code == 2 and "expected orca or learned" in r.output


def test_cli_dataset_driven_by_an_nm_and_rollouts_without_the_shield(trained):
    import h5py

    from stages.artefacts import read_rollouts

    d, run = trained
    base = ["modulator", "dataset", "--maps", d / "m.h5", "--routers", d / "r.h5", "--samples", "600", "--robots", "3"]
    r = run(*base, "--drive", d / "nm.pt", "--out", d / "driven.h5")
    assert r.exit_code == 0 and "moved by N_M" in r.output, r.output
    with h5py.File(d / "driven.h5") as f:
        assert f.attrs["driver"] == "learned" and len(f["samples/label"]) == 600
    assert h5_digest(d / "driven.h5") != h5_digest(d / "md.h5")  # other states: the robots moved otherwise
    r = run(*base, "--drive", d / "m.h5", "--out", d / "bad.h5")
    assert r.exit_code == 2 and "not a readable checkpoint" in r.output and not (d / "bad.h5").exists()
    common = ["--maps", d / "m.h5", "--routers", d / "r.h5", "--robots", "3", "--episodes", "2", "--horizon", "40",
              "--modulator-checkpoint", d / "nm.pt"]
    hashes = []
    for flag in ("--shield", "--no-shield"):
        r = run("expert", "rollout", *common, flag, "--out", d / f"e{flag}.h5")
        assert r.exit_code == 0, r.output
        hashes.append(read_rollouts(d / f"e{flag}.h5")[1]["config_sha256"])
    assert hashes[0] != hashes[1]  # a run without the shield never passes for one with it
    train = ["modulator", "train", "--dataset", d / "md.h5", "--dataset", d / "driven.h5", "--epochs", "1"]
    r = run(*train, "--safety", "5", "--out", d / "safe.pt")
    assert r.exit_code == 0 and "closing faster than the shield allows" in r.output, r.output
    assert torch.load(d / "safe.pt", weights_only=False)["meta"]["safety"] == 5.0
    r = run(*train, "--safety", "50", "--out", d / "safe.pt")
    assert r.exit_code == 2 and "another nm.safety" in r.output
    r = run(*train, "--safety", "-1", "--out", d / "neg.pt")
    assert r.exit_code == 2 and "--safety: expected a number >= 0" in r.output and not (d / "neg.pt").exists()


def test_the_shield_keeps_a_robot_off_a_wall_and_off_a_robot():
    m = room([])
    mod = LearnedModulator(net(), Lidar([m], 64, 80.0, radius=10.0), speed=3.0, radius=10.0, shield=True)
    x = np.array([[[12.0, 150.0], [150.0, 150.0], [172.0, 150.0]]])  # 2 from the wall; two robots 2 apart
    s = snapshot(x)
    for _ in range(30):  # full speed toward what is near, every step
        v = mod.shielded(np.array([[[-3.0, 0.0], [3.0, 0.0], [-3.0, 0.0]]]), mod.lidar.scan(s.position, s.heading), s.heading)
        s.position = s.position + v
    assert s.position[0, 0, 0] >= 10.0  # never into the wall
    assert s.position[0, 2, 0] - s.position[0, 1, 0] >= 20.0  # never into each other


def test_cli_dagger_rolls_out_with_the_learned_modulator_and_keeps_it_on_resume(trained):
    d, run = trained
    base = ["dagger", "--maps", d / "m.h5", "--routers", d / "r.h5", "--out", d / "run"]
    r = run(*base, "--rounds", "0", "--modulator-checkpoint", d / "nm.pt")
    assert r.exit_code == 0, r.output
    r = run(*base, "--rounds", "1")
    assert r.exit_code == 2 and "rolled out with modulator learned" in r.output
