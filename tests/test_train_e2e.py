"""End to end through the stock command line: lerobot-train --policy.type=x_dp3 on a tiny dataset."""

import os

import pytest
import torch
from commands import run_command, tiny_train_args
from tiny_dataset import make_tiny_dataset

from lerobot_ximitator.policies.x_dp3.modeling_x_dp3 import XDP3Policy


@pytest.mark.slow
def test_lerobot_train_x_dp3_then_select_action(tmp_path):
    root = tmp_path / "ds"
    make_tiny_dataset(root, num_episodes=2, episode_length=20)
    out = tmp_path / "train"
    env = {**os.environ, "HF_HUB_OFFLINE": "1"}
    proc = run_command(
        tiny_train_args(root, out, "x_dp3") + ["--policy.interaction.n_cond_steps=4"],
        env=env, capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-4000:]
    assert "loss_pose" in proc.stdout + proc.stderr  # lerobot-train logs the policy's loss parts
    ckpt = out / "checkpoints" / "last" / "pretrained_model"
    assert (ckpt / "model.safetensors").exists()
    assert (ckpt / "policy_preprocessor.json").exists()

    policy = XDP3Policy.from_pretrained(ckpt)
    assert policy.config.interaction.n_cond_steps == 4
    assert policy.config.pose_dim == 9 and "observation.object_pose" not in policy.config.input_features

    from lerobot.policies.factory import make_pre_post_processors

    pre, post = make_pre_post_processors(policy.config, pretrained_path=str(ckpt))
    obs = {"observation.point_cloud": torch.rand(1, 64, 3) * 0.1, "observation.state": torch.rand(1, 4)}
    for _ in range(3):
        action = post(policy.select_action(pre(dict(obs))))
        assert action.shape == (1, 4) and torch.isfinite(action).all()


@pytest.mark.slow
def test_fine_tuning_with_policy_path_uses_the_new_datasets_adapted_stats(tmp_path):
    """lerobot-train --policy.path=<checkpoint> on a second dataset: LeRobot overrides the normaliser's
    stats with the new dataset's; they must go through the same pose / point-cloud adaptation."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_ximitator.processing import adapt_stats, find_normalizer

    first, second = tmp_path / "ds_a", tmp_path / "ds_b"
    make_tiny_dataset(first, num_episodes=2, episode_length=20, seed=0)
    make_tiny_dataset(second, num_episodes=2, episode_length=20, seed=5)
    env = {**os.environ, "HF_HUB_OFFLINE": "1"}
    extra = ["--policy.interaction.n_cond_steps=4"]
    proc = run_command(tiny_train_args(first, tmp_path / "a", "x_dp3", steps=3) + extra, env=env, capture_output=True, text=True, timeout=600)  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-4000:]
    ckpt_a = tmp_path / "a" / "checkpoints" / "last" / "pretrained_model"
    args = tiny_train_args(second, tmp_path / "b", "x_dp3", steps=3)
    args[1] = f"--policy.path={ckpt_a}"  # instead of --policy.type: fine-tune the checkpoint
    args = [
        a for a in args if not a.startswith("--policy.action_head")
    ]  # the architecture comes from the checkpoint
    proc = run_command(args, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-4000:]

    ckpt_b = tmp_path / "b" / "checkpoints" / "last" / "pretrained_model"
    # fine-tuning starts a fresh EMA (a resume would continue the first run's): 3 steps, not 3 + 3
    from safetensors.torch import load_file

    from lerobot_ximitator.core.ema import training_state_file

    assert int(load_file(str(training_state_file(ckpt_a)))["ema_step"]) == 3
    assert int(load_file(str(training_state_file(ckpt_b)))["ema_step"]) == 3
    policy = XDP3Policy.from_pretrained(ckpt_b)
    pre, _ = make_pre_post_processors(policy.config, pretrained_path=str(ckpt_b))
    got = find_normalizer(pre)._tensor_stats["observation.object_pose"]
    want = adapt_stats(LeRobotDataset("local/tiny", root=second).meta.stats)["observation.object_pose"]
    old = adapt_stats(LeRobotDataset("local/tiny", root=first).meta.stats)["observation.object_pose"]
    assert torch.allclose(got["min"], want["min"]) and torch.allclose(got["max"], want["max"])
    assert not torch.allclose(got["min"][:3], old["min"][:3])  # really the second dataset's
    assert got["min"][3:].tolist() == [-1.0] * 6 and got["max"][3:].tolist() == [1.0] * 6
