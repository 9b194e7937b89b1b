"""The Makefile reruns only what a config change affects: its targets depend on per-section content stamps
(`gnnnav config stamps`), not on the config file's mtime. Checked with make's dry run (-n) and touch mode
(-t) on a temporary DATA tree, so no pipeline command runs."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
GNNNAV = str(Path(sys.executable).with_name("gnnnav"))  # the gnnnav of the environment running the tests

pytestmark = pytest.mark.skipif(shutil.which("make") is None or not os.path.exists(GNNNAV), reason="needs make and gnnnav")


def make(tree: Path, *args: str, ok: bool = True) -> subprocess.CompletedProcess:
    """make in the repository with CONFIG, DATA and the venv's STAMP under ``tree``: nothing of the checkout
    is touched. MAKEFLAGS of an enclosing make (make test) would change what a dry run prints."""
    env = {k: v for k, v in os.environ.items() if k not in ("MAKEFLAGS", "MFLAGS", "MAKELEVEL")}
    done = subprocess.run(["make", *args, f"CONFIG={tree / 'c.yaml'}", f"DATA={tree / 'data'}", f"STAMP={tree / 'installed'}",
                           f"GNNNAV={GNNNAV}"], cwd=ROOT, env=env, capture_output=True, text=True)
    if ok:
        assert done.returncode == 0, done.stderr
    return done


def commands(tree: Path) -> list[str]:
    """The gnnnav commands `make -n all` would run, by name (``maps generate``, ``evaluate``, ...)."""
    names = []
    for line in make(tree, "-n", "all").stdout.splitlines():
        words = line.split()
        if words and words[0] == GNNNAV:
            name = []
            for w in words[1:]:
                if w.startswith("-") or "/" in w:
                    break
                name.append(w)
            names.append(" ".join(name))
    return names


@pytest.fixture
def tree(tmp_path) -> Path:
    """A copy of configs/default.yaml and a venv stamp newer than pyproject.toml (the venv counts as installed)."""
    shutil.copy(ROOT / "configs" / "default.yaml", tmp_path / "c.yaml")
    (tmp_path / "installed").touch()
    return tmp_path


def test_a_config_change_reruns_only_the_commands_that_read_it(tree):
    touched = [line.split(" ", 1)[1] for line in make(tree, "-t", "-n", "all").stdout.splitlines() if line.startswith("touch ")]
    assert len(touched) > 30
    for path in touched:  # make -t creates the files, not their folders
        Path(path).parent.mkdir(parents=True, exist_ok=True)
    make(tree, "-t", "all")  # every target up to date, made by no command
    for p in (tree / "data").rglob("*"):  # into the past, order kept: a stamp rewritten later is newer at any mtime resolution
        st = p.stat()
        os.utime(p, ns=(st.st_atime_ns - 10**10, st.st_mtime_ns - 10**10))

    (tree / "c.yaml").touch()
    assert commands(tree) == []

    data = yaml.safe_load((tree / "c.yaml").read_text())
    data["evaluate"]["episodes"] += 1
    (tree / "c.yaml").write_text(yaml.safe_dump(data))
    ran = commands(tree)
    # the three sets, the d_l sweep, the shipped model and end to end (N_M with and without the shield); nothing
    # upstream (maps, routers, rollouts, dagger)
    assert ran == ["evaluate"] * 7 + ["report"]
    assert commands(tree) == ran  # a dry run changed nothing: the same commands are still due


def test_a_first_run_makes_the_stamps_once_the_venv_exists(tree):
    (tree / "installed").unlink()
    lines = make(tree, "-n", "all").stdout.splitlines()
    assert not (tree / "data").exists()  # no venv yet: nothing stamped as make starts
    venv = lines.index(f"touch {tree / 'installed'}")
    stamps = next(i for i, line in enumerate(lines) if line.startswith(f"{GNNNAV} config stamps --config {tree / 'c.yaml'} "))
    first = next(i for i, line in enumerate(lines) if line.startswith(f"{GNNNAV} maps generate"))
    assert venv < stamps < first


def test_a_config_that_does_not_load_stops_make(tree):
    (tree / "c.yaml").write_text("robot: {radius: -1}\n")
    done = make(tree, "-n", "all", ok=False)
    assert done.returncode != 0
    assert "robot.radius: expected a positive number" in done.stderr and "could not stamp the configs" in done.stderr


def test_help_lists_the_targets_without_stamping(tree):
    out = make(tree, "help").stdout
    assert "all" in out and "$(DATA)/maps/%.h5" in out
    assert not (tree / "data").exists()
