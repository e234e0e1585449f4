"""The pose-error figures (``rollout_pose_errors``, behind every cm / degree number reported) on a stub
policy and env whose poses are known: a prediction equal to the truth gives 0, a known offset gives
its centimetres and degrees, and the prediction is compared with the pose of the frame it was made at."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from lerobot.configs.types import FeatureType, NormalizationMode, PolicyFeature
from lerobot.processor import PolicyProcessorPipeline

from lerobot_ximitator.diagnostics import rollout_pose_errors
from lerobot_ximitator.features import OBJECT_POSE
from lerobot_ximitator.pose import pose9d_from_matrix_np
from lerobot_ximitator.processing import PointCloudPoseNormalizerStep, normalize_pose

STEP_M = 0.01  # the object moves 1 cm along x per frame
STEP_DEG = 10.0  # and turns 10 degrees about z per frame
LENGTH = 6


def rot_z(deg: float) -> np.ndarray:
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def object_pose(frame: int, row: int) -> np.ndarray:
    """The true pose at ``frame``; rows start at different places."""
    return pose9d_from_matrix_np(
        rot_z(STEP_DEG * frame + 5 * row), np.array([0.1 * row + STEP_M * frame, 0.2, 0.3])
    )


class StubEnv:
    """A vector env of ``n`` rows: observation ``agent_pos`` = (frame, row), info ``object_pose`` = the pose
    of the observed frame (as lerobot-eval's envs and ours give it), episodes of LENGTH frames."""

    def __init__(self, n: int = 2):
        self.num_envs, self.frame = n, 0

    def _out(self):
        obs = {"agent_pos": np.array([[self.frame, i] for i in range(self.num_envs)], dtype=np.float32)}
        info = {"object_pose": np.stack([object_pose(self.frame, i) for i in range(self.num_envs)])}
        return obs, info

    def reset(self, seed=None, options=None):
        self.frame = 0
        return self._out()

    def call(self, name: str):
        return {"_max_episode_steps": (LENGTH,) * self.num_envs, "task": ("t",) * self.num_envs}[name]

    def step(self, action):
        self.frame += 1
        obs, info = self._out()
        done = np.full(self.num_envs, self.frame >= LENGTH - 1)
        info["is_success"] = np.zeros(self.num_envs, dtype=bool)
        return obs, np.zeros(self.num_envs), done, np.zeros(self.num_envs, dtype=bool), info


class StubPolicy:
    """Predicts, at each step, the true pose of the observed frame moved by (``offset_m``, ``offset_deg``
    about z), normalised with the pre-processor's pose stats as the real policies' ``current_pose`` is."""

    name = "stub"

    def __init__(self, preprocessor, offset_m=(0.0, 0.0, 0.0), offset_deg: float = 0.0):
        self.preprocessor, self.offset_m, self.offset_deg = preprocessor, np.asarray(offset_m), offset_deg
        self.interaction = type("Interaction", (), {"past_pose_override": None})()
        self.current_pose = None

    def reset(self):
        self.current_pose = None

    def select_action(self, obs):
        state = obs["observation.state"]
        poses = []
        for frame, row in state.round().long().tolist():
            true = object_pose(frame, row)
            rot = rot_z(self.offset_deg) @ np.stack(
                [true[3:6], true[6:9], np.cross(true[3:6], true[6:9])], -1
            )
            poses.append(pose9d_from_matrix_np(rot, true[:3] + self.offset_m))
        self.current_pose = normalize_pose(
            self.preprocessor, torch.tensor(np.stack(poses), dtype=torch.float32)
        )
        return torch.zeros(len(poses), 4)


def preprocessor() -> PolicyProcessorPipeline:
    """Only the pose normaliser, with stats that are not the identity (translation range 0.5 m)."""
    pose = {
        "min": torch.tensor([-0.2, 0.0, 0.1] + [-1.0] * 6),
        "max": torch.tensor([0.3, 0.5, 0.6] + [1.0] * 6),
    }
    step = PointCloudPoseNormalizerStep(features={}, norm_map={FeatureType.STATE: NormalizationMode.MIN_MAX},
                                        stats={OBJECT_POSE: pose},
                                        target_features={OBJECT_POSE: PolicyFeature(FeatureType.STATE, (9,))})  # fmt: skip
    return PolicyProcessorPipeline(steps=[step])


def run(policy_offsets: dict) -> list[dict]:
    pre = preprocessor()
    policy = StubPolicy(pre, **policy_offsets)
    same = lambda x: x  # noqa: E731
    return rollout_pose_errors(policy, StubEnv(), pre, same, same, same, seed=0)


def test_a_prediction_equal_to_the_truth_has_no_error():
    rows = run({})
    assert [r["steps"] for r in rows] == [LENGTH - 1, LENGTH - 1]
    for row in rows:
        np.testing.assert_allclose(row["trans_cm"], 0.0, atol=1e-4)  # float32 poses: ~1e-6 m
        np.testing.assert_allclose(row["rot_deg"], 0.0, atol=0.05)
        np.testing.assert_allclose(row["pred"], row["true"], atol=1e-5)


@pytest.mark.parametrize(("offset_m", "offset_deg", "cm", "deg"), [((0.03, 0.04, 0.0), 0.0, 5.0, 0.0),
                                                                    ((0.0, 0.0, 0.0), 30.0, 0.0, 30.0),
                                                                    ((0.0, 0.0, -0.02), 90.0, 2.0, 90.0)])  # fmt: skip
def test_a_known_offset_gives_its_centimetres_and_degrees(offset_m, offset_deg, cm, deg):
    for row in run({"offset_m": offset_m, "offset_deg": offset_deg}):
        np.testing.assert_allclose(row["trans_cm"], cm, atol=1e-3)
        np.testing.assert_allclose(row["rot_deg"], deg, atol=0.05)
