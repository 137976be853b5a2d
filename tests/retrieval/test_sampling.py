import numpy as np
import pytest

from calib_app.geometry.se3 import T_from_xyz_rpy, apply, invert, is_rigid, rot_y
from calib_app.retrieval.sampling import apply_offsets, grid_params, offsets_to_T, sample_candidates
from calib_app.retrieval.schedule import Level, fine_schedule, paper_schedule

T0 = T_from_xyz_rpy([0.1, -0.2, 0.3], [0.05, -0.1, 1.2])


def test_paper_grid_729_yaw_about_camera_y_and_ground_translation():
    g = sample_candidates(T0, paper_schedule().levels[0])
    assert g.n == 729 and g.T.shape == (729, 4, 4) and g.params.shape == (729, 6)
    assert g.shape == (1, 9, 1, 9, 1, 9)
    np.testing.assert_array_equal(g.T[g.center_index], T0)
    np.testing.assert_array_equal(g.params[g.center_index], 0.0)
    assert np.all(g.params[:, [0, 2, 4]] == 0)
    np.testing.assert_allclose(np.unique(np.round(np.degrees(g.params[:, 1]), 9)), np.arange(-160, 161, 40))
    np.testing.assert_allclose(np.unique(g.params[:, 3]), np.linspace(-10, 10, 9))
    assert all(is_rigid(T) for T in g.T)


def test_offset_is_applied_in_the_camera_frame():
    params = np.array([[0.0, 0.3, 0.0, 1.0, 0.0, -2.0]])
    T = apply_offsets(T0, params)[0]
    # T_cand = [Ry(0.3) | (1, 0, -2)] @ T_center: points rotate about the camera centre, then shift in camera axes
    expected = np.eye(4)
    expected[:3, :3] = rot_y(0.3)
    expected[:3, 3] = [1.0, 0.0, -2.0]
    np.testing.assert_allclose(T, expected @ T0, atol=1e-12)
    # a pure rotation offset keeps the camera centre (in the LiDAR frame) where it was
    Tr = apply_offsets(T0, np.array([[0.1, -0.2, 0.3, 0, 0, 0]]))[0]
    np.testing.assert_allclose(invert(Tr)[:3, 3], invert(T0)[:3, 3], atol=1e-12)
    p = np.array([[1.0, 2.0, 3.0]])
    np.testing.assert_allclose(apply(T, p), apply(offsets_to_T(params)[0], apply(T0, p)), atol=1e-12)


def test_6dof_grid_is_symmetric_and_contains_centre():
    g = sample_candidates(T0, fine_schedule().levels[0])
    assert g.n == 3**6 and g.shape == (3,) * 6
    np.testing.assert_allclose(g.params.sum(axis=0), 0.0, atol=1e-12)
    for a in range(6):
        vals = np.unique(g.params[:, a])
        assert len(vals) == 3
        np.testing.assert_allclose(vals, -vals[::-1])
    np.testing.assert_array_equal(g.T[g.center_index], T0)
    assert len({tuple(np.round(p, 12)) for p in g.params}) == g.n


def test_grid_order_rotation_major_and_indices():
    lv = Level(rot_range_deg=(0, 10, 0), rot_counts=(1, 3, 1), trans_range_m=(1, 0, 1), trans_counts=(3, 1, 5))
    g = sample_candidates(np.eye(4), lv)
    idx = g.grid_indices()
    assert idx.shape == (45, 6)
    # candidates sharing a rotation are contiguous
    assert np.all(np.diff(idx[:, 1]) >= 0)
    np.testing.assert_array_equal(grid_params(g.axis_values), g.params)


def test_bad_inputs():
    with pytest.raises(ValueError, match="rigid"):
        sample_candidates(np.ones((4, 4)), paper_schedule().levels[0])
    with pytest.raises(ValueError, match=r"\(M, 6\)"):
        offsets_to_T(np.zeros((3, 5)))
