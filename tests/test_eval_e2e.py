"""End to end on MetaWorld through the stock command lines: record -> lerobot-train x_dp3 ->
lerobot-eval --env.type=x_metaworld (batch 2), then the pose diagnostics on the same checkpoint."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from test_train_e2e import tiny_train_args

BIN = Path(sys.executable).parent


def run(args: list[str], timeout: int = 600) -> subprocess.CompletedProcess:
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "MUJOCO_GL": "egl"}
    proc = subprocess.run(args, env=env, capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 0, f"{args[0]} failed:\n{proc.stdout[-2000:]}\n{proc.stderr[-4000:]}"
    return proc


def record_and_train(tmp_path: Path, num_episodes: int, steps: int) -> Path:
    """Record reach-v3 demos (64 points, no image) and train a tiny x_dp3; return its checkpoint."""
    data = tmp_path / "reach"
    run([str(BIN / "lerobot-ximitator-record"), "--task=reach-v3", f"--num_episodes={num_episodes}", "--seed=0",
         "--dataset.repo_id=local/reach", f"--dataset.root={data}", "--dataset.image_mode=none",
         "--obs.num_points=64", "--progress=false"])  # fmt: skip
    train = tmp_path / "train"
    args = tiny_train_args(data, train, "x_dp3", steps=steps)
    args[2] = "--dataset.repo_id=local/reach"
    run(args)
    return train / "checkpoints" / "last" / "pretrained_model"


@pytest.mark.slow
def test_record_train_eval_x_metaworld(tmp_path):
    ckpt = record_and_train(tmp_path, num_episodes=2, steps=2)

    env_args = ["--env.type=x_metaworld", "--env.task=reach-v3", "--env.episode_length=24", "--env.obs.num_points=64"]
    out = tmp_path / "eval"
    run([str(BIN / "lerobot-eval"), f"--policy.path={ckpt}", "--policy.device=cpu", *env_args,
         "--eval.n_episodes=2", "--eval.batch_size=2", f"--output_dir={out}"])  # fmt: skip
    info = json.loads((out / "eval_info.json").read_text())
    assert info["overall"]["n_episodes"] == 2
    assert 0.0 <= info["overall"]["pc_success"] <= 100.0
    assert len(info["per_task"][0]["metrics"]["successes"]) == 2  # one result per batch row

    pose = tmp_path / "pose"
    run([str(BIN / "lerobot-ximitator-pose-eval"), f"--policy.path={ckpt}", "--policy.device=cpu", *env_args,
         "--eval.n_episodes=2", "--eval.batch_size=2", f"--output_dir={pose}"])  # fmt: skip
    result = json.loads((pose / "pose_errors.json").read_text())
    assert len(result["episodes"]) == 2
    for ep in result["episodes"]:
        assert len(ep["trans_cm"]) > 0 and len(ep["trans_cm"]) == len(ep["rot_deg"]) == len(ep["true"])
        assert all(v >= 0 for step in ep["trans_cm"] for v in step)
    assert (pose / "pose_errors.png").exists() and (pose / "pose_trajectories.png").exists()


@pytest.mark.slow
def test_eval_with_mismatched_point_count_is_a_clear_error(tmp_path):
    ckpt = record_and_train(tmp_path, num_episodes=1, steps=1)
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "MUJOCO_GL": "egl"}
    proc = subprocess.run(
        [str(BIN / "lerobot-eval"), f"--policy.path={ckpt}", "--policy.device=cpu", "--env.type=x_metaworld",
         "--env.task=reach-v3", "--env.episode_length=8", "--env.obs.num_points=128", "--eval.n_episodes=1",
         "--eval.batch_size=1", f"--output_dir={tmp_path / 'eval'}"],
        env=env, capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert proc.returncode != 0
    assert "trained on (64, 3)" in proc.stderr + proc.stdout
