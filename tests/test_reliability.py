"""Failure model (README): outputs never replace inputs, resumable stages survive kill -9 (tests/test_learn.py)."""

import h5py
import pytest

from stages.artefacts import write_maps
from stages.config import Config
from stages.scenes import maps as M


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    from typer.testing import CliRunner

    from gnnnav_cli.main import app

    d = tmp_path_factory.mktemp("rel")
    write_maps(d / "m.h5", M.generate(Config(), "grid", 1, 2), "x")
    run = lambda *a: CliRunner().invoke(app, [str(x) for x in a])
    assert run("routers", "build", "--maps", d / "m.h5", "--out", d / "r.h5").exit_code == 0
    common = ["--maps", d / "m.h5", "--routers", d / "r.h5", "--robots", "2", "--episodes", "1", "--horizon", "30"]
    assert run("expert", "rollout", *common, "--out", d / "e.h5").exit_code == 0
    return d, common


@pytest.mark.parametrize("case", ["routers", "rollout", "merge", "dataset", "maps-merge"])
def test_out_equal_to_an_input_is_refused_and_the_input_kept(files, invoke, case):
    d, common = files
    target = {"routers": d / "m.h5", "rollout": d / "r.h5", "merge": d / "e.h5", "dataset": d / "e.h5", "maps-merge": d / "m.h5"}[case]
    args = {"routers": ["routers", "build", "--maps", d / "m.h5"],
            "rollout": ["expert", "rollout", *common],
            "merge": ["rollouts", "merge", d / "e.h5", d / "e.h5"],
            "dataset": ["dataset", "build", "--rollouts", d / "e.h5", *common[:4]],
            "maps-merge": ["maps", "merge", d / "m.h5"]}[case]
    before = target.read_bytes()
    r = invoke(*args, "--out", d / "." / target.name)  # the same file under another spelling
    assert r.exit_code == 2 and "is also an input of this command" in r.output, r.output
    assert target.read_bytes() == before


def test_a_second_writer_of_the_same_output_is_refused(files, invoke):
    from stages.artefacts.io import OutputLock

    d, common = files
    held = OutputLock(d / "busy.h5")  # another process writing busy.h5 (flock conflicts per open file, as across processes)
    r = invoke("expert", "rollout", *common, "--out", d / "busy.h5")
    assert r.exit_code == 2 and "another gnnnav process (pid" in r.output and "is writing it" in r.output
    assert not (d / "busy.h5").exists()
    held.release()
    assert not (d / ".busy.h5.lock").exists()
    (d / ".busy.h5.lock").write_text("12345")  # left by a writer killed with -9: the file stays, its flock does not
    assert invoke("expert", "rollout", *common, "--out", d / "busy.h5").exit_code == 0
    assert not (d / ".busy.h5.lock").exists()
    run = OutputLock(d / "ev")  # folder outputs too
    r = invoke("evaluate", "--checkpoint", d / "none.pt", *common, "--out", d / "ev")
    assert r.exit_code == 2 and "is writing it" in r.output
    run.release()


def test_temps_of_dead_writers_are_removed_live_ones_kept(files, invoke):
    import os
    import subprocess
    import sys

    d, common = files
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True).stdout.strip()
    stale, live = d / f".r2.h5.{dead}.k3j.tmp", d / f".r2.h5.{os.getppid()}.q9z.tmp"
    stale.write_bytes(b"half")
    live.write_bytes(b"busy")
    assert invoke("routers", "build", "--maps", d / "m.h5", "--out", d / "r2.h5").exit_code == 0
    assert not stale.exists() and live.exists()
    assert not [p for p in d.glob(".r2.h5.*.tmp") if p != live]


def test_an_evaluation_folder_is_replaced_whole_and_a_mixed_one_refused(invoke, tmp_path, monkeypatch):
    import json
    import shutil

    from tests.test_evaluate import two_maps_and_a_checkpoint

    two_maps_and_a_checkpoint(invoke, tmp_path)
    base = ["evaluate", "--checkpoint", tmp_path / "c.pt", "--maps", tmp_path / "m.h5", "--routers", tmp_path / "r.h5",
            "--robots", "2", "--episodes", "2", "--horizon", "30"]
    assert invoke(*base, "--seed", "0", "--out", tmp_path / "ev").exit_code == 0
    assert invoke(*base, "--seed", "1", "--out", tmp_path / "ev1").exit_code == 0
    before = {p.name: p.read_bytes() for p in (tmp_path / "ev").iterdir()}

    import stages.evaluate.evaluate as ev

    def broken(*a, **k):
        raise KeyboardInterrupt  # the user stops it half-way
    monkeypatch.setattr(ev, "compare", broken)
    invoke(*base, "--seed", "2", "--out", tmp_path / "ev")
    monkeypatch.undo()
    assert {p.name: p.read_bytes() for p in (tmp_path / "ev").iterdir()} == before  # the old run, untouched
    assert not list(tmp_path.glob(".ev.*"))  # no temp folder, no lock file left
    shutil.copyfile(tmp_path / "ev1" / "gnn.h5", tmp_path / "ev" / "gnn.h5")  # a folder mixing two runs
    r = invoke("report", "--eval", f"unseen={tmp_path / 'ev'}", "--no-gifs", "--out", tmp_path / "rep")
    assert r.exit_code == 2 and "gnn.h5: belongs to another evaluation" in r.output
    r = invoke("evaluate-merge", tmp_path / "ev", tmp_path / "ev1", "--out", tmp_path / "mg")
    assert r.exit_code == 2 and "belongs to another evaluation" in r.output and not (tmp_path / "mg").exists()
    s = json.loads((tmp_path / "ev1" / "metrics.json").read_text())
    s["paths"]["maps"] = str(tmp_path / "r.h5")  # a summary naming another file as its maps: not opened
    (tmp_path / "ev1" / "metrics.json").write_text(json.dumps(s))
    r = invoke("report", "--eval", f"unseen={tmp_path / 'ev1'}", "--out", tmp_path / "rep1")
    assert r.exit_code == 0, r.output
    assert "is not the maps file that evaluation used" in (tmp_path / "rep1" / "report.md").read_text()
    assert not list((tmp_path / "rep1").glob("*.gif"))


def test_rollouts_merge_refuses_shards_of_different_runs(files, invoke):
    d, common = files
    shard = lambda seed, i, out: invoke("expert", "rollout", *common[:4], "--robots", "2", "--episodes", "2", "--horizon", "30",
                                        "--seed", seed, "--shard", f"{i}/2", "--out", d / out)
    assert shard(0, 0, "s0.h5").exit_code == 0 and shard(5, 1, "s1.h5").exit_code == 0
    r = invoke("rollouts", "merge", d / "s0.h5", d / "s1.h5", "--out", d / "s.h5")
    assert r.exit_code == 2 and "another run than" in r.output and "seed" in r.output and not (d / "s.h5").exists()
    assert shard(0, 1, "s1.h5").exit_code == 0
    with h5py.File(d / "s1.h5", "r+") as f:  # that shard ran where numpy used other SIMD kernels
        simd, f.attrs["numpy_simd"] = f.attrs["numpy_simd"], "X86_V3 X86_V4 AVX512_ICL-elsewhere"
    r = invoke("rollouts", "merge", d / "s0.h5", d / "s1.h5", "--out", d / "s.h5")
    assert r.exit_code == 2 and "numpy_simd" in r.output and not (d / "s.h5").exists()
    with h5py.File(d / "s1.h5", "r+") as f:
        f.attrs["numpy_simd"] = simd
    assert invoke("rollouts", "merge", d / "s0.h5", d / "s1.h5", "--out", d / "s.h5").exit_code == 0
    with h5py.File(d / "s.h5", "r") as f:
        assert f.attrs["numpy_simd"] == simd


def test_bad_paths_and_seeds_and_the_unexpected_get_one_line(invoke, tmp_path, monkeypatch):
    r = invoke("maps", "generate", "--config", tmp_path, "--out", tmp_path / "m.h5")
    assert r.exit_code == 2 and "expected a YAML config file, got a folder" in r.output
    (tmp_path / "bin.yaml").write_bytes(bytes(range(256)))
    r = invoke("maps", "generate", "--config", tmp_path / "bin.yaml", "--out", tmp_path / "m.h5")
    assert r.exit_code == 2 and "not a readable YAML text file" in r.output
    for seed in ("-1", str(2**63)):
        r = invoke("maps", "generate", "--count", "1", "--seed", seed, "--out", tmp_path / "m.h5")
        assert r.exit_code == 2 and "--seed: expected an integer in [0, 2^63)" in r.output
    import stages.scenes.maps as maps_stage

    def boom(*a, **k):
        raise ValueError("a case no reader checks\nsecond line")
    monkeypatch.setattr(maps_stage, "generate", boom)
    r = invoke("maps", "generate", "--count", "1", "--out", tmp_path / "m.h5")
    assert r.exit_code == 2 and r.output.strip().splitlines() == [
        "error: unexpected ValueError: a case no reader checks (re-run with GNNNAV_DEBUG=1 for the traceback)"]
    monkeypatch.setenv("GNNNAV_DEBUG", "1")
    r = invoke("maps", "generate", "--count", "1", "--out", tmp_path / "m.h5")
    assert isinstance(r.exception, ValueError)
    assert not (tmp_path / "m.h5").exists()


def test_sizes_are_checked_before_anything_is_allocated(files, invoke, tmp_path, monkeypatch):
    import h5py

    d, common = files
    r = invoke("expert", "rollout", *common[:4], "--horizon", "1000000000", "--out", tmp_path / "x.h5")
    assert r.exit_code == 2 and "above sim.max_steps = 100000" in r.output
    for text, fragment in [("maps: {width: 1000000000.0}", "maps.width: expected at most maps.max_side = 20000"),
                           ("scenario: {horizon_eval: 200000}", "scenario.horizon_eval: expected at most sim.max_steps"),
                           ("maps: {sets: {big: {kind: grid, size: 1.0e+9}}}", "maps.sets.big.size: expected at most maps.max_side")]:
        (tmp_path / "c.yaml").write_text(text + "\n")
        r = invoke("maps", "generate", "--config", tmp_path / "c.yaml", "--out", tmp_path / "m.h5")
        assert r.exit_code == 2 and fragment in r.output, r.output
    big = tmp_path / "big.h5"
    with h5py.File(d / "e.h5") as src, h5py.File(big, "w") as f:  # an episode declaring a 4e9-row array
        for k, v in src.attrs.items():
            f.attrs[k] = v
        src.copy("episodes", f)
        g = next(iter(f["episodes"].values()))
        del g["controls"]
        g.create_dataset("controls", shape=(4_000_000_000, 2, 2), dtype="f8")  # sparse: nothing written
    r = invoke("metrics", big)
    assert r.exit_code == 2 and "/controls: declares shape (4000000000, 2, 2)" in r.output and "GNNNAV_MAX_ARRAY_GB" in r.output
    with h5py.File(d / "e.h5") as src, h5py.File(tmp_path / "odd.h5", "w") as f:  # arrays that disagree in shape
        for k, v in src.attrs.items():
            f.attrs[k] = v
        src.copy("episodes", f)
        g = next(iter(f["episodes"].values()))
        m = g["modulated"][()]
        del g["modulated"]
        g.create_dataset("modulated", data=m[:, :1])
    r = invoke("metrics", tmp_path / "odd.h5")
    assert r.exit_code == 2 and "/modulated: shape" in r.output and "expected" in r.output


def test_a_checkpoint_with_nan_weights_is_refused(tmp_path):
    import torch

    from stages.artefacts.checkpoint import load_checkpoint, save_checkpoint
    from stages.errors import GnnnavError
    from stages.learn.train import new_model

    c = Config()
    c.learn.hidden = 8
    model = new_model(c)
    with torch.no_grad():
        next(model.parameters()).fill_(float("nan"))
    save_checkpoint(tmp_path / "nan.pt", model, torch.optim.Adam(model.parameters()), c, 0, 1.0)
    with pytest.raises(GnnnavError, match="holds NaN or inf"):
        load_checkpoint(tmp_path / "nan.pt")


def test_warnings_before_an_error_are_dropped_and_sweep_folders_stay_inside(invoke, tmp_path, monkeypatch):
    import json
    import warnings

    import stages.scenes.maps as maps_stage
    from stages.errors import GnnnavError

    def warns_then_fails(*a, **k):
        warnings.warn("invalid value encountered in subtract", RuntimeWarning)
        raise GnnnavError("m.yaml: obstacle 3: vertex 2 is not finite")
    monkeypatch.setattr(maps_stage, "generate", warns_then_fails)
    r = invoke("maps", "generate", "--count", "1", "--out", tmp_path / "m.h5")
    assert r.exit_code == 2 and r.output.strip().splitlines() == ["error: m.yaml: obstacle 3: vertex 2 is not finite"]
    (tmp_path / "sw").mkdir()
    (tmp_path / "sw" / "sweep.json").write_text(json.dumps({"schema": "gnnnav/sweep", "schema_version": 1, "comm_ranges": [1],
                                                             "folders": ["../../etc"]}))
    from stages.artefacts.summaries import sweep_folders

    with pytest.raises(GnnnavError, match=r"folder '../../etc' is not a sub-folder of"):
        sweep_folders([tmp_path / "sw"])


@pytest.mark.parametrize("damage", ["weights", "config"])
def test_a_checkpoint_of_another_network_or_a_damaged_config_is_refused(tmp_path, damage):
    import torch

    from stages.artefacts.checkpoint import save_checkpoint
    from stages.errors import GnnnavError
    from stages.learn.train import new_model
    from stages.policies import PolicySpec, build_policy

    c = Config()
    c.learn.hidden = 8
    model = new_model(c)
    save_checkpoint(tmp_path / "c.pt", model, torch.optim.Adam(model.parameters()), c, 0, 1.0)
    ck = torch.load(tmp_path / "c.pt", weights_only=True)
    if damage == "weights":
        ck["config"]["learn"]["hidden"] = 16  # another architecture than the weights
    else:
        del ck["config"]["learn"]["aggregate"], ck["config"]["scenario"]
    torch.save(ck, tmp_path / "bad.pt")
    with pytest.raises(GnnnavError, match=r"bad.pt: its weights and config do not describe one network"):
        build_policy(PolicySpec("gnn", str(tmp_path / "bad.pt")))


def test_out_under_a_file_gets_one_line(files, invoke, tmp_path):
    d, common = files
    (tmp_path / "plain").write_text("x")
    r = invoke("expert", "rollout", *common, "--out", tmp_path / "plain" / "e.h5")
    assert r.exit_code == 2 and "plain is a file, not a folder" in r.output
    r = invoke("evaluate", "--checkpoint", d / "none.pt", *common, "--out", tmp_path / "plain" / "sub" / "ev")
    assert r.exit_code == 2 and "is a file, not a folder" in r.output


def test_out_in_a_read_only_folder_gets_one_line(files, invoke, tmp_path):
    import os

    d, common = files
    (tmp_path / "ro").mkdir()
    os.chmod(tmp_path / "ro", 0o555)
    try:
        if os.access(tmp_path / "ro", os.W_OK):  # root writes anywhere: nothing to refuse
            pytest.skip("running as a user who may write in read-only folders")
        r = invoke("expert", "rollout", *common, "--out", tmp_path / "ro" / "e.h5")
        assert r.exit_code == 2 and "permission denied" in r.output
    finally:
        os.chmod(tmp_path / "ro", 0o755)


def test_inputs_of_another_run_and_inconsistent_dataset_episodes_get_one_line(files, invoke, tmp_path):
    import h5py

    d, _ = files
    other = tmp_path / "other.h5"  # the same map ids, other obstacles
    write_maps(other, M.generate(Config(), "grid", 1, 3), "x")
    assert invoke("routers", "build", "--maps", other, "--out", tmp_path / "ro.h5").exit_code == 0
    for args in (["metrics", d / "e.h5", "--maps", other],
                 ["metrics", d / "e.h5", "--maps", d / "m.h5", "--routers", tmp_path / "ro.h5"],
                 ["dataset", "build", "--rollouts", d / "e.h5", "--maps", other, "--routers", tmp_path / "ro.h5", "--out", tmp_path / "x.h5"],
                 ["render", "--rollouts", d / "e.h5", "--maps", other, "--out", tmp_path / "x.png"]):
        r = invoke(*args)
        assert r.exit_code == 2 and "not the " in r.output and "file " + str(d / "e.h5") + " was made from" in r.output, r.output
        assert len(r.output.strip().splitlines()) == 1 and not (tmp_path / "x.h5").exists() and not (tmp_path / "x.png").exists()
    ds = tmp_path / "ds.h5"
    r = invoke("dataset", "build", "--rollouts", d / "e.h5", "--maps", d / "m.h5", "--routers", d / "r.h5", "--out", ds)
    assert r.exit_code == 0, r.output
    for damage, fragment in [("labels", "/labels: shape"), ("robot_router", "/robot_router: shape"),
                             ("router_edges", "/router_edges: names a router outside"), ("live_rounds", "live_rounds 999 outside")]:
        bad = tmp_path / f"ds-{damage}.h5"
        with h5py.File(ds) as src, h5py.File(bad, "w") as f:
            for k, v in src.attrs.items():
                f.attrs[k] = v
            src.copy("episodes", f)
            g = next(iter(f["episodes"].values()))
            if damage == "live_rounds":
                g.attrs["live_rounds"] = 999
            else:
                a = g[damage][()]
                del g[damage]
                g.create_dataset(damage, data=a + 1000 if damage == "router_edges" else a[:, :, :1])
        r = invoke("train", "--dataset", bad, "--epochs", "1", "--out", tmp_path / "c.pt")
        assert r.exit_code == 2 and fragment in r.output and "gnnnav dataset build" in r.output, r.output
        assert not (tmp_path / "c.pt").exists()
