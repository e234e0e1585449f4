"""x_act end to end through the stock command lines, on a two-camera VIDEO dataset from our recorder:
record -> lerobot-train --policy.type=x_act (and LeRobot's act on the same data) -> lerobot-eval
--env.type=x_metaworld at batch 2 -> lerobot-ximitator-pose-eval, plus the clear errors for an env whose
cameras or image size differ from the checkpoint's."""

import json
from pathlib import Path

import pytest
from commands import BIN, LEROBOT_TRAIN, TINY_ACT, run

CAMERAS = "[corner2,gripperPOV]"
OBS = ["--obs.num_points=64", "--obs.image_height=64", "--obs.image_width=64", f"--obs.cameras={CAMERAS}"]
ENV_ARGS = ["--env.type=x_metaworld", "--env.task=reach-v3", "--env.episode_length=16"] + [
    a.replace("--obs.", "--env.obs.") for a in OBS
]


def train_args(data: Path, out: Path, policy_type: str, steps: int = 2) -> list[str]:
    return [str(LEROBOT_TRAIN), f"--policy.type={policy_type}", "--dataset.repo_id=local/reach2cam",
            f"--dataset.root={data}", f"--output_dir={out}", f"--steps={steps}", "--batch_size=2",
            f"--save_freq={steps}", "--log_freq=1", "--num_workers=0", "--policy.device=cpu",
            "--policy.push_to_hub=false", "--wandb.enable=false", *TINY_ACT]  # fmt: skip


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    data = tmp_path_factory.mktemp("x_act") / "reach2cam"
    run([str(BIN / "lerobot-ximitator-record"), "--task=reach-v3", "--num_episodes=2", "--seed=0",
         "--dataset.repo_id=local/reach2cam", f"--dataset.root={data}",
         "--dataset.image_mode=video", "--progress=false", *OBS])  # fmt: skip
    return data


@pytest.fixture(scope="module")
def checkpoint(dataset, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("x_act_train") / "train"
    proc = run(
        train_args(dataset, out, "x_act")
        + ["--policy.interaction.n_cond_steps=4", "--policy.interaction.pose_head.num_inference_steps=2"]
    )
    logs = proc.stdout + proc.stderr
    assert "l1_loss" in logs and "kld_loss" in logs and "loss_pose" in logs
    ckpt = out / "checkpoints" / "last" / "pretrained_model"
    config = json.loads((ckpt / "config.json").read_text())
    assert config["type"] == "x_act" and config["pose_feature"]["shape"] == [9]
    assert sorted(k for k in config["input_features"] if "images" in k) == [
        "observation.images.corner2",
        "observation.images.gripperPOV",
    ]
    assert config["observation_settings"]["cameras"] == ["corner2", "gripperPOV"]
    return ckpt


@pytest.mark.slow
def test_lerobot_act_trains_on_the_same_dataset(dataset, tmp_path):
    """The baseline: LeRobot's own ACT reads the recorder's two-camera dataset as it is."""
    run(train_args(dataset, tmp_path / "act", "act"))
    config = json.loads(
        (tmp_path / "act" / "checkpoints" / "last" / "pretrained_model" / "config.json").read_text()
    )
    assert config["type"] == "act" and sorted(k for k in config["input_features"] if "images" in k) == [
        "observation.images.corner2",
        "observation.images.gripperPOV",
    ]


@pytest.mark.slow
def test_lerobot_eval_and_pose_eval_x_act(checkpoint, tmp_path):
    out = tmp_path / "eval"
    run([str(BIN / "lerobot-eval"), f"--policy.path={checkpoint}", "--policy.device=cpu", *ENV_ARGS,
         "--eval.n_episodes=2", "--eval.batch_size=2", "--seed=1000", f"--output_dir={out}"])  # fmt: skip
    info = json.loads((out / "eval_info.json").read_text())
    metrics = info["per_task"][0]["metrics"]
    assert info["overall"]["n_episodes"] == 2 and len(metrics["successes"]) == 2
    assert metrics["sum_rewards"][0] != metrics["sum_rewards"][1]  # two real episodes
    pose = tmp_path / "pose"
    run([str(BIN / "lerobot-ximitator-pose-eval"), f"--policy.path={checkpoint}", "--policy.device=cpu", *ENV_ARGS,
         "--eval.n_episodes=2", "--eval.batch_size=2", "--seed=5", f"--output_dir={pose}"])  # fmt: skip
    result = json.loads((pose / "pose_errors.json").read_text())
    assert [ep["seed"] for ep in result["episodes"]] == [5, 6]
    assert all(ep["steps"] == len(ep["trans_cm"]) > 1 for ep in result["episodes"])


@pytest.mark.slow
def test_eval_without_a_trained_camera_is_a_clear_error(checkpoint, tmp_path):
    one_camera = [a for a in ENV_ARGS if "cameras" not in a] + ["--env.obs.cameras=[corner2]"]
    args = [str(BIN / "lerobot-eval"), f"--policy.path={checkpoint}", "--policy.device=cpu", *one_camera,
            "--env.episode_length=4", "--eval.n_episodes=1", "--eval.batch_size=1"]  # fmt: skip
    proc = run([*args, f"--output_dir={tmp_path / 'eval'}"], ok=False)
    assert proc.returncode != 0
    out = proc.stderr + proc.stdout
    # refused before the policy is made (eval_check), naming the camera and the settings that differ
    assert "x_act checkpoint does not fit --env.type=x_metaworld" in out
    assert "observation.images.gripperPOV: trained on (3, 64, 64), the env does not give it" in out
    assert "--env.obs.cameras: trained with ['corner2', 'gripperPOV'], env has ['corner2']" in out


@pytest.mark.slow
def test_eval_at_another_image_size_is_a_clear_error(checkpoint, tmp_path):
    bigger = [a for a in ENV_ARGS if "image_" not in a] + [
        "--env.obs.image_height=96",
        "--env.obs.image_width=96",
    ]
    proc = run(
        [str(BIN / "lerobot-eval"), f"--policy.path={checkpoint}", "--policy.device=cpu", *bigger,
         "--env.episode_length=4", "--eval.n_episodes=1", "--eval.batch_size=1",
         "--policy.check_observation_settings=false", f"--output_dir={tmp_path / 'eval'}"],
        ok=False,
    )  # fmt: skip
    assert proc.returncode != 0
    assert "trained on (3, 64, 64)" in proc.stderr + proc.stdout
