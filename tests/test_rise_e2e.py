"""rise and x_rise end to end through the stock command lines: record -> lerobot-train --policy.type=rise
(xyz + rgb clouds, as RISE) / x_rise (xyz, as X-RISE) -> lerobot-eval --env.type=x_metaworld at batch 2
-> lerobot-ximitator-pose-eval for x_rise, plus the clear error for an env without the cloud's colours."""

import json
from pathlib import Path

import pytest
from commands import BIN, LEROBOT_TRAIN, REACH_POINTS_OBS, TINY_RISE, run

OBS = {"xyz": REACH_POINTS_OBS, "rgb": ["--obs.num_points=64", "--obs.use_rgb=true"]}
POLICIES = {
    "rise": ("rgb", ["--policy.use_point_color=true"]),
    "x_rise": ("xyz", ["--policy.interaction.n_cond_steps=4"]),
}


def env_args(colour: str) -> list[str]:
    return ["--env.type=x_metaworld", "--env.task=reach-v3", "--env.episode_length=20"] + [
        a.replace("--obs.", "--env.obs.") for a in OBS[colour]
    ]


@pytest.fixture(scope="module")
def checkpoints(reach_points, tmp_path_factory) -> dict[str, Path]:
    tmp = tmp_path_factory.mktemp("rise")
    out = {}
    for policy_type, (colour, extra) in POLICIES.items():
        data = reach_points if colour == "xyz" else tmp / f"reach_{colour}"  # conftest's, recorded once
        if colour == "rgb":
            run([str(BIN / "lerobot-ximitator-record"), "--task=reach-v3", "--num_episodes=2", "--seed=0",
                 f"--dataset.repo_id=local/reach_{colour}", f"--dataset.root={data}", "--dataset.image_mode=none",
                 "--progress=false", *OBS[colour]])  # fmt: skip
        train = tmp / f"train_{policy_type}"
        proc = run([str(LEROBOT_TRAIN), f"--policy.type={policy_type}", f"--dataset.repo_id=local/reach_{colour}",
                    f"--dataset.root={data}", f"--output_dir={train}", "--steps=2", "--batch_size=2", "--save_freq=2",
                    "--log_freq=1", "--num_workers=0", "--policy.device=cpu", "--policy.push_to_hub=false",
                    "--wandb.enable=false", *TINY_RISE, *extra])  # fmt: skip
        logs = proc.stdout + proc.stderr
        assert "loss_action" in logs and (("loss_pose" in logs) == (policy_type == "x_rise"))
        ckpt = train / "checkpoints" / "last" / "pretrained_model"
        config = json.loads((ckpt / "config.json").read_text())
        assert config["type"] == policy_type and config["dim_model"] == 32
        assert config["input_features"]["observation.point_cloud"]["shape"] == [
            64,
            6 if colour == "rgb" else 3,
        ]
        out[policy_type] = ckpt
    return out


@pytest.mark.slow
@pytest.mark.parametrize("policy_type", sorted(POLICIES))
def test_lerobot_eval_x_metaworld(checkpoints, policy_type, tmp_path):
    out = tmp_path / "eval"
    colour = POLICIES[policy_type][0]
    run([str(BIN / "lerobot-eval"), f"--policy.path={checkpoints[policy_type]}", "--policy.device=cpu",
         *env_args(colour), "--eval.n_episodes=2", "--eval.batch_size=2", "--seed=1000", f"--output_dir={out}"])  # fmt: skip
    info = json.loads((out / "eval_info.json").read_text())
    metrics = info["per_task"][0]["metrics"]
    assert info["overall"]["n_episodes"] == 2 and len(metrics["successes"]) == 2
    assert metrics["sum_rewards"][0] != metrics["sum_rewards"][1]  # two real episodes


@pytest.mark.slow
def test_pose_eval_x_rise(checkpoints, tmp_path):
    pose = tmp_path / "pose"
    run([str(BIN / "lerobot-ximitator-pose-eval"), f"--policy.path={checkpoints['x_rise']}", "--policy.device=cpu",
         *env_args("xyz"), "--eval.n_episodes=2", "--eval.batch_size=2", "--seed=5", f"--output_dir={pose}"])  # fmt: skip
    result = json.loads((pose / "pose_errors.json").read_text())
    assert [ep["seed"] for ep in result["episodes"]] == [5, 6]
    assert all(ep["steps"] == len(ep["trans_cm"]) > 1 for ep in result["episodes"])
    # --seed seeds the policy's sampling as lerobot-eval's does: a process that drew random numbers first
    # gives the same episodes
    again = tmp_path / "again"
    args = [f"--policy.path={checkpoints['x_rise']}", "--policy.device=cpu", *env_args("xyz"), "--eval.n_episodes=2",
            "--eval.batch_size=2", "--seed=5", f"--output_dir={again}"]  # fmt: skip
    code = ("import sys, torch; torch.randn(100); sys.argv = ['pose-eval', *sys.argv[1:]]; "
            "from lerobot_ximitator.cli.pose_eval import main; main()")  # fmt: skip
    run([str(BIN / "python"), "-c", code, *args])
    second = json.loads((again / "pose_errors.json").read_text())
    assert [ep["pred"] for ep in second["episodes"]] == [ep["pred"] for ep in result["episodes"]]


@pytest.mark.slow
def test_eval_of_a_colour_checkpoint_without_colours_is_a_clear_error(checkpoints, tmp_path):
    proc = run(
        [str(BIN / "lerobot-eval"), f"--policy.path={checkpoints['rise']}", "--policy.device=cpu", *env_args("xyz"),
         "--env.episode_length=4", "--eval.n_episodes=1", "--eval.batch_size=1",
         "--policy.check_observation_settings=false", f"--output_dir={tmp_path / 'eval'}"],
        ok=False,
    )  # fmt: skip
    assert proc.returncode != 0
    assert "trained on (64, 6)" in proc.stderr + proc.stdout
