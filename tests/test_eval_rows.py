"""Batch rows of a vectorised x_metaworld rollout do not interfere: row 0 of a batch-2 rollout is the
same whatever episode row 1 plays (per-row history, per-row observation queues, per-row envs)."""

import numpy as np
import torch
from common import small_head
from lerobot.configs.types import FeatureType, PolicyFeature
from lerobot.envs.utils import env_to_policy_features, preprocess_observation

from lerobot_ximitator.core.interaction import InteractionConfig
from lerobot_ximitator.envs.x_metaworld_config import XMetaWorldEnvConfig
from lerobot_ximitator.observation.config import ObservationConfig
from lerobot_ximitator.policies.x_dp3.configuration_x_dp3 import XDP3Config
from lerobot_ximitator.policies.x_dp3.modeling_x_dp3 import XDP3Policy


def rollout(policy, env_cfg, seeds, steps):
    env = next(iter(env_cfg.create_envs(n_envs=len(seeds)).values()))[0]
    obs, _ = env.reset(seed=seeds)
    policy.reset()
    torch.manual_seed(0)
    actions = []
    for _ in range(steps):
        batch = preprocess_observation(obs)
        batch = {k: batch[k] for k in ("observation.point_cloud", "observation.state")}
        action = policy.select_action(batch).clamp(-1, 1)
        actions.append(action.numpy())
        obs, *_ = env.step(action.numpy())
    env.close()
    return np.stack(actions)  # (steps, B, 4)


def test_rows_do_not_interfere_in_a_vectorised_rollout():
    env_cfg = XMetaWorldEnvConfig(task="reach-v3", episode_length=40, obs=ObservationConfig(num_points=64))
    features = env_to_policy_features(env_cfg)
    inputs = {k: v for k, v in features.items() if v.type is not FeatureType.ACTION}
    inputs = {k: v for k, v in inputs.items() if k != "observation.image"}
    inputs["observation.object_pose"] = PolicyFeature(type=FeatureType.STATE, shape=(9,))
    cfg = XDP3Config(
        input_features=inputs, output_features={"action": PolicyFeature(FeatureType.ACTION, (4,))}, device="cpu",
        action_head=small_head(), interaction=InteractionConfig(pose_head=small_head(), n_cond_steps=4),
    )  # fmt: skip
    policy = XDP3Policy(cfg).eval()
    first = rollout(policy, env_cfg, [3, 4], steps=20)
    second = rollout(policy, env_cfg, [3, 9], steps=20)
    assert np.allclose(first[:, 0], second[:, 0], atol=1e-5)  # row 0: same episode, same actions
    assert not np.allclose(first[:, 1], second[:, 1])  # row 1 played another episode
