"""End to end on MetaWorld through the stock command lines: record -> lerobot-train x_dp3 ->
lerobot-eval --env.type=x_metaworld (batch 2) and the pose diagnostics on the same checkpoint, plus
the clear errors for an env that does not match the checkpoint."""

import json
import math
from pathlib import Path

import numpy as np
import pytest
from commands import BIN, run, tiny_train_args

from lerobot_ximitator.features import DATASET_SIDECAR

ENV_ARGS = [
    "--env.type=x_metaworld",
    "--env.task=reach-v3",
    "--env.episode_length=24",
    "--env.obs.num_points=64",
]


@pytest.fixture(scope="module")
def checkpoint(reach_points, tmp_path_factory) -> Path:
    """A tiny x_dp3 trained for 2 steps on 2 reach-v3 demos (64 points, no image)."""
    data = reach_points
    train = tmp_path_factory.mktemp("e2e") / "train"
    args = tiny_train_args(data, train, "x_dp3", steps=2)
    args[2] = "--dataset.repo_id=local/reach"
    run(args)
    ckpt = train / "checkpoints" / "last" / "pretrained_model"
    # the checkpoint remembers how its training observations were made
    settings = json.loads((ckpt / "config.json").read_text())["observation_settings"]
    assert settings == json.loads((data / DATASET_SIDECAR).read_text())["obs"]
    return ckpt


@pytest.mark.slow
def test_lerobot_eval_x_metaworld(checkpoint, tmp_path):
    out = tmp_path / "eval"
    run([str(BIN / "lerobot-eval"), f"--policy.path={checkpoint}", "--policy.device=cpu", *ENV_ARGS,
         "--eval.n_episodes=2", "--eval.batch_size=2", "--seed=1000", f"--output_dir={out}"])  # fmt: skip
    info = json.loads((out / "eval_info.json").read_text())
    metrics = info["per_task"][0]["metrics"]
    overall = info["overall"]
    successes, sums, maxes = metrics["successes"], metrics["sum_rewards"], metrics["max_rewards"]
    assert overall["n_episodes"] == 2 and len(successes) == len(sums) == len(maxes) == 2  # one per batch row
    assert all(isinstance(s, bool) for s in successes)
    assert overall["pc_success"] == pytest.approx(100 * sum(successes) / 2)
    assert overall["avg_sum_reward"] == pytest.approx(sum(sums) / 2)
    assert overall["avg_max_reward"] == pytest.approx(sum(maxes) / 2)
    # MetaWorld's reward lies in [0, 10] per step; at most 24 steps per episode
    for total, best in zip(sums, maxes, strict=True):
        assert math.isfinite(total) and 0 < best <= 10 and best <= total <= 24 * 10
    assert sums[0] != sums[1]  # seeds 1000 and 1001 place the goal differently: two real episodes
    assert info["per_group"]["reach-v3"]["pc_success"] == overall["pc_success"]
    videos = [Path(v) for v in metrics["video_paths"]]
    assert len(videos) == 2 and all(v.is_file() and v.stat().st_size > 0 for v in videos)


@pytest.mark.slow
def test_pose_diagnostics_run_every_episode_when_episodes_exceed_the_batch(checkpoint, tmp_path):
    """n_episodes > batch_size: every episode is a fresh rollout, not a replay of a frozen state."""
    out = tmp_path / "pose"
    run([str(BIN / "lerobot-ximitator-pose-eval"), f"--policy.path={checkpoint}", "--policy.device=cpu", *ENV_ARGS,
         "--eval.n_episodes=3", "--eval.batch_size=2", "--seed=5", f"--output_dir={out}"])  # fmt: skip
    result = json.loads((out / "pose_errors.json").read_text())
    episodes = result["episodes"]
    assert [ep["seed"] for ep in episodes] == [5, 6, 7]
    assert len({tuple(ep["true"][0][:3]) for ep in episodes}) == 3  # three different initial goal positions
    for ep in episodes:
        assert (
            ep["steps"] == len(ep["trans_cm"]) == len(ep["rot_deg"]) == len(ep["true"]) == len(ep["pred"]) > 1
        )
        assert all(v >= 0 for step in ep["trans_cm"] for v in step)
    assert result["summary"]["n_episodes"] == 3
    assert (out / "pose_errors.png").exists() and (out / "pose_trajectories.png").exists()
    assert (out / "pose_chunks.png").stat().st_size > 0


@pytest.mark.slow
def test_viz_of_a_checkpoint_plots_its_pose_chunks(checkpoint, tmp_path):
    out = tmp_path / "viz"
    proc = run([str(BIN / "lerobot-ximitator-viz"), f"--policy.path={checkpoint}", "--policy.device=cpu", *ENV_ARGS,
                "--eval.n_episodes=1", "--eval.batch_size=1", f"--output_dir={out}"])  # fmt: skip
    assert (out / "pose_chunks.png").stat().st_size > 0 and "pose_chunks.png" in proc.stdout


@pytest.mark.slow
def test_eval_with_mismatched_point_count_is_a_clear_error(checkpoint, tmp_path):
    proc = run(
        [str(BIN / "lerobot-eval"), f"--policy.path={checkpoint}", "--policy.device=cpu", "--env.type=x_metaworld",
         "--env.task=reach-v3", "--env.episode_length=8", "--env.obs.num_points=128", "--eval.n_episodes=1",
         "--eval.batch_size=1", f"--output_dir={tmp_path / 'eval'}"],
        ok=False,
    )  # fmt: skip
    assert proc.returncode != 0
    assert "trained on (64, 3)" in proc.stderr + proc.stdout


@pytest.mark.slow
def test_eval_with_other_observation_settings_is_a_clear_error_unless_overridden(checkpoint, tmp_path):
    """Same shapes, another crop box: only the saved observation settings can tell."""
    args = [str(BIN / "lerobot-eval"), f"--policy.path={checkpoint}", "--policy.device=cpu", *ENV_ARGS,
            "--env.obs.crop_max=[0.55,1.05,0.3]", "--env.episode_length=4", "--eval.n_episodes=1", "--eval.batch_size=1"]  # fmt: skip
    proc = run([*args, f"--output_dir={tmp_path / 'refused'}"], ok=False)
    assert proc.returncode != 0
    assert "crop_max: trained with [0.55, 1.05, 0.6], env has [0.55, 1.05, 0.3]" in proc.stderr + proc.stdout
    run([*args, "--policy.check_observation_settings=false", f"--output_dir={tmp_path / 'knowingly'}"])


@pytest.mark.slow
@pytest.mark.parametrize("oracle", ["gt", "gt_noise"])
def test_pose_diagnostics_with_the_oracle_report_success_next_to_the_pose_errors(
    checkpoint, tmp_path, oracle
):
    out = tmp_path / "oracle"
    run([str(BIN / "lerobot-ximitator-pose-eval"), f"--policy.path={checkpoint}", "--policy.device=cpu", *ENV_ARGS,
         "--eval.n_episodes=2", "--eval.batch_size=2", "--seed=5", f"--oracle={oracle}", f"--output_dir={out}"])  # fmt: skip
    report = json.loads((out / "pose_errors.json").read_text())
    summary, episodes = report["summary"], report["episodes"]
    assert summary["oracle"] == oracle and summary["n_episodes"] == 2
    assert summary["oracle_noise"] == ([0.2, 0.02] if oracle == "gt_noise" else None)
    # the success next to the errors is the episodes' own, and the error is the mean of their means
    assert summary["success_rate"] == sum(e["success"] for e in episodes) / 2
    per_episode = [np.mean(e["trans_cm"]) for e in episodes]
    assert (
        summary["mean_translation_error_cm"] == pytest.approx(np.mean(per_episode), rel=1e-6)
        and per_episode[0] > 0
    )


@pytest.mark.slow
def test_an_unknown_oracle_is_a_clear_error(checkpoint, tmp_path):
    proc = run([str(BIN / "lerobot-ximitator-pose-eval"), f"--policy.path={checkpoint}", "--policy.device=cpu",
                *ENV_ARGS, "--eval.n_episodes=1", "--eval.batch_size=1", "--oracle=truth",
                f"--output_dir={tmp_path}"], ok=False)  # fmt: skip
    assert proc.returncode != 0 and "--oracle must be gt or gt_noise" in proc.stdout + proc.stderr
