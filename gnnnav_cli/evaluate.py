"""`gnnnav evaluate`: GNN, expert and greedy baseline on the same instances, compared."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import typer

from gnnnav_cli.common import (ConfigOpt, ExecutorOpt, InstancesOpt, ModulatorCkptOpt, ModulatorOpt, SchedulerOpt, ShieldOpt, Tally, WorkersOpt,
                               check_out_dir, config, default_model, executor, handle_errors, parse_shard, progress, torch_threads, warn_cut,
                               with_modulator)
from gnnnav_cli.learn import given_episodes, run_options
from stages.artefacts import merge_shards, sha256_file, sha256_json, write_rollouts
from stages.artefacts.io import staged_dir
from stages.artefacts.summaries import EVALUATION_FILES, check_evaluation, sweep_folders, write_evaluation, write_sweep
from stages.errors import GnnnavError


@handle_errors
def evaluate(
    checkpoint: Optional[Path] = typer.Option(None, "--checkpoint", help="Trained GNN (.pt) (default: the robot kind's default "
                                              "model, models/README.md)."),
    maps_path: Path = typer.Option(..., "--maps", help="Maps file (.h5)."),
    routers_path: Path = typer.Option(..., "--routers", help="Routers file of those maps (.h5)."),
    out: Path = typer.Option(..., "--out", help="Folder: gnn.h5, expert.h5, greedy.h5, metrics.json, table.txt."),
    robots: Optional[str] = typer.Option(None, "--robots", help="Robot counts, e.g. 3,5,7 (default: evaluate.robots, "
                                         "with --sweep evaluate.sweep_robots)."),
    episodes: Optional[int] = typer.Option(None, "--episodes", help="Episodes per robot count (default: evaluate.episodes)."),
    seed: Optional[int] = typer.Option(None, "--seed", help="Instance seed (default: evaluate.seed)."),
    horizon: Optional[int] = typer.Option(None, "--horizon", help="Steps per episode (default: scenario.horizon_eval, 600)."),
    shard: Optional[str] = typer.Option(None, "--shard", help="i/n: run only episodes e with e % n == i."),
    comm_range: Optional[float] = typer.Option(None, "--comm-range", help="d_l for the GNN's communication graph "
                                               "(default: scenario.comm_range)."),
    sweep: bool = typer.Option(False, "--sweep", help="Fig. 6: one evaluation per d_l in evaluate.comm_ranges, "
                               "in OUT/dl<d_l>/, listed in OUT/sweep.json."),
    instances_path: Optional[Path] = InstancesOpt,
    modulator_name: Optional[str] = ModulatorOpt,
    modulator_checkpoint: Optional[Path] = ModulatorCkptOpt,
    shield: Optional[bool] = ShieldOpt,
    executor_name: Optional[str] = ExecutorOpt,
    scheduler: Optional[str] = SchedulerOpt,
    workers: Optional[int] = WorkersOpt,
    config_path: Optional[Path] = ConfigOpt,
):
    """Roll out the GNN, the expert and the greedy baseline on the same seeded instances (or --instances); SR / RR / TO per robot count."""
    from stages.evaluate import evaluate as ev
    from stages.exec.tasks import read_inputs
    from stages.policies import PolicySpec, build_policy
    from stages.sim.instances import shard_episodes

    from stages.artefacts.belong import check_inputs

    cfg, nm_input = with_modulator(config(config_path), modulator_name, modulator_checkpoint, shield)
    checkpoint = default_model(cfg) if checkpoint is None else checkpoint
    check_out_dir(out, [checkpoint, maps_path, routers_path, modulator_checkpoint, cfg.nm.checkpoint or None, instances_path],
                  EVALUATION_FILES)
    ec = cfg.evaluate
    if sweep and (comm_range is not None or shard is not None):
        raise GnnnavError("--sweep runs every evaluate.comm_ranges value whole; for shards run --comm-range D --shard i/n per value")
    asked = (robots, episodes, seed)
    if robots is None and sweep and instances_path is None:
        robots = ",".join(map(str, ec.sweep_robots))
    counts, n_ep, seed, horizon, _ = run_options(cfg, robots, episodes, seed, horizon, cfg.scenario.horizon_eval, shard, ec)
    ranges = ec.comm_ranges if sweep else [cfg.scenario.comm_range if comm_range is None else comm_range]
    for d in ranges:
        if d < 0:
            raise GnnnavError(f"{'evaluate.comm_ranges' if sweep else '--comm-range'}: expected 0 or more, got {d:g}")
    torch_threads(cfg)
    check_inputs(cfg, maps=maps_path, routers=routers_path, instances=instances_path)  # attributes and hashes: before reading them whole
    read_inputs(str(maps_path), str(routers_path))  # a bad input is refused here, before any worker starts
    policies = {name: PolicySpec(name, str(checkpoint) if name == "gnn" else None) for name in ev.POLICIES}
    build_policy(policies["gnn"])  # a bad checkpoint is refused here, before any worker starts
    inputs = {"maps": str(maps_path), "routers": str(routers_path), "checkpoint": str(checkpoint)} | nm_input
    ids = shard_episodes(n_ep, parse_shard(shard))
    if instances_path is not None:
        counts, ids, n_ep = given_episodes(instances_path, *asked, parse_shard(shard))
        inputs["instances"] = str(instances_path)
    hashes = {k: sha256_file(v) for k, v in inputs.items()}
    folders = []
    with executor(cfg, executor_name, scheduler, workers) as ex, staged_dir(out) as staged:  # the folder appears whole, or the old one stays
        for d in ranges:
            folder, shown = (staged / f"dl{d:g}", out / f"dl{d:g}") if sweep else (staged, out)
            if sweep:
                typer.echo(f"== d_l = {d:g}")
            at, runs = ev.stream_at(ex, cfg, d, str(maps_path), str(routers_path), policies, counts, ids, seed, horizon,
                                    progress, instances_path)
            summary = {"horizon": horizon, "seed": seed, "robots": counts, "comm_range": d, "episodes_per_count": len(ids),
                       "shard": shard or "0/1", "inputs": hashes, "paths": inputs}
            summary["run_id"] = run_id(summary, cfg)
            tallies = out_runs(folder, at, runs, horizon, n_ep, counts, seed, shard, inputs, hashes, summary["run_id"])
            result = ev.compare_numbers({name: t.numbers for name, t in tallies.items()})
            write_evaluation(folder, summary, result, ev.table(result))
            echo_table(shown, result)
            expert = tallies["expert"]  # its time-outs say whether H fits these maps
            warn_cut(expert.cut, expert.total, horizon)
            folders.append(folder.name)
        if sweep:
            write_sweep(staged, ranges, folders)
            typer.echo(f"wrote {out}/sweep.json")


def run_id(summary: dict, cfg=None) -> str:
    """What makes an evaluation itself (inputs, scenarios, shard and the simulation config), hashed: every file
    of one evaluation folder carries it, so a reader can tell a folder mixing two runs. Deterministic: the
    same evaluation rerun has the same id."""
    keys = ("horizon", "seed", "robots", "comm_range", "episodes_per_count", "shard", "inputs", "merged_from")
    sim = {"config": sha256_json(cfg.simulation())} if cfg is not None else {}
    return sha256_json({k: summary.get(k) for k in keys} | sim)[:16]


def out_runs(folder: Path, cfg, runs, horizon: int, n_ep: int, counts, seed, shard, inputs, hashes, rid: str) -> dict:
    """One rollouts file per policy of an evaluation folder, from ``runs``' (policy, episodes) pairs (``ev.stream``:
    each episode written as it comes, none kept); each policy's ``Tally``."""
    from gnnnav_cli.learn import rollout_hash

    folder.mkdir(parents=True, exist_ok=True)
    run_attrs = {"robots": json.dumps(counts), "seed": seed, "episodes_total": n_ep, "shard": shard or "0/1", "run_id": rid}
    tallies = {}
    for name, eps in runs:
        tallies[name] = Tally(cfg, numbers=True)
        write_rollouts(folder / f"{name}.h5", tallies[name].passed(eps), rollout_hash(cfg, horizon, name), inputs,
                       run_attrs | {"policy": name}, hashes)
    return tallies


def echo_table(out: Path, result: dict) -> None:
    from stages.evaluate import evaluate as ev

    typer.echo(ev.table(result))
    typer.echo(f"wrote {out}/gnn.h5, expert.h5, greedy.h5, metrics.json, table.txt")


@handle_errors
def merge(
    shards: list[Path] = typer.Argument(..., help="gnnnav evaluate --shard i/n folders of one run."),
    out: Path = typer.Option(..., "--out", help="Merged evaluation folder."),
):
    """Join the shards of one evaluation (gnn.h5, expert.h5, greedy.h5) and recompute its metrics."""
    from stages.evaluate import evaluate as ev

    check_out_dir(out, shards, EVALUATION_FILES)
    summary = ev.merged_summary(shards, [check_evaluation(d) for d in shards])
    summary["run_id"] = run_id(summary)
    with staged_dir(out) as staged:  # the folder appears whole, or the old one stays
        runs = {p: merge_shards([d / f"{p}.h5" for d in shards], staged / f"{p}.h5", {"run_id": summary["run_id"]})
                for p in ev.POLICIES}
        result = ev.compare(runs)
        write_evaluation(staged, summary, result, ev.table(result))
    echo_table(out, result)


@handle_errors
def report(
    evals: list[str] = typer.Option(..., "--eval", help="LABEL=DIR of a gnnnav evaluate folder (repeatable); "
                                    "labels seen / unseen / irregular sit beside the paper's Tables III / IV / V; cars (and disks) make Fig. 7."),
    out: Path = typer.Option(..., "--out", help="Report folder: report.md, metrics.png, GIFs."),
    sweep: Optional[list[Path]] = typer.Option(None, "--sweep", help="A gnnnav evaluate --sweep folder, or evaluate folders "
                                               "that differ only in --comm-range (repeatable): SR vs d_l."),
    gifs: bool = typer.Option(True, "--gifs/--no-gifs", help="Animate one GNN success and one failure per scenario."),
    title: str = typer.Option("gnnnav evaluation report", "--title", help="Report title."),
    generalization: bool = typer.Option(False, "--generalization", help="The --eval labels are families of the generalization "
                                        "benchmark (make generalize): one summary table of GNN against expert SR first."),
    config_path: Optional[Path] = ConfigOpt,
):
    """Render the Markdown report: Tables III-V with the paper's numbers beside ours, plots, rollout GIFs."""
    from stages.artefacts import atomic_write_bytes
    from stages.evaluate import report as rp

    config(config_path)  # a bad config is refused here too
    summaries, dirs = {}, {}
    for item in evals:
        label, sep, folder = item.partition("=")
        if not sep or not label or not folder:
            raise GnnnavError(f"--eval: expected LABEL=DIR such as unseen=data/eval/test, got '{item}'")
        summaries[label], dirs[label] = check_evaluation(Path(folder)), Path(folder)
    check_out_dir(out, [*dirs.values(), *(sweep or [])])
    swept = [check_evaluation(f) for f in sweep_folders(sweep or [])]
    files = rp.build(summaries, dirs, swept, title, gifs, generalization)
    out.mkdir(parents=True, exist_ok=True)
    for name, data in files.items():
        atomic_write_bytes(out / name, data)
    typer.echo(f"report: {out / 'report.md'}")
