"""Group axioms and round trips of calib_app.geometry.se3 (hypothesis property tests, numpy and torch)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from calib_app.geometry import se3

SETTINGS = settings(max_examples=50, deadline=None)
finite = st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False)
angle = st.floats(-np.pi, np.pi, allow_nan=False)
vec3 = arrays(np.float64, 3, elements=finite)
rpy_regular = st.tuples(angle, st.floats(-1.5, 1.5), angle).map(np.array)  # away from gimbal lock


@st.composite
def rotations(draw) -> np.ndarray:
    q = draw(arrays(np.float64, 4, elements=st.floats(-1, 1)).filter(lambda q: np.linalg.norm(q) > 1e-3))
    return se3.quat_to_matrix(q)


@st.composite
def transforms(draw) -> np.ndarray:
    return se3.make_T(draw(rotations()), draw(arrays(np.float64, 3, elements=st.floats(-100, 100))))


def _is_rotation(R: np.ndarray, tol: float = 1e-9) -> bool:
    return np.allclose(R.T @ R, np.eye(3), atol=tol) and abs(np.linalg.det(R) - 1) < tol


# ------------------------------------------------------------------------------------------------------------ SE(3)
@SETTINGS
@given(transforms())
def test_inverse_composes_to_identity(T):
    assert np.allclose(se3.compose(T, se3.invert(T)), np.eye(4), atol=1e-9)
    assert np.allclose(se3.compose(se3.invert(T), T), np.eye(4), atol=1e-9)
    assert np.allclose(se3.invert(se3.invert(T)), T, atol=1e-9)


@SETTINGS
@given(transforms(), transforms(), transforms())
def test_compose_is_associative_and_inverse_reverses_order(A, B, C):
    assert np.allclose(se3.compose(se3.compose(A, B), C), se3.compose(A, se3.compose(B, C)), atol=1e-6)
    assert np.allclose(se3.invert(se3.compose(A, B)), se3.compose(se3.invert(B), se3.invert(A)), atol=1e-6)
    assert se3.is_rigid(se3.compose(A, B, C))


@SETTINGS
@given(transforms(), transforms(), arrays(np.float64, (7, 3), elements=st.floats(-50, 50)))
def test_apply_matches_homogeneous_product_and_composition(A, B, p):
    homog = (A @ np.c_[p, np.ones(len(p))].T).T[:, :3]
    assert np.allclose(se3.apply(A, p), homog, atol=1e-8)
    assert np.allclose(se3.apply(se3.compose(A, B), p), se3.apply(A, se3.apply(B, p)), atol=1e-6)
    assert np.allclose(se3.apply(se3.invert(A), se3.apply(A, p)), p, atol=1e-8)


@SETTINGS
@given(transforms(), arrays(np.float64, (5, 3), elements=st.floats(-50, 50)))
def test_rigid_transform_preserves_distances(T, p):
    q = se3.apply(T, p)
    assert np.allclose(np.linalg.norm(q[1:] - q[0], axis=1), np.linalg.norm(p[1:] - p[0], axis=1), atol=1e-8)


def test_apply_batched_matches_loop():
    rng = np.random.default_rng(1)
    Ts = se3.T_from_xyz_rpy(rng.normal(size=(4, 3)), rng.uniform(-1, 1, size=(4, 3)))  # (4, 4, 4)
    p = rng.normal(size=(10, 3))
    out = se3.apply(Ts, p)
    assert out.shape == (4, 10, 3)
    for i in range(4):
        assert np.allclose(out[i], se3.apply(Ts[i], p))
    assert np.allclose(se3.invert(Ts) @ Ts, np.eye(4), atol=1e-12)


def test_apply_planes_is_apply_as_coordinate_planes():
    rng = np.random.default_rng(2)
    Ts = se3.T_from_xyz_rpy(rng.normal(size=(5, 3)), rng.uniform(-1, 1, size=(5, 3)))
    p = rng.normal(size=(7, 3)) * 20
    planes = se3.apply_planes(Ts, p)
    assert planes.shape == (5, 3, 7) and planes.dtype == np.float32
    assert np.allclose(planes.transpose(0, 2, 1), se3.apply(Ts, p), atol=1e-4)
    assert se3.apply_planes(Ts, p, dtype=np.float64).dtype == np.float64


def test_frame_convention_example():
    """A LiDAR (x forward, y left, z up) looking the camera's way: p_cam = T_cam_lidar @ p_lidar."""
    R_cam_lidar = np.array([[0, -1, 0], [0, 0, -1], [1, 0, 0]], dtype=float)
    T_cam_lidar = se3.make_T(R_cam_lidar, [0.0, -0.1, 0.0])
    ahead_left_up = np.array([[10.0, 2.0, 1.0]])
    assert np.allclose(se3.apply(T_cam_lidar, ahead_left_up), [[-2.0, -1.1, 10.0]])  # x right, y down, z fwd


# ---------------------------------------------------------------------------------------------------- rotations
@SETTINGS
@given(rpy_regular)
def test_euler_round_trip(rpy):
    R = se3.euler_to_matrix(rpy)
    assert _is_rotation(R)
    assert np.allclose(se3.matrix_to_euler(R), rpy, atol=1e-9)


@SETTINGS
@given(rotations())
def test_matrix_euler_matrix_round_trip_everywhere(R):
    assert np.allclose(se3.euler_to_matrix(se3.matrix_to_euler(R)), R, atol=1e-8)


def test_euler_convention_is_fixed_axes_xyz():
    roll, pitch, yaw = 0.3, -0.2, 1.1
    R = se3.euler_to_matrix([roll, pitch, yaw])
    assert np.allclose(R, se3.rot_z(yaw) @ se3.rot_y(pitch) @ se3.rot_x(roll))
    assert np.allclose(se3.rot_z(np.pi / 2) @ [1, 0, 0], [0, 1, 0])  # right-handed


@pytest.mark.parametrize("pitch", [np.pi / 2, -np.pi / 2])
def test_euler_at_gimbal_lock_still_reconstructs(pitch):
    R = se3.euler_to_matrix([0.4, pitch, -0.7])
    rpy = se3.matrix_to_euler(R)
    assert rpy[0] == 0.0
    assert np.allclose(se3.euler_to_matrix(rpy), R, atol=1e-9)


@SETTINGS
@given(rotations())
def test_quaternion_round_trip(R):
    q = se3.matrix_to_quat(R)
    assert np.isclose(np.linalg.norm(q), 1.0) and q[3] >= 0
    assert np.allclose(se3.quat_to_matrix(q), R, atol=1e-9)
    assert np.allclose(se3.quat_to_matrix(-q), R, atol=1e-9)  # q and -q are the same rotation


@SETTINGS
@given(arrays(np.float64, 4, elements=st.floats(-1, 1)).filter(lambda q: np.linalg.norm(q) > 1e-2))
def test_quaternion_from_matrix_recovers_input_up_to_sign(q):
    q = q / np.linalg.norm(q)
    q_back = se3.matrix_to_quat(se3.quat_to_matrix(q))
    assert np.allclose(q_back, q, atol=1e-9) or np.allclose(q_back, -q, atol=1e-9)


def test_quaternion_order_is_xyzw():
    q = se3.matrix_to_quat(se3.rot_z(np.pi / 2))
    assert np.allclose(q, [0, 0, np.sin(np.pi / 4), np.cos(np.pi / 4)])


@SETTINGS
@given(arrays(np.float64, 3, elements=st.floats(-1, 1)), st.floats(0.0, np.pi - 1e-3))
def test_axis_angle_round_trip(axis, theta):
    if np.linalg.norm(axis) < 1e-3:
        axis = np.array([0.0, 0.0, 1.0])
    rotvec = axis / np.linalg.norm(axis) * theta
    R = se3.axis_angle_to_matrix(rotvec)
    assert _is_rotation(R)
    assert np.isclose(se3.rotation_angle(R), theta, atol=1e-7)
    assert np.allclose(se3.matrix_to_axis_angle(R), rotvec, atol=1e-7)


@SETTINGS
@given(rotations())
def test_axis_angle_quaternion_and_euler_agree(R):
    assert np.allclose(se3.axis_angle_to_matrix(se3.matrix_to_axis_angle(R)), R, atol=1e-8)
    q = se3.matrix_to_quat(R)
    assert np.isclose(se3.rotation_angle(R), 2 * np.arctan2(np.linalg.norm(q[:3]), q[3]), atol=1e-7)


def test_axis_angle_small_angle_and_batch():
    rv = np.array([[1e-10, 0, 0], [0, 0.5, 0]])
    R = se3.axis_angle_to_matrix(rv)
    assert R.shape == (2, 3, 3)
    assert np.allclose(R[1], se3.rot_y(0.5))
    assert np.allclose(se3.matrix_to_axis_angle(R), rv, atol=1e-12)


def test_rotation_angle_is_exact_near_zero_and_pi():
    # arccos of the trace would give ~1e-8 rad of rounding noise here, or 0 for the 1e-10 rotation
    R = se3.axis_angle_to_matrix(np.array([[1e-10, 0, 0], [0, 2e-9, 0], [0, 0, np.pi - 1e-9]]))
    np.testing.assert_allclose(se3.rotation_angle(R), [1e-10, 2e-9, np.pi - 1e-9], rtol=1e-6, atol=0)
    Rk = se3.T_from_xyz_rpy([0, 0, 0], [0.3, -1.1, 2.0])[:3, :3]
    assert se3.rotation_angle(Rk @ Rk.T) < 1e-14  # rounding only


# ---------------------------------------------------------------------------------------------------- rigidity
def test_rigidity_and_orthonormalize():
    T = se3.T_from_xyz_rpy([1, 2, 3], [0.1, 0.2, 0.3])
    assert se3.is_rigid(T) and se3.rigidity_error(T) < 1e-12
    noisy = T.copy()
    noisy[:3, :3] += 1e-6 * np.arange(9).reshape(3, 3)
    assert 1e-7 < se3.rigidity_error(noisy) < 1e-4
    fixed = se3.orthonormalize(noisy)
    assert se3.rigidity_error(fixed) < 1e-12 and np.allclose(fixed, T, atol=1e-5)
    assert not se3.is_rigid(np.diag([1.0, 1.0, -1.0, 1.0]))  # a reflection
    assert not se3.is_rigid(np.diag([2.0, 1.0, 1.0, 1.0]))
    assert se3.rigidity_error(np.full((4, 4), np.nan)) == float("inf")


# ------------------------------------------------------------------------------------------------------- torch
@SETTINGS
@given(st.lists(rpy_regular, min_size=1, max_size=4))
def test_torch_euler_matches_numpy(rpys):
    rpy = np.stack(rpys)
    R_t = se3.euler_to_matrix_torch(torch.as_tensor(rpy))
    assert np.allclose(R_t.numpy(), se3.euler_to_matrix(rpy), atol=1e-12)


def test_torch_apply_and_invert_match_numpy():
    rng = np.random.default_rng(2)
    Ts = se3.T_from_xyz_rpy(rng.normal(size=(3, 3)), rng.uniform(-2, 2, size=(3, 3)))
    p = rng.normal(size=(8, 3))
    Tt, pt = torch.as_tensor(Ts), torch.as_tensor(p)
    assert np.allclose(se3.apply_torch(Tt, pt).numpy(), se3.apply(Ts, p), atol=1e-12)
    assert np.allclose(se3.apply_torch(Tt, pt.expand(3, 8, 3)).numpy(), se3.apply(Ts, p), atol=1e-12)
    assert np.allclose(se3.invert_torch(Tt).numpy(), se3.invert(Ts), atol=1e-12)
    rpy = torch.tensor([[0.1, 0.2, 0.3]], requires_grad=True)
    se3.euler_to_matrix_torch(rpy).sum().backward()  # differentiable for the model
    assert rpy.grad is not None and torch.isfinite(rpy.grad).all()


def test_camera_centres_are_minus_R_transpose_t_one_or_batched():
    T = se3.make_T(se3.rot_y(0.3), [1.0, -2.0, 0.5])
    np.testing.assert_allclose(se3.camera_centres(T), se3.invert(T)[:3, 3], atol=1e-12)  # (3,)
    Ts = np.stack([T, np.eye(4)])
    np.testing.assert_allclose(se3.camera_centres(Ts), [se3.invert(T)[:3, 3], np.zeros(3)], atol=1e-12)  # (2, 3)
