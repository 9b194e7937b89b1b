"""Executors (stages/exec/): a Dask cluster writes the artefacts a local run writes, reruns the
task of a worker that died, and an address where no scheduler answers is one line."""

from __future__ import annotations

import os
import signal
import threading
import time
from dataclasses import fields, replace

import numpy as np
import pytest

from stages.config import Config
from stages.exec import LocalExecutor, rollout_tasks, split_task
from stages.policies import PolicySpec
from tests.golden import h5_digest, state_digest

distributed = pytest.importorskip("distributed")


@pytest.fixture(scope="module")
def cluster():
    """The LocalCluster of the issue: two worker processes (each behind a nanny that restarts it)."""
    with distributed.LocalCluster(n_workers=2, processes=True, threads_per_worker=1, dashboard_address=":0") as c:
        yield c


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """A config with two-environment batches (so rollout tasks split), 4 maps, their routers, an untrained GNN."""
    import torch

    from stages.artefacts import sha256_json, write_maps, write_routers
    from stages.artefacts.checkpoint import save_checkpoint
    from stages.learn.train import new_model
    from stages.scenes import maps as M
    from stages.scenes.routers import build

    d = tmp_path_factory.mktemp("exec")
    (d / "c.yaml").write_text("seed: 0\nsim:\n  batch: 2\nlearn:\n  hidden: 8\n  pretrain_envs: 4\n  dagger_envs: 2\n"
                              "  pretrain_epochs: 1\n  epochs: 1\n  val_episodes: 2\n"
                              "maps:\n  sets:\n    tiny: {kind: grid, count: 4, seed: 5}\n")
    c = Config()
    c.sim.batch, c.learn.hidden = 2, 8
    maps = M.generate(c, "grid", 4, 5)
    write_maps(d / "m.h5", maps, "x")
    write_routers(d / "r.h5", [build(m, c) for m in maps], sha256_json(c.sections("robot", "routers")), {"maps": str(d / "m.h5")})
    model = new_model(c)
    save_checkpoint(d / "g.pt", model, torch.optim.Adam(model.parameters()), c, 0, 1.0)
    return d, c


def same_episodes(a, b) -> bool:
    def eq(x, y):
        if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            return x is not None and y is not None and np.array_equal(x, y)
        if isinstance(x, dict):
            return x.keys() == y.keys() and all(eq(x[k], y[k]) for k in x)
        return x == y

    return len(a) == len(b) and all(eq(getattr(x, f.name), getattr(y, f.name)) for x, y in zip(a, b) for f in fields(x))


def test_split_task_keeps_whole_batches_in_order(files):
    d, c = files
    t = rollout_tasks(c, d / "m.h5", d / "r.h5", [3], list(range(7)), 0, 10, PolicySpec("expert"))[0]
    pieces = split_task(t, 1)
    assert [p.episodes for p in pieces] == [(0, 1), (2, 3), (4, 5), (6,)]
    assert [e for p in split_task(t, 2) for e in p.episodes] == list(range(7))
    crowd = replace(c, sim=replace(c.sim, batch_robots=5))  # one 3-robot episode a batch (sim.batch_robots)
    t = rollout_tasks(crowd, d / "m.h5", d / "r.h5", [3], list(range(3)), 0, 10, PolicySpec("expert"))[0]
    assert [p.episodes for p in split_task(t, 1)] == [(0,), (1,), (2,)]


def test_cli_stages_on_dask_write_the_local_artefacts(invoke, files, cluster, tmp_path):
    d, _ = files
    cfg, at = d / "c.yaml", ("--scheduler", cluster.scheduler_address)
    outs = {}
    for where, extra in (("local", ()), ("dask", at)):
        o = tmp_path / where
        o.mkdir()
        for args in (["maps", "generate", "--set", "tiny", "--out", o / "m.h5"],
                     ["routers", "build", "--maps", d / "m.h5", "--out", o / "r.h5"],
                     ["expert", "rollout", "--maps", d / "m.h5", "--routers", d / "r.h5", "--robots", "2,3", "--episodes", "5",
                      "--horizon", "60", "--out", o / "e.h5"],
                     ["rollout", "--policy", "gnn", "--checkpoint", d / "g.pt", "--maps", d / "m.h5", "--routers", d / "r.h5",
                      "--robots", "3", "--episodes", "5", "--horizon", "60", "--out", o / "g.h5"],
                     ["evaluate", "--checkpoint", d / "g.pt", "--maps", d / "m.h5", "--routers", d / "r.h5", "--robots", "2,3",
                      "--episodes", "3", "--horizon", "60", "--out", o / "ev"],
                     ["dagger", "--maps", d / "m.h5", "--routers", d / "r.h5", "--rounds", "1", "--out", o / "run"]):
            r = invoke(*args, *extra, "--config", cfg)
            assert r.exit_code == 0, (args[:2], r.output)
        outs[where] = o
    a, b = outs["local"], outs["dask"]
    for f in ("m.h5", "r.h5", "e.h5", "g.h5", "ev/gnn.h5", "ev/expert.h5", "ev/greedy.h5", "run/dataset.h5"):
        assert h5_digest(a / f) == h5_digest(b / f), f
    assert (a / "ev/metrics.json").read_text() == (b / "ev/metrics.json").read_text()
    assert state_digest(a / "run/checkpoint.pt") == state_digest(b / "run/checkpoint.pt")
    assert not (b / "run/rollout-policy.pt").exists()  # the workers' weights file does not outlive the run


def test_routers_shards_merge_into_the_whole_build(invoke, files, tmp_path):
    d, _ = files
    for i in range(3):
        assert invoke("routers", "build", "--maps", d / "m.h5", "--shard", f"{i}/3", "--out", tmp_path / f"s{i}.h5").exit_code == 0
    r = invoke("routers", "merge", *(tmp_path / f"s{i}.h5" for i in range(3)), "--out", tmp_path / "all.h5")
    assert r.exit_code == 0 and "4 router graphs" in r.output
    assert h5_digest(tmp_path / "all.h5") == h5_digest(d / "r.h5")
    r = invoke("routers", "merge", tmp_path / "s0.h5", tmp_path / "s0.h5", "--out", tmp_path / "twice.h5")
    assert r.exit_code == 2 and "merge each shard once" in r.output and not (tmp_path / "twice.h5").exists()
    r = invoke("routers", "build", "--maps", d / "m.h5", "--shard", "5/6", "--out", tmp_path / "none.h5")
    assert r.exit_code == 2 and "no map falls in it" in r.output


def test_a_killed_worker_is_rerun_by_dask_and_the_episodes_are_the_same(files, cluster):
    from stages.exec.dask import DaskExecutor

    d, c = files
    tasks = rollout_tasks(c, d / "m.h5", d / "r.h5", [5], list(range(12)), 3, 300, PolicySpec("expert"))
    local = LocalExecutor().rollouts(tasks)
    killed = []
    with DaskExecutor(cluster.scheduler_address, retries=0, chunk=1) as ex:
        def kill_a_busy_worker():
            for _ in range(2000):
                busy = [w for w, keys in ex.client.processing().items() if keys]
                if busy:
                    pid = ex.client.run(os.getpid, workers=busy[:1])[busy[0]]
                    os.kill(pid, signal.SIGKILL)
                    killed.append(pid)
                    return
                time.sleep(0.005)

        killer = threading.Thread(target=kill_a_busy_worker, daemon=True)
        killer.start()
        eps = ex.rollouts(tasks)
        killer.join(5)
    assert killed, "no worker was busy to kill"
    assert same_episodes(eps, local)


def test_a_scheduler_that_does_not_answer_is_one_line(invoke, files, tmp_path):
    d, _ = files
    args = ["expert", "rollout", "--maps", d / "m.h5", "--routers", d / "r.h5", "--robots", "2", "--episodes", "1",
            "--out", tmp_path / "e.h5", "--config", d / "c.yaml"]
    (tmp_path / "t.yaml").write_text((d / "c.yaml").read_text() + "exec:\n  timeout: 1\n")
    r = invoke(*args[:-1], tmp_path / "t.yaml", "--scheduler", "tcp://127.0.0.1:9")
    assert r.exit_code == 2 and "no Dask scheduler answered within 1 s" in r.output
    assert len(r.output.strip().splitlines()) == 1 and not (tmp_path / "e.h5").exists()
    r = invoke(*args, "--scheduler", "not an address")
    assert r.exit_code == 2 and "not a Dask scheduler address" in r.output
    r = invoke(*args, "--executor", "local", "--scheduler", "tcp://127.0.0.1:9")
    assert r.exit_code == 2 and "needs --executor dask" in r.output
    r = invoke(*args, "--executor", "ray")
    assert r.exit_code == 2 and "expected local or dask" in r.output


def test_executor_dask_starts_its_own_local_cluster(invoke, files, tmp_path):
    d, _ = files
    r = invoke("expert", "rollout", "--maps", d / "m.h5", "--routers", d / "r.h5", "--robots", "2", "--episodes", "3",
               "--horizon", "40", "--out", tmp_path / "e.h5", "--config", d / "c.yaml", "--executor", "dask", "--workers", "2")
    assert r.exit_code == 0, r.output
    assert "dask: 2 workers" in r.output


def _worker_settings(_):
    import dask

    from stages.exec import dask as dx

    return {"tuned": dx._tuned, "trim": os.environ.get("MALLOC_TRIM_THRESHOLD_"),
            "threads": {k: os.environ.get(k) for k in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS",
                                                       "NUMBA_NUM_THREADS")},
            "profile": dask.config.get("distributed.worker.profile.enabled")}


def test_local_cluster_workers_run_one_thread_without_dasks_malloc_setting():
    """Dask's MALLOC_TRIM_THRESHOLD_ made a worker's GNN rollout 1.7x slower than here (issue 32): the
    LocalCluster started here does not set it, a worker that has it anyway (inherited) gets glibc's
    thresholds back before its first task, every numeric library runs one thread, no profiler."""
    from stages.exec.dask import DaskExecutor

    with DaskExecutor(workers=1) as ex:
        [s] = ex.map(_worker_settings, [0])
    assert s["tuned"] and s["trim"] in (None, "65536")  # 65536 only if this process had it (another cluster set it)
    assert s["threads"] == dict.fromkeys(s["threads"], "1") and s["profile"] is False


def test_dasks_malloc_setting_is_undone_and_nothing_else(monkeypatch):
    import subprocess
    import sys

    from stages.exec import dask as dx

    for env in ({}, {"MALLOC_TRIM_THRESHOLD_": "1000000"}, {"MALLOC_TRIM_THRESHOLD_": "65536", "MALLOC_MMAP_THRESHOLD_": "4096"}):
        for k in ("MALLOC_TRIM_THRESHOLD_", "MALLOC_MMAP_THRESHOLD_"):
            monkeypatch.delenv(k, raising=False)
        for k, v in env.items():
            monkeypatch.setenv(k, v)
        assert dx._restore_malloc() is False, env
    if sys.platform == "linux":
        r = subprocess.run([sys.executable, "-c", "from stages.exec.dask import _restore_malloc; print(_restore_malloc())"],
                           env={**{k: v for k, v in os.environ.items() if not k.startswith("MALLOC_")},
                                "MALLOC_TRIM_THRESHOLD_": "65536"}, capture_output=True, text=True, check=True)
        assert r.stdout.strip() == "True"


def test_dask_rollouts_run_largest_first_and_come_back_in_task_order_streamed_too(files, cluster):
    from stages.exec.dask import DaskExecutor

    d, c = files
    tasks = [t for s in (PolicySpec("greedy"), PolicySpec("expert"))
             for t in rollout_tasks(c, d / "m.h5", d / "r.h5", [2, 4], list(range(3)), 1, 40, s)]
    local = LocalExecutor().rollouts(tasks)
    with DaskExecutor(cluster.scheduler_address) as ex:
        submitted, map_ = [], ex.map
        ex.map = lambda fn, items, *a: submitted.extend(items) or map_(fn, items, *a)
        eps = ex.rollouts(tasks)
        streamed = list(ex.stream(tasks))  # pieces in task order, each episode as its piece comes back
    steps = [p.robots * len(p.episodes) for p in submitted]
    assert steps == sorted(steps, reverse=True) and len(set(steps)) > 1
    assert same_episodes(eps, local) and same_episodes(streamed, local)


def test_instances_files_reach_dask_workers(invoke, files, cluster, tmp_path):
    """`--instances` on Dask: the workers read the file the task names; the episodes are the local ones."""
    d, _ = files
    cfg, at = d / "c.yaml", ("--scheduler", cluster.scheduler_address)
    assert invoke("instances", "generate", "--config", cfg, "--maps", d / "m.h5", "--robots", 3, "--episodes", 5, "--seed", 2,
                  "--out", tmp_path / "i.h5").exit_code == 0
    for where, extra in (("local", ()), ("dask", at)):
        r = invoke("rollout", "--policy", "gnn", "--checkpoint", d / "g.pt", "--maps", d / "m.h5", "--routers", d / "r.h5",
                   "--instances", tmp_path / "i.h5", "--horizon", 40, "--config", cfg, "--out", tmp_path / f"{where}.h5", *extra)
        assert r.exit_code == 0, r.output
    assert h5_digest(tmp_path / "local.h5") == h5_digest(tmp_path / "dask.h5")
