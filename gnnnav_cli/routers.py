"""`gnnnav routers ...`: build (Algorithm 1) and check router graphs."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import numpy as np
import typer

from gnnnav_cli.common import (ConfigOpt, ExecutorOpt, SchedulerOpt, WorkersOpt, check_out, config, executor, handle_errors,
                               parse_shard, progress)
from stages.artefacts import atomic_write_text, merge_routers, read_maps, read_routers, sha256_json, write_routers
from stages.errors import GnnnavError

app = typer.Typer(no_args_is_help=True, help="Router graphs: build (Algorithm 1) and verify.")


@app.command("build")
@handle_errors
def build(
    maps_path: Path = typer.Option(..., "--maps", help="Maps file (.h5), ours or any file in the maps layout."),
    out: Path = typer.Option(..., "--out", help="Routers file to write (.h5)."),
    shard: Optional[str] = typer.Option(None, "--shard", help="i/n: build only the maps at positions p with p % n == i "
                                        "(join the shards with gnnnav routers merge)."),
    executor_name: Optional[str] = ExecutorOpt,
    scheduler: Optional[str] = SchedulerOpt,
    workers: Optional[int] = WorkersOpt,
    config_path: Optional[Path] = ConfigOpt,
):
    """Medial axis + constrained Delaunay + greedy visibility simplification, per map."""
    from stages.exec import run_routers_task
    from stages.scenes.maps import check_sides

    cfg = config(config_path)
    check_out(out, (".h5", ".hdf5"), [maps_path])
    sh = parse_shard(shard)
    maps = read_maps(maps_path)
    check_sides(maps, cfg, str(maps_path))
    if sh is not None:
        maps = maps[sh[0]::sh[1]]
        if not maps:
            raise GnnnavError(f"--shard {shard}: no map falls in it ({maps_path} holds fewer than {sh[0] + 1})")
    with executor(cfg, executor_name, scheduler, workers) as ex:
        graphs = ex.map(run_routers_task, [(cfg, m) for m in maps], progress, "routers")
    write_routers(out, graphs, sha256_json(cfg.sections("robot", "routers")), {"maps": str(maps_path)})
    counts = np.array([len(g.router_positions) for g in graphs])
    typer.echo(f"wrote {len(graphs)} router graphs to {out}: routers per map min {counts.min()} / mean {counts.mean():.1f} / max {counts.max()}")
    warn_out_of_reach(graphs, cfg)


def warn_out_of_reach(graphs, cfg) -> None:
    """A warning for maps where part of the free space sees no router within d_l: the GNN's robots hear nothing there."""
    from stages.scenes.routers import out_of_reach

    far = [(g.map_id, share) for g in graphs if (share := out_of_reach(g, cfg.scenario.comm_range)) > 0.01]
    if far:
        worst = max(far, key=lambda x: x[1])
        typer.echo(f"warning: {len(far)} map(s) have free space that sees no router within d_l = {cfg.scenario.comm_range:g} "
                   f"(scenario.comm_range; map {worst[0]}: {worst[1]:.0%} of it): the GNN's robots hear nothing there. "
                   "Set routers.cover_range (350 in configs/movingai.yaml) for large or open maps.", err=True)


@app.command("merge")
@handle_errors
def merge(
    files: list[Path] = typer.Argument(..., help="Routers files of one build's shards (.h5)."),
    out: Path = typer.Option(..., "--out", help="Merged routers file (.h5)."),
):
    """Join the shards of one `routers build --shard` run into one file (graphs sorted by map id)."""
    check_out(out, (".h5", ".hdf5"), files)
    n = merge_routers(files, out)
    typer.echo(f"merged {len(files)} shards, {n} router graphs, into {out}")


@app.command("check")
@handle_errors
def check(
    maps_path: Path = typer.Option(..., "--maps", help="Maps file (.h5)."),
    routers_path: Path = typer.Option(..., "--routers", help="Routers file (.h5)."),
    samples: Optional[int] = typer.Option(None, "--samples", help="Sampled points per map (default: routers.check_samples)."),
    out: Optional[Path] = typer.Option(None, "--out", help="Also write the per-map results as JSON."),
    config_path: Optional[Path] = ConfigOpt,
):
    """Verify coverage, edges inside the free space and connectivity, independently of the builder. Exit 1 if any map fails."""
    from stages.scenes import checks

    from stages.artefacts.belong import check_routers

    cfg = config(config_path)
    if out is not None:
        check_out(out, (".json",), [maps_path, routers_path])
    check_routers(routers_path, maps_path)  # the footprint is one of the checks below, reported per map
    maps = read_maps(maps_path)
    graphs = read_routers(routers_path)
    results = checks.run(cfg, maps, graphs, samples or cfg.routers.check_samples, progress)
    bad = [r for r in results if not r.ok]
    for r in bad:
        typer.echo(f"FAIL {r.map_id}: " + "; ".join(r.problems))
    counts = np.array([r.routers for r in results])
    typer.echo(
        f"{len(results) - len(bad)}/{len(results)} maps pass (coverage on {sum(r.samples for r in results)} sampled points, "
        f"edges in free space, connected); routers per map {counts.min()}-{counts.max()}, mean {counts.mean():.1f}"
    )
    if out is not None:
        rows = [r.__dict__ | {"ok": r.ok} for r in results]
        atomic_write_text(out, json.dumps({"maps": str(maps_path), "routers": str(routers_path), "results": rows}, indent=1))
    if bad:
        raise typer.Exit(1)
