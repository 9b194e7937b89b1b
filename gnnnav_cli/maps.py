"""`gnnnav maps ...`: generate or import scenes."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from gnnnav_cli.common import (DEFAULT_CONFIG, ConfigOpt, ExecutorOpt, SchedulerOpt, WorkersOpt, check_out, check_seed, config, executor,
                               handle_errors, progress)
from stages.scenes import maps as maps_stage
from stages.artefacts import atomic_write_text, map_id, sha256_json, write_maps
from stages.config import MapSetConfig
from stages.errors import GnnnavError

app = typer.Typer(no_args_is_help=True, help="Generate or import maps (scenes with polygon obstacles).")


@app.command("generate")
@handle_errors
def generate(
    out: Path = typer.Option(..., "--out", help="Maps file to write (.h5)."),
    set_name: Optional[str] = typer.Option(None, "--set", help="Named set from maps.sets in the config (kind, count, seed, overrides)."),
    kind: Optional[str] = typer.Option(None, "--kind", help="grid (axis-aligned, training), irregular (non-convex, test), "
                                       "or a MovingAI-style grid: random, rooms, maze, game."),
    count: Optional[int] = typer.Option(None, "--count", help="Number of maps."),
    seed: Optional[int] = typer.Option(None, "--seed", help="Seed of the set (overrides the config)."),
    executor_name: Optional[str] = ExecutorOpt,
    scheduler: Optional[str] = SchedulerOpt,
    workers: Optional[int] = WorkersOpt,
    config_path: Optional[Path] = ConfigOpt,
):
    """Generate seeded scenes whose configuration free space is connected and roomy enough."""
    cfg = config(config_path)
    check_out(out, (".h5", ".hdf5"))
    cfg, kind, count, seed, spec = _resolve(cfg, config_path, set_name, kind, count, seed)
    if kind == "files":
        _write_imported(out, [(config_path or DEFAULT_CONFIG).parent / f for f in spec.files], cfg, None)
        return
    from stages.exec import maps_tasks, run_maps_task

    maps_stage.check_set(cfg, kind, count)
    with executor(cfg, executor_name, scheduler, workers) as ex:
        maps = [m for part in ex.map(run_maps_task, maps_tasks(cfg, kind, count, seed), progress, f"maps ({kind})") for m in part]
    effective = cfg.sections("robot", "maps", "imports") | {"generate": {"kind": kind, "count": count, "seed": seed}}
    write_maps(out, maps, sha256_json(effective))
    typer.echo(f"wrote {len(maps)} {kind} maps to {out}")


@app.command("grid")
@handle_errors
def grid(
    out: Path = typer.Option(..., "--out", help="Folder to write the MovingAI .map files into."),
    set_name: Optional[str] = typer.Option(None, "--set", help="Named set from maps.sets in the config (a random, rooms, maze or game kind)."),
    kind: Optional[str] = typer.Option(None, "--kind", help="random, rooms, maze or game."),
    count: Optional[int] = typer.Option(None, "--count", help="Number of maps."),
    seed: Optional[int] = typer.Option(None, "--seed", help="Seed of the set (overrides the config)."),
    config_path: Optional[Path] = ConfigOpt,
):
    """Write MovingAI benchmark-style grids as .map files (the grids `maps generate` imports for the same set)."""
    from stages.scenes.gridmaps import to_movingai

    cfg = config(config_path)
    cfg, kind, count, seed, _spec = _resolve(cfg, config_path, set_name, kind, count, seed)
    grids = maps_stage.grids(cfg, kind, count, seed)
    out.mkdir(parents=True, exist_ok=True)
    for i, g in enumerate(grids):
        atomic_write_text(out / f"{set_name or kind}-{map_id(i)}.map", to_movingai(g))
    typer.echo(f"wrote {len(grids)} {kind} .map files ({g.shape[1]} x {g.shape[0]} cells) to {out}/")


def _resolve(cfg, config_path, set_name, kind, count, seed):
    """(config with the set's overrides, kind, count, seed, set) from --set and the options that override it."""
    spec = MapSetConfig()
    if set_name is not None:
        if set_name not in cfg.maps.sets:
            known = ", ".join(sorted(cfg.maps.sets)) or "none"
            raise GnnnavError(f"{config_path or DEFAULT_CONFIG}: maps.sets has no set '{set_name}' (known: {known})")
        spec = cfg.maps.sets[set_name]
        kind, count, seed = kind or spec.kind, count if count is not None else spec.count, seed if seed is not None else spec.seed
    kind, count, seed = kind or "grid", count if count is not None else 8, seed if seed is not None else cfg.seed
    check_seed(seed)
    return maps_stage.for_set(cfg, spec), kind, count, seed, spec


@app.command("import")
@handle_errors
def import_(
    files: list[Path] = typer.Argument(..., help="MovingAI .map, ROS map_server .yaml, or polygon .yaml/.json files."),
    out: Path = typer.Option(..., "--out", help="Maps file to write (.h5)."),
    scale: Optional[float] = typer.Option(None, "--scale", help="Units per grid cell (default: imports.cell_size; ROS: imports.ros_units_per_meter x resolution)."),
    config_path: Optional[Path] = ConfigOpt,
):
    """Import maps drawn elsewhere: blocked cells become merged polygons."""
    cfg = config(config_path)
    check_out(out, (".h5", ".hdf5"), files)
    if scale is not None and scale <= 0:
        raise GnnnavError(f"--scale: expected a positive number, got {scale}")
    _write_imported(out, files, cfg, scale)


def _write_imported(out: Path, files: list[Path], cfg, scale: float | None) -> None:
    """Import ``files`` (``maps import``, or a set of kind files) and write them as one maps file."""
    from stages.scenes.imports import import_files

    maps = import_files(files, cfg.imports, scale)
    maps_stage.check_sides(maps, cfg, ", ".join(map(str, files)))
    inputs = {f"file{i}:{f.name}": str(f) for i, f in enumerate(files)}
    write_maps(out, maps, sha256_json(cfg.sections("robot", "imports") | {"scale": scale}), inputs)
    typer.echo(f"wrote {len(maps)} imported maps to {out}")


@app.command("sets")
@handle_errors
def sets(
    names_only: bool = typer.Option(False, "--names", help="Only the set names, space-separated (for make)."),
    config_path: Optional[Path] = ConfigOpt,
):
    """List the named sets of maps.sets in the config (kind, count, seed, overrides)."""
    cfg = config(config_path)
    if names_only:
        typer.echo(" ".join(cfg.maps.sets))
        return
    for name, s in cfg.maps.sets.items():
        if s.kind == "files":
            typer.echo(f"{name}: files {', '.join(s.files)}")
            continue
        extra = {k: v for k, v in vars(s).items() if k not in ("kind", "count", "seed", "files") and v is not None}
        typer.echo(f"{name}: {s.kind}, {s.count} maps, seed {s.seed}" + "".join(f", {k} {v}" for k, v in extra.items()))


@app.command("merge")
@handle_errors
def merge(
    files: list[Path] = typer.Argument(..., help="Maps files (.h5) to join, in order."),
    out: Path = typer.Option(..., "--out", help="Maps file to write (.h5); map ids are renumbered 000000, 000001, ..."),
    interleave: bool = typer.Option(False, "--interleave", help="One map from each file in turn (a file that runs out "
                                    "drops out), not file after file: with K files of equal length and learn.robot_mix "
                                    "of a multiple of K counts, count i always lands on a map of file i % K."),
):
    """Join maps files into one (e.g. a training set that mixes scene sizes or kinds)."""
    from stages.artefacts import read_maps

    check_out(out, (".h5", ".hdf5"), files)
    per_file = [read_maps(f) for f in files]
    maps = ([m for i in range(max(map(len, per_file), default=0)) for ms in per_file if i < len(ms) for m in ms[i:i + 1]]
            if interleave else [m for ms in per_file for m in ms])
    for i, m in enumerate(maps):
        m.map_id = map_id(i)
    inputs = {f"maps{i}:{f.name}": str(f) for i, f in enumerate(files)}
    how = {"merge": [str(f) for f in files]} | ({"interleave": True} if interleave else {})  # plain merges keep their hash
    write_maps(out, maps, sha256_json(how), inputs)
    typer.echo(f"wrote {len(maps)} maps from {len(files)} files to {out}")
