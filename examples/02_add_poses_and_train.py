"""Add ``observation.object_pose`` to an existing dataset, then train x_dp3 on it.

X- policies need the target objects' poses in the training data only. For a dataset of your own they
come from an offline pose estimator (the paper uses FoundationPose) as positions and quaternions; this
example stands in for that with a recording whose pose feature we drop first, and the "estimator
output" read back from it as (position, wxyz quaternion) per frame.

    python examples/02_add_poses_and_train.py --out=outputs/example_02
    python examples/02_add_poses_and_train.py --out=/tmp/ex02 --tiny
"""

import argparse
from pathlib import Path

import numpy as np
import torch
from lerobot.configs.default import DatasetConfig
from lerobot.configs.train import TrainPipelineConfig
from lerobot.datasets.dataset_tools import remove_feature
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.scripts.lerobot_train import train

from lerobot_ximitator.data.object_pose import add_object_pose
from lerobot_ximitator.data.recorder import RecordConfig, RecordDatasetConfig, record
from lerobot_ximitator.features import OBJECT_POSE
from lerobot_ximitator.observation.config import ObservationConfig
from lerobot_ximitator.policies.x_dp3.configuration_x_dp3 import XDP3Config
from lerobot_ximitator.pose import pose9d_from_pos_quat, pose9d_to_pos_quat


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("outputs/example_02"))
    ap.add_argument("--tiny", action="store_true", help="2 demos, 64 points, 2 training steps")
    args = ap.parse_args()
    episodes, points, steps = (2, 64, 2) if args.tiny else (10, 512, 2000)

    # A dataset "of your own": a recording without its pose feature.
    record(
        RecordConfig(
            task="door-open-v3",
            num_episodes=episodes,
            obs=ObservationConfig(num_points=points),
            overwrite=True,
            progress=False,
            dataset=RecordDatasetConfig(
                repo_id="local/mine_full", root=str(args.out / "full"), image_mode="none"
            ),
        )
    )
    full = LeRobotDataset("local/mine_full", root=args.out / "full")
    estimated = torch.as_tensor(
        np.stack(full.hf_dataset[OBJECT_POSE])
    )  # (frames, 9): stands in for an estimator
    mine = remove_feature(full, OBJECT_POSE, output_dir=args.out / "mine", repo_id="local/mine")

    # Your estimator's output: per frame and object a position (metres) and a quaternion, in the
    # frame of the point clouds and actions. Convert to the 9-d layout; the quaternion order is explicit.
    pos, quat_wxyz = pose9d_to_pos_quat(estimated, order="wxyz")  # (frames, 1, 3), (frames, 1, 4)
    poses = pose9d_from_pos_quat(pos, quat_wxyz, order="wxyz").numpy()  # (frames, 9 * n_objects)

    # A new dataset with the feature added (LeRobot's dataset tools; the source is left unchanged).
    # add_object_pose refuses a wrong frame count, a length that is not 9n, NaN/inf, non-orthonormal rotations.
    add_object_pose(mine, poses, output_dir=args.out / "mine_pose", repo_id="local/mine_pose")

    policy = XDP3Config(device="cpu", push_to_hub=False, scheduler_warmup_steps=min(200, steps))
    if args.tiny:
        policy.action_head.down_dims = (32, 64)
    cfg = TrainPipelineConfig(
        dataset=DatasetConfig(repo_id="local/mine_pose", root=str(args.out / "mine_pose")),
        policy=policy,
        output_dir=args.out / "train",
        steps=steps,
        batch_size=4 if args.tiny else 32,
        save_freq=steps,
        num_workers=0,
    )
    cfg.wandb.enable = False
    train(cfg)
    print(f"checkpoint: {args.out / 'train' / 'checkpoints' / 'last' / 'pretrained_model'}")


if __name__ == "__main__":
    main()
