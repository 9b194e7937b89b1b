"""`gnnnav evaluate`: GNN, expert and greedy baseline on the same instances, compared."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Optional

import typer

from gnnnav_cli.common import ConfigOpt, config, handle_errors, parse_shard, progress
from gnnnav_cli.learn import run_options
from stages.artefacts import atomic_write_text, read_maps, read_routers, sha256_file, sha256_json, write_rollouts
from stages.errors import GnnnavError


@handle_errors
def evaluate(
    checkpoint: Path = typer.Option(..., "--checkpoint", help="Trained GNN (.pt)."),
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
    config_path: Path = ConfigOpt,
):
    """Roll out the GNN, the expert and the greedy baseline on the same seeded instances; SR / RR / TO per robot count."""
    import torch

    from stages import learn

    cfg = config(config_path)
    if out.exists() and not out.is_dir():
        raise GnnnavError(f"--out {out}: expected a folder")
    ec = cfg.evaluate
    if sweep and (comm_range is not None or shard is not None):
        raise GnnnavError("--sweep runs every evaluate.comm_ranges value whole; for shards run --comm-range D --shard i/n per value")
    if robots is None and sweep:
        robots = ",".join(map(str, ec.sweep_robots))
    counts, n_ep, seed, horizon, _ = run_options(cfg, robots, episodes, seed, horizon, cfg.scenario.horizon_eval, shard, ec)
    ranges = ec.comm_ranges if sweep else [cfg.scenario.comm_range if comm_range is None else comm_range]
    for d in ranges:
        if d < 0:
            raise GnnnavError(f"{'evaluate.comm_ranges' if sweep else '--comm-range'}: expected 0 or more, got {d:g}")
    torch.set_num_threads(cfg.learn.threads)
    model = learn.model_from_checkpoint(learn.load_checkpoint(checkpoint))
    model.eval()
    maps = read_maps(maps_path)
    graphs = read_routers(routers_path)
    inputs = {"maps": str(maps_path), "routers": str(routers_path), "checkpoint": str(checkpoint)}
    hashes = {"maps": sha256_file(maps_path), "routers": sha256_file(routers_path), "checkpoint": sha256_file(checkpoint)}
    folders = []
    for d in ranges:
        cfg.scenario.comm_range = d  # only the GNN reads it: the expert is centralized, greedy silent
        folder = out / f"dl{d:g}" if sweep else out
        if sweep:
            typer.echo(f"== d_l = {d:g}")
        evaluate_one(cfg, model, maps, graphs, counts, n_ep, seed, horizon, shard, folder, inputs, hashes)
        folders.append(folder.name)
    if sweep:
        atomic_write_text(out / "sweep.json", json.dumps({"schema": "gnnnav/sweep", "schema_version": 1, "comm_ranges": ranges,
                                                           "folders": folders}, indent=1) + "\n")
        typer.echo(f"wrote {out}/sweep.json")


def evaluate_one(cfg, model, maps, graphs, counts, n_ep, seed, horizon, shard, out: Path, inputs, hashes) -> None:
    """One evaluation folder at ``cfg.scenario.comm_range``."""
    from stages import evaluate as ev
    from stages import rollout as ro

    ids = ro.shard_episodes(n_ep, parse_shard(shard))
    runs = ev.run(cfg, maps, graphs, model, counts, ids, seed, horizon, progress)
    result = ev.compare(runs)
    out.mkdir(parents=True, exist_ok=True)
    run_attrs = {"robots": json.dumps(counts), "seed": seed, "episodes_total": n_ep, "shard": shard or "0/1"}
    for name, eps in runs.items():
        effective = cfg.section("expert") | {"scenario": cfg.section("scenario")["scenario"], "horizon": horizon, "policy": name}
        write_rollouts(out / f"{name}.h5", eps, sha256_json(effective), inputs, run_attrs | {"policy": name}, hashes)
    summary = {"schema": "gnnnav/evaluation", "schema_version": 1, "horizon": horizon, "seed": seed, "robots": counts,
               "comm_range": cfg.scenario.comm_range,
               "episodes_per_count": len(ids), "shard": shard or "0/1", "inputs": hashes, "paths": inputs}
    write_summary(out, summary, result)


def write_summary(out: Path, summary: dict, result: dict) -> None:
    """metrics.json (``summary`` plus the per-policy metrics) and table.txt of an evaluation folder."""
    from stages import evaluate as ev

    summary = summary | {"policies": {name: {str(n): row for n, row in s.items()} for name, s in result.items()}}
    atomic_write_text(out / "metrics.json", json.dumps(summary, indent=1, allow_nan=True) + "\n")
    atomic_write_text(out / "table.txt", ev.table(result) + "\n")
    typer.echo(ev.table(result))
    typer.echo(f"wrote {out}/gnn.h5, expert.h5, greedy.h5, metrics.json, table.txt")


@handle_errors
def merge(
    shards: list[Path] = typer.Argument(..., help="gnnnav evaluate --shard i/n folders of one run."),
    out: Path = typer.Option(..., "--out", help="Merged evaluation folder."),
):
    """Join the shards of one evaluation (gnn.h5, expert.h5, greedy.h5) and recompute its metrics."""
    from gnnnav_cli.expert import merge_shards
    from stages import evaluate as ev

    if out.exists() and not out.is_dir():
        raise GnnnavError(f"--out {out}: expected a folder")
    parts = [read_evaluation(d) for d in shards]
    keep = ("horizon", "seed", "robots", "comm_range", "inputs")
    for d, p in zip(shards[1:], parts[1:]):
        if any(p.get(k) != parts[0].get(k) for k in keep):
            raise GnnnavError(f"{d}: another evaluation than {shards[0]} (horizon, seed, robots, d_l or inputs differ)")
    fresh = not out.exists()
    out.mkdir(parents=True, exist_ok=True)
    try:
        runs = {p: merge_shards([d / f"{p}.h5" for d in shards], out / f"{p}.h5") for p in ev.POLICIES}
    except GnnnavError:
        if fresh:
            shutil.rmtree(out)  # no half-merged folder
        raise
    summary = {k: v for k, v in parts[0].items() if k != "policies"}
    summary |= {"shard": "0/1", "episodes_per_count": sum(p["episodes_per_count"] for p in parts),
                "merged_from": [str(d) for d in shards]}
    write_summary(out, summary, ev.compare(runs))


def sweep_folders(paths: list[Path]) -> list[Path]:
    """Evaluation folders of ``--sweep``: a folder with sweep.json stands for the folders it lists."""
    folders = []
    for p in paths:
        if not (p / "sweep.json").exists():
            folders.append(p)
            continue
        s = read_summary(p / "sweep.json", "gnnnav/sweep", "gnnnav evaluate --sweep")
        if not isinstance(s.get("folders"), list):
            raise GnnnavError(f"{p / 'sweep.json'}: no list 'folders'; regenerate it with gnnnav evaluate --sweep")
        folders += [p / f for f in s["folders"]]
    return folders


def read_evaluation(folder: Path) -> dict:
    """metrics.json of a gnnnav evaluate folder, checked."""
    path = folder / "metrics.json"
    if not path.exists():
        raise GnnnavError(f"{folder}: no metrics.json; run gnnnav evaluate --out {folder} first")
    return read_summary(path, "gnnnav/evaluation", "gnnnav evaluate")


def read_summary(path: Path, schema: str, command: str) -> dict:
    """A JSON summary of ``schema`` v1; the error names ``command``, which regenerates it."""
    try:
        s = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise GnnnavError(f"{path}: not JSON ({e.msg} at line {e.lineno})") from None
    if not isinstance(s, dict) or s.get("schema") != schema or s.get("schema_version") != 1:
        raise GnnnavError(f"{path}: expected schema {schema} v1; regenerate it with {command}")
    return s


@handle_errors
def report(
    evals: list[str] = typer.Option(..., "--eval", help="LABEL=DIR of a gnnnav evaluate folder (repeatable); "
                                    "labels seen / unseen / irregular sit beside the paper's Tables III / IV / V."),
    out: Path = typer.Option(..., "--out", help="Report folder: report.md, metrics.png, GIFs."),
    sweep: Optional[list[Path]] = typer.Option(None, "--sweep", help="A gnnnav evaluate --sweep folder, or evaluate folders "
                                               "that differ only in --comm-range (repeatable): SR vs d_l."),
    gifs: bool = typer.Option(True, "--gifs/--no-gifs", help="Animate one GNN success and one failure per scenario."),
    title: str = typer.Option("gnnnav evaluation report", "--title", help="Report title."),
    config_path: Path = ConfigOpt,
):
    """Render the Markdown report: Tables III-V with the paper's numbers beside ours, plots, rollout GIFs."""
    from stages import report as rp
    from stages.artefacts import atomic_write_bytes, read_rollouts
    from stages import render as rd

    cfg = config(config_path)
    if out.exists() and not out.is_dir():
        raise GnnnavError(f"--out {out}: expected a folder")
    summaries, dirs = {}, {}
    for item in evals:
        label, sep, folder = item.partition("=")
        if not sep or not label or not folder:
            raise GnnnavError(f"--eval: expected LABEL=DIR such as unseen=data/eval/test, got '{item}'")
        summaries[label], dirs[label] = read_evaluation(Path(folder)), Path(folder)
    swept = [read_evaluation(f) for f in sweep_folders(sweep or [])]
    out.mkdir(parents=True, exist_ok=True)
    if swept:
        atomic_write_bytes(out / "sweep.png", rp.sweep_plot(swept))
    images = ["metrics.png"]
    atomic_write_bytes(out / "metrics.png", rp.plot(summaries))
    notes = [f"`{label}`: {dirs[label]} (maps {summaries[label].get('paths', {}).get('maps', '?')}, "
             f"checkpoint {summaries[label].get('paths', {}).get('checkpoint', '?')})" for label in summaries]
    if gifs:
        for label, folder in dirs.items():
            maps_path = Path(summaries[label].get("paths", {}).get("maps", ""))
            if not maps_path.is_file():
                notes.append(f"no GIFs for `{label}`: maps file {maps_path} not found")
                continue
            by_id = {m.map_id: m for m in read_maps(maps_path)}
            eps, _ = read_rollouts(folder / "gnn.h5")
            for kind, pick in (("success", [e for e in eps if e.success]), ("failure", [e for e in eps if not e.success])):
                if pick:
                    name = f"{label}-{kind}-{pick[0].episode_id}.gif"
                    atomic_write_bytes(out / name, rd.render_gif(pick[0], by_id[pick[0].map_id], every=4))
                    images.append(name)
    atomic_write_text(out / "report.md", rp.markdown(summaries, title, notes, images, swept))
    typer.echo(f"report: {out / 'report.md'}")
