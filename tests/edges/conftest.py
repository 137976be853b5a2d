"""The ray-cast toy rig of the edge-scorer tests (tests/retrieval/edge_toy.py) for the edge method's own tests."""

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "retrieval"))
from edge_toy import toy_frame  # noqa: E402

from calib_app.retrieval.edge_scorer import EdgeScorer  # noqa: E402


@pytest.fixture(scope="module")
def toy():
    """(frame, T_gt, EdgeScorer(), its prepared state of the frame)."""
    frame, T_gt = toy_frame()
    scorer = EdgeScorer()
    return frame, T_gt, scorer, scorer.prepare(frame)
