"""Add ``observation.object_pose`` to an existing LeRobot dataset (e.g. poses from a pose estimator).

X- policies need the target objects' poses only in the training data. For real-robot datasets they
typically come from an offline estimator (the paper uses FoundationPose). This validates them and
writes a new dataset with LeRobot's own editing tool (``lerobot.datasets.dataset_tools.add_features``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from lerobot.datasets.dataset_tools import add_features
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from lerobot_ximitator.features import OBJECT_POSE
from lerobot_ximitator.pose import POSE_DIM, num_objects, object_pose_feature


def validate_pose_array(poses: np.ndarray, num_frames: int) -> np.ndarray:
    """Check a (num_frames, 9n) pose array; return it as float32. Raises ValueError saying what is wrong."""
    poses = np.asarray(poses)
    if poses.ndim != 2 or poses.shape[0] != num_frames:
        raise ValueError(f"poses must have shape (num_frames={num_frames}, 9*n), got {poses.shape}")
    n = num_objects(poses.shape[1])
    if not np.isfinite(poses).all():
        bad = np.argwhere(~np.isfinite(poses))[0].tolist()
        raise ValueError(
            f"poses contain NaN or inf (first at [frame, dim] = {bad}); fill or drop those frames first"
        )
    per_obj = poses.reshape(num_frames, n, POSE_DIM).astype(np.float64)
    c1, c2 = per_obj[..., 3:6], per_obj[..., 6:9]
    worst = max(
        np.abs(np.linalg.norm(c1, axis=-1) - 1).max(),
        np.abs(np.linalg.norm(c2, axis=-1) - 1).max(),
        np.abs((c1 * c2).sum(-1)).max(),
    )
    if worst > 1e-3:
        raise ValueError(
            f"the rotation part of the poses is not two orthonormal columns of a rotation matrix (error {worst:.3g}). "
            "Build them with lerobot_ximitator.pose (e.g. pose9d_from_pos_quat(pos, quat, order='wxyz'))."
        )
    return poses.astype(np.float32)


def add_object_pose(
    dataset: LeRobotDataset, poses: np.ndarray, output_dir: str | Path, repo_id: str, frame: str = "world"
) -> LeRobotDataset:
    """Write a copy of ``dataset`` with ``observation.object_pose`` added.

    Args:
        dataset: the source dataset (unchanged).
        poses: (num_frames, 9n) poses in the dataset's frame order, metres, in the same frame as the
            point clouds and actions; rotation = first two columns of R (see lerobot_ximitator.pose).
        output_dir, repo_id: where and under which id the new dataset is written.
        frame: name of the reference frame, recorded in the feature's ``names``.
    """
    if OBJECT_POSE in dataset.meta.features:
        raise ValueError(f"the dataset already has '{OBJECT_POSE}'")
    poses = validate_pose_array(poses, dataset.meta.total_frames)
    info = object_pose_feature(poses.shape[1] // POSE_DIM, frame)
    return add_features(dataset, {OBJECT_POSE: (poses, info)}, output_dir=output_dir, repo_id=repo_id)
