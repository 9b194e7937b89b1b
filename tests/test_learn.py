import numpy as np
import pytest

torch = pytest.importorskip("torch")

from stages import learn as L  # noqa: E402
from stages import maps as M  # noqa: E402
from stages import routers as R  # noqa: E402
from stages.artefacts import read_dataset  # noqa: E402
from stages.config import Config  # noqa: E402
from stages.expert import plan_map  # noqa: E402


@pytest.fixture(scope="module")
def small():
    c = Config()
    c.learn.pretrain_envs, c.learn.dagger_envs, c.learn.epochs, c.learn.hidden, c.learn.batch = 4, 2, 1, 8, 4
    ms = M.generate(c, "grid", 2, 3)
    gs = {m.map_id: R.build(m, c) for m in ms}
    plans = {m.map_id: plan_map(m, gs[m.map_id], c.robot.radius, c.expert.orca_buffer) for m in ms}
    return c, ms, gs, plans


def test_beta_schedule_and_round_episodes():
    assert L.betas(0.94, 3) == pytest.approx([1.0, 0.94, 0.94**2, 0.94**3])
    c = Config()
    c.learn.pretrain_envs, c.learn.dagger_envs = 5, 2
    rounds = [L.round_episodes(c, r) for r in range(4)]
    assert rounds[0] == [0, 1, 2, 3, 4] and rounds[1] == [5, 6] and rounds[3] == [9, 10]
    flat = sum(rounds, [])
    assert len(flat) == len(set(flat))  # every round samples new environments


def test_checkpoint_round_trip(tmp_path):
    c = Config()
    c.learn.hidden = 8
    model = L.new_model(c)
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    L.save_checkpoint(tmp_path / "c.pt", model, opt, c, 3, 0.5)
    ck = L.load_checkpoint(tmp_path / "c.pt")  # weights_only=True
    back = L.model_from_checkpoint(ck)
    assert ck["round"] == 3 and ck["beta"] == 0.5 and ck["config"]["learn"]["hidden"] == 8
    for a, b in zip(model.state_dict().values(), back.state_dict().values()):
        assert torch.equal(a, b)
    (tmp_path / "bad.pt").write_bytes(b"nope")
    with pytest.raises(Exception, match="not a readable checkpoint"):
        L.load_checkpoint(tmp_path / "bad.pt")


def test_dagger_aggregates_and_resumes(small, tmp_path):
    c, ms, gs, plans = small
    quiet = lambda it, n, d: it
    L.dagger(c, ms, gs, plans, tmp_path, 1, quiet, lambda s: None)
    first, _ = read_dataset(tmp_path / "dataset.h5")
    assert sorted({e["dagger_round"] for e in first}) == [0, 1] and len(first) == 4 + 2
    L.dagger(c, ms, gs, plans, tmp_path, 2, quiet, lambda s: None)  # resumes at round 2
    log = L.read_log(tmp_path / "train_log.jsonl")
    assert [r["round"] for r in log] == [0, 1, 2]
    assert [r["beta"] for r in log] == pytest.approx([1.0, 0.94, 0.94**2])
    data, _ = read_dataset(tmp_path / "dataset.h5")
    assert len(data) == 8
    old = {e["id"]: e for e in first}
    for e in data:  # appending never rewrites earlier episodes
        if e["id"] in old:
            assert np.array_equal(e["positions"], old[e["id"]]["positions"])
    R_ = L.rounds_of(c)
    assert data[0]["positions"].shape == (R_, 5, 2) and data[0]["labels"].shape == (R_, 5, 2)
    assert np.linalg.norm(data[0]["labels"], axis=-1).max() <= 1 + 1e-6
    assert (tmp_path / "loss.png").exists() and (tmp_path / "checkpoint.pt").exists()
