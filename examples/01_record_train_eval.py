"""Record MetaWorld demos, train x_dp3 and evaluate it, all from Python.

The same three steps as ``scripts/main_job.sh``, through the functions behind the command lines:
our recorder, LeRobot's ``train`` (what ``lerobot-train`` runs) and LeRobot's ``eval_main`` (what
``lerobot-eval`` runs). Defaults are the demo run's (``scripts/main_job.sh``); ``--tiny`` makes it a seconds-long smoke run.

    python examples/01_record_train_eval.py --out=outputs/example_01
    python examples/01_record_train_eval.py --out=/tmp/ex01 --tiny
"""

import argparse
import json
from pathlib import Path

from lerobot.configs.default import DatasetConfig, EvalConfig
from lerobot.configs.eval import EvalPipelineConfig
from lerobot.configs.policies import PreTrainedConfig
from lerobot.configs.train import TrainPipelineConfig
from lerobot.scripts.lerobot_eval import eval_main
from lerobot.scripts.lerobot_train import train

from lerobot_ximitator.data.recorder import RecordConfig, RecordDatasetConfig, record
from lerobot_ximitator.envs.x_metaworld_config import XMetaWorldEnvConfig
from lerobot_ximitator.observation.config import ObservationConfig
from lerobot_ximitator.policies.x_dp3.configuration_x_dp3 import XDP3Config


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("outputs/example_01"))
    ap.add_argument("--task", default="door-open-v3")
    ap.add_argument("--tiny", action="store_true", help="2 demos, 64 points, 2 steps, 1 short episode")
    args = ap.parse_args()
    episodes, points, steps, eval_episodes, episode_length = (
        (2, 64, 2, 1, 16) if args.tiny else (10, 512, 2000, 10, None)
    )
    obs = ObservationConfig(num_points=points)  # the same observation settings for recording and evaluation

    # 1. Record expert demos: point clouds, state, actions and the object poses (observation.object_pose).
    repo_id, root = f"local/{args.task}", args.out / "dataset"
    record(
        RecordConfig(
            task=args.task,
            num_episodes=episodes,
            obs=obs,
            overwrite=True,
            progress=False,
            dataset=RecordDatasetConfig(repo_id=repo_id, root=str(root), image_mode="none"),
        )
    )

    # 2. Train x_dp3: the config a `lerobot-train --policy.type=x_dp3 ...` command line would build.
    policy = XDP3Config(device="cpu", push_to_hub=False, scheduler_warmup_steps=min(200, steps))
    if args.tiny:
        policy.action_head.down_dims = (32, 64)
    train_cfg = TrainPipelineConfig(
        dataset=DatasetConfig(repo_id=repo_id, root=str(root)),
        policy=policy,
        output_dir=args.out / "train",
        steps=steps,
        batch_size=32 if not args.tiny else 4,
        save_freq=steps,
        log_freq=100,
        num_workers=0,
    )
    train_cfg.wandb.enable = False
    train(train_cfg)
    checkpoint = args.out / "train" / "checkpoints" / "last" / "pretrained_model"

    # 3. Evaluate in the x_metaworld env, as `lerobot-eval --policy.path=<checkpoint> --env.type=x_metaworld`.
    #    (EvalPipelineConfig warns "No pretrained path was provided": it looks for --policy.path on the
    #    command line; the weights come from `pretrained_path` below.)
    policy_cfg = PreTrainedConfig.from_pretrained(checkpoint)
    policy_cfg.pretrained_path = checkpoint
    eval_cfg = EvalPipelineConfig(
        env=XMetaWorldEnvConfig(task=args.task, obs=obs, episode_length=episode_length),
        eval=EvalConfig(n_episodes=eval_episodes, batch_size=min(5, eval_episodes)),
        policy=policy_cfg,
        output_dir=args.out / "eval",
    )
    eval_main(eval_cfg)
    overall = json.loads((args.out / "eval" / "eval_info.json").read_text())["overall"]
    print(
        f"success rate: {overall['pc_success']:.1f}% over {overall['n_episodes']} episodes; checkpoint: {checkpoint}"
    )


if __name__ == "__main__":
    main()
