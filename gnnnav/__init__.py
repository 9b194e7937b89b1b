"""gnnnav's Python API: the CLI's stages as functions, for notebooks and scripts (docs/api.md).

Maps, router graphs, policies and rollouts are the same objects the CLI reads and writes
(``stages.artefacts``), so a notebook can load what ``make`` built, or make its own and hand it on.
Every ``config`` argument is a ``stages.config.Config``; left out, it is the packaged default
(``DEFAULT_CONFIG``, what ``gnnnav`` uses without ``--config``).

The multi-agent environments live in ``gnnnav.env`` (``NavEnv``, no extra dependencies),
``gnnnav.pettingzoo`` (a PettingZoo ``ParallelEnv``) and ``gnnnav.gym`` (a Gymnasium ``VectorEnv``);
the latter two need the ``env`` extra (``pip install -e '.[env]'``).

Shapes: B environments, N robots each; positions (B, N, 2) (batch first).
"""

from __future__ import annotations

from pathlib import Path

from gnnnav.env import NavEnv, ObservationSpec, unpack
from gnnnav_cli.common import DEFAULT_CONFIG  # the config `gnnnav` runs with when given no --config

__all__ = ["DEFAULT_CONFIG", "NavEnv", "ObservationSpec", "build_routers", "evaluate", "generate_maps", "import_maps", "load_config",
           "load_maps", "load_policy", "load_routers", "make_env", "metrics", "rollout", "table", "unpack"]



def load_config(path=None):
    """The config of YAML file ``path``, or the packaged default (``DEFAULT_CONFIG``) when None."""
    from stages.config import load_config as load

    return load(DEFAULT_CONFIG if path is None else path)


def _config(config):
    return load_config() if config is None else config


def load_maps(path) -> list:
    """The maps of a maps file (``gnnnav maps generate / import``): a list of ``MapData``."""
    from stages.artefacts import read_maps

    return read_maps(path)


def generate_maps(kind: str = "grid", count: int = 1, seed: int = 0, config=None) -> list:
    """``count`` seeded scenes of ``kind`` (grid, irregular, random, rooms, maze, game), as ``gnnnav maps
    generate --kind KIND --count COUNT --seed SEED`` draws them (scene i depends only on (seed, i))."""
    from stages.scenes import maps

    config = _config(config)
    maps.check_set(config, kind, count)
    return maps.generate(config, kind, count, seed)


def import_maps(paths, config=None, scale: float | None = None) -> list:
    """Maps drawn elsewhere (MovingAI ``.map``, ROS map_server ``.yaml``, polygon ``.yaml`` / ``.json``
    files), as ``gnnnav maps import`` reads them; ``scale``: units per grid cell (default imports.cell_size)."""
    from stages.scenes.imports import import_files
    from stages.scenes.maps import check_sides

    config = _config(config)
    paths = [Path(p) for p in ([paths] if isinstance(paths, (str, Path)) else paths)]
    maps = import_files(paths, config.imports, scale)
    check_sides(maps, config, ", ".join(map(str, paths)))
    return maps


def load_routers(path) -> dict:
    """The router graphs of a routers file (``gnnnav routers build``): map id -> ``RouterGraph``."""
    from stages.artefacts import read_routers

    return read_routers(path)


def build_routers(maps: list, config=None) -> dict:
    """Algorithm 1 on every map, as ``gnnnav routers build`` runs it: map id -> ``RouterGraph``."""
    from stages.exec import run_routers_task

    config = _config(config)
    return {m.map_id: run_routers_task((config, m)) for m in maps}


def load_policy(name: str = "gnn", checkpoint=None, config=None):
    """A ``stages.policies`` policy by registry name: ``gnn`` (the model ``checkpoint``, by default the
    robot kind's default model, ``stages.policies.registry.default_checkpoint``), ``expert`` (Graph-CAPT,
    centralized) or ``greedy`` (no communication), or any name ``--policy`` accepts. With a checkpoint it
    also sets torch's threads to learn.threads, as the CLI's rollout tasks do, so the floats come out as
    the CLI's."""
    from stages.policies import PolicySpec, build_policy
    from stages.policies.registry import default_checkpoint

    config = _config(config)
    if name == "gnn" and checkpoint is None:
        checkpoint = default_checkpoint(config)
    if checkpoint is not None:
        import torch

        torch.set_num_threads(config.learn.threads)
    return build_policy(PolicySpec(name, None if checkpoint is None else str(checkpoint)))


def make_env(maps: list, routers: dict, robots: int, config=None, *, seed: int = 0, horizon: int | None = None,
             num_envs: int = 1, **options) -> NavEnv:
    """A batched ``NavEnv`` over the CLI's simulator (``gnnnav.env``): ``num_envs`` environments of ``robots``
    robots, the instances of instance seed ``seed``; ``horizon`` defaults to rollout.horizon. ``options``:
    ``observation`` (an ``ObservationSpec``), ``collision_penalty``, ``record``."""
    return NavEnv(maps, routers, robots, _config(config), seed=seed, horizon=horizon, num_envs=num_envs, **options)


def rollout(policy, maps: list, routers: dict, robots: int = 5, episodes=20, seed: int = 0, horizon: int | None = None,
            config=None) -> list:
    """Episodes of ``policy`` (a name or a ``load_policy`` object) exactly as ``gnnnav rollout`` simulates
    them (``stages.sim.rollout.run``): ``episodes`` is a count or a list of episode ids; ``horizon``
    defaults to rollout.horizon. Returns a list of ``stages.artefacts.Episode`` (positions (T + 1, N, 2),
    ``success``, ``failure``, ...).

    Shapes: each episode's positions (T + 1, N, 2), targets (N, 2)."""
    from stages.sim import rollout as ro

    config = _config(config)
    if isinstance(policy, str):
        policy = load_policy(policy, config=config)
    ids = list(range(episodes)) if isinstance(episodes, int) else [int(e) for e in episodes]
    return ro.run(config, maps, routers, robots, ids, seed, config.rollout.horizon if horizon is None else horizon, policy)


def evaluate(maps: list, routers: dict, checkpoint=None, robots=None, episodes: int | None = None, seed: int | None = None,
             horizon: int | None = None, comm_range: float | None = None, config=None) -> tuple[dict, dict]:
    """``gnnnav evaluate`` in memory: the GNN (``checkpoint``, default the default model), the expert and the
    greedy baseline on the same instances, with the CLI's defaults (evaluate.robots, evaluate.episodes,
    evaluate.seed, scenario.horizon_eval, d_l = scenario.comm_range). Returns (runs: policy -> episodes,
    metrics: policy -> robot count -> SR, RR, TO, collision rate, ...); ``table(metrics)`` prints them."""
    from dataclasses import replace

    from stages.evaluate import evaluate as ev

    config = _config(config)
    ec = config.evaluate
    if comm_range is not None:  # as stream_at: only the GNN's graph reads d_l
        config = replace(config, scenario=replace(config.scenario, comm_range=comm_range))
    counts = list(ec.robots if robots is None else ([robots] if isinstance(robots, int) else robots))
    ids = list(range(ec.episodes if episodes is None else episodes))
    seed = ec.seed if seed is None else seed
    horizon = config.scenario.horizon_eval if horizon is None else horizon
    policies = {name: load_policy(name, checkpoint if name == "gnn" else None, config) for name in ev.POLICIES}
    runs = {name: [e for n in counts for e in rollout(p, maps, routers, n, ids, seed, horizon, config)] for name, p in policies.items()}
    return runs, ev.compare(runs)


def metrics(episodes: list) -> dict:
    """Success-Rate, Reach-Rate, path length, collisions and failures per robot count (``gnnnav metrics``)."""
    from stages.evaluate.metrics import summarize

    return summarize(episodes)


def table(result: dict) -> str:
    """The plain-text table of ``evaluate``'s metrics (``gnnnav evaluate``'s table.txt)."""
    from stages.evaluate.evaluate import table as tab

    return tab(result)
