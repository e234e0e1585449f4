"""x_adroit and x_fetch: the task tables against the real models, the observations (crop, poses, no pose
leak), the configs' clear errors, the Fetch and Adroit door experts, and Fetch and Adroit recordings replayed
bit-exactly."""

from __future__ import annotations

import json
import re
from dataclasses import dataclass

import draccus
import mujoco
import numpy as np
import pytest
from commands import run_command
from lerobot.envs.configs import EnvConfig

from lerobot_ximitator.envs.point_cloud_env import OBSERVATION_KEYS
from lerobot_ximitator.envs.robotics_tasks import ROBOTICS_TASKS, robotics_task
from lerobot_ximitator.envs.x_robotics import XRoboticsEnv
from lerobot_ximitator.features import DATASET_SIDECAR
from lerobot_ximitator.observation.config import ObservationConfig
from lerobot_ximitator.observation.presets import ADROIT_HAND_JOINTS, ENV_CAMERAS
from lerobot_ximitator.pose import pose9d_from_matrix_np

ALL_TASKS = [(family, name) for family, table in ROBOTICS_TASKS.items() for name in table]


@dataclass
class _Cli:
    env: EnvConfig


def _parse(*args: str) -> EnvConfig:
    return draccus.parse(_Cli, args=list(args)).env


def _parse_error(*args: str) -> str:
    """The message of the error parsing ``args`` raises (draccus wraps our ValueError: its cause)."""
    with pytest.raises(Exception) as info:
        _parse(*args)
    return f"{info.value} {info.value.__cause__}"


@pytest.fixture(scope="module")
def stepped():
    """Every task's env, reset with seed 3 and stepped 5 times with a fixed action: (env, obs, info)."""
    out = {}
    for family, name in ALL_TASKS:
        env = XRoboticsEnv(robotics_task(family, name), obs=ObservationConfig(preset=family, num_points=256))
        obs, info = env.reset(seed=3)
        action = np.linspace(-0.5, 0.5, env.action_space.shape[0], dtype=np.float32)
        for _ in range(5):
            obs, _, _, _, info = env.step(action)
        out[(family, name)] = (env, obs, info)
    yield out
    for env, _, _ in out.values():
        env.close()


@pytest.mark.parametrize("family,name", ALL_TASKS)
def test_task_table_matches_the_model(stepped, family, name):
    env, _, _ = stepped[(family, name)]
    m = env.sim.model
    spec = env.spec_entry
    assert (
        m.nu == spec.action_dim or family == "fetch"
    )  # Fetch moves a mocap, its 4 actions are not actuators
    if family == "adroit":
        actuated = [m.joint(int(m.actuator_trnid[i][0])).name for i in range(m.nu)]
        assert actuated == spec.action_names  # arm joints, then the 24 hand joints
        assert set(ADROIT_HAND_JOINTS) <= {m.joint(j).name for j in range(m.njnt)}
    cameras = {m.camera(i).name for i in range(m.ncam)}
    assert {"fixed", "vil_camera"} <= cameras if family == "adroit" else set(ENV_CAMERAS["fetch"]) <= cameras
    assert env.metadata["render_fps"] == round(1 / env.sim.dt)


@pytest.mark.parametrize("family,name", ALL_TASKS)
def test_observation_is_cropped_and_poses_are_the_bodies(stepped, family, name):
    env, obs, info = stepped[(family, name)]
    cfg = env.obs_config
    assert set(obs) == set(OBSERVATION_KEYS)  # no object_pose in the observation
    pc = obs["point_cloud"]
    assert pc.shape == (256, 3) and pc.dtype == np.float32 and np.isfinite(pc).all()
    lo, hi = np.asarray(cfg.crop_min) - 1e-5, np.asarray(cfg.crop_max) + 1e-5
    assert np.all((pc >= lo) & (pc <= hi)), "points outside the crop box"
    assert len(np.unique(pc, axis=0)) > 100  # a real cloud, not padding
    assert obs["agent_pos"].shape == (cfg.state_dim,)
    # the poses in info are those of the target bodies in the simulator, in the table's order
    d = env.sim.data
    expected = np.concatenate(
        [
            pose9d_from_matrix_np(d.body(t.name).xmat.reshape(3, 3), d.body(t.name).xpos)
            for t in env.spec_entry.targets
        ]
    )
    np.testing.assert_allclose(info["object_pose"], expected, atol=1e-6)
    assert info["object_pose"].shape == (9 * env.spec_entry.num_targets,)
    # some points lie on (near) each target: the cloud shows what the pose describes
    for k in range(env.spec_entry.num_targets):
        nearest = np.min(np.linalg.norm(pc - info["object_pose"][9 * k : 9 * k + 3], axis=1))
        assert nearest < 0.15, f"no point within 15 cm of target {k}"


def test_state_readers_read_the_named_joints_and_sites(stepped):
    env, obs, _ = stepped[("adroit", "pen")]
    m, d = env.sim.model, env.sim.data
    want = [
        d.qpos[m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, j)]] for j in ADROIT_HAND_JOINTS
    ]
    np.testing.assert_array_equal(obs["agent_pos"], np.asarray(want, np.float32))
    env, obs, _ = stepped[("fetch", "push")]
    raw = env.sim._get_obs()["observation"]  # Fetch's own: grip xyz at 0:3, fingers at 9:11
    np.testing.assert_allclose(obs["agent_pos"], np.r_[raw[0:3], raw[9:11]].astype(np.float32), atol=1e-6)


def test_fetch_goal_marker_is_drawn_at_the_goal_and_kept_in_the_cloud(stepped):
    env, obs, _ = stepped[("fetch", "push")]
    goal = env.sim.goal
    np.testing.assert_allclose(env.sim.data.site("target0").xpos, goal, atol=1e-9)
    near_goal = np.linalg.norm(obs["point_cloud"] - goal, axis=1) < 0.025  # target0: a 2 cm sphere
    assert 1 <= near_goal.sum() <= env.obs_config.goal_points + 2


def test_relocate_target_is_in_the_cloud(stepped):
    env, obs, _ = stepped[("adroit", "relocate")]
    target = env.sim.data.site("target").xpos
    assert np.min(np.linalg.norm(obs["point_cloud"] - target, axis=1)) < 0.08  # its 7 cm sphere


def test_env_configs_parse_and_reject_mixed_settings():
    cfg = _parse("--env.type=x_adroit", "--env.task=hammer", "--env.obs.num_points=128")
    assert cfg.obs.preset == "adroit" and cfg.obs.num_points == 128 and cfg.fps == 100
    assert cfg.features["action"].shape == (26,) and cfg.features["agent_pos"].shape == (24,)
    assert cfg.features["point_cloud"].shape == (128, 3)
    cfg = _parse("--env.type=x_fetch", "--env.task=FetchPickAndPlace-v4")
    assert cfg.features["action"].shape == (4,) and cfg.fps == 25 and cfg.obs.goal_points == 16
    assert re.search(
        "reads the metaworld robot", _parse_error("--env.type=x_fetch", "--env.obs.preset=default")
    )
    assert re.search("not an x_adroit task.*door", _parse_error("--env.type=x_adroit", "--env.task=push"))
    assert re.search("different action sizes", _parse_error("--env.type=x_adroit", "--env.task=door,pen"))
    assert re.search("fps=25", _parse_error("--env.type=x_fetch", "--env.fps=80"))
    assert re.search(
        "x_metaworld needs a MetaWorld preset",
        _parse_error("--env.type=x_metaworld", "--env.task=reach-v3", "--env.obs.preset=adroit"),
    )
    with pytest.raises(ValueError, match="Camera 'view_1'.*not in the MuJoCo model"):
        XRoboticsEnv(
            robotics_task("adroit", "door"), obs=ObservationConfig(preset="adroit", camera_name="view_1")
        ).reset()


def test_create_envs_gives_lerobot_eval_layout():
    cfg = _parse("--env.type=x_fetch", "--env.task=push", "--env.obs.num_points=64")
    envs = cfg.create_envs(n_envs=2)
    venv = envs["push"][0]
    obs, info = venv.reset(seed=[0, 1])
    assert obs["point_cloud"].shape == (2, 64, 3) and obs["agent_pos"].shape == (2, 5)
    assert info["object_pose"].shape == (2, 9)
    assert not np.array_equal(info["object_pose"][0], info["object_pose"][1])  # two seeds, two placements
    venv.close()


@pytest.mark.parametrize(
    ("family", "task", "at_least"),
    # Adroit door: 189 of 200 seeds in benchmarks/results/robotics_recorders.txt; Fetch: every seed tried.
    [("fetch", "push", 5), ("fetch", "pick_and_place", 5), ("adroit", "door", 4)],
)
def test_scripted_experts_succeed(family, task, at_least):
    from lerobot_ximitator.data.recorder import run_expert_episode
    from lerobot_ximitator.envs.families import env_family

    env = XRoboticsEnv(robotics_task(family, task), obs=ObservationConfig(preset=family, num_points=32))
    expert = env_family(family).make_expert(task)  # one expert for all episodes: reset() must suffice
    wins = sum(run_expert_episode(env, expert, 100 + seed, 0, with_image=False)[0] for seed in range(5))
    env.close()
    assert wins >= at_least


def test_adroit_tasks_without_expert_point_to_the_converter():
    from lerobot_ximitator.envs.families import env_family

    for task in ("hammer", "pen", "relocate"):
        with pytest.raises(ValueError, match=f"D4RL/{task}/expert-v2"):
            env_family("adroit").make_expert(task)


@pytest.mark.parametrize(
    ("family", "task", "fps", "robot", "target"),
    [
        ("fetch", "pick_and_place", 25, "fetch", "body:object0"),
        ("adroit", "door", 100, "adroit_hand", "body:latch"),
    ],
)
def test_recording_replays_bit_exactly(tmp_path, family, task, fps, robot, target):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_ximitator.data.recorder import RECORD_CONFIGS, RecordDatasetConfig, record

    root = tmp_path / family
    cfg = RECORD_CONFIGS[family](
        task=task,
        num_episodes=2,
        seed=7,
        progress=False,
        obs=ObservationConfig(preset=family, num_points=128),
        dataset=RecordDatasetConfig(repo_id=f"local/{family}", root=str(root), image_mode="none"),
    )
    summary = record(cfg)
    assert summary.kept == {task: 2}
    side = json.loads((root / DATASET_SIDECAR).read_text())
    assert side["env_type"] == f"x_{family}" and side["fps"] == fps and side["targets"] == {task: [target]}
    ds = LeRobotDataset(f"local/{family}", root=root)
    assert ds.fps == fps and ds.meta.robot_type == robot
    env = XRoboticsEnv(robotics_task(family, task), obs=ObservationConfig.from_dict(side["obs"]))
    for ep in side["episodes"]:
        start = int(ds.meta.episodes["dataset_from_index"][ep["episode_index"]])
        obs, info = env.reset(seed=ep["seed"])
        for t in range(ep["frames"]):
            frame = ds.hf_dataset[start + t]
            np.testing.assert_array_equal(
                frame["observation.point_cloud"].numpy(), obs["point_cloud"].reshape(-1)
            )
            np.testing.assert_array_equal(frame["observation.state"].numpy(), obs["agent_pos"])
            np.testing.assert_array_equal(frame["observation.object_pose"].numpy(), info["object_pose"])
            obs, _, _, _, info = env.step(frame["action"].numpy())
        assert info["is_success"]  # the recorded actions reach the goal again
    env.close()


def test_recorder_cli_env_choice(tmp_path):
    import sys
    from pathlib import Path

    bin_dir = Path(sys.executable).parent
    args = [
        str(bin_dir / "lerobot-ximitator-record"),
        "--env=adroit",
        "--task=hammer",
        f"--dataset.root={tmp_path / 'x'}",
    ]
    proc = run_command(args, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 1 and "convert-minari" in proc.stderr and not (tmp_path / "x").exists()
    args = [str(bin_dir / "lerobot-ximitator-record"), "--env=fetch", "--obs.preset=default"]
    proc = run_command(args, capture_output=True, text=True, timeout=300)
    assert proc.returncode != 0 and "--obs.preset=fetch" in proc.stderr
