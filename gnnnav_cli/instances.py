"""`gnnnav instances ...`: the starts and targets of a run as a file (MovingAI .scen, your own, or the seeded ones)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from gnnnav_cli.common import ConfigOpt, check_out, check_seed, config, handle_errors
from stages.artefacts import read_maps
from stages.artefacts.instances import write_instances
from stages.errors import GnnnavError
from stages.sim import instances as inst_stage

app = typer.Typer(no_args_is_help=True, help="Instances (every episode's starts and targets) for --instances of expert "
                  "rollout, rollout and evaluate.")


@app.command("import")
@handle_errors
def import_(
    files: list[Path] = typer.Argument(..., help="MovingAI scenario files (.scen, version 1: one episode each, its first "
                                       "--robots rows), or one YAML / JSON file of your own starts and targets."),
    maps_path: Path = typer.Option(..., "--maps", help="Maps file the instances are on (.h5; for .scen, maps imported from "
                                   "the .map files the rows name)."),
    out: Path = typer.Option(..., "--out", help="Instances file to write (.h5)."),
    robots: Optional[int] = typer.Option(None, "--robots", help="Robots per episode (.scen: required; YAML / JSON: "
                                         "checked if given)."),
    config_path: Optional[Path] = ConfigOpt,
):
    """Read instances: rows off the map, within an obstacle's clearance or too close together are refused, naming the row."""
    cfg = config(config_path)
    check_out(out, (".h5", ".hdf5"), [maps_path, *files])
    maps = read_maps(maps_path)
    kinds = {f.suffix.lower() for f in files}
    if kinds == {".scen"}:
        if robots is None:
            raise GnnnavError("--robots: needed with .scen files (how many of each file's rows make its episode)")
        inst = inst_stage.from_scen(cfg, files, maps, robots)
    elif kinds <= {".yaml", ".yml", ".json"} and len(files) == 1:
        inst = inst_stage.from_user(cfg, files[0], maps, robots)
    else:
        raise GnnnavError(f"{files[0]}: expected MovingAI .scen files or one .yaml / .json file of starts and targets, "
                          f"got {', '.join(sorted(kinds))}")
    write_instances(out, inst, cfg, maps_path)
    typer.echo(f"wrote {len(inst.episodes)} episodes of {inst.robots} robots to {out} ({inst.source})")


@app.command("generate")
@handle_errors
def generate(
    maps_path: Path = typer.Option(..., "--maps", help="Maps file (.h5): episode e is on map e % count."),
    out: Path = typer.Option(..., "--out", help="Instances file to write (.h5)."),
    robots: int = typer.Option(..., "--robots", help="Robots per episode."),
    episodes: Optional[int] = typer.Option(None, "--episodes", help="Episodes (default: rollout.episodes)."),
    seed: Optional[int] = typer.Option(None, "--seed", help="Instance seed (default: rollout.seed)."),
    config_path: Optional[Path] = ConfigOpt,
):
    """Write the seeded instances a rollout draws without --instances (the same starts and targets)."""
    cfg = config(config_path)
    check_out(out, (".h5", ".hdf5"), [maps_path])
    n_ep = cfg.rollout.episodes if episodes is None else episodes
    seed = cfg.rollout.seed if seed is None else seed
    check_seed(seed)
    if n_ep < 1 or robots < 1:
        raise GnnnavError(f"--{'episodes' if n_ep < 1 else 'robots'}: expected a positive number")
    inst = inst_stage.generate(cfg, read_maps(maps_path), robots, list(range(n_ep)), seed)
    write_instances(out, inst, cfg, maps_path)
    typer.echo(f"wrote {n_ep} episodes of {robots} robots to {out} ({inst.source})")
