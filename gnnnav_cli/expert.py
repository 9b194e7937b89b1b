"""`gnnnav expert ...`, `gnnnav rollouts ...` and `gnnnav metrics`."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import typer

from gnnnav_cli.common import (ConfigOpt, ExecutorOpt, InstancesOpt, ModulatorCkptOpt, ModulatorOpt, SchedulerOpt, ShieldOpt, WorkersOpt, check_out, config,
                               handle_errors)
from stages.artefacts import atomic_write_text, iter_rollouts, merge_shards, read_maps, read_rollouts, read_routers
from stages.artefacts.belong import check_inputs
from stages.errors import GnnnavError

app = typer.Typer(no_args_is_help=True, help="The centralized expert: Graph-CAPT (Algorithm 2) + ORCA.")
rollouts_app = typer.Typer(no_args_is_help=True, help="Rollouts files: merge shards.")


@app.command("rollout")
@handle_errors
def rollout(
    maps_path: Path = typer.Option(..., "--maps", help="Maps file (.h5)."),
    routers_path: Path = typer.Option(..., "--routers", help="Routers file built from those maps (.h5)."),
    out: Path = typer.Option(..., "--out", help="Rollouts file to write (.h5)."),
    robots: Optional[str] = typer.Option(None, "--robots", help="Robot counts, e.g. 3,5,7 (default: rollout.robots)."),
    episodes: Optional[int] = typer.Option(None, "--episodes", help="Episodes per robot count (default: rollout.episodes)."),
    seed: Optional[int] = typer.Option(None, "--seed", help="Instance seed (default: rollout.seed)."),
    horizon: Optional[int] = typer.Option(None, "--horizon", help="Steps per episode H (default: rollout.horizon)."),
    shard: Optional[str] = typer.Option(None, "--shard", help="i/n: run only episodes e with e % n == i."),
    instances_path: Optional[Path] = InstancesOpt,
    modulator_name: Optional[str] = ModulatorOpt,
    modulator_checkpoint: Optional[Path] = ModulatorCkptOpt,
    shield: Optional[bool] = ShieldOpt,
    executor_name: Optional[str] = ExecutorOpt,
    scheduler: Optional[str] = SchedulerOpt,
    workers: Optional[int] = WorkersOpt,
    config_path: Optional[Path] = ConfigOpt,
):
    """Run seeded expert episodes over the maps (cycling through them) and write a rollouts file."""
    from gnnnav_cli.learn import run_rollouts

    run_rollouts(config_path, maps_path, routers_path, out, "expert", None, robots, episodes, seed, horizon, shard,
                 (executor_name, scheduler, workers), (modulator_name, modulator_checkpoint, shield), instances_path)


@rollouts_app.command("merge")
@handle_errors
def merge(
    files: list[Path] = typer.Argument(..., help="Shard files of one run (.h5)."),
    out: Path = typer.Option(..., "--out", help="Merged rollouts file (.h5)."),
):
    """Join the shards of one rollout run into one file (episodes sorted by id)."""
    check_out(out, (".h5", ".hdf5"), files)
    eps = merge_shards(files, out)
    typer.echo(f"merged {len(files)} shards, {len(eps)} episodes, into {out}")


def metrics(
    rollouts: Path = typer.Argument(..., help="Rollouts file (.h5)."),
    out: Optional[Path] = typer.Option(None, "--out", help="Also write the metrics as JSON."),
    maps_path: Optional[Path] = typer.Option(None, "--maps", help="With the run's maps: also compare path lengths with exact shortest paths."),
    routers_path: Optional[Path] = typer.Option(None, "--routers", help="With --maps and the run's routers: also sort the expert's "
                                                "waypoints by what the GNN's pointer head can name (stages/learn/labels.py)."),
    config_path: Optional[Path] = ConfigOpt,
):
    """Success-Rate, Reach-Rate, path length, collisions and failures per robot count."""
    from stages.evaluate import metrics as mt

    if out is not None:
        check_out(out, (".json",), [rollouts, maps_path, routers_path])
    check_inputs(config(config_path) if routers_path is not None else None, maps=maps_path, routers=routers_path, rollouts=rollouts)
    # Without --maps / --routers the episodes are read one at a time, so a crowd's file need not fit in memory.
    eps = read_rollouts(rollouts)[0] if maps_path is not None or routers_path is not None else None
    summary = mt.summarize(iter_rollouts(rollouts) if eps is None else eps)
    if not summary:
        raise GnnnavError(f"{rollouts}: the file holds no episodes")
    policies = sorted({p for s in summary.values() for p in s["policies"]})
    typer.echo(f"{rollouts}: {sum(s['episodes'] for s in summary.values())} episodes, policy {', '.join(policies)}")
    typer.echo(mt.table(summary))
    if maps_path is not None:
        by_id = {m.map_id: m for m in read_maps(maps_path)}
        missing = sorted({e.map_id for e in eps} - set(by_id))
        if missing:
            raise GnnnavError(f"{maps_path}: no map {missing[0]}, which the rollouts use")
        detour = mt.detour_ratio(eps, by_id, config(config_path))
        typer.echo("path length vs exact visibility-graph shortest paths (same instances, min-sum assignment):")
        for n, d in detour.items():
            summary[n]["detour"] = d
            typer.echo(f"  N={n:<3} expert {d['expert_path']:7.1f}   shortest {d['shortest_path']:7.1f}   ratio {d['ratio']:.3f}")
    labels = None
    if routers_path is not None:
        from stages.learn.labels import rollout_label_kinds

        if maps_path is None:
            raise GnnnavError("--routers needs --maps")
        labels = rollout_label_kinds(eps, by_id, read_routers(routers_path), config(config_path))
        total = sum(labels.values())
        typer.echo(f"expert waypoints of {total} travelling-robot rounds (every H0 steps), by what the robot can name:")
        for kind, count in labels.items():
            typer.echo(f"  {kind:<40} {count:>7}  {count / max(total, 1):.3f}")
    if out is not None:
        atomic_write_text(out, json.dumps({"rollouts": str(rollouts), "by_robots": {str(k): v for k, v in summary.items()}}
                                          | ({"label_kinds": labels} if labels is not None else {}), indent=1))
