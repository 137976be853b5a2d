"""Phase views: the network's image shifted by half a feature pixel, so the tail consensus's reruns bin differently.

Why: the learned scorer reads F2d on a stride-4 grid and scatter-means the projected points into the same grid, so
where the grid's cells fall on the scene moves each candidate's score, and every rerun of the tail consensus on
one image shares that displacement. A view shifts the image by (dx, dy) px and the principal point alike (every
point keeps its place on the image content), which bins the scene at another phase of the grid; reruns on
different views then average out part of it. Measured on the paper protocol (docs/benchmarks.md,
docs/history.md): with 2 views (calibrate.GLOBAL_TAIL_VIEWS) the test set's RTE went from 0.512 to 0.481 m, the three
selection sets' down by 0.013-0.036 m, RR unchanged; 4 views did not hold up on the whole selection sets.

The global search itself (its hypotheses, the winner and the guard) reads view 0, the unshifted image: summing the
views' scores at every level turned one more pair per selection set to the wrong heading.
Scorer-agnostic: ``PhaseViewScorer`` wraps any scorer; ``tail_consensus`` picks the view of each rerun.
"""

from __future__ import annotations

from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, Iterator

import cv2
import numpy as np

from calib_app.geometry.camera import PinholeCamera
from calib_app.retrieval.frames import Frame
from calib_app.retrieval.scorers import SearchLevel


def shifted_frame(frame: Frame, dx: float, dy: float) -> Frame:
    """``frame`` with its image moved by (dx, dy) px (edge pixels repeated into the gap) and cx, cy moved alike."""
    if (dx, dy) == (0, 0):
        return frame
    h, w = frame.image.shape[:2]
    M = np.float32([[1.0, 0.0, dx], [0.0, 1.0, dy]])
    # nearest neighbour for whole-pixel shifts keeps the pixels' values; linear otherwise
    whole = float(dx).is_integer() and float(dy).is_integer()
    img = cv2.warpAffine(frame.image, M, (w, h), flags=cv2.INTER_NEAREST if whole else cv2.INTER_LINEAR,
                         borderMode=cv2.BORDER_REPLICATE)  # (H, W, 3) uint8
    K = frame.camera.K.copy()
    K[0, 2] += dx
    K[1, 2] += dy
    cam = PinholeCamera(w, h, K, frame.camera.distortion_model, frame.camera.dist)
    return Frame(points=frame.points, image=img, camera=cam, intensity=frame.intensity, meta=frame.meta,
                 ring=frame.ring)


def phase_offsets(n_views: int, stride: int = 4) -> list[tuple[float, float]]:
    """(dx, dy) px of ``n_views`` views: 1 -> the image alone; 2 -> also shifted by half a feature pixel on both
    axes; 4 -> the half-pixel lattice (0, 0), (s/2, 0), (0, s/2), (s/2, s/2) for feature stride s."""
    h = stride / 2.0
    lattices = {1: [(0.0, 0.0)], 2: [(0.0, 0.0), (h, h)], 4: [(0.0, 0.0), (h, 0.0), (0.0, h), (h, h)]}
    if n_views not in lattices:
        raise ValueError(f"views must be 1, 2 or 4, got {n_views}")
    return lattices[n_views]


@dataclass
class PhaseViews:
    """Prepared states of the views (view 0 unshifted) and the one that scores now (``active``)."""

    views: list[Any]
    offsets: list[tuple[float, float]]
    active: int = 0

    @property
    def n_views(self) -> int:
        return len(self.views)

    @contextmanager
    def select(self, v: int) -> Iterator["PhaseViews"]:
        """Score with view ``v`` inside the block, then with the one before."""
        if not 0 <= v < self.n_views:
            raise ValueError(f"view {v} out of range 0..{self.n_views - 1}")
        before, self.active = self.active, v
        try:
            yield self
        finally:
            self.active = before


class PhaseViewScorer:
    """Wraps a scorer: ``prepare`` prepares one state per view, ``score`` scores with the active view."""

    def __init__(self, base: Any, offsets: list[tuple[float, float]]):
        if not offsets or tuple(offsets[0]) != (0.0, 0.0):
            raise ValueError(f"view 0 must be the unshifted image, got offsets {offsets}")
        self.base, self.offsets = base, [tuple(map(float, o)) for o in offsets]
        self.name = getattr(base, "name", type(base).__name__)

    @property
    def last_timings(self) -> dict[str, float]:
        return getattr(self.base, "last_timings", {})

    def prepare(self, frame: Frame) -> PhaseViews:
        return PhaseViews([self.base.prepare(shifted_frame(frame, dx, dy)) for dx, dy in self.offsets],
                          list(self.offsets))

    def score(self, prepared: PhaseViews, T_cand: np.ndarray, level: SearchLevel | None = None) -> np.ndarray:
        return self.base.score(prepared.views[prepared.active], T_cand, level)
