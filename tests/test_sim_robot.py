"""The simulated LeRobot robot and its scripted teleoperator: LeRobot's API, episodes ended by the robot,
the expert's actions reaching MetaWorld unchanged, the logs, and the stock record -> train -> rollout chain."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from commands import run_command

from lerobot_ximitator.envs.sim_robot.config_x_metaworld_expert import XMetaWorldExpertConfig
from lerobot_ximitator.envs.sim_robot.config_x_metaworld_robot import (
    RGBDObservationConfig,
    XMetaWorldRobotConfig,
)
from lerobot_ximitator.envs.sim_robot.x_metaworld_robot import (
    CONNECTED,
    XMetaWorldRobot,
    check_lerobot_episode_hooks,
)

BIN = Path(sys.executable).parent
ENV = {**os.environ, "HF_HUB_OFFLINE": "1", "MUJOCO_GL": "egl"}
TASK = "door-open-v3"
ROBOT = ["--robot.type=x_metaworld_robot", f"--robot.task={TASK}", "--robot.obs.image_height=48",
         "--robot.obs.image_width=48"]  # fmt: skip


def make_robot(tmp_path: Path, **kw) -> XMetaWorldRobot:
    cfg = XMetaWorldRobotConfig(task=TASK, obs=RGBDObservationConfig(image_height=48, image_width=48),
                                log_dir=str(tmp_path / "log"), calibration_dir=tmp_path / "calib", **kw)  # fmt: skip
    return XMetaWorldRobot(cfg)


def test_the_cli_finds_the_robot_and_teleop_types_by_lerobots_own_factories(tmp_path):
    from lerobot.robots.utils import make_robot_from_config
    from lerobot.teleoperators.utils import make_teleoperator_from_config

    robot = make_robot_from_config(make_robot(tmp_path).config)
    teleop = make_teleoperator_from_config(XMetaWorldExpertConfig(calibration_dir=tmp_path / "calib"))
    assert type(robot).__name__ == "XMetaWorldRobot" and type(teleop).__name__ == "XMetaWorldExpert"
    check_lerobot_episode_hooks()


def test_features_are_a_realsense_robots(tmp_path):
    robot = make_robot(tmp_path)
    feats = robot.observation_features
    assert feats["corner2"] == (48, 48, 3) and feats["corner2_depth"] == (48, 48, 1)
    assert [k for k, v in feats.items() if v is float] == [f"{n}.pos" for n in robot.config.obs.state_names]
    assert list(robot.action_features) == ["ee.x.pos", "ee.y.pos", "ee.z.pos", "gripper.pos"]
    robot.connect()
    try:
        obs = robot.get_observation()
        assert obs["corner2"].dtype == np.uint8 and obs["corner2_depth"].dtype == np.uint16
        assert obs["corner2_depth"].shape == (48, 48, 1) and "object_pose" not in obs
        assert set(obs) == set(feats)
    finally:
        robot.disconnect()
    assert not robot.is_connected and not CONNECTED


def test_the_experts_moves_reach_metaworld_as_its_own_delta_actions(tmp_path):
    """Expert target -> robot -> MetaWorld delta: the delta is the expert's action (to float rounding),
    and the robot returns the target it sent, which is where MetaWorld moved the mocap."""
    from lerobot.teleoperators.utils import make_teleoperator_from_config

    robot = make_robot(tmp_path)
    teleop = make_teleoperator_from_config(XMetaWorldExpertConfig(calibration_dir=tmp_path / "calib"))
    teleop.connect()
    robot.connect()
    try:
        sent_deltas = []
        real_step = robot.env.step
        robot.env.step = lambda a: sent_deltas.append(np.asarray(a)) or real_step(a)
        for _ in range(5):
            robot.get_observation()
            raw = robot.env.raw_obs.copy()
            action = teleop.get_action()
            want = np.clip(teleop._policies[TASK].get_action(raw), -1, 1)
            sent = robot.send_action(action)
            np.testing.assert_allclose(sent_deltas[-1], want, atol=1e-6)
            assert sent == pytest.approx(action, abs=1e-9)
            # and that target is where MetaWorld put the end effector's mocap (its own action scale)
            np.testing.assert_allclose(robot.mocap_pos(), [sent[k] for k in ("ee.x.pos", "ee.y.pos", "ee.z.pos")],
                                       atol=1e-6)  # fmt: skip
        assert robot.expert_attached
    finally:
        robot.disconnect()
        teleop.disconnect()


def test_the_robot_ends_episodes_logs_them_and_rerecords_an_experts_failure(tmp_path):
    robot = make_robot(tmp_path, episode_length=3, steps_after_success=0)
    robot.connect()
    try:
        events = {"exit_early": False, "rerecord_episode": False, "stop_recording": False}
        robot.events = events
        hold = {"ee.x.pos": 0.0, "ee.y.pos": 0.6, "ee.z.pos": 0.2, "gripper.pos": -1.0}
        first = robot.get_observation()["corner2_depth"].copy()
        for _ in range(3):  # a policy that does not open the door: the cap ends the episode, kept
            robot.get_observation()
            robot.send_action(hold)
        assert events == {"exit_early": True, "rerecord_episode": False, "stop_recording": False}
        assert robot.episode == 1 and robot._seed == 1 and robot._steps == 0  # reset with the next seed
        assert not np.array_equal(robot.get_observation()["corner2_depth"], first)
        robot.expert_attached = True  # the same failure with the expert driving: recorded again
        events["exit_early"] = False
        for _ in range(3):
            robot.get_observation()
            robot.send_action(hold)
        assert events["exit_early"] and events["rerecord_episode"] and robot.episode == 1
        with pytest.raises(ValueError, match="missing"):
            robot.send_action({"ee.x.pos": 0.0})
    finally:
        robot.disconnect()
    log = [json.loads(line) for line in robot.log_file.read_text().splitlines()]
    assert [(e["episode"], e["seed"], e["success"], e["rerecorded"], e["frames"]) for e in log] == [
        (0, 0, False, False, 3), (1, 1, False, True, 3)]  # fmt: skip
    assert len(log[0]["object_pose"]) == 3 and len(log[0]["object_pose"][0]) == 9
    described = json.loads((robot.log_file.parent / "robot.json").read_text())
    assert described["task"] == TASK and described["calibration"]["cameras"]["corner2"]["width"] == 48
    with pytest.raises(FileExistsError, match="never writes over a log"):
        make_robot(tmp_path).connect()


def test_the_expert_needs_its_robot(tmp_path):
    from lerobot.teleoperators.utils import make_teleoperator_from_config

    teleop = make_teleoperator_from_config(XMetaWorldExpertConfig(calibration_dir=tmp_path / "c"))
    teleop.connect()
    with pytest.raises(RuntimeError, match="0 are connected.*--robot.type=x_metaworld_robot"):
        teleop.get_action()
    named = make_teleoperator_from_config(
        XMetaWorldExpertConfig(robot_id="left", calibration_dir=tmp_path / "c")
    )
    with pytest.raises(RuntimeError, match="no x_metaworld_robot with id 'left'"):
        named.get_action()


def run(args, ok=True, timeout=900):
    proc = run_command(args, env=ENV, capture_output=True, text=True, timeout=timeout)
    if ok:
        assert proc.returncode == 0, f"{Path(args[0]).name}:\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    return proc


@pytest.mark.slow
def test_stock_record_then_train_then_rollout_on_the_simulated_robot(tmp_path):
    """lerobot-record (robot + scripted teleop) -> add-sim-poses -> depth-to-cloud -> lerobot-train x_dp3
    -> lerobot-rollout: the stock commands end to end, the robot ending every episode."""
    rec = tmp_path / "rec"
    run([str(BIN / "lerobot-record"), *ROBOT, f"--robot.log_dir={tmp_path / 'rec_log'}", "--teleop.type=x_metaworld_expert",
         "--dataset.repo_id=local/rec", f"--dataset.root={rec}", "--dataset.single_task=open the door",
         "--dataset.num_episodes=2", "--dataset.episode_time_s=600", "--dataset.reset_time_s=0", "--dataset.fps=80",
         "--dataset.push_to_hub=false", "--dataset.no_stamp=true", "--play_sounds=false"])  # fmt: skip
    info = json.loads((rec / "meta" / "info.json").read_text())
    log = [json.loads(line) for line in (tmp_path / "rec_log" / "episodes.jsonl").read_text().splitlines()]
    kept = [e for e in log if not e["rerecorded"]]
    assert info["total_episodes"] == 2 and all(e["success"] for e in kept)
    assert info["total_frames"] == sum(e["frames"] for e in kept)  # the robot's episodes are the dataset's
    assert info["features"]["observation.images.corner2_depth"]["info"]["is_depth_map"]
    run([str(BIN / "lerobot-ximitator-add-sim-poses"), "--repo_id=local/rec", f"--root={rec}",
         f"--log_dir={tmp_path / 'rec_log'}", "--output.repo_id=local/poses", f"--output.root={tmp_path / 'poses'}"])  # fmt: skip
    run([str(BIN / "lerobot-ximitator-depth-to-cloud"), "--repo_id=local/poses", f"--root={tmp_path / 'poses'}",
         "--output.repo_id=local/cloud", f"--output.root={tmp_path / 'cloud'}", "--progress=false"])  # fmt: skip
    run([str(BIN / "lerobot-train"), "--policy.type=x_dp3", "--dataset.repo_id=local/cloud",
         f"--dataset.root={tmp_path / 'cloud'}", f"--output_dir={tmp_path / 'train'}", "--steps=2", "--batch_size=2",
         "--save_freq=2", "--num_workers=0", "--policy.device=cpu", "--policy.push_to_hub=false", "--wandb.enable=false",
         "--policy.action_head.down_dims=[32,64]", "--policy.action_head.num_inference_steps=2",
         "--policy.interaction.n_cond_steps=4"])  # fmt: skip
    ckpt = tmp_path / "train" / "checkpoints" / "last" / "pretrained_model"
    rollout = [str(BIN / "lerobot-rollout"), *ROBOT, "--robot.episode_length=12", f"--policy.path={ckpt}",
               "--strategy.type=episodic", "--strategy.reset_to_initial_position=false", "--dataset.num_episodes=2",
               "--dataset.episode_time_s=600", "--dataset.reset_time_s=0", "--dataset.fps=80", "--fps=80",
               "--dataset.push_to_hub=false", "--dataset.single_task=open the door", "--play_sounds=false",
               "--device=cpu"]  # fmt: skip
    run([*rollout, f"--robot.log_dir={tmp_path / 'roll_log'}", "--dataset.repo_id=local/rollout_a",
         f"--dataset.root={tmp_path / 'rollout_a'}"])  # fmt: skip
    rolled = [
        json.loads(line) for line in (tmp_path / "roll_log" / "episodes.jsonl").read_text().splitlines()
    ]
    assert [(e["episode"], e["frames"], e["rerecorded"]) for e in rolled] == [(0, 12, False), (1, 12, False)]
    assert json.loads((tmp_path / "rollout_a" / "meta" / "info.json").read_text())["total_frames"] == 24

    # Ctrl-C during a rollout: the rollout stops, the robot is disconnected (its summary is printed)
    proc = subprocess.Popen([*rollout, f"--robot.log_dir={tmp_path / 'int_log'}", "--dataset.repo_id=local/rollout_b",
                             f"--dataset.root={tmp_path / 'rollout_b'}", "--dataset.num_episodes=50"],
                            env=ENV, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)  # fmt: skip
    deadline = time.time() + 300
    while time.time() < deadline and not (tmp_path / "int_log" / "episodes.jsonl").exists():
        time.sleep(1)
    proc.send_signal(signal.SIGINT)
    out, _ = proc.communicate(timeout=300)
    assert "x_metaworld_robot door-open-v3:" in out and "successes" in out, out[-3000:]

    # a robot whose camera is not the one the policy was trained on: refused, naming both
    wrong = run([*[a for a in rollout if "image" not in a], "--robot.obs.camera_name=corner3", "--robot.obs.cameras=[corner3]",
                 f"--robot.log_dir={tmp_path / 'wrong_log'}", "--dataset.repo_id=local/rollout_c",
                 f"--dataset.root={tmp_path / 'rollout_c'}"], ok=False)  # fmt: skip
    assert (
        wrong.returncode != 0
        and "makes its point cloud from ['observation.images.corner2_depth']" in wrong.stdout + wrong.stderr
    )

    # real-time chunking: our policies do not implement it, and lerobot-rollout says so before it starts
    rtc = run([*rollout, "--inference.type=rtc", f"--robot.log_dir={tmp_path / 'rtc_log'}",
               "--dataset.repo_id=local/rollout_d", f"--dataset.root={tmp_path / 'rollout_d'}"], ok=False)  # fmt: skip
    assert rtc.returncode != 0 and "RTC" in rtc.stdout + rtc.stderr and "x_dp3" in rtc.stdout + rtc.stderr
