import math

import numpy as np
import pytest
import torch

from lerobot_ximitator import pose as P


def random_rotations(n: int, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    q = torch.randn(n, 4, generator=g, dtype=torch.float64)
    return P.quaternion_to_matrix(q, order="wxyz")


def test_rotations_are_orthonormal():
    r = random_rotations(100)
    eye = torch.eye(3, dtype=torch.float64).expand(100, 3, 3)
    assert torch.allclose(r.transpose(-1, -2) @ r, eye, atol=1e-10)
    assert torch.allclose(torch.linalg.det(r), torch.ones(100, dtype=torch.float64), atol=1e-10)


def test_rot6d_round_trip_uses_columns():
    r = random_rotations(50, seed=1)
    r6 = P.matrix_to_rot6d(r)
    assert torch.allclose(r6[:, :3], r[:, :, 0]) and torch.allclose(r6[:, 3:], r[:, :, 1])
    assert torch.allclose(P.rot6d_to_matrix(r6), r, atol=1e-10)


def test_pose9d_matrix_round_trip_multi_object_and_batch_shape():
    r = random_rotations(2 * 3 * 5, seed=2).reshape(2, 3, 5, 3, 3)  # batch (2, 3), 5 objects
    t = torch.randn(2, 3, 5, 3, dtype=torch.float64)
    mat = torch.zeros(2, 3, 5, 4, 4, dtype=torch.float64)
    mat[..., :3, :3], mat[..., :3, 3], mat[..., 3, 3] = r, t, 1
    pose = P.matrix_to_pose9d(mat)
    assert pose.shape == (2, 3, 45)
    assert torch.allclose(P.pose9d_to_matrix(pose), mat, atol=1e-10)
    assert P.num_objects(45) == 5


@pytest.mark.parametrize("order", ["wxyz", "xyzw"])
def test_quaternion_round_trip_both_orders(order):
    r = random_rotations(64, seed=3)
    q = P.matrix_to_quaternion(r, order=order)
    w = q[:, 0] if order == "wxyz" else q[:, 3]
    assert (w >= 0).all()
    assert torch.allclose(P.quaternion_to_matrix(q, order=order), r, atol=1e-9)


def test_known_rotation_90deg_about_z_in_both_orders():
    s = math.sqrt(0.5)
    rz = torch.tensor([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]], dtype=torch.float64)
    assert torch.allclose(
        P.quaternion_to_matrix(torch.tensor([s, 0, 0, s], dtype=torch.float64), "wxyz"), rz, atol=1e-12
    )
    assert torch.allclose(
        P.quaternion_to_matrix(torch.tensor([0, 0, s, s], dtype=torch.float64), "xyzw"), rz, atol=1e-12
    )
    pose = P.pose9d_from_pos_quat(
        torch.zeros(1, 3, dtype=torch.float64), torch.tensor([[s, 0, 0, s]], dtype=torch.float64), "wxyz"
    )
    # columns of Rz: first (0, 1, 0), second (-1, 0, 0)
    assert torch.allclose(pose, torch.tensor([0, 0, 0, 0, 1, 0, -1, 0, 0], dtype=torch.float64), atol=1e-12)
    pos, quat = P.pose9d_to_pos_quat(pose, "xyzw")
    assert torch.allclose(quat, torch.tensor([[0, 0, s, s]], dtype=torch.float64), atol=1e-12)


def test_quaternion_order_is_required():
    with pytest.raises(ValueError, match="wxyz"):
        P.quaternion_to_matrix(torch.zeros(4), order="zyxw")  # type: ignore[arg-type]


def test_degenerate_6d_input_gives_finite_rotation():
    bad = torch.tensor(
        [[0.0] * 6, [1, 0, 0, 2, 0, 0], [0, 0, 0, 0, 1, 0], [1e-12, 0, 0, 0, 1e-12, 0], [0, 1, 0, 0, 1, 0]],
        dtype=torch.float32,
    )
    r = P.rot6d_to_matrix(bad)
    assert torch.isfinite(r).all()
    eye = torch.eye(3).expand(len(bad), 3, 3)
    assert torch.allclose(r.transpose(-1, -2) @ r, eye, atol=1e-5)
    assert torch.allclose(torch.linalg.det(r), torch.ones(len(bad)), atol=1e-5)
    assert torch.isfinite(P.rotation_error(torch.zeros(2, 9), torch.zeros(2, 9))).all()


def test_errors_translation_and_geodesic_rotation():
    ident = torch.tensor([0, 0, 0, 1, 0, 0, 0, 1, 0], dtype=torch.float64)
    s = math.sqrt(0.5)
    rz90 = P.pose9d_from_pos_quat(
        torch.tensor([[0.03, 0.04, 0.0]], dtype=torch.float64),
        torch.tensor([[s, 0, 0, s]], dtype=torch.float64),
        "wxyz",
    )
    assert torch.allclose(P.translation_error(rz90, ident), torch.tensor([0.05], dtype=torch.float64))
    assert torch.allclose(P.rotation_error(rz90, ident), torch.tensor([math.pi / 2], dtype=torch.float64))
    two = torch.cat([ident, rz90])
    assert P.rotation_error(two, two).shape == (2,)
    assert torch.allclose(P.rotation_error(two, two), torch.zeros(2, dtype=torch.float64), atol=1e-6)


def test_pose_length_must_be_multiple_of_nine():
    with pytest.raises(ValueError, match="9\\*n"):
        P.num_objects(10)
    with pytest.raises(ValueError, match="9\\*n"):
        P.pose9d_to_matrix(torch.zeros(3, 8))


def test_numpy_helpers_match_torch():
    r = random_rotations(4, seed=5).numpy()
    t = np.random.default_rng(0).normal(size=(4, 3))
    pose = P.pose9d_from_matrix_np(r, t)
    assert pose.dtype == np.float32 and pose.shape == (4, 9)
    back = P.pose9d_to_matrix_np(pose)[:, 0]
    assert np.allclose(back[:, :3, :3], r, atol=1e-6) and np.allclose(back[:, :3, 3], t, atol=1e-6)
    assert P.pose_feature_names(2)[9] == "obj1.tx@world" and len(P.pose_feature_names(2)) == 18
