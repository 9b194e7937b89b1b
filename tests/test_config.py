import dataclasses

import pytest

from stages.config import SIMULATION, Config, load_config
from stages.errors import GnnnavError


def write(tmp_path, text):
    p = tmp_path / "c.yaml"
    p.write_text(text)
    return p


def test_defaults_load_and_shipped_configs_are_valid():
    for name in ("configs/default.yaml", "configs/paper.yaml", "configs/car.yaml"):
        c = load_config(name)
        assert c.robot.clearance == c.robot.radius + c.robot.margin
        assert {"train", "test", "irregular"} <= set(c.maps.sets)
    for name in ("configs/generalize.yaml", "recipes/finetune.yaml", "recipes/finetune-route.yaml", "recipes/finetune-assign.yaml",
                 "configs/scale.yaml", "recipes/modulator.yaml", "recipes/finetune-crowd-dagger.yaml", "recipes/crowd32.yaml"):
        assert load_config(name).maps.sets  # valid, and with their named map sets
    car, ft = load_config("configs/car.yaml"), load_config("recipes/finetune-car.yaml")
    # the car fine-tune trains the very car of configs/car.yaml, on its training maps, labelled by its expert
    # but for the two rules whose labels taught the GNN less (README, Car-like robots)
    teacher = dataclasses.replace(car.capt, carry_costs=False, hold_hidden=False)
    assert (ft.robot, ft.car, ft.sim, ft.capt, ft.maps.sets["train"]) == (car.robot, car.car, car.sim, teacher, car.maps.sets["train"])
    assert car.capt.carry_costs and car.capt.hold_hidden
    assert ft.learn.route_target == "assigned"
    paper = load_config("configs/paper.yaml")
    assert paper.maps.sets["train"].count == 500 and paper.maps.sets["test"].count == 500
    assert (paper.scenario.comm_range, paper.scenario.sensing_range, paper.scenario.horizon_train, paper.scenario.comm_interval) == (700, 80, 500, 20)


def test_nested_values_are_typed(tmp_path):
    c = load_config(write(tmp_path, "robot: {radius: 5}\nmaps:\n  sets:\n    a: {kind: irregular, count: 3, seed: 9}\n"))
    assert isinstance(c.robot.radius, float) and c.robot.radius == 5.0
    assert c.maps.sets["a"].kind == "irregular" and c.maps.sets["a"].count == 3
    assert c.routers == Config().routers


@pytest.mark.parametrize(
    "text, fragment",
    [
        ("robot: {radius: 5, wheels: 3}\n", "robot.wheels: unknown key"),
        ("bogus: 1\n", "bogus: unknown key"),
        ("maps: {sets: {a: {count: ten}}}\n", "maps.sets.a.count: expected int, got 'ten'"),
        ("maps: {sets: {a: {count: 2.5}}}\n", "maps.sets.a.count: expected int"),
        ("maps: {sets: {a: {kind: round}}}\n", "maps.sets.a.kind: expected one of grid, irregular"),
        ("robot: [1, 2]\n", "robot: expected a mapping"),
        ("robot: {radius: true}\n", "robot.radius: expected a number"),
        ("seed: 1\nrobot: {radius: [1\n", "malformed YAML"),
        ("learn: {gamma: 1.5}\n", "learn.gamma: expected a number in [0, 1], got 1.5"),
        ("learn: {dagger_lr: -0.1}\n", "learn.dagger_lr: expected 0 (use lr) or a positive"),
        ("learn: {robot_mix: [3, 0]}\n", "learn.robot_mix: expected robot counts of 1 or more"),
        ("learn: {dagger_robots: [0]}\n", "learn.dagger_robots: expected robot counts of 1 or more"),
        ("learn: {loss: ce, head: mlp}\n", "learn.loss: expected mse with head mlp"),
        ("learn: {route_passes: 8, head: mlp, loss: mse}\n", "learn.route_passes: expected 0 with head mlp"),
        ("learn: {route_prior: -1}\n", "learn.route_prior: expected a number <= 0, and 0 unless route_passes > 0"),
        ("learn: {route_passes: 8, route_prior: 0.5}\n", "learn.route_prior: expected a number <= 0"),
        ("learn: {route_target: assigned}\n", "learn.route_target: expected nearest unless route_passes > 0"),
        ("learn: {route_passes: 8, route_target: farthest}\n", "learn.route_target"),
    ],
)
def test_bad_config_names_the_key(tmp_path, text, fragment):
    with pytest.raises(GnnnavError) as e:
        load_config(write(tmp_path, text))
    msg = str(e.value)
    assert fragment in msg and "c.yaml" in msg and "\n" not in msg


def test_missing_config_file(tmp_path):
    with pytest.raises(GnnnavError, match="config file not found"):
        load_config(tmp_path / "nope.yaml")


def test_a_config_in_the_layout_before_the_split_is_told_where_keys_went(tmp_path):
    with pytest.raises(GnnnavError) as e:
        load_config(write(tmp_path, "expert:\n  robots: [5]\n  orca_buffer: 1.0\n"))
    assert "expert.robots: moved to rollout.robots" in str(e.value) and "c.yaml" in str(e.value)
    with pytest.raises(GnnnavError, match="imports.simplify: removed"):
        load_config(write(tmp_path, "imports: {simplify: 1.0}\n"))


def test_old_checkpoint_configs_translate_to_todays_sections():
    from stages.config import from_dict, translate_legacy

    old = {"seed": 3, "expert": {"speed": 4.0, "dt": 0.5, "orca_buffer": 0.7, "time_horizon": 8.0, "lookahead": 5, "robots": [3, 5],
                                 "horizon": 400, "batch": 16},
           "imports": {"cell_size": 20.0, "simplify": 0.0}, "learn": {"hidden": 32}}
    c = from_dict(Config, translate_legacy(old), "checkpoint", "")
    assert (c.sim.speed, c.sim.dt, c.sim.batch) == (4.0, 0.5, 16)
    assert (c.orca.buffer, c.orca.time_horizon, c.capt.lookahead) == (0.7, 8.0, 5)
    assert (c.rollout.robots, c.rollout.horizon, c.imports.cell_size, c.learn.hidden, c.seed) == ([3, 5], 400, 20.0, 32, 3)
    today = dataclasses.asdict(Config())
    assert translate_legacy(today) == today  # idempotent on today's layout
    assert c.step_length == 2.0 and c.label_reach == 2.0 * c.scenario.comm_interval and c.reach_tolerance == 10.0


def test_the_shipped_checkpoint_loads_with_its_old_config():
    pytest.importorskip("torch")
    from stages.artefacts.checkpoint import load_checkpoint
    from stages.nn.model import model_from_checkpoint

    ck = load_checkpoint("models/point-paper.pt")
    assert "expert" not in ck["config"] and ck["config"]["sim"]["speed"] == 3.0 and ck["config"]["orca"]["buffer"] == 0.5
    assert model_from_checkpoint(ck).conv.aggr == "sum+max"


def test_the_packaged_default_config_is_the_documented_copy():
    from gnnnav_cli.common import DEFAULT_CONFIG

    assert DEFAULT_CONFIG.read_text() == open("configs/default.yaml").read()


def test_keys_a_config_leaves_out_take_the_packaged_defaults(tmp_path, monkeypatch):
    """One source of defaults: a config holding only rollout.robots trains and evaluates with the packaged
    recipe (learn, evaluate, maps sets), not the dataclasses' older one; a section it gives merges key by
    key, its named map sets replace the default's."""
    import gnnnav_cli.common as common

    packaged = load_config("configs/default.yaml")
    short = load_config(write(tmp_path, "rollout: {robots: [5]}\n"))
    assert dataclasses.asdict(short) == dataclasses.asdict(packaged)
    assert (short.learn.loss, short.learn.sense_range, short.learn.relays, short.learn.rounds) == ("ce", 700.0, True, 1)
    assert dataclasses.asdict(short.learn) != dataclasses.asdict(Config().learn)  # the dataclasses' recipe is the older one
    mixed = load_config(write(tmp_path, "learn: {hidden: 8}\nmaps:\n  sets:\n    mine: {kind: grid, count: 1}\n"))
    assert mixed.learn.hidden == 8 and mixed.learn.loss == "ce" and list(mixed.maps.sets) == ["mine"]
    assert load_config(write(tmp_path, "learn: {hidden: 8}\n"), None).learn.loss == Config().learn.loss
    short_path = write(tmp_path, "rollout: {robots: [5]}\n")  # every command loads its --config through common.config
    for section in ("learn", "evaluate", "scenario", "maps"):
        assert getattr(common.config(short_path), section) == getattr(packaged, section)
    with pytest.raises(GnnnavError, match="c.yaml: learn.hiden: unknown key"):  # the user's file is the one named
        load_config(write(tmp_path, "learn: {hiden: 8}\n"))


def test_gnnnav_works_from_any_folder(tmp_path, monkeypatch, invoke):
    """No --config: the packaged default, wherever the user works."""
    monkeypatch.chdir(tmp_path)
    r = invoke("maps", "generate", "--set", "test", "--count", "1", "--out", "m.h5")
    assert r.exit_code == 0, r.output
    assert (tmp_path / "m.h5").exists()


def test_dataset_provenance_covers_the_simulation_sections():
    """A dataset depends on where robots can go and how they move, not only on learn."""
    from stages.artefacts import sha256_json

    a, b = Config(), Config()
    b.scenario.comm_range = 200.0
    c = Config()
    c.orca.buffer = 1.0
    hashes = {sha256_json(x.simulation() | x.sections("learn")) for x in (a, b, c)}
    assert len(hashes) == 3


def test_the_shield_of_a_learned_modulator_is_part_of_what_a_rollout_depends_on():
    from stages.artefacts import sha256_json

    runs = {}
    for modulator in ("orca", "learned"):
        for shield in (True, False):
            c = Config()
            c.sim.modulator, c.nm.shield = modulator, shield
            runs[modulator, shield] = sha256_json(c.simulation())
    assert runs["orca", True] == runs["orca", False] == sha256_json(Config().sections(*SIMULATION))  # ORCA: unchanged
    assert runs["learned", True] != runs["learned", False]


@pytest.mark.parametrize("text, fragment", [
    ("robot: {radius: -10}", "robot.radius: expected a positive number, got -10.0"),
    ("sim: {speed: .nan}", "sim.speed: expected a finite number, got nan"),
    ("sim: {batch: 0}", "sim.batch: expected an integer >= 1, got 0"),
    ("scenario: {comm_interval: 0}", "scenario.comm_interval: expected an integer >= 1, got 0"),
    ("scenario: {horizon_eval: -5}", "scenario.horizon_eval: expected an integer >= 1"),
    ("maps: {width: .inf}", "maps.width: expected a finite number"),
    ("maps: {grid: {block_prob: 1.5}}", "maps.grid.block_prob: expected a number in [0, 1]"),
    ("maps: {grid: {min_fill: 0.8, max_fill: 0.5}}", "maps.grid.max_fill: expected a fraction >= min_fill"),
    ("seed: 18446744073709551616", "seed: expected an integer in [0, 2^63)"),
    ("rollout: {robots: [5, 0]}", "rollout.robots: expected an integer >= 1, got [5, 0]"),
    ("evaluate: {comm_ranges: [100, -1]}", "evaluate.comm_ranges: expected 0 or more"),
    ("learn: {lr: 0}", "learn.lr: expected a positive number"),
    ("learn: {ema_decay: 1.0}", "learn.ema_decay: expected a number in [0, 1)"),
    ("learn: {route_k: 0}", "learn.route_k: expected an integer >= 1, got 0"),
    ("capt: {handoff_cone: 0}", "capt.handoff_cone: expected degrees in (0, 180]"),
    ("gnn: {give_way_after: 0}", "gnn.give_way_after: expected an integer >= 1"),
    ("gnn: {follow_rounds: 0}", "gnn.follow_rounds: expected an integer >= 1"),
    ("gnn: {round_interval: -1}", "gnn.round_interval: expected 0 or more"),
    ("orca: {time_horizon: 0}", "orca.time_horizon: expected a positive number"),
    ("render: {dpi: 0}", "render.dpi: expected an integer >= 1"),
])
def test_every_numeric_key_is_range_checked_when_the_config_loads(tmp_path, text, fragment):
    p = tmp_path / "c.yaml"
    p.write_text(text + "\n")
    with pytest.raises(GnnnavError) as e:
        load_config(p)
    assert str(e.value) == f"{p}: {fragment}" or str(e.value).startswith(f"{p}: {fragment}")


def _mtimes(folder):
    return {p.stem: p.stat().st_mtime_ns for p in folder.glob("*.sha256")}


def test_config_stamps_rewrite_only_the_sections_that_changed(tmp_path):
    """One stamp per top-level field, holding its section's provenance hash; a rewrite only on a real change,
    so make sees a stamp's mtime move only then (stages/stamps.py)."""
    import os

    from stages.artefacts import sha256_json
    from stages.stamps import write_stamps

    out = tmp_path / "stamps"
    cfg = load_config(write(tmp_path, "evaluate: {episodes: 20}\n"))
    names = [f.name for f in dataclasses.fields(Config)]
    assert write_stamps(cfg, out) == names
    assert sorted(_mtimes(out)) == sorted(names)
    assert (out / "evaluate.sha256").read_text() == sha256_json(cfg.sections("evaluate")) + "\n"
    for p in out.iterdir():  # far in the past, so a rewrite shows whatever the file system's mtime resolution
        os.utime(p, ns=(10**9, 10**9))
    before = _mtimes(out)
    # the same resolved values (a default spelled out, the file rewritten) rewrite nothing
    assert write_stamps(load_config(write(tmp_path, "evaluate: {episodes: 20}\nrender: {dpi: 110}\n")), out) == []
    assert _mtimes(out) == before
    assert write_stamps(load_config(write(tmp_path, "evaluate: {episodes: 21}\n")), out) == ["evaluate"]
    after = _mtimes(out)
    assert after.pop("evaluate") != before.pop("evaluate") and after == before


def test_config_stamps_command_checks_every_config_before_writing(tmp_path, invoke):
    good, bad = write(tmp_path, "seed: 1\n"), tmp_path / "bad.yaml"
    bad.write_text("robot: {radius: -1}\n")
    r = invoke("config", "stamps", "--config", good, "--out", tmp_path / "a", "--config", bad, "--out", tmp_path / "b")
    assert r.exit_code == 2 and "robot.radius" in r.output
    assert not (tmp_path / "a").exists()
    r = invoke("config", "stamps", "--config", good, "--out", tmp_path / "a", "--config", good)
    assert r.exit_code == 2 and "--out: give one per --config" in r.output
    r = invoke("config", "stamps", "--config", good, "--out", tmp_path / "a")
    assert r.exit_code == 0 and "new or changed sections: seed, robot" in r.output
    r = invoke("config", "stamps", "--config", good, "--out", tmp_path / "a")
    assert r.exit_code == 0 and r.output == ""


def test_gnnnav_version_is_the_installed_package_version(invoke):
    from importlib.metadata import version

    r = invoke("--version")
    assert r.exit_code == 0 and r.output.strip() == f"gnnnav {version('gnnnav')}"


def test_learn_val_robots_is_a_count_or_a_list_of_counts(tmp_path):
    """``int | list[int]``: a count, a list of counts, and anything else refused naming the key."""
    assert load_config(write(tmp_path, "learn: {val_robots: 15}\n")).learn.val_robots == 15
    assert load_config(write(tmp_path, "learn: {val_robots: [15, 100]}\n")).learn.val_robots == [15, 100]
    with pytest.raises(GnnnavError, match=r"learn.val_robots\[1\]: expected int"):
        load_config(write(tmp_path, "learn: {val_robots: [15, x]}\n"))
    with pytest.raises(GnnnavError, match="learn.val_robots: expected int"):
        load_config(write(tmp_path, "learn: {val_robots: 1.5}\n"))
    with pytest.raises(GnnnavError, match="learn.val_robots"):
        load_config(write(tmp_path, "learn: {val_robots: [15, -1]}\n"))
