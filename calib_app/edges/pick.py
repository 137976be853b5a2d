"""Choosing between results of one frame by the edge scorer: which pose's own outlines land on image edges best."""

from __future__ import annotations

import numpy as np

PICK_SIGMA_PX = 2.0  # a sharp potential: the choice between speeds turns on a few pixels


def pick_by_edge_score(scorer, candidates: list[tuple[object, np.ndarray]]) -> tuple[int, list[float]]:
    """Index of the best (prepared, T_cam_lidar (4, 4)) pair and every pair's score.

    ``prepared``: the edge scorer's state of the frame de-skewed at that pair's speed. Each T is scored anchored at
    itself (the outlines it sees) with a sharp potential (PICK_SIGMA_PX): the fraction of its outline weight that
    lands on image edges."""
    scores = [float(scorer.self_scores(prepared, T, PICK_SIGMA_PX)[0]) for prepared, T in candidates]
    return int(np.argmax(scores)), scores
