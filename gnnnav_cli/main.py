"""The root `gnnnav` command."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from gnnnav_cli import evaluate, expert, learn, maps, routers
from gnnnav_cli.common import ConfigOpt, check_out, config, handle_errors
from stages.errors import GnnnavError

app = typer.Typer(
    no_args_is_help=True,
    add_completion=False,
    help="gnnnav: decentralized unlabeled multi-robot navigation with GNNs (staged pipeline of HDF5 artefacts).",
)
app.add_typer(maps.app, name="maps")
app.add_typer(routers.app, name="routers")
app.add_typer(expert.app, name="expert")
app.add_typer(expert.rollouts_app, name="rollouts")
app.command("metrics")(handle_errors(expert.metrics))
app.add_typer(learn.dataset_app, name="dataset")
app.command("dagger")(learn.dagger)
app.command("train")(learn.train)
app.command("rollout")(learn.rollout)
app.command("evaluate")(evaluate.evaluate)
app.command("report")(evaluate.report)
app.command("evaluate-merge")(evaluate.merge)


@app.command("render")
@handle_errors
def render(
    maps_path: Path = typer.Option(..., "--maps", help="Maps file (.h5)."),
    out: Path = typer.Option(..., "--out", help="PNG to write."),
    routers_path: Optional[Path] = typer.Option(None, "--routers", help="Routers file: draw skeleton, triangles, routers, edges."),
    rollouts_path: Optional[Path] = typer.Option(None, "--rollouts", help="Rollouts file: draw trajectories instead of graphs."),
    map_ids: Optional[list[str]] = typer.Option(None, "--map-id", help="Map to draw (repeatable); default the first render.max_maps."),
    episode_ids: Optional[list[str]] = typer.Option(None, "--episode", help="Episode to draw (repeatable); default the first render.max_maps."),
    gif: Optional[Path] = typer.Option(None, "--gif", help="With --rollouts: also an animated GIF of the first chosen episode."),
    config_path: Optional[Path] = ConfigOpt,
):
    """Draw maps and router graphs, or rollout trajectories (PNG, optional GIF)."""
    from stages.artefacts import atomic_write_bytes, check_made_from, read_maps, read_rollouts, read_routers
    from stages.evaluate import render as rd

    cfg = config(config_path)
    check_out(out, (".png",))
    if gif is not None:
        if rollouts_path is None:
            raise GnnnavError("--gif needs --rollouts")
        check_out(gif, (".gif",))
    all_maps = read_maps(maps_path)
    graphs = read_routers(routers_path) if routers_path else None
    if rollouts_path is not None:
        rolled, root = read_rollouts(rollouts_path)
        check_made_from(rollouts_path, root.get("inputs"), "maps", maps_path)
        if routers_path:
            check_made_from(rollouts_path, root.get("inputs"), "routers", routers_path)
        eps, by_id = rd.pick_episodes(rolled, all_maps, episode_ids, cfg.render.max_maps,
                                      str(rollouts_path), str(maps_path))
        atomic_write_bytes(out, rd.render_trajectories(eps, by_id, graphs, dpi=cfg.render.dpi))
        typer.echo(f"wrote {out} ({len(eps)} episodes)")
        if gif is not None:
            atomic_write_bytes(gif, rd.render_gif(eps[0], by_id[eps[0].map_id]))
            typer.echo(f"wrote {gif} (episode {eps[0].episode_id})")
        return
    chosen = rd.pick_maps(all_maps, map_ids, cfg.render.max_maps, str(maps_path))
    atomic_write_bytes(out, rd.render_maps(chosen, graphs, dpi=cfg.render.dpi))
    typer.echo(f"wrote {out} ({len(chosen)} maps)")


@app.command("inspect")
@handle_errors
def inspect(file: Path = typer.Argument(..., help="Any gnnnav artefact (.h5) or GNN checkpoint (.pt).")):
    """Show an artefact's schema, version, provenance and a summary of its contents."""
    from stages.evaluate.inspect import summarize, summarize_checkpoint

    if file.suffix == ".pt":
        rows = summarize_checkpoint(file)
    else:
        prov, rows = summarize(file)
        inputs = prov.get("inputs") or {}
        rows = [("schema", f"{prov.get('schema')} v{prov.get('schema_version')}"),
                ("gnnnav_version", prov.get("gnnnav_version", "(missing)")),
                ("config_sha256", prov.get("config_sha256", "(missing)")),
                ("inputs", ", ".join(f"{k}={v[:12]}" for k, v in inputs.items()) if inputs else "(none)")] + rows
    typer.echo(f"{file}")
    for label, value in rows:
        typer.echo(f"  {label:<26} {value}")
