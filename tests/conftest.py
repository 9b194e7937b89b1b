from pathlib import Path

# stages first, so that numpy is pinned here as in the CLI (stages/__init__.py)
from stages.artefacts import MapData
from stages.config import Config, MapSetConfig

import numpy as np
import pytest
from typer.testing import CliRunner

from gnnnav_cli.main import app

FIXTURES = Path(__file__).parent / "fixtures"


@pytest.fixture
def cfg() -> Config:
    c = Config()
    c.maps.sets = {"tiny": MapSetConfig(kind="grid", count=2, seed=5)}
    return c


@pytest.fixture
def runner() -> CliRunner:
    return CliRunner()


@pytest.fixture
def invoke(runner):
    def _invoke(*args):
        return runner.invoke(app, [str(a) for a in args])

    return _invoke


@pytest.fixture
def config_file(tmp_path) -> Path:
    p = tmp_path / "cfg.yaml"
    p.write_text("seed: 0\nmaps:\n  sets:\n    tiny: {kind: grid, count: 2, seed: 5}\n    odd: {kind: irregular, count: 2, seed: 6}\n")
    return p


def box_ring(x0, y0, x1, y1) -> np.ndarray:
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=float)


def room(obstacles, w=300.0, h=300.0, mid="000000") -> MapData:
    return MapData(mid, w, h, "imported", 0, [np.asarray(o, float) for o in obstacles])
