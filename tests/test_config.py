import pytest

from stages.config import Config, load_config
from stages.errors import GnnnavError


def write(tmp_path, text):
    p = tmp_path / "c.yaml"
    p.write_text(text)
    return p


def test_defaults_load_and_shipped_configs_are_valid():
    for name in ("configs/default.yaml", "configs/paper.yaml"):
        c = load_config(name)
        assert c.robot.clearance == c.robot.radius + c.robot.margin
        assert {"train", "test", "irregular"} <= set(c.maps.sets)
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
