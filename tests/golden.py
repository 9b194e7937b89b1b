"""Golden artefacts: the pipeline's outputs on small fixed inputs, reduced to content digests.

The architecture redesign (issue 9) must not change behaviour. ``build`` runs the
commands of the pipeline on a tiny config through the CLI, ``digests`` reduces
every artefact to sha256 digests of its content (datasets: dtype, shape and bytes;
attributes: their values), leaving out the provenance stamp (``config_sha256``,
``inputs``, ``gnnnav_version``, ``numpy_simd``), which legitimately changes when config sections
move. ``tests/fixtures/golden.json`` holds the digests recorded on the code before
the redesign; ``tests/test_golden.py`` compares.

Record anew (only when a behaviour change is intended and explained in the commit):
``python -m tests.golden --write``.

The GNN's artefacts (its rollouts, DAgger's learner rounds and checkpoint, the evaluation) depend on
torch's float rounding, which differs between CPUs (measured: an AMD EPYC machine differs from the
one the digests were recorded on in 10 of them, at the same torch 2.13.0; the expert's, the maps'
and the routers' do not). ``tests/fixtures/golden-cpus.json`` holds those parts as recorded on
other CPUs; a run matches when its digests equal golden.json's except for parts that all equal one
such recording. ``python -m tests.golden --write-cpu`` adds this machine's (only where golden.json
itself still matches the rest).
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
GOLDEN = ROOT / "tests" / "fixtures" / "golden.json"
GOLDEN_CPUS = ROOT / "tests" / "fixtures" / "golden-cpus.json"
TORCH_PARTS = ("gnn", "dagger/", "eval/gnn", "eval/metrics")  # the artefacts torch's rounding reaches
CHECKPOINT = ROOT / "models" / "point-paper.pt"
STAMP = {"config_sha256", "inputs", "gnnnav_version", "numpy_simd"}
# Root attributes added since the digests were recorded (an evaluation's run id) are new information too.
NEW_ATTRS = {"run_id"}
# So are episode members added since: a GNN episode's trace/ (what it heard and output, for the
# viewer) and every episode's headings (all 0 for the disks of these digests).
NEW_GROUPS = {"trace", "headings"}
# The fields of an evaluation row when the digests were recorded; fields added since (the
# standard errors) are new information, not changed behaviour.
METRIC_KEYS = {"both_solved", "collision_episodes", "collision_rate", "episodes", "failures", "mean_path_length", "mean_steps_success",
               "policies", "reach_rate", "robot_obstacle_overlaps", "robot_robot_overlaps", "success_rate", "trajectory_optimality"}
CONFIG = """\
seed: 0
maps:
  sets:
    train: {kind: grid, count: 2, seed: 11}
    test: {kind: irregular, count: 1, seed: 12}
learn:
  robots: 3
  hidden: 16
  pretrain_envs: 4
  dagger_envs: 2
  rounds: 1
  epochs: 1
  pretrain_epochs: 1
  batch: 2
  val_episodes: 2
  # the recipe the digests were recorded with, spelled out: keys a config leaves out take
  # configs/default.yaml's values, which moved on
  aggregate: sum
  loss: mse
  sense_range: 80.0
  relays: false
  augment: false
  ema_decay: 0.999
evaluate: {robots: [3, 5, 7, 9, 11, 13, 15], episodes: 100, seed: 7}
capt:
  enter_relays: false  # the expert the digests were recorded with: robots entered the graph at routers only
gnn:
  hold_parked: false  # the GNN controller the digests were recorded with: the network may send a robot off its target
"""


def _value(v) -> str:
    if isinstance(v, bytes):
        v = v.decode()
    if isinstance(v, np.ndarray):
        return f"{v.dtype}{v.shape}{v.tobytes().hex()}"
    if isinstance(v, np.generic):
        v = v.item()
    return repr(v)


def h5_digest(path: Path) -> dict[str, str]:
    """One digest per top-level group member (a map, an episode), plus the root attributes."""
    import h5py

    out = {}
    with h5py.File(path, "r") as f:
        out["attrs"] = hashlib.sha256(repr(sorted((k, _value(v)) for k, v in f.attrs.items() if k not in STAMP | NEW_ATTRS)).encode()).hexdigest()
        for top in f:
            for name, g in f[top].items():
                h = hashlib.sha256()

                def visit(sub, obj):
                    if sub.split("/")[0] in NEW_GROUPS:
                        return None
                    h.update(sub.encode())
                    h.update(repr(sorted((k, _value(v)) for k, v in obj.attrs.items())).encode())
                    if isinstance(obj, h5py.Dataset):
                        h.update(_value(obj[()]).encode())

                visit("", g)
                g.visititems(visit) if isinstance(g, h5py.Group) else None
                out[f"{top}/{name}"] = h.hexdigest()
    return out


def state_digest(path: Path) -> str:
    """The weights (and averaged weights) of a checkpoint: what training produced, not how it was stamped."""
    import torch

    ck = torch.load(path, weights_only=True, map_location="cpu")
    h = hashlib.sha256()
    for key in ("state_dict", "ema_state_dict"):
        for name, t in sorted(ck.get(key, {}).items()):
            h.update(f"{key}/{name}".encode())
            h.update(t.numpy().tobytes())
    h.update(repr(ck["round"]).encode())
    return h.hexdigest()


def build(work: Path) -> dict[str, dict | str]:
    """Run the pipeline's commands in ``work``; their digests by artefact name."""
    from typer.testing import CliRunner

    from gnnnav_cli.main import app

    cfg = work / "golden.yaml"
    cfg.write_text(CONFIG)
    runner = CliRunner()

    def gnnnav(*args):
        r = runner.invoke(app, [str(a) for a in args] + ["--config", str(cfg)])
        if r.exit_code != 0:
            raise RuntimeError(f"gnnnav {' '.join(map(str, args))} failed ({r.exit_code}): {r.output}{r.exception!r}")

    d = work
    run = ["--robots", "3,5", "--episodes", "3", "--seed", "4", "--horizon", "300"]
    for s in ("train", "test"):
        gnnnav("maps", "generate", "--set", s, "--out", d / f"maps-{s}.h5")
        gnnnav("routers", "build", "--maps", d / f"maps-{s}.h5", "--out", d / f"routers-{s}.h5")
    m, r = d / "maps-test.h5", d / "routers-test.h5"
    gnnnav("expert", "rollout", "--maps", m, "--routers", r, "--out", d / "expert.h5", *run)
    gnnnav("rollout", "--policy", "gnn", "--checkpoint", CHECKPOINT, "--maps", m, "--routers", r, "--out", d / "gnn.h5", *run)
    gnnnav("rollout", "--policy", "greedy", "--maps", m, "--routers", r, "--out", d / "greedy.h5", *run)
    gnnnav("dataset", "build", "--rollouts", d / "expert.h5", "--maps", m, "--routers", r, "--out", d / "dataset.h5")
    gnnnav("dagger", "--maps", d / "maps-train.h5", "--routers", d / "routers-train.h5", "--out", d / "model")
    gnnnav("evaluate", "--checkpoint", d / "model" / "checkpoint.pt", "--maps", m, "--routers", r, "--out", d / "eval",
           "--robots", "3", "--episodes", "2", "--seed", "1", "--horizon", "200")
    out: dict[str, dict | str] = {}
    for name in ("maps-train", "maps-test", "routers-train", "routers-test", "expert", "gnn", "greedy", "dataset"):
        out[name] = h5_digest(d / f"{name}.h5")
    out["dagger/dataset"] = h5_digest(d / "model" / "dataset.h5")
    out["dagger/checkpoint"] = state_digest(d / "model" / "checkpoint.pt")
    for p in ("gnn", "expert", "greedy"):
        out[f"eval/{p}"] = h5_digest(d / "eval" / f"{p}.h5")
    metrics = json.loads((d / "eval" / "metrics.json").read_text())
    rows = {p: {n: {k: v for k, v in row.items() if k in METRIC_KEYS} for n, row in s.items()} for p, s in metrics["policies"].items()}
    out["eval/metrics"] = hashlib.sha256(json.dumps(rows, sort_keys=True).encode()).hexdigest()
    return out


def differences(got: dict, want: dict) -> list[str]:
    """Names of the artefact parts whose digests differ (or that one side lacks)."""
    bad = []
    for name in sorted(set(got) | set(want)):
        a, b = got.get(name), want.get(name)
        if isinstance(a, dict) and isinstance(b, dict):
            bad += [f"{name}:{k}" for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)]
        elif a != b:
            bad.append(name)
    return bad


def _digest_of(got: dict, part: str):
    name, _, key = part.partition(":")
    return got.get(name, {}).get(key) if key else got.get(name)


def cpu_name() -> str:
    for line in Path("/proc/cpuinfo").read_text().splitlines() if Path("/proc/cpuinfo").exists() else []:
        if line.startswith("model name"):
            return line.split(":", 1)[1].strip()
    import platform

    return platform.processor() or platform.machine()


def mismatches(got: dict) -> list[str]:
    """``differences`` from golden.json, less the torch-dependent parts that all match one CPU's
    recording in golden-cpus.json (module docstring)."""
    diff = differences(got, json.loads(GOLDEN.read_text()))
    if not diff:
        return []
    for rec in json.loads(GOLDEN_CPUS.read_text()) if GOLDEN_CPUS.exists() else []:
        if all(d.startswith(TORCH_PARTS) and d in rec["digests"] and rec["digests"][d] == _digest_of(got, d) for d in diff):
            return []
    return diff


if __name__ == "__main__":
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        digests = build(Path(tmp))
    if "--write" in sys.argv:
        GOLDEN.write_text(json.dumps(digests, indent=1, sort_keys=True) + "\n")
        print(f"wrote {GOLDEN}")
    elif "--write-cpu" in sys.argv:
        diff = differences(digests, json.loads(GOLDEN.read_text()))
        if not diff or not all(d.startswith(TORCH_PARTS) for d in diff):
            sys.exit("nothing to record: " + ("identical" if not diff else "parts beside the GNN's differ: " + ", ".join(diff)))
        recs = json.loads(GOLDEN_CPUS.read_text()) if GOLDEN_CPUS.exists() else []
        recs.append({"cpu": cpu_name(), "digests": {d: _digest_of(digests, d) for d in diff}})
        GOLDEN_CPUS.write_text(json.dumps(recs, indent=1, sort_keys=True) + "\n")
        print(f"wrote {GOLDEN_CPUS}: {len(diff)} parts for {cpu_name()}")
    else:
        diff = mismatches(digests)
        print("identical" if not diff else "differ: " + ", ".join(diff))
