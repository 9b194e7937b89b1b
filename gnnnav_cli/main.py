"""The root `gnnnav` command."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from gnnnav_cli import configcmd, evaluate, expert, instances, learn, maps, modulator, routers
from gnnnav_cli.common import ConfigOpt, check_out, config, handle_errors
from stages.errors import GnnnavError

app = typer.Typer(
    no_args_is_help=True,
    add_completion=False,
    help="gnnnav: decentralized unlabeled multi-robot navigation with GNNs (staged pipeline of HDF5 artefacts).",
)


def _version(show: bool) -> None:
    if show:
        from stages.artefacts import GNNNAV_VERSION

        typer.echo(f"gnnnav {GNNNAV_VERSION}")
        raise typer.Exit()


@app.callback()
def main(version: bool = typer.Option(False, "--version", callback=_version, is_eager=True, help="Print the version and exit.")):
    """gnnnav: decentralized unlabeled multi-robot navigation with GNNs (staged pipeline of HDF5 artefacts)."""


app.add_typer(maps.app, name="maps")
app.add_typer(configcmd.app, name="config")
app.add_typer(routers.app, name="routers")
app.add_typer(instances.app, name="instances")
app.add_typer(expert.app, name="expert")
app.add_typer(expert.rollouts_app, name="rollouts")
app.command("metrics")(handle_errors(expert.metrics))
app.add_typer(learn.dataset_app, name="dataset")
app.add_typer(modulator.app, name="modulator")
app.command("dagger")(learn.dagger)
app.command("train")(learn.train)
app.command("reread")(learn.reread)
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
    from stages.artefacts import atomic_write_bytes, read_maps, read_rollouts, read_routers
    from stages.artefacts.belong import check_inputs
    from stages.evaluate import render as rd

    cfg = config(config_path)
    check_out(out, (".png",), [maps_path, routers_path, rollouts_path])
    if gif is not None:
        if rollouts_path is None:
            raise GnnnavError("--gif needs --rollouts")
        check_out(gif, (".gif",), [maps_path, routers_path, rollouts_path, out])
    check_inputs(cfg, maps=maps_path, routers=routers_path, rollouts=rollouts_path)
    all_maps = read_maps(maps_path)
    graphs = read_routers(routers_path) if routers_path else None
    if rollouts_path is not None:
        rolled, _ = read_rollouts(rollouts_path)
        eps, by_id = rd.pick_episodes(rolled, all_maps, episode_ids, cfg.render.max_maps,
                                      str(rollouts_path), str(maps_path))
        atomic_write_bytes(out, rd.render_trajectories(eps, by_id, graphs, dpi=cfg.render.dpi))
        typer.echo(f"wrote {out} ({len(eps)} episodes)")
        if gif is not None:
            atomic_write_bytes(gif, rd.render_gif(eps[0], by_id[eps[0].map_id], graphs.get(eps[0].map_id) if graphs else None))
            typer.echo(f"wrote {gif} (episode {eps[0].episode_id})")
        return
    chosen = rd.pick_maps(all_maps, map_ids, cfg.render.max_maps, str(maps_path))
    atomic_write_bytes(out, rd.render_maps(chosen, graphs, dpi=cfg.render.dpi))
    typer.echo(f"wrote {out} ({len(chosen)} maps)")


@app.command("view")
@handle_errors
def view(
    rollouts_path: Path = typer.Argument(..., help="Rollouts file (.h5)."),
    maps_path: Path = typer.Option(..., "--maps", help="Maps file of those rollouts (.h5)."),
    out: Path = typer.Option(..., "--out", help="HTML page to write (.html)."),
    routers_path: Optional[Path] = typer.Option(None, "--routers", help="Routers file: draw the router graph."),
    episode_id: Optional[str] = typer.Option(None, "--episode", help="Episode to show; default the first failed one, else the first."),
    compare: Optional[Path] = typer.Option(None, "--compare", help="A second rollouts file with the same instance (e.g. expert.h5): side by side."),
):
    """One episode as a self-contained interactive HTML page (slider, layers, hover); no network needed."""
    import numpy as np

    from stages.artefacts import atomic_write_text, check_made_from, read_maps, read_rollouts, read_routers
    from stages.artefacts.belong import check_inputs
    from stages.evaluate.viewer import viewer_html

    check_out(out, (".html",), [rollouts_path, maps_path, routers_path, compare])
    eps, _ = read_rollouts(rollouts_path)
    if not eps:
        raise GnnnavError(f"{rollouts_path}: the file holds no episodes")
    check_inputs(None, maps=maps_path, routers=routers_path, rollouts=rollouts_path)
    by_id = {e.episode_id: e for e in eps}
    if episode_id is None:
        episode_id = next((e.episode_id for e in eps if not e.success), eps[0].episode_id)
    if episode_id not in by_id:
        raise GnnnavError(f"{rollouts_path}: no episode {episode_id} (ids run {eps[0].episode_id}..{eps[-1].episode_id})")
    ep = by_id[episode_id]
    runs = [(ep.policy, ep)]
    if compare is not None:
        other, other_root = read_rollouts(compare)
        check_made_from(compare, other_root.get("inputs"), maps=maps_path)
        twin = next((e for e in other if e.episode_id == episode_id), None)
        if twin is None or twin.map_id != ep.map_id or not np.array_equal(twin.targets, ep.targets):
            raise GnnnavError(f"{compare}: no episode {episode_id} on map {ep.map_id} with the same targets; "
                              "compare rollouts of the same instances (one evaluation's gnn.h5 and expert.h5)")
        runs.append((twin.policy, twin))
    maps = {m.map_id: m for m in read_maps(maps_path)}
    if ep.map_id not in maps:
        raise GnnnavError(f"{maps_path}: no map {ep.map_id}, which episode {episode_id} uses")
    graph = read_routers(routers_path).get(ep.map_id) if routers_path is not None else None
    atomic_write_text(out, viewer_html(runs, maps[ep.map_id], graph))
    typer.echo(f"wrote {out} (episode {episode_id}, {' vs '.join(label for label, _ in runs)}, {out.stat().st_size / 1e6:.2f} MB)")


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
                ("numpy_simd", prov.get("numpy_simd", "(not recorded)")),
                ("config_sha256", prov.get("config_sha256", "(missing)")),
                ("inputs", ", ".join(f"{k}={v[:12]}" for k, v in inputs.items()) if inputs else "(none)")] + rows
    typer.echo(f"{file}")
    for label, value in rows:
        typer.echo(f"  {label:<26} {value}")
