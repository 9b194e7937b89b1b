"""The root `gnnnav` command."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from gnnnav_cli import maps, routers
from gnnnav_cli.common import ConfigOpt, check_out, config, handle_errors
from stages.errors import GnnnavError

app = typer.Typer(
    no_args_is_help=True,
    add_completion=False,
    help="gnnnav: decentralized unlabeled multi-robot navigation with GNNs (staged pipeline of HDF5 artefacts).",
)
app.add_typer(maps.app, name="maps")
app.add_typer(routers.app, name="routers")


@app.command("render")
@handle_errors
def render(
    maps_path: Path = typer.Option(..., "--maps", help="Maps file (.h5)."),
    out: Path = typer.Option(..., "--out", help="PNG to write."),
    routers_path: Optional[Path] = typer.Option(None, "--routers", help="Routers file: draw skeleton, triangles, routers, edges."),
    map_ids: Optional[list[str]] = typer.Option(None, "--map-id", help="Map to draw (repeatable); default the first render.max_maps."),
    config_path: Path = ConfigOpt,
):
    """Draw maps (and their router graphs) to a PNG."""
    from stages.artefacts import atomic_write_bytes, read_maps, read_routers
    from stages.render import render_maps

    cfg = config(config_path)
    check_out(out, (".png",))
    all_maps = read_maps(maps_path)
    if map_ids:
        by_id = {m.map_id: m for m in all_maps}
        missing = [i for i in map_ids if i not in by_id]
        if missing:
            raise GnnnavError(f"{maps_path}: no map with id {missing[0]} (ids run {all_maps[0].map_id}..{all_maps[-1].map_id})")
        chosen = [by_id[i] for i in map_ids]
    else:
        chosen = all_maps[: cfg.render.max_maps]
    graphs = read_routers(routers_path) if routers_path else None
    atomic_write_bytes(out, render_maps(chosen, graphs, dpi=cfg.render.dpi))
    typer.echo(f"wrote {out} ({len(chosen)} maps)")


@app.command("inspect")
@handle_errors
def inspect(file: Path = typer.Argument(..., help="Any gnnnav artefact (.h5).")):
    """Show an artefact's schema, version, provenance and a summary of its contents."""
    from stages.inspect import summarize

    prov, rows = summarize(file)
    typer.echo(f"{file}")
    typer.echo(f"  {'schema':<26} {prov.get('schema')} v{prov.get('schema_version')}")
    typer.echo(f"  {'gnnnav_version':<26} {prov.get('gnnnav_version', '(missing)')}")
    typer.echo(f"  {'config_sha256':<26} {prov.get('config_sha256', '(missing)')}")
    inputs = prov.get("inputs") or {}
    typer.echo(f"  {'inputs':<26} " + (", ".join(f"{k}={v[:12]}" for k, v in inputs.items()) if inputs else "(none)"))
    for label, value in rows:
        typer.echo(f"  {label:<26} {value}")
