"""Behaviour is unchanged by refactoring: the pipeline's artefacts on small fixed inputs match
the digests recorded before the architecture redesign (tests/golden.py says what is compared)."""

import json

import pytest

from tests.golden import GOLDEN, build, differences


@pytest.mark.slow
def test_pipeline_artefacts_match_the_recorded_digests(tmp_path):
    got = build(tmp_path)
    assert differences(got, json.loads(GOLDEN.read_text())) == []
