"""Shared plumbing of the typer commands: config loading, errors, progress bars."""

from __future__ import annotations

import functools
import os
import sys
import warnings
from pathlib import Path

import typer

from stages.config import PACKAGED_DEFAULT, Config, load_config
from stages.errors import GnnnavError

# The packaged copy of configs/default.yaml (a test keeps them identical), so `gnnnav` works from any folder.
DEFAULT_CONFIG = PACKAGED_DEFAULT

ConfigOpt = typer.Option(None, "--config", help="YAML config file (default: the packaged configs/default.yaml).", show_default=False)
ExecutorOpt = typer.Option(None, "--executor", help="local or dask (default: exec.executor): where the independent tasks run.",
                           show_default=False)
SchedulerOpt = typer.Option(None, "--scheduler", help="Address of a running Dask scheduler, e.g. tcp://host:8786 (implies "
                            "--executor dask; default: exec.scheduler, or a LocalCluster here).", show_default=False)
ModulatorOpt = typer.Option(None, "--modulator", help="orca or learned (N_M; needs --modulator-checkpoint or nm.checkpoint; "
                            "default: sim.modulator).", show_default=False)
ModulatorCkptOpt = typer.Option(None, "--modulator-checkpoint", help="N_M's weights (.pt, gnnnav modulator train) for "
                                "--modulator learned.", show_default=False)
ShieldOpt = typer.Option(None, "--shield/--no-shield", help="With --modulator learned: nm.shield, the analytic shield on N_M's "
                         "velocities (default: nm.shield; --no-shield is N_M alone).", show_default=False)
WorkersOpt = typer.Option(None, "--workers", help="LocalCluster worker processes (default: exec.workers, 0 = one per core).",
                          show_default=False)
InstancesOpt = typer.Option(None, "--instances", help="Instances file (gnnnav instances import / generate): run exactly its "
                            "episodes (its robot count and starts and targets) instead of seeded draws.", show_default=False)


def fail(message: str) -> None:
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(2)


_LOCKS: list = []  # output locks of the running command (lock_output)
DEBUG = "GNNNAV_DEBUG"  # set it to see the traceback of an unexpected error


def handle_errors(fn):
    """Turn GnnnavError into a one-line message on stderr and exit code 2; release the command's output locks."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        with warnings.catch_warnings(record=True) as seen:
            warnings.simplefilter("default")
            try:
                out = fn(*args, **kwargs)
            except GnnnavError as e:
                fail(str(e))  # one line: warnings raised on the way there (a NaN vertex, torch on a bad file) are dropped
            except (typer.Exit, typer.Abort):
                raise
            except Exception as e:  # a case no reader checks yet: one line, the traceback on request
                if os.environ.get(DEBUG):
                    raise
                text = str(e).splitlines()[0] if str(e) else ""
                fail(f"unexpected {type(e).__name__}{': ' + text if text else ''} (re-run with {DEBUG}=1 for the traceback)")
            finally:
                while _LOCKS:
                    _LOCKS.pop().release()
        for w in seen:  # a command that succeeded shows its warnings
            warnings.showwarning(w.message, w.category, w.filename, w.lineno)
        return out

    return wrapper


def lock_output(path: Path) -> None:
    """Hold an exclusive lock on output ``path`` until the command ends: a second writer is refused."""
    from stages.artefacts.io import OutputLock

    _LOCKS.append(OutputLock(path))


def config(path: Path | None) -> Config:
    return load_config(DEFAULT_CONFIG if path is None else path)


def executor(cfg: Config, name: str | None, scheduler: str | None, workers: int | None):
    """The executor of --executor / --scheduler / --workers over the config's ``exec:`` section (a context manager)."""
    from dataclasses import replace

    from stages.exec import executor_for

    ec = cfg.exec
    if name is not None and name not in ("local", "dask"):
        raise GnnnavError(f"--executor: expected local or dask, got '{name}'")
    if scheduler is not None and name == "local":
        raise GnnnavError("--scheduler: needs --executor dask (a scheduler runs Dask workers)")
    if workers is not None and workers < 0:
        raise GnnnavError(f"--workers: expected 0 (one per core) or more, got {workers}")
    ec = replace(ec, executor=name or ("dask" if scheduler else ec.executor), scheduler=scheduler or ec.scheduler,
                 workers=ec.workers if workers is None else workers)
    return executor_for(ec, say=lambda msg: typer.echo(msg, err=True))


def with_modulator(cfg: Config, name: str | None, checkpoint: Path | None, shield: bool | None = None) -> tuple[Config, dict]:
    """The config with --modulator / --modulator-checkpoint / --shield applied, and the inputs to record (N_M's weights)."""
    from dataclasses import replace

    if shield is not None:
        cfg = replace(cfg, nm=replace(cfg.nm, shield=shield))

    if name is not None and name not in ("orca", "learned"):
        raise GnnnavError(f"--modulator: expected orca or learned, got '{name}'")
    if checkpoint is not None and name is None:
        name = "learned"
    if name is not None:
        cfg = replace(cfg, sim=replace(cfg.sim, modulator=name),
                      nm=replace(cfg.nm, checkpoint=str(checkpoint) if checkpoint is not None else cfg.nm.checkpoint))
    if cfg.sim.modulator != "learned":
        return cfg, {}
    if not cfg.nm.checkpoint:
        raise GnnnavError("--modulator learned needs --modulator-checkpoint M.pt (train one with gnnnav modulator train)")
    if cfg.robot.model != "disk":
        raise GnnnavError("--modulator learned: N_M is trained on disk robots; this config drives cars")
    from stages.sim.modulators.learned import load_nm

    load_nm(cfg.nm.checkpoint)  # a bad file is refused before any rollout
    return cfg, {"modulator_checkpoint": cfg.nm.checkpoint}


def default_model(cfg: Config) -> Path:
    """The robot kind's default checkpoint, for a command given no --checkpoint; said on stderr."""
    from stages.policies.registry import default_checkpoint

    path = default_checkpoint(cfg)
    typer.echo(f"--checkpoint not given: the default {cfg.robot.model} model {path.relative_to(path.parents[1])}", err=True)
    return path


def warn_cut(cut: int, total: int, horizon: int) -> None:
    """A warning on stderr when ``cut`` of ``total`` episodes ran out of time with most robots still on their way
    (``metrics.cut_short``: the horizon, not the policy, failed them)."""
    if cut:
        typer.echo(f"warning: {cut} of {total} episodes timed out at H = {horizon} with most robots still "
                   f"travelling: the horizon looks too short for these maps; rerun with --horizon {2 * horizon} or more", err=True)


class Tally:
    """What a command says of episodes it writes as they come (``rollout.stream``): how many, how many succeeded,
    how many timed out cut short (``warn_cut``), and with ``numbers`` each one's ``metrics.numbers`` (for the
    metrics ``gnnnav evaluate`` writes; ``gnnnav rollout`` writes none). ``passed(episodes)`` hands them on, keeping
    none."""

    def __init__(self, cfg: Config, numbers: bool = False):
        self.window, self.total, self.ok, self.cut = cfg.scenario.comm_interval, 0, 0, 0
        self.numbers = [] if numbers else None

    def passed(self, episodes):
        from stages.evaluate.metrics import cut_short, numbers

        for ep in episodes:
            self.total, self.ok, self.cut = self.total + 1, self.ok + ep.success, self.cut + len(cut_short([ep], self.window))
            if self.numbers is not None:
                self.numbers.append(numbers(ep))
            yield ep
            del ep  # not held while the next one is simulated


def progress(iterable, total: int, desc: str):
    """tqdm on stderr; silent when stderr is not a terminal (logs, CI, tests)."""
    from tqdm import tqdm

    return tqdm(iterable, total=total, desc=desc, file=sys.stderr, disable=None, leave=False)


def check_seed(seed: int | None) -> None:
    """--seed: numpy's generators take any integer >= 0; HDF5 attributes hold one below 2^63."""
    if seed is not None and not 0 <= seed < 2**63:
        raise GnnnavError(f"--seed: expected an integer in [0, 2^63), got {seed}")


def parse_shard(text: str | None) -> tuple[int, int] | None:
    if text is None:
        return None
    try:
        i, n = (int(x) for x in text.split("/"))
    except ValueError:
        raise GnnnavError(f"--shard: expected i/n such as 0/4, got '{text}'") from None
    if n < 1 or not 0 <= i < n:
        raise GnnnavError(f"--shard: need 0 <= i < n, got '{text}'")
    return i, n


def check_out(path: Path, suffixes: tuple[str, ...], inputs=()) -> None:
    """--out must have the artefact's suffix, not be a folder, and not be one of the command's ``inputs``
    (writing over an input would replace what is still being read)."""
    if path.suffix.lower() not in suffixes:
        raise GnnnavError(f"--out {path}: expected a file ending in {' or '.join(suffixes)}")
    if path.exists() and path.is_dir():
        raise GnnnavError(f"--out {path}: is a directory")
    never_an_input(path, inputs)
    check_writable(path)
    lock_output(path)


def never_an_input(out: Path, inputs) -> None:
    """--out neither names one of ``inputs`` nor (a folder) contains one, under any spelling (``./``, ``..``,
    symbolic or hard links): a command replaces its output whole, so it would destroy what it reads."""
    target = Path(out).resolve()
    for p in inputs:
        if p is None:
            continue
        p = Path(p)
        same = p.exists() and target.exists() and os.path.samefile(p, target)
        if same or p.resolve() == target:
            raise GnnnavError(f"--out {out}: is also an input of this command ({p}); write to another file")
        if target in p.resolve().parents:
            raise GnnnavError(f"--out {out}: holds {p}, an input of this command, and would replace it; choose another --out")


def check_writable(path: Path) -> None:
    """--out can be created: its nearest existing ancestor is a folder this user may write in."""
    parent = path.parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise GnnnavError(f"--out {path}: {parent} is a file, not a folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise GnnnavError(f"--out {path}: cannot write in {parent} (permission denied)")


def check_out_dir(path: Path, inputs=(), replaces: tuple[str, ...] | None = None) -> None:
    """--out of a folder artefact (a run folder, an evaluation): not a file, holding none of ``inputs``, and
    locked for this command. ``replaces``: the names (globs) of what the command writes there when it replaces
    the folder whole; an existing folder holding anything else (a run folder, a user's notes) is refused."""
    if path.exists() and not path.is_dir():
        raise GnnnavError(f"--out {path}: expected a folder")
    never_an_input(path, inputs)
    if replaces is not None and path.is_dir():
        foreign = sorted(p.name for p in path.iterdir() if not any(p.match(g) for g in replaces))
        if foreign:
            raise GnnnavError(f"--out {path}: holds {foreign[0]}{f' and {len(foreign) - 1} more' if len(foreign) > 1 else ''}, "
                              "which this command did not write and would delete when it replaces the folder; choose a new "
                              "or empty folder")
    check_writable(path)
    lock_output(path)


def torch_threads(cfg: Config) -> None:
    """torch's intra-op threads for this process (learn.threads): more than the free cores stalls it."""
    import torch

    torch.set_num_threads(cfg.learn.threads)
