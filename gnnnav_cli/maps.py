"""`gnnnav maps ...`: generate or import scenes."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from gnnnav_cli.common import DEFAULT_CONFIG, ConfigOpt, check_out, config, handle_errors, progress
from stages.scenes import maps as maps_stage
from stages.artefacts import sha256_json, write_maps
from stages.errors import GnnnavError

app = typer.Typer(no_args_is_help=True, help="Generate or import maps (scenes with polygon obstacles).")


@app.command("generate")
@handle_errors
def generate(
    out: Path = typer.Option(..., "--out", help="Maps file to write (.h5)."),
    set_name: Optional[str] = typer.Option(None, "--set", help="Named set from maps.sets in the config (kind, count, seed)."),
    kind: Optional[str] = typer.Option(None, "--kind", help="grid (axis-aligned, training) or irregular (non-convex, test)."),
    count: Optional[int] = typer.Option(None, "--count", help="Number of maps."),
    seed: Optional[int] = typer.Option(None, "--seed", help="Seed of the set (overrides the config)."),
    config_path: Optional[Path] = ConfigOpt,
):
    """Generate seeded scenes whose configuration free space is connected and roomy enough."""
    cfg = config(config_path)
    check_out(out, (".h5", ".hdf5"))
    if set_name is not None:
        if set_name not in cfg.maps.sets:
            known = ", ".join(sorted(cfg.maps.sets)) or "none"
            raise GnnnavError(f"{config_path or DEFAULT_CONFIG}: maps.sets has no set '{set_name}' (known: {known})")
        base = cfg.maps.sets[set_name]
        kind, count, seed = kind or base.kind, count if count is not None else base.count, seed if seed is not None else base.seed
    kind, count, seed = kind or "grid", count if count is not None else 8, seed if seed is not None else cfg.seed
    maps = maps_stage.generate(cfg, kind, count, seed, progress)
    effective = cfg.sections("robot", "maps") | {"generate": {"kind": kind, "count": count, "seed": seed}}
    write_maps(out, maps, sha256_json(effective))
    typer.echo(f"wrote {len(maps)} {kind} maps to {out}")


@app.command("import")
@handle_errors
def import_(
    files: list[Path] = typer.Argument(..., help="MovingAI .map, ROS map_server .yaml, or polygon .yaml/.json files."),
    out: Path = typer.Option(..., "--out", help="Maps file to write (.h5)."),
    scale: Optional[float] = typer.Option(None, "--scale", help="Units per grid cell (default: imports.cell_size; ROS: imports.ros_units_per_meter x resolution)."),
    config_path: Optional[Path] = ConfigOpt,
):
    """Import maps drawn elsewhere: blocked cells become merged polygons."""
    from stages.scenes.imports import import_files

    cfg = config(config_path)
    check_out(out, (".h5", ".hdf5"))
    if scale is not None and scale <= 0:
        raise GnnnavError(f"--scale: expected a positive number, got {scale}")
    maps = import_files(files, cfg.imports, scale)
    inputs = {f"file{i}:{f.name}": str(f) for i, f in enumerate(files)}
    write_maps(out, maps, sha256_json(cfg.sections("robot", "imports") | {"scale": scale}), inputs)
    typer.echo(f"wrote {len(maps)} imported maps to {out}")
