"""The ready config files of configs/: each parses through LeRobot's own parser (with command-line
overrides winning), and each starts the real lerobot-train / lerobot-eval with ``--config_path``."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest
from commands import BIN, LEROBOT_TRAIN, run
from conftest import REACH_CAMERA_OBS

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
TRAIN = sorted((CONFIGS / "train").glob("*.json"))
EVAL = sorted((CONFIGS / "eval").glob("*.json"))


def parse(config_class, argv: list[str]):
    """What lerobot-train / lerobot-eval's ``@parser.wrap()`` makes of ``argv``."""
    from lerobot.configs import parser
    from lerobot.utils.import_utils import register_third_party_plugins

    register_third_party_plugins()  # as lerobot-train's main does first: our policy types join the parser

    def entry(cfg):
        return cfg

    entry.__annotations__ = {"cfg": config_class}  # the parser reads the config class from here
    entry = parser.wrap()(entry)
    old = sys.argv
    sys.argv = ["lerobot", *argv]
    try:
        return entry()
    finally:
        sys.argv = old


def test_the_shipped_configs_are_the_ones_the_docs_list():
    assert [p.name for p in TRAIN] == ["act_aloha_transfer_cube.json", "dp3_metaworld.json", "rise_metaworld_cpu.json",
                                       "x_act_aloha_transfer_cube.json", "x_act_metaworld_cpu.json",
                                       "x_dp3_metaworld.json", "x_rise_metaworld.json", "x_rise_metaworld_cpu.json"]  # fmt: skip
    assert [p.name for p in EVAL] == ["aloha_transfer_cube.json", "x_adroit_door.json", "x_fetch_push.json",
                                      "x_metaworld_door_open.json", "x_metaworld_reach.json"]  # fmt: skip
    readme = (CONFIGS / "README.md").read_text()
    for path in TRAIN + EVAL:
        assert f"{path.parent.name}/{path.name}" in readme, path.name


@pytest.mark.parametrize("path", TRAIN, ids=lambda p: p.stem)
def test_each_train_config_parses_with_lerobot_and_takes_overrides(path):
    from lerobot.configs.train import TrainPipelineConfig

    written = json.loads(path.read_text())
    cfg = parse(TrainPipelineConfig, [f"--config_path={path}", "--steps=7", "--policy.device=cpu"])
    assert cfg.policy.type == written["policy"]["type"] and cfg.steps == 7  # the command line wins
    assert cfg.batch_size == written["batch_size"] and cfg.dataset.repo_id == written["dataset"]["repo_id"]
    for key, value in written["policy"].items():
        if key in ("type", "device"):
            continue
        got = getattr(cfg.policy, key)
        if isinstance(value, dict):
            for sub, sub_value in value.items():
                assert getattr(got, sub) == sub_value, f"policy.{key}.{sub}"
        else:
            assert got == value, f"policy.{key}"
    if cfg.policy.type.startswith("x_"):
        cfg = parse(TrainPipelineConfig, [f"--config_path={path}", "--policy.interaction.n_cond_steps=4"])
        assert cfg.policy.interaction.n_cond_steps == 4


@pytest.mark.parametrize("path", EVAL, ids=lambda p: p.stem)
def test_each_eval_config_parses_with_lerobot(path):
    from lerobot.configs.eval import EvalPipelineConfig

    written = json.loads(path.read_text())
    cfg = parse(EvalPipelineConfig, [f"--config_path={path}", "--eval.n_episodes=3"])
    assert cfg.env.type == written["env"]["type"] and cfg.env.task == written["env"]["task"]
    assert cfg.eval.n_episodes == 3
    if "obs" in written["env"]:  # this package's env types; LeRobot's own (aloha) have fixed features
        assert cfg.env.obs.preset == written["env"]["obs"]["preset"]


@pytest.mark.slow
@pytest.mark.parametrize("path", TRAIN, ids=lambda p: p.stem)
def test_each_train_config_starts_lerobot_train(path, reach_cameras, tmp_path):
    out = tmp_path / "train"
    # the GPU-sized ACT configs start from ImageNet weights, which cannot be downloaded here
    offline = ["--policy.pretrained_backbone_weights=null"] if "aloha" in path.name else []
    run([str(LEROBOT_TRAIN), f"--config_path={path}", "--dataset.repo_id=local/reach", f"--dataset.root={reach_cameras}",
         f"--output_dir={out}", "--steps=1", "--batch_size=2", "--save_freq=1", "--policy.device=cpu",
         "--num_workers=0", *offline])  # fmt: skip
    config = json.loads((out / "checkpoints" / "last" / "pretrained_model" / "config.json").read_text())
    assert config["type"] == json.loads(path.read_text())["policy"]["type"]


@pytest.mark.slow
def test_the_eval_config_starts_lerobot_eval(reach_cameras, tmp_path):
    out = tmp_path / "train"
    run([str(LEROBOT_TRAIN), f"--config_path={CONFIGS / 'train' / 'x_dp3_metaworld.json'}", "--dataset.repo_id=local/reach",
         f"--dataset.root={reach_cameras}", f"--output_dir={out}", "--steps=1", "--batch_size=2", "--save_freq=1",
         "--num_workers=0"])  # fmt: skip
    ckpt = out / "checkpoints" / "last" / "pretrained_model"
    run([str(BIN / "lerobot-eval"), f"--config_path={CONFIGS / 'eval' / 'x_metaworld_reach.json'}",
         f"--policy.path={ckpt}", "--policy.device=cpu", "--eval.n_episodes=1", "--eval.batch_size=1",
         "--env.episode_length=8", *[a.replace("--obs.", "--env.obs.") for a in REACH_CAMERA_OBS],
         f"--output_dir={tmp_path / 'eval'}"])  # fmt: skip
    assert json.loads((tmp_path / "eval" / "eval_info.json").read_text())["overall"]["n_episodes"] == 1


def test_an_inference_option_overrides_a_saved_checkpoint_written_before_it_existed(tmp_path):
    """``lerobot-eval --policy.path=<ckpt> --policy.interaction.action_past_from_step=16`` (an inference
    option, docs/policies.md) on a checkpoint whose config.json predates the field."""
    from common import make_rise
    from lerobot.configs.eval import EvalPipelineConfig

    make_rise("x_rise").config.save_pretrained(tmp_path)
    saved = json.loads((tmp_path / "config.json").read_text())
    assert saved["interaction"].pop("action_past_from_step") is None
    (tmp_path / "config.json").write_text(json.dumps(saved))
    env = ["--env.type=x_metaworld", "--env.task=door-open-v3"]
    cfg = parse(EvalPipelineConfig, [f"--policy.path={tmp_path}", *env])
    assert cfg.policy.interaction.action_past_from_step is None  # the paper's rule
    cfg = parse(
        EvalPipelineConfig,
        [f"--policy.path={tmp_path}", "--policy.interaction.action_past_from_step=16", *env],
    )
    assert cfg.policy.interaction.action_past_from_step == 16
