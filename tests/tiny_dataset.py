"""A tiny synthetic LeRobotDataset with the features X- policies train on (no simulator needed).

Each episode moves one object along a smooth path with a slowly turning rotation; the "robot"
follows it, and the action is the robot's next displacement. Point clouds are a fixed table patch
plus points around the object, so the policies have something real to learn from.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from lerobot_ximitator.features import point_cloud_feature
from lerobot_ximitator.pose import pose9d_from_matrix_np, pose_feature_names

FPS = 10
NUM_POINTS = 64
STATE_DIM = 4
ACTION_DIM = 4


LAYOUTS = ("flat", "legacy")
"""How the cloud is stored: ``flat`` (P*3,), what this package writes; ``legacy`` (P, 3), recordings
made before the flat layout (which must still train)."""


def tiny_features(num_points: int = NUM_POINTS, n_objects: int = 1, layout: str = "flat") -> dict:
    assert layout in LAYOUTS, layout
    cloud = (
        point_cloud_feature(num_points, 3)
        if layout == "flat"
        else {"dtype": "float32", "shape": (num_points, 3), "names": ["points", "xyz"]}
    )
    return {
        "observation.point_cloud": cloud,
        "observation.state": {"dtype": "float32", "shape": (STATE_DIM,), "names": ["x", "y", "z", "gripper"]},
        "observation.object_pose": {
            "dtype": "float32",
            "shape": (9 * n_objects,),
            "names": pose_feature_names(n_objects, frame="world"),
        },
        "action": {"dtype": "float32", "shape": (ACTION_DIM,), "names": ["dx", "dy", "dz", "grip"]},
    }


def _rot_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def make_tiny_dataset(
    root: Path,
    num_episodes: int = 3,
    episode_length: int = 24,
    num_points: int = NUM_POINTS,
    seed: int = 0,
    with_pose: bool = True,
    n_objects: int = 1,
    layout: str = "flat",
) -> LeRobotDataset:
    """Write and finalize a tiny dataset at ``root`` (which must not exist) and return it."""
    rng = np.random.default_rng(seed)
    features = tiny_features(num_points, n_objects, layout)
    shape = tuple(features["observation.point_cloud"]["shape"])
    if not with_pose:
        features.pop("observation.object_pose")
    ds = LeRobotDataset.create(repo_id="local/tiny", fps=FPS, features=features, root=root, use_videos=False)
    table = np.stack(
        [
            rng.uniform(-0.3, 0.3, num_points // 2),
            rng.uniform(-0.3, 0.3, num_points // 2),
            np.zeros(num_points // 2),
        ],
        -1,
    )
    for _ in range(num_episodes):
        start = rng.uniform(-0.2, 0.2, 3) * [1, 1, 0] + [0, 0, 0.02]
        velocity = rng.uniform(-0.01, 0.01, 3) * [1, 1, 0]
        spin = rng.uniform(-0.05, 0.05)
        robot = np.array([0.0, 0.0, 0.2])
        for t in range(episode_length):
            obj = start + velocity * t
            rot = _rot_z(spin * t)
            blob = obj + rng.normal(0, 0.01, (num_points - num_points // 2, 3))
            step = np.clip(obj + [0, 0, 0.05] - robot, -0.02, 0.02)
            poses = [pose9d_from_matrix_np(rot, obj + [0.05 * k, 0, 0]) for k in range(n_objects)]
            frame = {
                "observation.point_cloud": np.concatenate([table, blob]).astype(np.float32).reshape(shape),
                "observation.state": np.concatenate([robot, [float(t > episode_length // 2)]]).astype(
                    np.float32
                ),
                "action": np.concatenate([step, [float(t > episode_length // 2)]]).astype(np.float32),
                "task": "follow the object",
            }
            if with_pose:
                frame["observation.object_pose"] = np.concatenate(poses).astype(np.float32)
            ds.add_frame(frame)
            robot = robot + step
        ds.save_episode()
    ds.finalize()
    return ds


MIXED_IMAGE_SHAPE = (8, 8, 3)


def make_mixed_dataset(
    root: Path, num_episodes: int = 3, episode_length: int = 8, seed: int = 0
) -> LeRobotDataset:
    """Write and finalize a tiny dataset with the X- features plus columns of other types, and return it.

    Besides the float32 point cloud (64 * 3,), state (4,), object pose (9,) and action (4,) of
    :func:`make_tiny_dataset` it has ``observation.image`` (an image, (8, 8, 3) uint8, stored in the
    parquet files, no video), ``observation.extra_f64`` (float64, (3,)) and ``observation.counter``
    (int64, (1,), values above 2**32 so that a 4-byte read would be wrong).
    """
    rng = np.random.default_rng(seed)
    features = tiny_features()
    features["observation.image"] = {
        "dtype": "image",
        "shape": MIXED_IMAGE_SHAPE,
        "names": ["height", "width", "channels"],
    }
    features["observation.extra_f64"] = {"dtype": "float64", "shape": (3,), "names": ["a", "b", "c"]}
    features["observation.counter"] = {"dtype": "int64", "shape": (1,), "names": ["count"]}
    ds = LeRobotDataset.create(repo_id="local/mixed", fps=FPS, features=features, root=root, use_videos=False)
    for episode in range(num_episodes):
        for t in range(episode_length):
            pose = pose9d_from_matrix_np(_rot_z(0.1 * t), rng.uniform(-0.2, 0.2, 3))
            ds.add_frame(
                {
                    "observation.point_cloud": rng.normal(0, 0.1, NUM_POINTS * 3).astype(np.float32),
                    "observation.state": rng.normal(0, 0.1, STATE_DIM).astype(np.float32),
                    "observation.object_pose": pose.astype(np.float32),
                    "action": rng.uniform(-0.02, 0.02, ACTION_DIM).astype(np.float32),
                    "observation.image": rng.integers(0, 256, MIXED_IMAGE_SHAPE, dtype=np.uint8),
                    # more precision than float32 holds: LeRobot's read returns float32, and the fast
                    # path must round exactly as it does
                    "observation.extra_f64": rng.normal(0, 1, 3) + 1e-9,
                    "observation.counter": np.array([2**33 + 1000 * episode + t], dtype=np.int64),
                    "task": "follow the object",
                }
            )
        ds.save_episode()
    ds.finalize()
    return ds
