"""calib_app.studies.objectives: every candidate scores the truth above a 2 deg rotated pose on the ray-cast toy
frame; the frame mean scores each frame at its own motion; pinhole undistorts."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from calib_app.edges.nid import NID, equalise, nid
from calib_app.geometry.camera import PinholeCamera
from calib_app.geometry.se3 import T_from_xyz_rpy
from calib_app.retrieval.sampling import offsets_to_T
from calib_app.studies.objectives import OBJECTIVES, FrameMean, pinhole


def turned(T: np.ndarray, axis: int, deg: float) -> np.ndarray:
    d = np.zeros((1, 6))
    d[0, axis] = np.radians(deg)
    return offsets_to_T(d)[0] @ T


@pytest.mark.parametrize("name", list(OBJECTIVES))
@pytest.mark.parametrize("axis", [0, 1, 2])
def test_each_objective_scores_the_truth_above_a_2_deg_rotated_pose(toy, name, axis):
    frame, T = toy
    objective = OBJECTIVES[name]
    prepared = objective.prepare(frame)
    anchored = objective.anchor(prepared, T)
    s = objective.score(anchored, np.stack([T, turned(T, axis, 2.0), turned(T, axis, -2.0)]))
    assert s.shape == (3,) and np.all(np.isfinite(s))
    assert s[0] > s[1] and s[0] > s[2], s


def test_frame_mean_scores_each_frame_at_its_motion(toy):
    frame, T = toy
    motion = T_from_xyz_rpy(np.array([0.4, 0.05, 0.0]), np.radians([0.0, 0.0, 0.7]))
    scan = dataclasses.replace(frame, points=(frame.points @ np.linalg.inv(motion)[:3, :3].T
                                              + np.linalg.inv(motion)[:3, 3]).astype(np.float32))
    edge = OBJECTIVES["edge4px"]
    alone = [edge.score(edge.anchor(edge.prepare(f), T_f), T_f[None])[0] for f, T_f in ((frame, T), (scan, T @ motion))]
    mean = FrameMean(edge)
    assert mean.name == "multi:edge4px"
    with_motion = mean.prepare([(frame, np.eye(4)), (scan, motion)])
    s_true = mean.score(mean.anchor(with_motion, T), np.stack([T, turned(T, 2, 1.0)]))
    assert s_true[0] == pytest.approx(np.mean(alone), abs=1e-5) and s_true[0] > s_true[1]
    without = mean.prepare([(frame, np.eye(4)), (scan, np.eye(4))])
    assert mean.score(mean.anchor(without, T), T[None])[0] < s_true[0] - 0.02  # the moved scan is off without it


def test_nid_is_zero_when_one_variable_determines_the_other_and_one_when_independent(toy):
    rng = np.random.default_rng(0)
    levels = rng.integers(0, 16, 20000)
    assert nid(levels, (levels + 0.5) / 16, 16) == pytest.approx(0.0, abs=1e-9)
    assert nid(levels, rng.uniform(0, 1, 20000), 16) > 0.95
    np.testing.assert_allclose(equalise(np.array([5.0, 1.0, 3.0])), [2 / 3, 0.0, 1 / 3])
    with pytest.raises(ValueError, match="intensity"):
        NID().prepare(dataclasses.replace(toy[0], intensity=None))


def test_pinhole_keeps_an_undistorted_frame_and_undistorts_a_distorted_one(toy):
    frame, _ = toy
    assert pinhole(frame) is frame
    K = frame.camera.K
    cam = PinholeCamera(frame.camera.width, frame.camera.height, K, distortion_model="plumb_bob",
                        dist=np.array([-0.2, 0.05, 0.0, 0.0, 0.0]))
    out = pinhole(dataclasses.replace(frame, camera=cam))
    assert not out.camera.is_distorted and out.image.shape == frame.image.shape
    np.testing.assert_allclose(out.camera.K, K)
    assert not np.array_equal(out.image, frame.image)
