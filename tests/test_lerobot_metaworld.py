"""``lerobot-ximitator-record --env=lerobot_metaworld``: demos in exactly LeRobot's ``--env.type=metaworld``
layout plus ``observation.object_pose``; x_act trained on them runs in stock ``lerobot-eval``.

The recording is PNG (lossless), so frame 0 of each episode can be compared pixel for pixel with what
LeRobot's own env shows after ``reset(seed)`` for that episode's seed.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from commands import BIN, CAPPED_EVAL, LEROBOT_TRAIN, TINY_ACT, run
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.envs.configs import MetaworldEnv as MetaworldEnvConfig
from lerobot.envs.metaworld import MetaworldEnv
from lerobot.envs.utils import env_to_policy_features
from lerobot.utils.feature_utils import dataset_to_policy_features

from lerobot_ximitator.data.recorder import LeRobotMetaWorldRecordConfig, record
from lerobot_ximitator.data.writer import RecordDatasetConfig
from lerobot_ximitator.features import OBJECT_POSE
from lerobot_ximitator.observation.config import ObservationConfig

TASK = "push-v3"
SEED = 4


@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("lerobot_mw") / "push"
    cfg = LeRobotMetaWorldRecordConfig(
        task=TASK, num_episodes=2, seed=SEED, steps_after_success=2, progress=False,
        dataset=RecordDatasetConfig(repo_id="local/lr_push", root=str(root), image_mode="image"),
    )  # fmt: skip
    record(cfg)
    return root


def sidecar(root: Path) -> dict:
    return json.loads((root / "meta" / "ximitator.json").read_text())


@pytest.mark.slow  # records through LeRobot's env (minutes)
def test_the_features_are_lerobots_metaworld_env_plus_the_pose(recording):
    dataset = LeRobotDataset("local/lr_push", root=recording)
    recorded = dataset_to_policy_features(dataset.meta.features)
    assert recorded.pop(OBJECT_POSE).shape == (9,)
    env = env_to_policy_features(MetaworldEnvConfig(task=f"metaworld-{TASK}"))
    assert {k: (f.type, f.shape) for k, f in recorded.items()} == {
        k: (f.type, f.shape) for k, f in env.items()
    }
    assert dataset.meta.fps == MetaworldEnvConfig().fps
    info = sidecar(recording)
    assert info["env_type"] == "metaworld" and info["obs"] is None


@pytest.mark.slow  # records through LeRobot's env (minutes)
def test_each_episode_starts_exactly_where_a_new_lerobot_env_starts_for_its_seed(recording):
    dataset = LeRobotDataset("local/lr_push", root=recording)
    for episode in sidecar(recording)["episodes"]:
        start = int(dataset.meta.episodes[episode["episode_index"]]["dataset_from_index"])
        frame = dataset[start]
        env = MetaworldEnv(task=TASK, obs_type="pixels_agent_pos")  # new, as lerobot-eval's first batch
        try:
            obs, _ = env.reset(seed=episode["seed"])
            raw = env._env._get_obs()
        finally:
            env.close()
        image = (frame["observation.image"].permute(1, 2, 0) * 255).round().to(torch.uint8).numpy()
        assert np.array_equal(image, obs["pixels"]), f"episode {episode['episode_index']}: frame 0 differs"
        assert np.array_equal(frame["observation.state"].numpy(), obs["agent_pos"].astype(np.float32))
        # the pose is the object's: MetaWorld's own observation has its position at entries 4:7
        np.testing.assert_allclose(frame[OBJECT_POSE][:3].numpy(), raw[4:7], atol=1e-6)
    seeds = [e["seed"] for e in sidecar(recording)["episodes"]]
    assert seeds[0] == SEED and len(set(seeds)) == 2


def test_the_stock_layout_takes_no_observation_settings(tmp_path):
    with pytest.raises(ValueError, match="--obs.\\* and --sticker.\\* do not apply"):
        LeRobotMetaWorldRecordConfig(obs=ObservationConfig(num_points=128))
    cfg = LeRobotMetaWorldRecordConfig(
        num_episodes=1, progress=False,
        dataset=RecordDatasetConfig(repo_id="local/none", root=str(tmp_path / "none"), image_mode="none"),
    )  # fmt: skip
    with pytest.raises(ValueError, match="observes through its camera"):
        record(cfg)
    assert not (tmp_path / "none").exists()


@pytest.fixture(scope="module")
def checkpoint(recording, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("lr_train") / "x_act"
    run([str(LEROBOT_TRAIN), "--policy.type=x_act", "--dataset.repo_id=local/lr_push", f"--dataset.root={recording}",
         f"--output_dir={out}", "--steps=2", "--batch_size=2", "--save_freq=2", "--log_freq=1", "--num_workers=0",
         "--policy.device=cpu", "--policy.push_to_hub=false", "--wandb.enable=false", *TINY_ACT,
         "--policy.n_action_steps=16", "--policy.interaction.n_cond_steps=4",
         "--policy.interaction.pose_head.num_inference_steps=2"])  # fmt: skip
    return out / "checkpoints" / "last" / "pretrained_model"


@pytest.mark.slow
def test_x_act_trained_on_it_runs_in_stock_lerobot_eval_metaworld(checkpoint, tmp_path):
    config = json.loads((checkpoint / "config.json").read_text())
    assert config["dataset_env_type"] == "metaworld" and config["observation_settings"] is None
    # one episode, capped at 40 steps (LeRobot's env ends only on success or after its 500 steps, minutes
    # here): tests/capped_eval.py sets the cap and runs lerobot-eval's own main
    proc = run([sys.executable, str(CAPPED_EVAL), "40", f"--policy.path={checkpoint}", "--policy.device=cpu",
                "--env.type=metaworld", f"--env.task=metaworld-{TASK}", "--eval.n_episodes=1", "--eval.batch_size=1",
                "--seed=0", f"--output_dir={tmp_path / 'eval'}"])  # fmt: skip
    assert "Running rollout with at most 40 steps" in proc.stdout + proc.stderr
    info = json.loads((tmp_path / "eval" / "eval_info.json").read_text())
    assert info["overall"]["n_episodes"] == 1


@pytest.mark.slow
def test_the_same_checkpoint_in_our_metaworld_env_is_refused_before_any_step(checkpoint, tmp_path):
    proc = run([str(BIN / "lerobot-eval"), f"--policy.path={checkpoint}", "--policy.device=cpu",
                "--env.type=x_metaworld", f"--env.task={TASK}", "--eval.n_episodes=1", "--eval.batch_size=1",
                f"--output_dir={tmp_path / 'eval'}"], ok=False)  # fmt: skip
    out = proc.stdout + proc.stderr
    assert proc.returncode != 0
    assert "x_act checkpoint does not fit --env.type=x_metaworld" in out
    assert "observation.state: trained on (4,), the env gives (9,)" in out
    assert "Evaluate it in --env.type=metaworld" in out
    assert "Running rollout" not in out  # refused before the first step


@pytest.mark.slow  # records through LeRobot's env (minutes)
def test_the_cards_evaluate_in_lerobots_own_env_without_our_options(recording):
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata
    from lerobot.policies.factory import make_policy_config

    from lerobot_ximitator.cards import build_model_card, dataset_card_kwargs

    meta = LeRobotDatasetMetadata("local/lr_push", root=recording)
    feats = dataset_to_policy_features(meta.features)
    config = make_policy_config("x_act", input_features=feats, device="cpu", pretrained_backbone_weights=None)
    card = str(build_model_card(config, dataset_repo_id="local/lr_push", dataset_meta=meta))
    assert f"--env.type=metaworld --env.task={TASK}" in card
    assert "--env.obs" not in card  # LeRobot's metaworld env has no such options
    assert "lerobot-ximitator-pose-eval" not in card  # it needs the true poses our env types report
    description = dataset_card_kwargs(recording, "local/lr_push")["dataset_description"]
    assert "exactly the features of LeRobot's `--env.type=metaworld`" in description
    assert "--policy.type=x_act" in description and "--env.obs" not in description
