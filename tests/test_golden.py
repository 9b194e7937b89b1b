"""Behaviour is unchanged by refactoring: the pipeline's artefacts on small fixed inputs match
the digests recorded before the architecture redesign, the GNN's parts as recorded on some CPU
(tests/golden.py says what is compared)."""

import pytest

from tests.golden import build, mismatches


@pytest.mark.slow
def test_pipeline_artefacts_match_the_recorded_digests(tmp_path):
    got = build(tmp_path)
    assert mismatches(got) == []
