"""Failure model (README): outputs never replace inputs, resumable stages survive kill -9 (tests/test_learn.py)."""

import h5py
import numpy as np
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
    monkeypatch.setattr(ev, "compare_numbers", broken)  # after the three rollouts files are written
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


# --- Second round (issue 30): inputs that must belong together, outputs that never eat inputs, NaN, sizes ---

@pytest.fixture(scope="module")
def other(files, tmp_path_factory):
    """Routers of another map with the same id (other obstacles), and a shipped-size small GNN checkpoint."""
    import torch

    from typer.testing import CliRunner

    from gnnnav_cli.main import app
    from stages.artefacts.checkpoint import save_checkpoint
    from stages.learn.train import new_model

    d = tmp_path_factory.mktemp("other")
    write_maps(d / "m.h5", M.generate(Config(), "grid", 1, 3), "x")
    assert CliRunner().invoke(app, ["routers", "build", "--maps", str(d / "m.h5"), "--out", str(d / "r.h5")]).exit_code == 0
    c = Config()
    c.learn.hidden = 8
    model = new_model(c)
    save_checkpoint(d / "c.pt", model, torch.optim.Adam(model.parameters()), c, 0, 1.0)
    return d


def _one_line(r, fragment):
    lines = r.output.strip().splitlines()
    assert r.exit_code == 2 and len(lines) == 1 and fragment in lines[0], r.output


READERS = {  # every command that reads maps and routers together: (arguments before --out, the output)
    "expert rollout": (["expert", "rollout"], "x.h5"),
    "rollout gnn": (["rollout", "--policy", "gnn", "--checkpoint", "{c}"], "x.h5"),
    "evaluate": (["evaluate", "--checkpoint", "{c}"], "ev"),
    "dagger": (["dagger", "--rounds", "0"], "run"),
    "modulator dataset": (["modulator", "dataset", "--samples", "10"], "x.h5"),
    "render": (["render"], "x.png"),
    "routers check": (["routers", "check"], "x.json"),
}


@pytest.mark.parametrize("command", list(READERS))
def test_routers_of_other_maps_and_of_another_footprint_are_refused_by_every_reader(files, other, invoke, tmp_path, command):
    d, common = files
    head, out = READERS[command]
    head = [a.format(c=other / "c.pt") for a in head]
    runs = ["--robots", "2", "--episodes", "1", "--horizon", "30"] if "rollout" in command or command == "evaluate" else []
    if command == "modulator dataset":
        runs = ["--robots", "2"]
    r = invoke(*head, "--maps", d / "m.h5", "--routers", other / "r.h5", *runs, "--out", tmp_path / out)
    _one_line(r, f"{d / 'm.h5'}: not the maps file {other / 'r.h5'} was made from")
    assert not (tmp_path / out).exists()
    if command == "routers check":
        return  # checks the footprint itself, per map (built with clearance ..., config says ...)
    (tmp_path / "wide.yaml").write_text("robot: {radius: 15.0}\n")  # r.h5 was built for radius 10 + margin 2
    r = invoke(*head, "--maps", d / "m.h5", "--routers", d / "r.h5", *runs, "--config", tmp_path / "wide.yaml", "--out", tmp_path / out)
    _one_line(r, "built for clearance 12 (robot radius + margin), this config's robot needs 17")
    assert not (tmp_path / out).exists()


def test_view_and_metrics_refuse_routers_of_other_maps(files, other, invoke, tmp_path):
    d, _ = files
    r = invoke("view", d / "e.h5", "--maps", d / "m.h5", "--routers", other / "r.h5", "--out", tmp_path / "v.html")
    _one_line(r, "not the routers file")
    assert not (tmp_path / "v.html").exists()


@pytest.mark.parametrize("case", ["maps", "routers"])
def test_routers_check_never_writes_its_report_over_an_input(files, invoke, tmp_path, case):
    import shutil

    d, _ = files
    for name in ("m.h5", "r.h5"):
        shutil.copyfile(d / name, tmp_path / name)
    target = tmp_path / ("m.h5" if case == "maps" else "r.h5")
    before = target.read_bytes()
    r = invoke("routers", "check", "--maps", tmp_path / "m.h5", "--routers", tmp_path / "r.h5", "--samples", "50", "--out", target)
    assert r.exit_code == 2 and target.read_bytes() == before
    json_twin = tmp_path / "m.json"  # the same file under the report's suffix: a hard link to an input
    import os
    os.link(target, json_twin)
    r = invoke("routers", "check", "--maps", tmp_path / "m.h5", "--routers", tmp_path / "r.h5", "--samples", "50", "--out", json_twin)
    _one_line(r, "is also an input of this command")
    assert target.read_bytes() == before


def test_train_never_writes_over_its_starting_checkpoint(other, invoke, tmp_path):
    import shutil

    shutil.copyfile(other / "c.pt", tmp_path / "c.pt")
    before = (tmp_path / "c.pt").read_bytes()
    r = invoke("train", "--dataset", tmp_path / "none.h5", "--checkpoint", tmp_path / "c.pt", "--out", tmp_path / "." / "c.pt")
    _one_line(r, "is also an input of this command")
    assert (tmp_path / "c.pt").read_bytes() == before


@pytest.mark.parametrize("held", ["checkpoint", "maps", "routers", "run folder", "notes"])
def test_evaluate_out_never_deletes_what_it_holds(files, other, invoke, tmp_path, held):
    import shutil

    d, common = files
    ev = tmp_path / "ev"
    ev.mkdir()
    paths = {"checkpoint": other / "c.pt", "maps": d / "m.h5", "routers": d / "r.h5"}
    if held in paths:
        paths[held] = shutil.copyfile(paths[held], ev / paths[held].name)
        fragment = f"holds {paths[held]}, an input of this command"
    elif held == "run folder":  # a copy of a dagger run folder
        for name in ("checkpoint.pt", "dataset.h5", "train_log.jsonl"):
            (ev / name).write_text(name)
        fragment = "holds checkpoint.pt and 2 more, which this command did not write"
    else:
        (ev / "metrics.json").write_text("{}")
        (ev / "notes.txt").write_text("mine")
        fragment = "holds notes.txt, which this command did not write"
    before = {p.name: p.read_bytes() for p in ev.iterdir()}
    r = invoke("evaluate", "--checkpoint", paths["checkpoint"], "--maps", paths["maps"], "--routers", paths["routers"],
               "--robots", "2", "--episodes", "1", "--horizon", "30", "--out", ev)
    _one_line(r, fragment)
    assert {p.name: p.read_bytes() for p in ev.iterdir()} == before


def test_an_evaluation_folder_is_replaced_by_a_new_evaluation(files, other, invoke, tmp_path):
    d, common = files
    args = ["evaluate", "--checkpoint", other / "c.pt", *common, "--out", tmp_path / "ev"]
    assert invoke(*args).exit_code == 0
    r = invoke(*args[:-4], "--episodes", "2", "--horizon", "30", "--out", tmp_path / "ev")
    assert r.exit_code == 0, r.output


def _modulator_dataset(path, scans):
    from stages.artefacts.modulator_dataset import write_modulator_dataset

    n, beams = scans.shape
    zeros2 = np.zeros((n, 2), np.float32)
    write_modulator_dataset(path, {"preferred": zeros2, "velocity": zeros2, "heading": np.zeros(n, np.float32), "scan": scans,
                                   "previous": scans, "label": zeros2}, "x", {},
                            {"beams": beams, "range": 80.0, "speed": 3.0, "radius": 10.0})


def test_nan_never_flows_through_a_modulator_dataset_training_or_checkpoint(files, invoke, tmp_path):
    import torch

    from stages.errors import GnnnavError
    from stages.learn.modulator import Excess, train_nm
    from stages.sim.modulators.learned import NMNet, save_nm

    scans = np.full((40, 8), 50.0, np.float32)
    scans[7, 3] = np.nan
    _modulator_dataset(tmp_path / "nan.h5", scans)
    r = invoke("modulator", "train", "--dataset", tmp_path / "nan.h5", "--epochs", "1", "--out", tmp_path / "nm.pt")
    _one_line(r, "/samples/scan: sample 7 holds NaN or inf")
    assert not (tmp_path / "nm.pt").exists()
    net = NMNet(8, 16, 1)
    with torch.no_grad():
        next(net.parameters()).fill_(float("nan"))  # training diverged: every loss from here on is NaN
    opt = torch.optim.Adam(net.parameters())
    saved = []
    with pytest.raises(GnnnavError, match="N_M epoch 1: the loss is nan"):
        train_nm(Config(), torch.zeros(20, 4 + 2 * 8), torch.zeros(20, 2), net, opt, Excess(8, 80.0, 10.0, 3.0), 0, 2, lambda it, n, d: it,
                 lambda e, loss: saved.append(e))
    assert saved == []  # no checkpoint of NaN weights
    save_nm(tmp_path / "nan-nm.pt", net, opt, {"beams": 8, "hidden": 16, "layers": 1, "range": 80.0, "speed": 3.0, "radius": 10.0})
    d, common = files
    r = invoke("expert", "rollout", *common, "--modulator-checkpoint", tmp_path / "nan-nm.pt", "--out", tmp_path / "e.h5")
    _one_line(r, "holds NaN or inf (training diverged: lower nm.lr)")
    assert not (tmp_path / "e.h5").exists()


def test_a_gnn_training_epoch_with_a_nan_loss_stops_the_run(monkeypatch):
    import torch

    import stages.learn.train as tr
    from stages.errors import GnnnavError

    c = Config()
    c.learn.hidden = 8
    model = tr.new_model(c)
    monkeypatch.setattr(tr, "Batch", lambda eps: None)
    monkeypatch.setattr(tr, "batch_loss", lambda *a: (model.position_scale * 0 + next(model.parameters()).sum()) * float("nan"))
    with pytest.raises(GnnnavError, match="training epoch 1: the loss is nan"):
        tr.train_epochs(model, torch.optim.Adam(model.parameters()), [{}], c, 2, np.random.default_rng(0))


def test_scenes_too_large_or_too_crowded_are_refused_up_front(invoke, tmp_path):
    (tmp_path / "huge.yaml").write_text("width: 1.0e+9\nheight: 1.0e+9\nobstacles:\n  - [[10, 10], [50, 10], [50, 50]]\n")
    r = invoke("maps", "import", tmp_path / "huge.yaml", "--out", tmp_path / "m.h5")
    _one_line(r, "map 000000 is 1e+09 x 1e+09, above maps.max_side = 20000")
    assert not (tmp_path / "m.h5").exists()
    (tmp_path / "crowd.yaml").write_text("maps: {max_robots: 1000, sets: {s: {kind: grid, count: 1}}}\n")
    r = invoke("maps", "generate", "--config", tmp_path / "crowd.yaml", "--set", "s", "--out", tmp_path / "m.h5")
    _one_line(r, "maps.max_robots = 1000: 2000 robots and targets 22 apart cannot fit in a 700 x 700 scene (at most 1289")
    assert not (tmp_path / "m.h5").exists()


def test_damaged_files_get_a_specific_line_not_an_unexpected_one(files, other, invoke, tmp_path):
    import torch

    d, _ = files
    with h5py.File(d / "e.h5") as src, h5py.File(tmp_path / "nosuccess.h5", "w") as f:
        for k, v in src.attrs.items():
            f.attrs[k] = v
        src.copy("episodes", f)
        del next(iter(f["episodes"].values())).attrs["success"]
    r = invoke("inspect", tmp_path / "nosuccess.h5")
    _one_line(r, "missing attribute 'success'")
    ck = torch.load(other / "c.pt", weights_only=True)
    ck["config"] = "robot: disk"
    torch.save(ck, tmp_path / "strcfg.pt")
    (tmp_path / "folder.pt").mkdir()
    head = (other / "c.pt").read_bytes()
    (tmp_path / "torn.pt").write_bytes(head[:len(head) // 2])
    import zipfile
    import io
    buf = io.BytesIO()  # a complete archive whose pickle stops half-way
    with zipfile.ZipFile(io.BytesIO(head)) as z, zipfile.ZipFile(buf, "w") as w:
        for n in z.namelist():
            w.writestr(n, z.read(n)[:len(z.read(n)) // 2] if n.endswith("data.pkl") else z.read(n))
    (tmp_path / "halfpickle.pt").write_bytes(buf.getvalue())
    torch.save({"net": torch.nn.Linear(2, 2)}, tmp_path / "object.pt")
    for name, fragment in [("strcfg.pt", "its 'config' is a str, expected the config sections"),
                           ("folder.pt", "is a folder, expected a checkpoint file"),
                           ("torn.pt", "truncated or corrupt"), ("halfpickle.pt", "truncated or corrupt"),
                           ("object.pt", "holds objects other than weights and plain data")]:
        for args in (["inspect", tmp_path / name], ["rollout", "--policy", "gnn", "--checkpoint", tmp_path / name, "--maps", d / "m.h5",
                                                    "--routers", d / "r.h5", "--robots", "2", "--episodes", "1", "--out", tmp_path / "x.h5"]):
            r = invoke(*args)
            _one_line(r, fragment)
            assert "weights_only=False" not in r.output and "unexpected" not in r.output
    _modulator_dataset(tmp_path / "one.h5", np.full((1, 8), 50.0, np.float32))
    r = invoke("modulator", "train", "--dataset", tmp_path / "one.h5", "--epochs", "1", "--out", tmp_path / "nm.pt")
    _one_line(r, "N_M training needs at least 10 samples")
    assert not (tmp_path / "nm.pt").exists() and not (tmp_path / "x.h5").exists()


@pytest.mark.parametrize("kind", ["torn", "half-pickle"])
def test_a_checkpoint_cut_anywhere_is_one_specific_line(other, tmp_path, kind):
    """Where a damaged file fails inside the unpickler depends on its bytes (IndexError, EOFError, ...);
    every cut gives the same one line."""
    import io
    import zipfile

    from stages.artefacts.checkpoint import load_checkpoint
    from stages.errors import GnnnavError

    head = (other / "c.pt").read_bytes()
    for frac in range(1, 20):
        if kind == "torn":
            data = head[:len(head) * frac // 20]
        else:
            buf = io.BytesIO()
            with zipfile.ZipFile(io.BytesIO(head)) as z, zipfile.ZipFile(buf, "w") as w:
                for n in z.namelist():
                    d = z.read(n)
                    w.writestr(n, d[:len(d) * frac // 20] if n.endswith("data.pkl") else d)
            data = buf.getvalue()
        (tmp_path / "cut.pt").write_bytes(data)
        with pytest.raises(GnnnavError, match="not a readable checkpoint|lacks"):
            load_checkpoint(tmp_path / "cut.pt")
