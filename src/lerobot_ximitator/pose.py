"""SE(3) <-> 9-d pose vectors, quaternions and pose errors: the one pose module of the project.

Layout of one object's pose (``observation.object_pose`` holds ``9 * n`` of these, one per object)::

    [tx, ty, tz, R00, R10, R20, R01, R11, R21]

i.e. translation in metres followed by the first two COLUMNS of the rotation matrix R
(Zhou et al. 2019, "On the continuity of rotation representations"). Decoding uses
Gram-Schmidt. Note that pytorch3d's ``matrix_to_rotation_6d`` uses ROWS: do not mix the two.

Quaternions are only an import/export format and every function that takes or returns one
names its order in the argument (``order="wxyz"`` or ``order="xyzw"``); there is no default.

Every torch function accepts any leading batch shape ``(..., 9n)`` / ``(..., 4, 4)``, and
returns finite values for degenerate 6-d input (zero or parallel columns): the Gram-Schmidt
step falls back to a fixed orthogonal direction instead of dividing by zero.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
import torch

POSE_DIM = 9
"""Length of one object's pose vector: 3 translation + 6 rotation (two matrix columns)."""

QuatOrder = Literal["wxyz", "xyzw"]

_EPS = 1e-8


def num_objects(pose_dim: int) -> int:
    """Number of objects in a pose vector of length ``pose_dim``; raises if not a multiple of 9."""
    if pose_dim <= 0 or pose_dim % POSE_DIM != 0:
        raise ValueError(
            f"A pose vector must have length 9*n (n objects, each [tx, ty, tz, r6d(6)]), got length "
            f"{pose_dim}. Check the shape of 'observation.object_pose' in your dataset."
        )
    return pose_dim // POSE_DIM


def pose_feature_names(n_objects: int, frame: str = "world") -> list[str]:
    """Human-readable names of every dimension of a ``9 * n_objects`` pose vector.

    Used as LeRobot feature metadata (``names``), e.g. ``obj0.tx@world``, ``obj0.R10@world``.
    """
    per_object = ["tx", "ty", "tz", "R00", "R10", "R20", "R01", "R11", "R21"]
    return [f"obj{i}.{name}@{frame}" for i in range(n_objects) for name in per_object]


def object_pose_feature(n_objects: int, frame: str = "world") -> dict:
    """The dataset feature of ``observation.object_pose`` for ``n_objects`` targets: float32 (9n,), named."""
    return {
        "dtype": "float32",
        "shape": (POSE_DIM * n_objects,),
        "names": pose_feature_names(n_objects, frame),
    }


# --------------------------------------------------------------------------------------
# torch
# --------------------------------------------------------------------------------------


def _split_objects(pose: torch.Tensor) -> torch.Tensor:
    """(..., 9n) -> (..., n, 9)."""
    n = num_objects(pose.shape[-1])
    return pose.reshape(*pose.shape[:-1], n, POSE_DIM)


def _safe_normalize(v: torch.Tensor, fallback: torch.Tensor) -> torch.Tensor:
    """Normalise the last axis of ``v``; rows with (near) zero norm take ``fallback`` (unit)."""
    norm = v.norm(dim=-1, keepdim=True)
    ok = norm > _EPS
    return torch.where(ok, v / norm.clamp_min(_EPS), fallback.expand_as(v))


def rot6d_to_matrix(r6d: torch.Tensor) -> torch.Tensor:
    """Decode 6-d rotations (two columns a1, a2 of R, concatenated) to rotation matrices.

    Args:
        r6d: (..., 6) as ``[a1 (3), a2 (3)]``.
    Returns:
        (..., 3, 3) rotation matrices whose columns are ``b1, b2, b3`` (Gram-Schmidt).
        Degenerate inputs (zero a1, or a2 parallel to a1) give a valid rotation, never NaN.
    """
    a1, a2 = r6d[..., :3], r6d[..., 3:6]
    ex = r6d.new_tensor([1.0, 0.0, 0.0])
    ey = r6d.new_tensor([0.0, 1.0, 0.0])
    b1 = _safe_normalize(a1, ex)
    a2_orth = a2 - (b1 * a2).sum(-1, keepdim=True) * b1
    # If a2 is (nearly) parallel to b1, pick any direction orthogonal to b1 instead.
    helper = torch.where((b1[..., :1].abs() < 0.9), ex.expand_as(b1), ey.expand_as(b1))
    helper_orth = helper - (b1 * helper).sum(-1, keepdim=True) * b1
    helper_orth = helper_orth / helper_orth.norm(dim=-1, keepdim=True).clamp_min(_EPS)
    norm2 = a2_orth.norm(dim=-1, keepdim=True)
    b2 = torch.where(norm2 > _EPS * 10, a2_orth / norm2.clamp_min(_EPS), helper_orth)
    b3 = torch.cross(b1, b2, dim=-1)
    return torch.stack([b1, b2, b3], dim=-1)


def matrix_to_rot6d(rot: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) rotation matrices -> (..., 6) as the first two COLUMNS ``[R00,R10,R20,R01,R11,R21]``."""
    return torch.cat([rot[..., :, 0], rot[..., :, 1]], dim=-1)


def pose9d_to_matrix(pose: torch.Tensor) -> torch.Tensor:
    """(..., 9n) pose vectors -> (..., n, 4, 4) homogeneous transforms."""
    per_obj = _split_objects(pose)
    rot = rot6d_to_matrix(per_obj[..., 3:9])
    mat = torch.zeros(*per_obj.shape[:-1], 4, 4, dtype=pose.dtype, device=pose.device)
    mat[..., :3, :3] = rot
    mat[..., :3, 3] = per_obj[..., :3]
    mat[..., 3, 3] = 1.0
    return mat


def matrix_to_pose9d(mat: torch.Tensor) -> torch.Tensor:
    """(..., n, 4, 4) homogeneous transforms -> (..., 9n) pose vectors."""
    per_obj = torch.cat([mat[..., :3, 3], matrix_to_rot6d(mat[..., :3, :3])], dim=-1)
    return per_obj.reshape(*per_obj.shape[:-2], -1)


def quaternion_to_matrix(quat: torch.Tensor, order: QuatOrder) -> torch.Tensor:
    """(..., 4) quaternions in the given ``order`` -> (..., 3, 3). Non-unit input is normalised."""
    if order == "xyzw":
        quat = quat[..., [3, 0, 1, 2]]
    elif order != "wxyz":
        raise ValueError(f"order must be 'wxyz' or 'xyzw', got {order!r}")
    quat = _safe_normalize(quat, quat.new_tensor([1.0, 0.0, 0.0, 0.0]))
    w, x, y, z = quat.unbind(-1)
    rows = [
        1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
        2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
        2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y),
    ]  # fmt: skip
    return torch.stack(rows, dim=-1).reshape(*quat.shape[:-1], 3, 3)


def matrix_to_quaternion(rot: torch.Tensor, order: QuatOrder) -> torch.Tensor:
    """(..., 3, 3) rotation matrices -> (..., 4) unit quaternions with w >= 0, in ``order``."""
    if order not in ("wxyz", "xyzw"):
        raise ValueError(f"order must be 'wxyz' or 'xyzw', got {order!r}")
    m = rot
    # Shepperd's method: pick, per matrix, the best conditioned of four candidate formulas.
    diag = torch.stack([m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]], dim=-1)
    trace = diag.sum(-1)
    cands = torch.stack(
        [
            torch.stack([1 + trace, m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]], -1),
            torch.stack([m[..., 2, 1] - m[..., 1, 2], 1 + 2 * m[..., 0, 0] - trace, m[..., 0, 1] + m[..., 1, 0], m[..., 0, 2] + m[..., 2, 0]], -1),
            torch.stack([m[..., 0, 2] - m[..., 2, 0], m[..., 0, 1] + m[..., 1, 0], 1 + 2 * m[..., 1, 1] - trace, m[..., 1, 2] + m[..., 2, 1]], -1),
            torch.stack([m[..., 1, 0] - m[..., 0, 1], m[..., 0, 2] + m[..., 2, 0], m[..., 1, 2] + m[..., 2, 1], 1 + 2 * m[..., 2, 2] - trace], -1),
        ],
        dim=-2,
    )  # (..., 4 candidates, 4 wxyz)  # fmt: skip
    best = torch.stack([trace, diag[..., 0], diag[..., 1], diag[..., 2]], dim=-1).argmax(-1)
    quat = torch.take_along_dim(cands, best[..., None, None].expand(*best.shape, 1, 4), dim=-2)[..., 0, :]
    quat = quat / quat.norm(dim=-1, keepdim=True).clamp_min(_EPS)
    quat = torch.where(quat[..., :1] < 0, -quat, quat)
    if order == "xyzw":
        quat = quat[..., [1, 2, 3, 0]]
    return quat


def pose9d_from_pos_quat(pos: torch.Tensor, quat: torch.Tensor, order: QuatOrder) -> torch.Tensor:
    """(..., n, 3) translations and (..., n, 4) quaternions -> (..., 9n) pose vectors."""
    per_obj = torch.cat([pos, matrix_to_rot6d(quaternion_to_matrix(quat, order))], dim=-1)
    return per_obj.reshape(*per_obj.shape[:-2], -1)


def pose9d_to_pos_quat(pose: torch.Tensor, order: QuatOrder) -> tuple[torch.Tensor, torch.Tensor]:
    """(..., 9n) pose vectors -> ((..., n, 3) translations, (..., n, 4) quaternions in ``order``)."""
    per_obj = _split_objects(pose)
    return per_obj[..., :3], matrix_to_quaternion(rot6d_to_matrix(per_obj[..., 3:9]), order)


def translation_error(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Euclidean translation error per object, in the pose's units (metres).

    Args:
        pred, target: (..., 9n) pose vectors.
    Returns:
        (..., n)
    """
    return (_split_objects(pred)[..., :3] - _split_objects(target)[..., :3]).norm(dim=-1)


def rotation_error(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Geodesic rotation error per object in radians, in [0, pi].

    Args:
        pred, target: (..., 9n) pose vectors (rotations are Gram-Schmidt decoded first).
    Returns:
        (..., n)
    """
    r_pred = rot6d_to_matrix(_split_objects(pred)[..., 3:9])
    r_true = rot6d_to_matrix(_split_objects(target)[..., 3:9])
    trace = (r_pred.transpose(-1, -2) @ r_true).diagonal(dim1=-2, dim2=-1).sum(-1)
    cos = ((trace - 1) / 2).clamp(-1.0, 1.0)
    return torch.acos(cos)


def rotvec_to_matrix(rotvec: torch.Tensor) -> torch.Tensor:
    """(..., 3) rotation vectors (axis * angle, radians) -> (..., 3, 3) rotation matrices (exp of the skew matrix)."""
    x, y, z = rotvec.unbind(-1)
    zero = torch.zeros_like(x)
    skew = torch.stack([zero, -z, y, z, zero, -x, -y, x, zero], dim=-1).reshape(*rotvec.shape[:-1], 3, 3)
    return torch.linalg.matrix_exp(skew)


def perturb_pose9d(
    pose: torch.Tensor, rotation_std: float, translation_std: float, generator: torch.Generator | None = None
) -> torch.Tensor:
    """Zero-mean noise on (..., 9n) poses, per object: ``R' = exp([w]x) R`` with a world-frame rotation
    vector ``w ~ N(0, rotation_std^2 I)`` (radians), and ``t' = t + N(0, translation_std^2 I)`` (metres).

    The paper's oracle "gt + noise" (appendix B: 0.2 rad, 0.02 m); the rotation part stays a rotation.
    """
    mat = pose9d_to_matrix(pose)
    shape = (*mat.shape[:-2], 3)
    rotvec = torch.randn(shape, generator=generator, dtype=pose.dtype, device=pose.device) * rotation_std
    shift = torch.randn(shape, generator=generator, dtype=pose.dtype, device=pose.device) * translation_std
    noisy = mat.clone()
    noisy[..., :3, :3] = rotvec_to_matrix(rotvec) @ mat[..., :3, :3]
    noisy[..., :3, 3] = mat[..., :3, 3] + shift
    return matrix_to_pose9d(noisy)


def orthonormalize_pose9d(pose: torch.Tensor) -> torch.Tensor:
    """Project the rotation part of (..., 9n) pose vectors onto valid rotations (Gram-Schmidt)."""
    return matrix_to_pose9d(pose9d_to_matrix(pose))


# --------------------------------------------------------------------------------------
# numpy (used by the recorder and the env, which work in numpy)
# --------------------------------------------------------------------------------------


def pose9d_from_matrix_np(rot: np.ndarray, pos: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) and translations (..., 3) -> (..., 9) float32 pose vectors."""
    rot = np.asarray(rot, dtype=np.float64)
    pos = np.asarray(pos, dtype=np.float64)
    return np.concatenate([pos, rot[..., :, 0], rot[..., :, 1]], axis=-1).astype(np.float32)


def pose9d_to_matrix_np(pose: np.ndarray) -> np.ndarray:
    """(..., 9n) pose vectors -> (..., n, 4, 4) float64 transforms (through the torch decoder)."""
    return pose9d_to_matrix(torch.as_tensor(np.asarray(pose), dtype=torch.float64)).numpy()


# --------------------------------------------------------------------------------------
# rigid transforms (4x4, numpy): checks, distances and means, for the pose labeller
# --------------------------------------------------------------------------------------


def check_rigid_np(transform: np.ndarray, what: str = "transform") -> None:
    """Raise ValueError (naming ``what``) unless ``transform`` is a finite 4x4 rigid transform."""
    t = np.asarray(transform, dtype=np.float64)
    if t.shape != (4, 4) or not np.isfinite(t).all():
        raise ValueError(
            f"{what} must be a 4x4 matrix of finite numbers, got {np.asarray(transform).tolist()!r}"
        )
    r = t[:3, :3]
    if (
        not np.allclose(r @ r.T, np.eye(3), atol=1e-4)
        or np.linalg.det(r) < 0
        or not np.allclose(t[3], [0, 0, 0, 1])
    ):
        raise ValueError(
            f"{what} must be a rigid transform (an orthonormal rotation with det +1 in the top-left 3x3, "
            f"last row 0 0 0 1), got {t.tolist()!r}"
        )


def rotation_angle_deg_np(a: np.ndarray, b: np.ndarray) -> float:
    """Geodesic angle between the rotations of two transforms (4x4 or 3x3), degrees."""
    r = np.asarray(a)[:3, :3].T @ np.asarray(b)[:3, :3]
    return float(np.degrees(np.arccos(np.clip((np.trace(r) - 1.0) / 2.0, -1.0, 1.0))))


def transform_errors_np(pred: np.ndarray, true: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per transform of (..., 4, 4) stacks: (translation error (m), rotation error (deg)), each (...)."""
    pred, true = np.asarray(pred, np.float64), np.asarray(true, np.float64)
    trans = np.linalg.norm(pred[..., :3, 3] - true[..., :3, 3], axis=-1)
    rel = np.swapaxes(pred[..., :3, :3], -1, -2) @ true[..., :3, :3]
    cos = np.clip((np.trace(rel, axis1=-2, axis2=-1) - 1.0) / 2.0, -1.0, 1.0)
    return trans, np.degrees(np.arccos(cos))


def mean_transform_np(transforms: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """Weighted mean of (K, 4, 4) rigid transforms: mean translation, rotation by the quaternion mean
    (``scipy.spatial.transform.Rotation.mean``, the chordal L2 mean). Returns (4, 4)."""
    from scipy.spatial.transform import Rotation

    transforms = np.asarray(transforms, np.float64)
    w = np.ones(len(transforms)) if weights is None else np.asarray(weights, np.float64)
    out = np.eye(4)
    out[:3, :3] = Rotation.from_matrix(transforms[:, :3, :3]).mean(weights=w).as_matrix()
    out[:3, 3] = np.average(transforms[:, :3, 3], axis=0, weights=w)
    return out
