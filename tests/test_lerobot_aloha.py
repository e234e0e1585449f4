"""LeRobot's ``--env.type=aloha``: the scripted experts, ``--env=lerobot_aloha`` recordings in exactly its
layout plus the objects' poses, and x_act trained on them in stock ``lerobot-eval``."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from commands import BIN, LEROBOT_TRAIN, TINY_ACT, run
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.envs.configs import AlohaEnv as AlohaEnvConfig
from lerobot.envs.utils import env_to_policy_features
from lerobot.utils.feature_utils import dataset_to_policy_features

from lerobot_ximitator.data.recorder import LeRobotAlohaRecordConfig, record
from lerobot_ximitator.data.writer import RecordDatasetConfig
from lerobot_ximitator.envs.aloha_expert import (
    ALOHA_EXPERTS,
    AlohaTransferCubeExpert,
    ArmController,
    Waypoints,
    tool_down,
)
from lerobot_ximitator.envs.lerobot_aloha import SUCCESS_REWARD, LeRobotAlohaRecording, step_physics
from lerobot_ximitator.features import OBJECT_POSE

CUBE = "AlohaTransferCube-v0"


def test_inverse_kinematics_puts_the_tool_where_asked():
    import mujoco

    env = LeRobotAlohaRecording(CUBE)
    env.aloha_env.reset(seed=0)
    model, data = env.sim.model.ptr, env.sim.data.ptr
    arm = ArmController(model, "right")
    scratch = mujoco.MjData(model)
    scratch.qpos[:] = data.qpos
    target, rotation = np.array([0.1, 0.45, 0.12]), tool_down(-1.0)
    q = arm.solve(scratch, data.qpos[arm.qpos_adr].copy(), target, rotation)
    scratch.qpos[arm.qpos_adr] = q
    mujoco.mj_kinematics(model, scratch)
    position, rot = arm.tool_pose(scratch)
    assert np.linalg.norm(position - target) < 1e-3
    assert np.abs(rot - rotation).max() < 1e-2


def test_waypoints_interpolate_follow_a_live_target_and_hold_after_the_end():
    moving = np.array([1.0, 0.0, 0.0])
    plan = Waypoints([(0, np.zeros(3), np.eye(3), 1.0), (10, lambda: moving, np.eye(3), 0.0)])
    position, _, gripper = plan.at(5)
    assert np.allclose(position, [0.5, 0, 0]) and gripper == 0.5
    moving[:] = [2.0, 0.0, 0.0]  # the target moved: read again at every step
    assert np.allclose(plan.at(5)[0], [1.0, 0, 0]) and np.allclose(plan.at(99)[0], [2.0, 0, 0])
    with pytest.raises(ValueError, match="must increase"):
        Waypoints([(5, np.zeros(3), np.eye(3), 1.0), (5, np.zeros(3), np.eye(3), 1.0)])


def test_the_recorders_steps_are_gym_alohas_own():
    """The recording renders only ``top`` and bench_aloha_experts renders nothing: both must step the
    physics exactly as gym-aloha's ``step`` does, and the recording must observe what it observes."""
    envs = [LeRobotAlohaRecording(CUBE) for _ in range(3)]
    experts = [AlohaTransferCubeExpert() for _ in envs]
    for env, expert in zip(envs, experts, strict=True):
        env.reset(seed=3)
        expert.attach(env.sim)
    for step in range(25):
        actions = [expert.get_action() for expert in experts]
        assert all(np.array_equal(actions[0], a) for a in actions)
        ours, _, _, _, _ = envs[0].step(actions[0])
        theirs, _, _, _, _ = envs[1].aloha_env.step(actions[1])  # gym-aloha's own step
        step_physics(envs[2].aloha_env, actions[2])
        if step % 8 == 0:
            assert np.array_equal(ours["pixels"]["top"], theirs["pixels"]["top"])
            assert np.array_equal(ours["agent_pos"], theirs["agent_pos"].astype(np.float32))
    for env in envs[1:]:
        assert np.array_equal(envs[0].sim.data.qpos, env.sim.data.qpos)
        assert np.array_equal(envs[0].sim.data.qvel, env.sim.data.qvel)


@pytest.mark.parametrize("task", list(ALOHA_EXPERTS))
def test_each_expert_succeeds_on_a_seed(task):
    env = LeRobotAlohaRecording(task)
    env.aloha_env.reset(seed=7)
    expert = ALOHA_EXPERTS[task]()
    expert.attach(env.sim)
    rewards = [step_physics(env.aloha_env, expert.get_action()) for _ in range(300)]
    assert SUCCESS_REWARD in rewards, f"{task}: best reward {max(rewards)} of {SUCCESS_REWARD}"


@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("lerobot_aloha") / "cube"
    record(LeRobotAlohaRecordConfig(
        task=CUBE, num_episodes=1, seed=2, steps_after_success=2, progress=False,
        dataset=RecordDatasetConfig(repo_id="local/aloha_cube", root=str(root), vcodec="h264"),
    ))  # fmt: skip
    return root


@pytest.mark.slow  # records through LeRobot's env (minutes)
def test_the_recording_has_lerobots_aloha_features_the_poses_and_unclipped_joint_actions(recording):
    dataset = LeRobotDataset("local/aloha_cube", root=recording)
    recorded = dataset_to_policy_features(dataset.meta.features)
    assert recorded.pop(OBJECT_POSE).shape == (9,)
    env = env_to_policy_features(AlohaEnvConfig(task=CUBE))
    assert {k: (f.type, f.shape) for k, f in recorded.items()} == {
        k: (f.type, f.shape) for k, f in env.items()
    }
    assert dataset.meta.fps == AlohaEnvConfig().fps
    sidecar = json.loads((recording / "meta" / "ximitator.json").read_text())
    seed = sidecar["episodes"][0]["seed"]
    fresh = LeRobotAlohaRecording(CUBE)
    obs, info = fresh.reset(seed=seed)
    first = dataset[0]
    assert np.array_equal(first["observation.state"].numpy(), obs["agent_pos"])
    np.testing.assert_allclose(first[OBJECT_POSE].numpy(), info["object_pose"], atol=1e-6)
    np.testing.assert_allclose(first[OBJECT_POSE][:3].numpy(), fresh.sim.named.data.xpos["box"], atol=1e-6)
    # joint targets beyond [-1, 1] rad are kept as sent (a clip would have broken the demo)
    actions = np.stack([dataset[i]["action"].numpy() for i in range(0, dataset.num_frames, 20)])
    assert np.abs(actions).max() > 1.0


@pytest.fixture(scope="module")
def checkpoint(recording, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("aloha_train") / "x_act"
    run([str(LEROBOT_TRAIN), "--policy.type=x_act", "--dataset.repo_id=local/aloha_cube",
         f"--dataset.root={recording}", f"--output_dir={out}", "--steps=2", "--batch_size=2", "--save_freq=2",
         "--log_freq=1", "--num_workers=0", "--policy.device=cpu", "--policy.push_to_hub=false",
         "--wandb.enable=false", *TINY_ACT, "--policy.interaction.n_cond_steps=4",
         "--policy.interaction.pose_head.num_inference_steps=2"])  # fmt: skip
    return out / "checkpoints" / "last" / "pretrained_model"


@pytest.mark.slow
def test_x_act_trained_on_it_runs_in_stock_lerobot_eval_aloha(checkpoint, tmp_path):
    run([str(BIN / "lerobot-eval"), f"--policy.path={checkpoint}", "--policy.device=cpu", "--env.type=aloha",
         f"--env.task={CUBE}", "--env.episode_length=8", "--eval.n_episodes=1", "--eval.batch_size=1",
         f"--output_dir={tmp_path / 'eval'}"])  # fmt: skip
    info = json.loads((tmp_path / "eval" / "eval_info.json").read_text())
    assert info["overall"]["n_episodes"] == 1


@pytest.mark.slow
def test_an_aloha_resolution_it_was_not_trained_on_is_refused_before_any_step(checkpoint, tmp_path):
    proc = run([str(BIN / "lerobot-eval"), f"--policy.path={checkpoint}", "--policy.device=cpu", "--env.type=aloha",
                f"--env.task={CUBE}", "--env.observation_height=240", "--env.observation_width=320",
                "--env.episode_length=8", "--eval.n_episodes=1", "--eval.batch_size=1",
                f"--output_dir={tmp_path / 'eval'}"], ok=False)  # fmt: skip
    out = proc.stdout + proc.stderr
    assert proc.returncode != 0 and "Running rollout" not in out
    assert "observation.images.top: trained on (3, 480, 640), the env gives (3, 240, 320)" in out
    assert "It was trained on a recording of --env.type=aloha." in out
