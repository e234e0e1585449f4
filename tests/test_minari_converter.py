"""lerobot-ximitator-convert-minari: Minari Adroit datasets made here with Minari's own DataCollector ->
LeRobot datasets (state and action replay agree, success filter, replay checks, clear errors) -> the real
lerobot-train x_dp3 and lerobot-eval --env.type=x_adroit."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from commands import run_command

from lerobot_ximitator.data.minari_converter import ConvertConfig, convert, replay_episode
from lerobot_ximitator.data.recorder import RecordDatasetConfig
from lerobot_ximitator.envs.robotics_tasks import robotics_task
from lerobot_ximitator.envs.x_robotics import XRoboticsEnv
from lerobot_ximitator.features import DATASET_SIDECAR
from lerobot_ximitator.observation.config import ObservationConfig
from lerobot_ximitator.pose import pose9d_from_matrix_np

BIN = Path(sys.executable).parent
STEPS = 8


def _open_door_state(seed: int) -> dict:
    """The door env's state after ``reset(seed)`` with the door swung open (hinge 1.6 rad > Adroit's
    1.35 success): the start of a stand-in for a successful demonstration."""
    sim = gym.make("AdroitHandDoor-v1").unwrapped
    sim.reset(seed=seed)
    state = sim.get_env_state()
    state["qpos"][sim.model.jnt_qposadr[sim.model.joint("door_hinge").id]] = 1.6
    sim.close()
    return state


def _collect(dataset_id: str, with_state: bool, episodes: int, open_episode: int | None = None) -> None:
    import gymnasium_robotics
    from minari import DataCollector, StepDataCallback

    class StateCallback(StepDataCallback):
        def __call__(self, env, **kwargs):
            step = super().__call__(env, **kwargs)
            step["info"]["state"] = env.unwrapped.get_env_state()
            step["info"].setdefault("success", False)  # reset's info has none
            return step

    gym.register_envs(gymnasium_robotics)
    env = gym.make("AdroitHandDoor-v1", max_episode_steps=STEPS)
    collector = DataCollector(
        env, step_data_callback=StateCallback if with_state else StepDataCallback, record_infos=with_state
    )
    rng = np.random.default_rng(0)
    for ep in range(episodes):
        options = {"initial_state_dict": _open_door_state(20 + ep)} if ep == open_episode else None
        collector.reset(seed=20 + ep, options=options)
        for _ in range(STEPS):
            _, _, terminated, truncated, _ = collector.step(rng.uniform(-0.3, 0.3, 28).astype(np.float32))
            if terminated or truncated:
                break
    collector.create_dataset(dataset_id=dataset_id, algorithm_name="random", description="test data")
    collector.close()


@pytest.fixture(scope="module")
def minari_home(tmp_path_factory):
    """MINARI_DATASETS_PATH with three door datasets: ``test/door/states-v0`` (3 episodes with
    infos['state']; episode 1 starts with the door open, so it succeeds), ``test/door/seeds-v0`` (2
    episodes, no states) and ``test/door/unreplayable-v0`` (no states; its one episode starts open, which
    its seed cannot reproduce)."""
    home = tmp_path_factory.mktemp("minari")
    old = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(home)
    _collect("test/door/states-v0", with_state=True, episodes=3, open_episode=1)
    _collect("test/door/seeds-v0", with_state=False, episodes=2)
    _collect("test/door/unreplayable-v0", with_state=False, episodes=1, open_episode=0)
    yield home
    if old is None:
        os.environ.pop("MINARI_DATASETS_PATH", None)
    else:
        os.environ["MINARI_DATASETS_PATH"] = old


def _cfg(root: Path, dataset_id: str, **kw) -> ConvertConfig:
    return ConvertConfig(
        dataset_id=dataset_id,
        obs=ObservationConfig(preset="adroit", num_points=128),
        dataset=RecordDatasetConfig(repo_id="local/adroit", root=str(root), image_mode="none"),
        progress=False,
        **kw,
    )


def _arrays(root: Path) -> dict[str, np.ndarray]:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset("local/adroit", root=root)
    keys = ["observation.point_cloud", "observation.state", "observation.object_pose", "action"]
    return {k: np.stack([ds.hf_dataset[i][k].numpy() for i in range(len(ds.hf_dataset))]) for k in keys}


def test_success_only_keeps_the_successful_episode(minari_home, tmp_path):
    import minari

    summary = convert(_cfg(tmp_path / "ds", "test/door/states-v0"))
    assert (summary.kept, summary.rejected, summary.frames, summary.replay) == (1, 2, STEPS, "state")
    side = json.loads((tmp_path / "ds" / DATASET_SIDECAR).read_text())
    assert side["env_type"] == "x_adroit" and side["fps"] == 100 and side["tasks"] == ["door"]
    assert side["episodes"] == [{"episode_index": 0, "minari_episode": 1, "frames": STEPS, "success": True}]
    assert side["source"] == {
        "minari_dataset": "test/door/states-v0",
        "replay": "state",
        "success_only": True,
    }
    # each frame is the simulator at the dataset's state: the latch pose of that state, the recorded action
    got = _arrays(tmp_path / "ds")
    episode = next(minari.load_dataset("test/door/states-v0").iterate_episodes([1]))
    env = XRoboticsEnv(
        robotics_task("adroit", "door"), obs=ObservationConfig(preset="adroit", num_points=128)
    )
    env.reset(seed=0)
    for t in range(STEPS):
        env.sim.set_env_state({k: v[t] for k, v in episode.infos["state"].items()})
        latch = env.sim.data.body("latch")
        np.testing.assert_allclose(
            got["observation.object_pose"][t],
            pose9d_from_matrix_np(latch.xmat.reshape(3, 3), latch.xpos),
            atol=1e-6,
        )
    env.close()
    np.testing.assert_array_equal(got["action"], np.clip(episode.actions, -1, 1))
    assert episode.infos["state"]["qpos"][0][-2] == pytest.approx(1.6)  # the open door, in the cloud's poses


def test_state_and_action_replay_give_the_same_frames(minari_home, tmp_path):
    kw = {"success_only": False, "num_episodes": 1}
    a = convert(_cfg(tmp_path / "state", "test/door/states-v0", replay="state", **kw))
    b = convert(_cfg(tmp_path / "actions", "test/door/states-v0", replay="actions", **kw))
    assert a.frames == b.frames == STEPS
    for key, value in _arrays(tmp_path / "state").items():
        np.testing.assert_array_equal(value, _arrays(tmp_path / "actions")[key], err_msg=key)


def test_dataset_without_states_replays_its_actions_from_the_seeds(minari_home, tmp_path):
    summary = convert(_cfg(tmp_path / "ds", "test/door/seeds-v0", success_only=False))
    assert (summary.replay, summary.kept, summary.frames) == ("actions", 2, 2 * STEPS)
    # the same frames as XRoboticsEnv.reset(seed) + the recorded actions
    import minari

    got = _arrays(tmp_path / "ds")
    env = XRoboticsEnv(
        robotics_task("adroit", "door"), obs=ObservationConfig(preset="adroit", num_points=128)
    )
    episode = next(minari.load_dataset("test/door/seeds-v0").iterate_episodes([1]))
    obs, _ = env.reset(seed=21)
    for t in range(STEPS):
        np.testing.assert_array_equal(
            got["observation.point_cloud"][STEPS + t], obs["point_cloud"].reshape(-1)
        )  # stored flat
        obs, *_ = env.step(episode.actions[t])
    env.close()


def test_replay_that_departs_from_the_dataset_is_an_error(minari_home, tmp_path):
    # the episode started from a state its seed does not give: replaying from the seed cannot follow it
    cfg = _cfg(tmp_path / "ds", "test/door/unreplayable-v0", success_only=False)
    with pytest.raises(RuntimeError, match=r"Episode 0, frame 0: the replayed env's observation differs"):
        convert(cfg)
    assert not (tmp_path / "ds").exists()  # nothing half-written
    assert not list(tmp_path.glob(".ds.*"))


def test_replay_checks_catch_a_wrong_observation(minari_home):
    import minari

    episode = next(minari.load_dataset("test/door/states-v0").iterate_episodes([0]))
    episode.observations[5, 0] += 0.01  # as if made by another env version
    env = XRoboticsEnv(robotics_task("adroit", "door"), obs=ObservationConfig(preset="adroit", num_points=32))
    cfg = _cfg(Path("unused"), "x")
    with pytest.raises(RuntimeError, match="frame 5"):
        replay_episode(env, episode, 20, cfg, "state", with_image=False)
    episode.observations[5, 0] -= 0.01
    ok, frames = replay_episode(env, episode, 20, cfg, "state", with_image=False)
    assert len(frames) == STEPS and not ok
    env.close()


def test_clear_errors(minari_home, tmp_path):
    with pytest.raises(FileNotFoundError, match="minari download D4RL/door/expert-v2"):
        convert(_cfg(tmp_path / "a", "D4RL/door/expert-v2"))
    with pytest.raises(ValueError, match=r"actions of shape \(8, 28\), but hammer takes 26"):
        convert(_cfg(tmp_path / "b", "test/door/seeds-v0", task="hammer"))
    with pytest.raises(RuntimeError, match="No episode .* reached success"):
        convert(_cfg(tmp_path / "c", "test/door/seeds-v0"))
    assert not (tmp_path / "c").exists()
    with pytest.raises(ValueError, match="replay must be one of"):
        _cfg(tmp_path / "d", "x", replay="teleport")


@pytest.mark.slow
def test_converted_dataset_trains_x_dp3_and_evaluates_in_x_adroit(minari_home, tmp_path):
    from commands import tiny_train_args

    env = {**os.environ, "HF_HUB_OFFLINE": "1", "MUJOCO_GL": "egl", "MINARI_DATASETS_PATH": str(minari_home)}
    data = tmp_path / "door"
    convert_args = [str(BIN / "lerobot-ximitator-convert-minari"), "--dataset_id=test/door/states-v0",
                    "--success_only=false", "--dataset.repo_id=local/tiny", f"--dataset.root={data}",
                    "--dataset.image_mode=none", "--obs.num_points=64", "--progress=false"]  # fmt: skip
    proc = run_command(convert_args, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "kept 3 episodes" in proc.stdout
    # drop a demo with LeRobot's own tool (our datasets are standard ones), and train on what is left
    edited = tmp_path / "door_edited"
    proc = run_command([str(BIN / "lerobot-edit-dataset"), "--repo_id=local/tiny", f"--root={data}",
                           "--new_repo_id=local/tiny", f"--new_root={edited}", "--operation.type=delete_episodes",
                           "--operation.episode_indices=[2]"], env=env, capture_output=True, text=True, timeout=600)  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert json.loads((edited / "meta" / "info.json").read_text())["total_episodes"] == 2
    data = edited
    train = tmp_path / "train"
    args = tiny_train_args(data, train, "x_dp3", steps=3) + [
        "--policy.horizon=8",
        "--policy.n_action_steps=4",
    ]
    proc = run_command(args, env=env, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-4000:]
    ckpt = train / "checkpoints" / "last" / "pretrained_model"
    saved = json.loads((ckpt / "config.json").read_text())["observation_settings"]
    assert (
        saved["num_points"] == 64 and saved["state"] == "adroit_hand"
    )  # carried through the edit: checked below
    out = tmp_path / "eval"
    proc = run_command(
        [str(BIN / "lerobot-eval"), f"--policy.path={ckpt}", "--policy.device=cpu", "--env.type=x_adroit",
         "--env.task=door", "--env.episode_length=12", "--env.obs.num_points=64", "--eval.n_episodes=2",
         "--eval.batch_size=2", "--seed=5", f"--output_dir={out}"],
        env=env, capture_output=True, text=True, timeout=900,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-4000:]
    info = json.loads((out / "eval_info.json").read_text())
    assert info["overall"]["n_episodes"] == 2 and len(info["per_task"][0]["metrics"]["successes"]) == 2
    # the pose diagnostics read the true latch pose from x_adroit's info
    pose = tmp_path / "pose"
    proc = run_command(
        [str(BIN / "lerobot-ximitator-pose-eval"), f"--policy.path={ckpt}", "--policy.device=cpu",
         "--env.type=x_adroit", "--env.task=door", "--env.episode_length=12", "--env.obs.num_points=64",
         "--eval.n_episodes=2", "--eval.batch_size=2", f"--output_dir={pose}"],
        env=env, capture_output=True, text=True, timeout=900,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-4000:]
    errors = json.loads((pose / "pose_errors.json").read_text())["summary"]
    assert errors["n_episodes"] == 2 and errors["mean_translation_error_cm"] > 0


def test_restored_state_keeps_the_episode_placement():
    """Per-step keys come from step t, object/goal placement from the episode's first state: relocate's
    mid-episode obj_pos is the ball's current position, which set_env_state would add to its joints again."""
    from lerobot_ximitator.data.minari_converter import _state_at

    states = {
        "qpos": np.arange(6.0).reshape(3, 2),
        "obj_pos": np.arange(9.0).reshape(3, 3),
        "qvel": np.ones((3, 2)),
    }
    got = _state_at(states, 2)
    np.testing.assert_array_equal(got["qpos"], [4.0, 5.0])
    np.testing.assert_array_equal(got["obj_pos"], [0.0, 1.0, 2.0])
