"""``lerobot-ximitator-push``: push a finished local checkpoint to the Hub, with its lerobot-eval results.

lerobot-train pushes (``--policy.push_to_hub=true``) before anyone has evaluated the checkpoint. This
pushes a local checkpoint afterwards, through the same ``push_model_to_hub``, with an
``eval_info.json`` of lerobot-eval attached to the card (:mod:`lerobot_ximitator.cards`)::

    lerobot-ximitator-push --checkpoint=outputs/train/checkpoints/last/pretrained_model \\
        --repo_id=<user>/<name> --eval_info=outputs/eval/eval_info.json
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path


@dataclass
class PushConfig:
    """Push a local checkpoint to the Hub with its model card.

    Args:
        checkpoint: a ``pretrained_model`` folder written by lerobot-train (config, weights, both
            processors and ``train_config.json``).
        repo_id: the Hub model repo, ``<user>/<name>``.
        eval_info: a lerobot-eval ``eval_info.json`` of this checkpoint; its success rate goes on the card.
        private: create the repo private.
    """

    checkpoint: str = ""
    repo_id: str = ""
    eval_info: str | None = None
    private: bool | None = None


def push_checkpoint(cfg: PushConfig) -> None:
    """Upload ``cfg.checkpoint`` (weights, config, card, train config, processors) to ``cfg.repo_id``."""
    from lerobot.configs.train import TrainPipelineConfig
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata
    from lerobot.policies.factory import get_policy_class
    from lerobot.processor import PolicyProcessorPipeline
    from lerobot.utils.constants import POLICY_POSTPROCESSOR_DEFAULT_NAME, POLICY_PREPROCESSOR_DEFAULT_NAME

    ckpt = Path(cfg.checkpoint)
    if not cfg.checkpoint or not (ckpt / "config.json").is_file():
        raise ValueError(f"--checkpoint={cfg.checkpoint!r} is not a checkpoint folder (no config.json); pass "
                         "<output_dir>/checkpoints/last/pretrained_model of a lerobot-train run")  # fmt: skip
    if cfg.repo_id.count("/") != 1:
        raise ValueError(f"--repo_id must be <user>/<name>, got {cfg.repo_id!r}")
    eval_info = None
    if cfg.eval_info is not None:
        path = Path(cfg.eval_info)
        if not path.is_file():
            raise FileNotFoundError(
                f"--eval_info={path} does not exist (lerobot-eval writes <output_dir>/eval_info.json)"
            )
        eval_info = json.loads(path.read_text())
    if not (ckpt / "train_config.json").is_file():
        raise ValueError(f"{ckpt} has no train_config.json: push a checkpoint written by lerobot-train")
    train_cfg = TrainPipelineConfig.from_pretrained(ckpt)
    policy_type = json.loads((ckpt / "config.json").read_text())["type"]
    policy = get_policy_class(policy_type).from_pretrained(ckpt)
    policy.config.repo_id = train_cfg.policy.repo_id = cfg.repo_id
    if cfg.private is not None:
        policy.config.private = cfg.private
    policy.card_eval_info = eval_info
    dataset_meta = None
    root = train_cfg.dataset.root
    if root is not None and (Path(root) / "meta" / "info.json").is_file():
        dataset_meta = LeRobotDatasetMetadata(train_cfg.dataset.repo_id, root=root)
    else:
        logging.warning("training dataset not found locally (%s): the card leaves out its section", root)
    policy.push_model_to_hub(train_cfg, dataset_meta=dataset_meta)
    for name in (POLICY_PREPROCESSOR_DEFAULT_NAME, POLICY_POSTPROCESSOR_DEFAULT_NAME):
        PolicyProcessorPipeline.from_pretrained(ckpt, config_filename=f"{name}.json").push_to_hub(cfg.repo_id)


def main() -> None:
    import draccus

    logging.basicConfig(level=logging.INFO)
    push_checkpoint(draccus.parse(PushConfig))


if __name__ == "__main__":
    main()
