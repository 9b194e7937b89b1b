"""`gnnnav modulator ...`: the learned modulator N_M's dataset and training (the end-to-end mode)."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Optional

import typer

from gnnnav_cli.common import DEFAULT_CONFIG, ConfigOpt, check_out, check_seed, config, handle_errors, parse_shard, progress, torch_threads
from stages.artefacts import read_maps, read_routers, sha256_file, sha256_json
from stages.artefacts.belong import check_inputs
from stages.errors import GnnnavError

app = typer.Typer(no_args_is_help=True, help="The learned modulator N_M (end-to-end mode): dataset and training.")


@app.command("dataset")
@handle_errors
def dataset(
    maps_path: Path = typer.Option(..., "--maps", help="Training maps (.h5)."),
    routers_path: Path = typer.Option(..., "--routers", help="Their routers file (.h5)."),
    out: Path = typer.Option(..., "--out", help="Modulator dataset to write (.h5)."),
    samples: int = typer.Option(..., "--samples", help="Samples to keep, e.g. 1500000 (the paper's 1.5 M)."),
    robots: Optional[str] = typer.Option(None, "--robots", help="Robot counts, cycled per batch (default: 5,15)."),
    seed: Optional[int] = typer.Option(None, "--seed", help="Instance seed (default: nm.seed + 2000, unseen by the GNN's data)."),
    shard: Optional[str] = typer.Option(None, "--shard", help="i/n: this shard's batches only (each shard keeps --samples)."),
    drive: Optional[Path] = typer.Option(None, "--drive", help="N_M checkpoint (.pt) the robots move with (unshielded) while ORCA labels: DAgger for N_M."),
    config_path: Optional[Path] = ConfigOpt,
):
    """Expert rollouts recorded through ORCA: LiDAR scans, preferred and own velocities, ORCA's answer
    (the robots move with ORCA's answer, or with --drive's N_M)."""
    from tqdm import tqdm

    from gnnnav_cli.learn import parse_robots
    from stages.artefacts.modulator_dataset import write_modulator_dataset
    from stages.learn.modulator import collect
    from stages.sim.modulators.learned import load_nm

    cfg = config(config_path)
    check_out(out, (".h5", ".hdf5"), [maps_path, routers_path] + ([drive] if drive else []))
    if samples < 1:
        raise GnnnavError(f"--samples: expected a positive number, got {samples}")
    if cfg.robot.model != "disk":
        raise GnnnavError(f"{config_path or DEFAULT_CONFIG}: robot.model: N_M is learned for disk robots (ORCA labels), "
                          f"got {cfg.robot.model}")
    counts = parse_robots(robots, [5, 15])
    seed = cfg.nm.seed + 2000 if seed is None else seed
    check_seed(seed)
    check_inputs(cfg, maps=maps_path, routers=routers_path)
    reach = cfg.lidar.range or cfg.scenario.sensing_range
    driver = None
    if drive is not None:
        driver = load_nm(drive)
        got = (driver[1]["beams"], driver[1]["range"], driver[1]["speed"], driver[1]["radius"])
        if got != (cfg.lidar.beams, reach, cfg.sim.speed, cfg.robot.radius):
            raise GnnnavError(f"--drive {drive}: N_M of {got[0]} beams, range {got[1]:g}, speed {got[2]:g}, radius {got[3]:g}; "
                              f"this config records {cfg.lidar.beams}, {reach:g}, {cfg.sim.speed:g}, {cfg.robot.radius:g}")
    torch_threads(cfg)  # a driving N_M runs every step: more threads than free cores stall it (30 ms a step, not 1)
    maps, graphs = read_maps(maps_path), read_routers(routers_path)
    bar = tqdm(total=samples, desc="modulator samples", file=sys.stderr, disable=None, leave=False)
    data, ran = collect(cfg, maps, graphs, counts, samples, seed, parse_shard(shard), lambda got: bar.update(min(got, samples) - bar.n),
                        driver)
    bar.close()
    attrs = {"beams": cfg.lidar.beams, "range": reach, "speed": cfg.sim.speed, "radius": cfg.robot.radius,
             "robots": ",".join(map(str, counts)), "episodes": ran, "seed": seed, "shard": shard or "0/1",
             "driver": "orca" if drive is None else "learned"}
    inputs = {"maps": str(maps_path), "routers": str(routers_path)} | ({"drive": str(drive)} if drive else {})
    write_modulator_dataset(out, data, sha256_json(cfg.sections("robot", "scenario", "sim", "orca", "capt", "lidar", "nm")),
                            inputs, attrs)
    by = "ORCA" if drive is None else f"N_M {drive}"
    typer.echo(f"wrote {len(data['label'])} samples ({ran} expert episodes moved by {by}, {cfg.lidar.beams} beams, range {reach:g}) to {out}")


@app.command("train")
@handle_errors
def train(
    datasets: list[Path] = typer.Option(..., "--dataset", help="Modulator dataset(s) (.h5; repeat for shards)."),
    out: Path = typer.Option(..., "--out", help="N_M checkpoint to write (.pt); an existing one of the same data resumes."),
    epochs: Optional[int] = typer.Option(None, "--epochs", help="Epochs in all (default: nm.epochs)."),
    safety: Optional[float] = typer.Option(None, "--safety", help="Weight of the loss on closing faster than the shield allows "
                                           "(default: nm.safety)."),
    config_path: Optional[Path] = ConfigOpt,
):
    """Supervised training of N_M on ORCA's answers (L2, plus nm.safety times the closing speed beyond the
    shield's rule); prints the held-out error (median, p95) and how often N_M and ORCA break the rule."""
    from dataclasses import replace

    import numpy as np
    import torch

    from stages.artefacts.modulator_dataset import read_modulator_dataset
    from stages.learn.modulator import Excess, errors, inputs_of, split, train_nm, unsafe_share
    from stages.sim.modulators.learned import NMNet, load_nm, save_nm

    cfg = config(config_path)
    if safety is not None:
        if not (np.isfinite(safety) and safety >= 0):
            raise GnnnavError(f"--safety: expected a number >= 0, got {safety}")
        cfg = replace(cfg, nm=replace(cfg.nm, safety=safety))
    check_out(out, (".pt",), datasets)
    torch_threads(cfg)
    parts = [read_modulator_dataset(d) for d in datasets]
    first = parts[0][1]
    for d, (_, prov) in zip(datasets[1:], parts[1:]):
        if any(prov.get(k) != first.get(k) for k in ("beams", "range", "speed", "radius")):
            raise GnnnavError(f"{d}: another LiDAR or robot than {datasets[0]} (beams, range, speed, radius); train on one kind")
    data = {k: np.concatenate([p[0][k] for p in parts]) for k in parts[0][0]}
    beams, reach, speed = int(first["beams"]), float(first["range"]), float(first["speed"])
    x, y = inputs_of(data, speed, reach)
    tr, ho = split(len(y), cfg.nm.seed)
    data_sha = sha256_json(sorted(sha256_file(d) for d in datasets))
    torch.manual_seed(cfg.nm.seed)
    net = NMNet(beams, cfg.nm.hidden, cfg.nm.layers)
    opt = torch.optim.Adam(net.parameters(), lr=cfg.nm.lr)
    start, total = 0, cfg.nm.epochs if epochs is None else epochs
    if out.exists():
        old, meta = load_nm(out)
        if meta.get("data_sha256") != data_sha or (meta["hidden"], meta["layers"], meta.get("safety", 0.0),
                                                     meta.get("safety_clearance", 0.5)) != (
                cfg.nm.hidden, cfg.nm.layers, cfg.nm.safety, cfg.nm.safety_clearance):
            raise GnnnavError(f"--out {out}: an N_M of other data, another network or another nm.safety or safety_clearance; "
                              "use another --out or delete it")
        net.load_state_dict(old.state_dict())
        opt.load_state_dict(meta["optimizer"])
        start = meta["epoch"] + 1
        typer.echo(f"resuming {out} after epoch {meta['epoch']}")
    radius = float(first["radius"])
    excess = Excess(beams, reach, radius, speed, cfg.nm.safety_clearance)
    meta = {"beams": beams, "range": reach, "speed": speed, "radius": radius, "hidden": cfg.nm.hidden,
            "layers": cfg.nm.layers, "samples": int(len(y)), "data_sha256": data_sha, "safety": cfg.nm.safety,
            "safety_clearance": cfg.nm.safety_clearance}

    def checkpoint(epoch, loss):
        err = errors(net, x[ho], y[ho], speed)
        save_nm(out, net, opt, meta | {"epoch": epoch, "loss": loss, "heldout_median": float(np.median(err)),
                                        "heldout_p95": float(np.percentile(err, 95))})

    losses = train_nm(cfg, x[tr], y[tr], net, opt, excess, start, total, progress, checkpoint)
    if not losses and start >= total:
        typer.echo(f"{out}: already trained for {start} epochs")
    err = errors(net, x[ho], y[ho], speed)
    mine, orcas = unsafe_share(net, x[ho], y[ho], Excess(beams, reach, radius, speed))  # the shield's own clearance
    typer.echo(f"wrote {out}: {len(tr)} training / {len(ho)} held-out samples; loss {losses[-1] if losses else float('nan'):.5f}; "
               f"held-out |N_M - ORCA| median {np.median(err):.3f}, p95 {np.percentile(err, 95):.3f} (speed {speed:g} per step); "
               f"closing faster than the shield allows: N_M {mine:.3f}, ORCA {orcas:.3f} of the held-out samples")
