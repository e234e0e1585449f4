"""The ``x_metaworld`` EnvConfig and gym env, including LeRobot's own eval rollout code path."""

from __future__ import annotations

import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import draccus
import numpy as np
import pytest
import torch
from lerobot.envs.configs import EnvConfig
from lerobot.envs.factory import make_env, make_env_config
from lerobot.envs.utils import NEW_ROLLOUT_OPTION, env_to_policy_features, preprocess_observation

from lerobot_ximitator.envs.tasks import DIFFICULTY_TO_TASKS, XMETAWORLD_FPS
from lerobot_ximitator.envs.x_metaworld import OBSERVATION_KEYS, XMetaWorldEnv
from lerobot_ximitator.envs.x_metaworld_config import XMetaWorldEnvConfig
from lerobot_ximitator.observation.config import ObservationConfig


@dataclass
class _Cli:
    env: EnvConfig


def _parse(*args: str) -> EnvConfig:
    return draccus.parse(_Cli, args=list(args)).env


def test_config_module_is_registered_and_cheap():
    assert EnvConfig.get_choice_class("x_metaworld") is XMetaWorldEnvConfig
    code = (
        "import sys, lerobot_ximitator.envs.x_metaworld_config as m; "
        "from lerobot.envs.configs import EnvConfig; "
        "assert EnvConfig.get_choice_class('x_metaworld') is m.XMetaWorldEnvConfig; "
        "assert 'mujoco' not in sys.modules and 'metaworld' not in sys.modules, 'heavy import'"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)


def test_cli_parsing_and_features():
    cfg = _parse(
        "--env.type=x_metaworld",
        "--env.task=assembly-v3,hard",
        "--env.obs.num_points=256",
        "--env.obs.use_rgb=true",
        "--env.obs.camera_pos=[0.7,0.1,0.7]",
        "--env.episode_length=50",
    )
    assert isinstance(cfg, XMetaWorldEnvConfig)
    assert cfg.fps == XMETAWORLD_FPS == 80
    assert cfg.obs.num_points == 256 and cfg.obs.use_rgb and cfg.obs.camera_pos == [0.7, 0.1, 0.7]
    pf = env_to_policy_features(cfg)
    assert pf["observation.point_cloud"].shape == (256, 6)
    assert pf["observation.state"].shape == (9,)
    assert pf["observation.image"].shape == (3, 128, 128)
    assert pf["action"].shape == (4,)
    assert not any("object_pose" in k for k in pf)


def test_config_errors():
    with pytest.raises(ValueError, match="not supported.*Supported tasks"):
        make_env_config("x_metaworld", task="fold-laundry-v3")
    with pytest.raises(ValueError, match="fps=80"):
        make_env_config("x_metaworld", task="reach-v3", fps=30)
    with pytest.raises(ValueError):
        make_env_config("x_metaworld", task="reach-v3", obs=ObservationConfig(num_points=0))


def test_create_envs_layout_for_a_group_is_lazy():
    cfg = make_env_config("x_metaworld", task="hard")
    envs = make_env(cfg, n_envs=1)
    assert list(envs) == ["hard"]
    assert sorted(envs["hard"]) == list(range(len(DIFFICULTY_TO_TASKS["hard"])))
    vec = envs["hard"][0]
    assert vec.call("task") == (DIFFICULTY_TO_TASKS["hard"][0],)
    assert vec.envs[0].unwrapped.mw_env is None  # no simulator before the first reset
    assert vec.call("_max_episode_steps") == (200,)
    assert envs["hard"][5].call("_max_episode_steps") == (400,)  # push-back: slow expert
    for group in envs.values():
        for v in group.values():
            v.close()


@pytest.fixture(scope="module")
def vec2():
    cfg = make_env_config("x_metaworld", task="pick-place-v3", episode_length=12)
    vec = make_env(cfg, n_envs=2, use_async_envs=False)["pick-place-v3"][0]
    yield vec
    vec.close()


def test_vector_env_batch_of_two(vec2):
    obs, info = vec2.reset(seed=[4, 5], options={NEW_ROLLOUT_OPTION: True})
    assert set(obs) == set(OBSERVATION_KEYS)
    assert "object_pose" not in obs
    assert obs["pixels"].shape == (2, 128, 128, 3) and obs["pixels"].dtype == np.uint8
    assert obs["point_cloud"].shape == (2, 512, 3) and obs["point_cloud"].dtype == np.float32
    assert obs["agent_pos"].shape == (2, 9)
    assert info["object_pose"].shape == (2, 9) and info["object_pose"].dtype == np.float32
    assert not info["is_success"].any()
    # Different seeds: different rows.
    assert np.abs(info["object_pose"][0, :3] - info["object_pose"][1, :3]).max() > 1e-3
    assert not np.array_equal(obs["point_cloud"][0], obs["point_cloud"][1])

    obs2, reward, terminated, truncated, info2 = vec2.step(np.zeros((2, 4), dtype=np.float32))
    assert "is_success" in info2 and info2["object_pose"].shape == (2, 9)
    assert "object_pose" not in obs2
    assert reward.shape == (2,) and terminated.shape == (2,) and not truncated.any()

    frame = vec2.envs[0].render()
    assert frame.shape == (128, 128, 3) and frame.dtype == np.uint8
    assert vec2.unwrapped.metadata["render_fps"] == XMETAWORLD_FPS
    assert vec2.call("_max_episode_steps") == (12, 12)
    assert vec2.call("task_description")[0] == "Pick and place a puck to a goal"

    batch = preprocess_observation(obs2)
    assert batch["observation.point_cloud"].shape == (2, 512, 3)
    assert batch["observation.state"].shape == (2, 9)
    assert batch["observation.image"].shape == (2, 3, 128, 128)


def test_same_seed_same_observation(vec2):
    a, ia = vec2.reset(seed=[9, 9], options={NEW_ROLLOUT_OPTION: True})
    for key in a:
        np.testing.assert_array_equal(a[key][0], a[key][1])
    b, ib = vec2.reset(seed=[9, 10], options={NEW_ROLLOUT_OPTION: True})
    np.testing.assert_array_equal(a["point_cloud"][0], b["point_cloud"][0])
    np.testing.assert_array_equal(ia["object_pose"][0], ib["object_pose"][0])
    assert not np.array_equal(ia["object_pose"][1], ib["object_pose"][1])


def test_truncation_and_success_termination():
    import metaworld.policies

    env = XMetaWorldEnv("reach-v3", episode_length=150)
    policy = metaworld.policies.SawyerReachV3Policy()
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    for _ in range(150):
        obs, _, terminated, truncated, info = env.step(policy.get_action(env.raw_obs))
        if terminated or truncated:
            break
    assert terminated and info["is_success"] and not truncated
    env.close()

    env = XMetaWorldEnv("reach-v3", episode_length=3)
    env.reset(seed=0)
    flags = [env.step(np.zeros(4, dtype=np.float32))[3] for _ in range(3)]
    assert flags == [False, False, True]
    env.close()


class _ZeroPolicy(torch.nn.Module):
    """Stands in for a trained policy in LeRobot's rollout: checks its inputs, returns zero actions."""

    def __init__(self) -> None:
        super().__init__()
        self.seen: list[set[str]] = []

    def reset(self) -> None:
        pass

    def select_action(self, batch: dict) -> torch.Tensor:
        self.seen.append({k for k in batch if k.startswith("observation")})
        assert batch["observation.point_cloud"].shape[1:] == (512, 3)
        return torch.zeros(batch["observation.state"].shape[0], 4)


def test_lerobot_eval_rollout_code_path(tmp_path: Path):
    from lerobot.processor import PolicyProcessorPipeline
    from lerobot.processor.converters import policy_action_to_transition, transition_to_policy_action
    from lerobot.scripts.lerobot_eval import rollout

    cfg = make_env_config("x_metaworld", task="door-open-v3", episode_length=6)
    vec = make_env(cfg, n_envs=2)["door-open-v3"][0]
    policy = _ZeroPolicy()
    ident = PolicyProcessorPipeline(steps=[])
    action_ident = PolicyProcessorPipeline(
        steps=[], to_transition=policy_action_to_transition, to_output=transition_to_policy_action
    )
    frames: list[np.ndarray] = []
    out = rollout(
        env=vec,
        policy=policy,
        env_preprocessor=ident,
        env_postprocessor=ident,
        preprocessor=ident,
        postprocessor=action_ident,
        seeds=[0, 1],
        render_callback=lambda e: frames.append(np.stack([x.render() for x in e.envs])),
    )
    vec.close()
    assert out["action"].shape == (2, 6, 4)
    assert out["done"][:, -1].all() and not out["success"].any()
    assert policy.seen[0] == {"observation.point_cloud", "observation.state", "observation.image"}
    assert len(frames) == 7 and frames[0].shape == (2, 128, 128, 3)


@pytest.mark.slow
def test_async_vector_env(tmp_path: Path):
    """``--eval.use_async_envs=true`` (LeRobot's default): workers build their own simulator and renderer."""
    cfg = make_env_config("x_metaworld", task="reach-v3", episode_length=5)
    vec = make_env(cfg, n_envs=2, use_async_envs=True)["reach-v3"][0]
    try:
        obs, info = vec.reset(seed=[0, 1], options={NEW_ROLLOUT_OPTION: True})
        assert obs["point_cloud"].shape == (2, 512, 3) and info["object_pose"].shape == (2, 9)
        obs, _, _, _, info = vec.step(np.zeros((2, 4), dtype=np.float32))
        assert "object_pose" not in obs and "is_success" in info
        assert vec.call("_max_episode_steps") == (5, 5)
        assert vec.call("render")[0].shape == (128, 128, 3)
        assert vec.metadata["render_fps"] == XMETAWORLD_FPS
    finally:
        vec.close()


def test_cli_presets_and_overrides():
    """``--env.obs.preset`` resolves like the recorder's ``--obs.preset``: equal settings, equal dicts."""
    from lerobot_ximitator.data.recorder import RecordConfig

    env_cfg = _parse("--env.type=x_metaworld", "--env.task=reach-v3", "--env.obs.preset=dp3")
    o = env_cfg.obs
    assert o.camera_pos == [0.6, 0.295, 0.8] and (o.znear, o.zfar) == (0.1, 1.5)
    assert o.state == "hand_fingers" and o.crop_frame == "camera" and o.goal_points == 16
    assert env_to_policy_features(env_cfg)["observation.state"].shape == (9,)
    rec_cfg = draccus.parse(RecordConfig, args=["--task=reach-v3", "--obs.preset=dp3"])
    assert rec_cfg.obs.to_dict() == o.to_dict()
    assert o.to_dict() != _parse("--env.type=x_metaworld", "--env.task=reach-v3").obs.to_dict()

    # A single-field override on top of a preset keeps the rest of the preset, in both tools.
    env_cfg = _parse(
        "--env.type=x_metaworld", "--env.task=reach-v3", "--env.obs.preset=dp3", "--env.obs.num_points=256"
    )
    rec_cfg = draccus.parse(RecordConfig, args=["--obs.preset=dp3", "--obs.num_points=256"])
    assert env_cfg.obs.num_points == 256 and env_cfg.obs.camera_pos == [0.6, 0.295, 0.8]
    assert env_to_policy_features(env_cfg)["observation.point_cloud"].shape == (256, 3)
    assert rec_cfg.obs.to_dict() == env_cfg.obs.to_dict()
    # Keep the model's own camera placement.
    assert _parse("--env.type=x_metaworld", "--env.obs.camera_pos=[]").obs.camera_pos == []

    # draccus wraps the config's ValueError; the reason is its cause (lerobot-eval prints both).
    with pytest.raises(Exception) as exc:
        _parse("--env.type=x_metaworld", "--env.task=reach-v3", "--env.obs.preset=dp2")
    assert isinstance(exc.value.__cause__, ValueError)
    assert "Unknown observation preset 'dp2'" in str(exc.value.__cause__)


def test_dp3_preset_env_episode():
    """The eval env with the dp3 preset: spaces, state and a goal-marker share of the cloud."""
    env = XMetaWorldEnv("reach-v3", obs=ObservationConfig(preset="dp3"), episode_length=5)
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    np.testing.assert_allclose(obs["agent_pos"][:3], env.mw_env.get_endeff_pos(), atol=1e-6)
    goal = env.mw_env._target_pos
    near_goal = np.linalg.norm(obs["point_cloud"] - goal, axis=1) <= 0.02 + 0.005
    assert near_goal.sum() >= 5  # plain FPS: 1-5
    for _ in range(5):
        obs, _, _, truncated, info = env.step(np.zeros(4, dtype=np.float32))
    assert truncated and obs["point_cloud"].shape == (512, 3)
    env.close()
