"""`gnnnav dagger`, `gnnnav train`, `gnnnav dataset build` and `gnnnav rollout`."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import typer

from gnnnav_cli.common import (ConfigOpt, ExecutorOpt, InstancesOpt, ModulatorCkptOpt, ModulatorOpt, SchedulerOpt, ShieldOpt, Tally, WorkersOpt, check_out,
                               check_out_dir, check_seed, config, default_model, executor, handle_errors, parse_shard, progress, torch_threads, warn_cut,
                               with_modulator)
from stages.artefacts import read_maps, read_rollouts, read_routers, sha256_file, sha256_json, write_rollouts
from stages.artefacts.belong import check_inputs
from stages.errors import GnnnavError

def parse_robots(text: Optional[str], default: list[int]) -> list[int]:
    if text is None:
        return list(default)
    try:
        counts = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise GnnnavError(f"--robots: expected comma-separated integers such as 3,5,7, got '{text}'") from None
    if not counts or min(counts) < 1:
        raise GnnnavError(f"--robots: need positive robot counts, got '{text}'")
    return counts


dataset_app = typer.Typer(no_args_is_help=True, help="Imitation datasets (every H0 steps of rollouts).")


def _plans(cfg, maps, graphs):
    from stages.scenes.plan import plan_map

    missing = [m.map_id for m in maps if m.map_id not in graphs]
    if missing:
        raise GnnnavError(f"routers file has no graph for map {missing[0]}; rebuild it with gnnnav routers build")
    return {m.map_id: plan_map(m, graphs[m.map_id], cfg.robot.radius, cfg.orca.buffer) for m in maps}


@handle_errors
def dagger(
    maps_path: Path = typer.Option(..., "--maps", help="Training maps (.h5)."),
    routers_path: Path = typer.Option(..., "--routers", help="Their routers file (.h5)."),
    out: Path = typer.Option(..., "--out", help="Run folder: checkpoint.pt, dataset.h5, train_log.jsonl, loss.png."),
    rounds: Optional[int] = typer.Option(None, "--rounds", help="DAgger rounds I after pre-training (default: learn.rounds)."),
    start_from: Optional[Path] = typer.Option(None, "--from", help="A new run starts from this checkpoint's weights "
                                              "(fine-tuning a model on other maps), not from fresh ones."),
    modulator_name: Optional[str] = ModulatorOpt,
    modulator_checkpoint: Optional[Path] = ModulatorCkptOpt,
    shield: Optional[bool] = ShieldOpt,
    executor_name: Optional[str] = ExecutorOpt,
    scheduler: Optional[str] = SchedulerOpt,
    workers: Optional[int] = WorkersOpt,
    config_path: Optional[Path] = ConfigOpt,
):
    """Train the GNN: supervised pre-training on D expert episodes, then DAgger rounds (Algorithm 3).

    Resumable: a run folder with a checkpoint continues after its last round."""
    from stages.learn.dagger import dagger as run_dagger

    cfg, _ = with_modulator(config(config_path), modulator_name, modulator_checkpoint, shield)  # the end-to-end mode's second phase
    check_out_dir(out, [maps_path, routers_path, start_from, modulator_checkpoint])
    rounds = cfg.learn.rounds if rounds is None else rounds
    if rounds < 0:
        raise GnnnavError(f"--rounds: expected 0 or more, got {rounds}")
    check_inputs(cfg, maps=maps_path, routers=routers_path)
    maps = read_maps(maps_path)
    graphs = read_routers(routers_path)
    torch_threads(cfg)
    with executor(cfg, executor_name, scheduler, workers) as ex:
        ran = run_dagger(cfg, maps, graphs, _plans(cfg, maps, graphs), out, rounds, progress, typer.echo, sha256_file(maps_path),
                         None if ex.name == "local" else ex, (str(maps_path), str(routers_path)), start_from)
    if ran == 0:
        (out / "checkpoint.pt").touch()  # up to date with its inputs: make need not run it again
    typer.echo(f"checkpoint: {out / 'checkpoint.pt'}  log: {out / 'train_log.jsonl'}  curve: {out / 'loss.png'}")


@handle_errors
def train(
    dataset: Path = typer.Option(..., "--dataset", help="Dataset file (.h5)."),
    out: Path = typer.Option(..., "--out", help="Checkpoint to write (.pt)."),
    epochs: Optional[int] = typer.Option(None, "--epochs", help="Epochs (default: learn.epochs)."),
    checkpoint: Optional[Path] = typer.Option(None, "--checkpoint", help="Start from these weights instead of fresh ones."),
    config_path: Optional[Path] = ConfigOpt,
):
    """Supervised training of the GNN on an existing dataset (Eq. 3)."""
    from stages.artefacts import read_dataset
    from stages.artefacts.checkpoint import load_checkpoint, save_checkpoint
    from stages.learn.train import train

    cfg = config(config_path)
    check_out(out, (".pt",), [dataset, checkpoint])
    torch_threads(cfg)
    data, _ = read_dataset(dataset)
    if not data:
        raise GnnnavError(f"{dataset}: the file holds no episodes")
    start = load_checkpoint(checkpoint) if checkpoint is not None else None
    model, opt, losses = train(cfg, data, cfg.learn.epochs if epochs is None else epochs, start, progress)
    save_checkpoint(out, model, opt, cfg, 0, 1.0, {"dataset_sha256": sha256_file(dataset)})
    typer.echo(f"wrote {out}: loss per epoch {', '.join(f'{x:.4f}' for x in losses)}")


@handle_errors
def reread(
    checkpoint: Path = typer.Argument(..., help="GNN checkpoint (.pt) to copy."),
    out: Path = typer.Option(..., "--out", help="Checkpoint to write (.pt): the same weights."),
    sets: list[str] = typer.Option(..., "--set", help="learn.KEY=VALUE, repeatable: route_target, route_rounds, route_k "
                                   "and the locality bounds (sense_k, router_k, router_robots, target_k, router_targets, "
                                   "route_routers)."),
):
    """A copy of a GNN checkpoint read another way: the route field's target and the locality bounds (e.g. the
    reading the crowd model models/point-crowd.pt was trained from: --set route_target=auction --set sense_k=16 ...;
    models/README.md)."""
    from stages.artefacts.checkpoint import load_checkpoint, reread as reread_checkpoint, write_checkpoint
    from stages.nn.model import model_from_checkpoint

    check_out(out, (".pt",), [checkpoint])
    changes = {}
    for item in sets:
        key, eq, value = item.partition("=")
        key = key.removeprefix("learn.")
        if not eq or not key or not value:
            raise GnnnavError(f"--set {item!r}: expected learn.KEY=VALUE, e.g. route_target=auction")
        changes[key] = value
    ck = reread_checkpoint(load_checkpoint(checkpoint), changes, "--set")
    model_from_checkpoint(ck, str(checkpoint))  # the copy still loads as one network
    write_checkpoint(out, {**ck, "start_from": str(checkpoint), "start_from_sha256": sha256_file(checkpoint), "reread": changes})
    typer.echo(f"wrote {out}: {checkpoint}'s weights with " + ", ".join(f"learn.{k} = {v}" for k, v in changes.items()))


@dataset_app.command("build")
@handle_errors
def build_dataset(
    rollouts: Path = typer.Option(..., "--rollouts", help="Expert rollouts (.h5) with expert_waypoints."),
    maps_path: Path = typer.Option(..., "--maps", help="Maps of those rollouts (.h5)."),
    routers_path: Path = typer.Option(..., "--routers", help="Routers of those maps (.h5)."),
    out: Path = typer.Option(..., "--out", help="Dataset file to write (.h5)."),
    config_path: Optional[Path] = ConfigOpt,
):
    """Down-sample rollouts every H0 steps into a GNN dataset (positions, comm edges, labels)."""
    from stages.artefacts import write_dataset
    from stages.learn.dataset import dataset_attrs, dataset_episode

    cfg = config(config_path)
    check_out(out, (".h5", ".hdf5"), [rollouts, maps_path, routers_path])
    check_inputs(cfg, maps=maps_path, routers=routers_path, rollouts=rollouts)
    eps, _ = read_rollouts(rollouts)
    maps = read_maps(maps_path)
    graphs = read_routers(routers_path)
    plans = _plans(cfg, [m for m in maps if m.map_id in {e.map_id for e in eps}], graphs)
    missing = sorted({e.map_id for e in eps} - set(plans))
    if missing:
        raise GnnnavError(f"{maps_path}: no map {missing[0]}, which the rollouts use")
    data = [dataset_episode(e, plans[e.map_id], graphs[e.map_id], cfg, 0) for e in progress(eps, len(eps), "dataset")]
    write_dataset(out, data, sha256_json(cfg.simulation() | cfg.sections("learn")), {"rollouts": str(rollouts), "maps": str(maps_path), "routers": str(routers_path)},
                  dataset_attrs(cfg))
    typer.echo(f"wrote {len(data)} episodes to {out}")


@handle_errors
def rollout(
    maps_path: Path = typer.Option(..., "--maps", help="Maps file (.h5)."),
    routers_path: Path = typer.Option(..., "--routers", help="Routers file (.h5)."),
    out: Path = typer.Option(..., "--out", help="Rollouts file to write (.h5)."),
    policy: str = typer.Option("gnn", "--policy", help="gnn, expert or greedy (no-communication baseline), or a registered policy."),
    checkpoint: Optional[Path] = typer.Option(None, "--checkpoint", help="Trained model (.pt) for --policy gnn (default: the "
                                              "robot kind's default model, models/README.md)."),
    robots: Optional[str] = typer.Option(None, "--robots", help="Robot counts, e.g. 3,5,7 (default: rollout.robots)."),
    episodes: Optional[int] = typer.Option(None, "--episodes", help="Episodes per robot count (default: rollout.episodes)."),
    seed: Optional[int] = typer.Option(None, "--seed", help="Instance seed (default: rollout.seed): same instances as the expert's."),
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
    """Roll out a policy in the expert's simulator on the same seeded instances (same rollouts schema)."""
    run_rollouts(config_path, maps_path, routers_path, out, policy, checkpoint, robots, episodes, seed, horizon, shard,
                 (executor_name, scheduler, workers), (modulator_name, modulator_checkpoint, shield), instances_path)


def run_options(cfg, robots, episodes, seed, horizon, default_horizon: int, shard, defaults=None):
    """The rollout overrides with their config defaults (``defaults``: a section with robots,
    episodes and seed; the expert's unless given), checked: (counts, episodes, seed, horizon, shard)."""
    defaults = cfg.rollout if defaults is None else defaults
    counts = parse_robots(robots, defaults.robots)
    n_ep = defaults.episodes if episodes is None else episodes
    seed = defaults.seed if seed is None else seed
    horizon = default_horizon if horizon is None else horizon
    if n_ep < 1:
        raise GnnnavError(f"--episodes: expected a positive number, got {n_ep}")
    if horizon < 1:
        raise GnnnavError(f"--horizon: expected a positive number, got {horizon}")
    if horizon > cfg.sim.max_steps:
        raise GnnnavError(f"--horizon: {horizon} is above sim.max_steps = {cfg.sim.max_steps} (trajectories are preallocated "
                          "for the horizon; raise sim.max_steps in the config if you mean it)")
    check_seed(seed)
    return counts, n_ep, seed, horizon, parse_shard(shard)


def run_rollouts(config_path, maps_path, routers_path, out, policy, checkpoint, robots, episodes, seed, horizon, shard,
                 where=(None, None, None), mod=(None, None, None), instances_path=None) -> None:
    """Shared by `gnnnav rollout` and `gnnnav expert rollout` (``where``: --executor, --scheduler, --workers;
    ``mod``: --modulator, --modulator-checkpoint, --shield; ``instances_path``: --instances, whose episodes replace
    --robots / --episodes / --seed)."""
    from stages.exec import rollout_tasks
    from stages.policies import PolicySpec
    from stages.policies.registry import policy_builder
    from stages.sim.instances import shard_episodes

    cfg, nm_input = with_modulator(config(config_path), *mod)
    if policy == "gnn" and checkpoint is None:
        checkpoint = default_model(cfg)
    check_out(out, (".h5", ".hdf5"), [maps_path, routers_path, checkpoint, mod[1], instances_path])
    if policy in ("dagger", "learner"):  # DAgger's training-time mixtures, not policies to evaluate
        raise GnnnavError(f"--policy: {policy} is a policy of gnnnav dagger's training rounds; choose gnn, expert, greedy, "
                          "another registered policy or module:builder")
    policy_builder(policy)  # an unknown name is refused before anything runs
    asked = (robots, episodes, seed)
    counts, n_ep, seed, horizon, sh = run_options(cfg, robots, episodes, seed, horizon, cfg.rollout.horizon, shard)
    check_inputs(cfg, maps=maps_path, routers=routers_path, instances=instances_path)
    ids = shard_episodes(n_ep, sh)
    if instances_path is not None:
        counts, ids, n_ep = given_episodes(instances_path, *asked, sh)
    inputs = {"maps": str(maps_path), "routers": str(routers_path)} | ({"checkpoint": str(checkpoint)} if policy == "gnn" else {}) | nm_input
    inputs |= {} if instances_path is None else {"instances": str(instances_path)}
    if policy == "gnn":
        torch_threads(cfg)
    spec = PolicySpec(policy, str(checkpoint) if policy == "gnn" else None)
    if policy == "gnn":
        from stages.policies import build_policy

        build_policy(spec)  # a bad checkpoint is refused here, before any worker starts
    tasks = rollout_tasks(cfg, maps_path, routers_path, counts, ids, seed, horizon, spec, instances_path)
    run_attrs = {"robots": json.dumps(counts), "seed": seed, "episodes_total": n_ep, "shard": shard or "0/1", "policy": policy}
    tally = Tally(cfg)
    with executor(cfg, *where) as ex:  # each episode written as its batch ends: memory holds one batch, not the run
        write_rollouts(out, tally.passed(ex.stream(tasks, progress)), rollout_hash(cfg, horizon, policy), inputs, run_attrs)
    typer.echo(f"wrote {tally.total} {policy} episodes to {out}: {tally.ok} succeeded ({tally.ok / max(tally.total, 1):.3f})")
    warn_cut(tally.cut, tally.total, horizon)


def given_episodes(instances_path, robots, episodes, seed, shard) -> tuple[list[int], list[int], int]:
    """(counts, episode ids, episodes in all) of an instances file; --robots / --episodes / --seed are its own."""
    from stages.artefacts.instances import read_instances

    for flag, value in (("--robots", robots), ("--episodes", episodes), ("--seed", seed)):
        if value is not None:
            raise GnnnavError(f"{flag}: the instances file {instances_path} sets the robots, episodes and starts; leave {flag} out")
    inst, _ = read_instances(instances_path)
    ids = [int(e) for e in inst.episodes if shard is None or int(e) % shard[1] == shard[0]]
    return [inst.robots], ids, len(inst.episodes)


def rollout_hash(cfg, horizon: int, policy: str) -> str:
    """config_sha256 of a rollouts file: what the simulation depends on, the horizon and the policy."""
    return sha256_json(cfg.simulation() | {"horizon": horizon, "policy": policy})
