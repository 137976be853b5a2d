"""Phase views: shifted images keep every point on its content, the wrapper scores with the active view, and the
tail consensus spreads its reruns over the views."""

import numpy as np
import pytest

from calib_app.geometry.camera import PinholeCamera
from calib_app.geometry.se3 import invert, make_T, rot_y
from calib_app.mafree.phase_views import PhaseViews, PhaseViewScorer, phase_offsets, shifted_frame
from calib_app.retrieval.frames import Frame
from calib_app.retrieval.schedule import paper_schedule
from calib_app.retrieval.solver import retrieve, tail_consensus
from calib_app.retrieval.tail_consensus import TailConfig
from calib_app.retrieval.trace import Trace


def _frame() -> Frame:
    rng = np.random.default_rng(0)
    K = np.array([[100.0, 0.0, 32.0], [0.0, 100.0, 12.0], [0.0, 0.0, 1.0]])
    img = rng.integers(0, 256, (24, 64, 3), dtype=np.uint8)
    pts = rng.uniform([-2, -1, 4], [2, 1, 8], (50, 3)).astype(np.float32)
    return Frame(points=pts, image=img, camera=PinholeCamera(64, 24, K), intensity=np.ones(50, np.float32))


def test_a_shifted_view_moves_image_and_principal_point_together():
    f = _frame()
    g = shifted_frame(f, 2, 3)
    # every pixel's content moved by (2, 3); the first columns / rows repeat the edge
    assert np.array_equal(g.image[3:, 2:], f.image[:-3, :-2])
    assert np.array_equal(g.image[3:, 0], f.image[:-3, 0]) and np.array_equal(g.image[0, 2:], f.image[0, :-2])
    # ... and so does every projected point: it stays on the same content
    uv_f, _ = f.camera.project(f.points.astype(np.float64))
    uv_g, _ = g.camera.project(g.points.astype(np.float64))
    np.testing.assert_allclose(uv_g - uv_f, np.tile([2.0, 3.0], (len(uv_f), 1)), atol=1e-9)
    assert np.array_equal(g.points, f.points) and np.array_equal(g.intensity, f.intensity)
    assert shifted_frame(f, 0, 0) is f


def test_offsets_are_half_a_feature_pixel():
    assert phase_offsets(1) == [(0.0, 0.0)]
    assert phase_offsets(2, stride=4) == [(0.0, 0.0), (2.0, 2.0)]
    assert phase_offsets(4, stride=2) == [(0.0, 0.0), (1.0, 0.0), (0.0, 1.0), (1.0, 1.0)]
    with pytest.raises(ValueError, match="views must be 1, 2 or 4"):
        phase_offsets(3)


class CxScorer:
    """Prepares the frame's principal point; scores every candidate with it (so a score names its view)."""

    name = "cx"

    def prepare(self, frame):
        return float(frame.camera.K[0, 2])

    def score(self, prepared, T_cand, level=None):
        return np.full(len(T_cand), prepared)


def test_the_wrapper_scores_with_view_0_unless_another_is_selected():
    s = PhaseViewScorer(CxScorer(), phase_offsets(4))
    p = s.prepare(_frame())
    assert isinstance(p, PhaseViews) and p.n_views == 4 and p.views == [32.0, 34.0, 32.0, 34.0]
    T = np.eye(4)[None]
    assert s.score(p, T)[0] == 32.0 and s.name == "cx"
    with p.select(1):
        assert s.score(p, T)[0] == 34.0
    assert p.active == 0 and s.score(p, T)[0] == 32.0
    with pytest.raises(ValueError, match="out of range"):
        with p.select(4):
            pass
    with pytest.raises(ValueError, match="view 0 must be the unshifted image"):
        PhaseViewScorer(CxScorer(), [(2.0, 2.0)])


class ViewLogScorer:
    """A bowl around T_gt; records which view scored each call (the prepared state is PhaseViews of view ids)."""

    name = "log"

    def __init__(self, T_gt):
        self.T_gt, self.calls = T_gt, []

    def score(self, prepared, T_cand, level=None):
        self.calls.append(prepared.views[prepared.active] if isinstance(prepared, PhaseViews) else prepared)
        d = (T_cand @ invert(self.T_gt))[:, :3, 3]
        return -np.sum(d ** 2, axis=1)


def test_tail_reruns_spread_over_the_views_and_the_record_says_so(tmp_path):
    T_gt = np.eye(4)
    sched = paper_schedule()
    T = invert(make_T(rot_y(0.01), [0.3, 0.0, -0.2])) @ T_gt
    scorer = ViewLogScorer(T_gt)
    prepared = PhaseViews(views=["v0", "v1"], offsets=[(0, 0), (2, 2)])
    _, rec = tail_consensus(scorer, prepared, sched, T, TailConfig(restarts=3))
    per_rerun = 9 - 4 + 1  # each rerun's levels 4..8 and its guard
    assert scorer.calls == ["v1"] * per_rerun + ["v0"] * per_rerun + ["v1"] * per_rerun
    assert rec["views"] == 2 and prepared.active == 0
    # a plain prepared state: no views, the record as before
    scorer = ViewLogScorer(T_gt)
    _, plain = tail_consensus(scorer, "no views", sched, T, TailConfig(restarts=3))
    assert "views" not in plain and set(scorer.calls) == {"no views"}
    # a whole search: the paths and the guard read view 0, the reruns the others; a saved trace keeps the count
    scorer = ViewLogScorer(T_gt)
    trace = retrieve(scorer, None, T, sched, prepared=PhaseViews(["v0", "v1", "v2", "v3"], [(0, 0)] * 4),
                     tail=TailConfig(restarts=6, views=4))
    assert scorer.calls[:9] == ["v0"] * 9 and scorer.calls[-1] == "v0"
    assert [scorer.calls[9 + r * per_rerun] for r in range(6)] == ["v1", "v2", "v3", "v0", "v1", "v2"]
    assert Trace.load(trace.save(tmp_path / "t.npz")).consensus["views"] == 4


def test_tail_config_refuses_other_view_counts():
    with pytest.raises(ValueError, match="views must be 1, 2 or 4"):
        TailConfig(views=3)
