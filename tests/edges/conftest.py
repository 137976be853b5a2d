"""Fixtures shared by the edge-scorer tests: the ray-cast toy rig (edge_toy.py) with a prepared edge scorer."""

import pytest
from edge_toy import toy_frame

from calib_app.edges.scorer import EdgeScorer


@pytest.fixture(scope="module")
def toy():
    """(frame, T_gt, EdgeScorer(), its prepared state of the frame)."""
    frame, T_gt = toy_frame()
    scorer = EdgeScorer()
    return frame, T_gt, scorer, scorer.prepare(frame)
