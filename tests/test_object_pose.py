import numpy as np
import pytest
import torch
from tiny_dataset import make_tiny_dataset

from lerobot_ximitator.data.object_pose import add_object_pose
from lerobot_ximitator.pose import pose9d_from_pos_quat


def test_add_object_pose_to_an_existing_dataset_then_x_dp3_can_train_on_it(tmp_path):
    ds = make_tiny_dataset(tmp_path / "src", num_episodes=2, episode_length=10, with_pose=False)
    n = ds.meta.total_frames
    quat = torch.nn.functional.normalize(
        torch.randn(n, 1, 4, generator=torch.Generator().manual_seed(0)), dim=-1
    )
    poses = pose9d_from_pos_quat(torch.rand(n, 1, 3), quat, order="wxyz").numpy()
    new = add_object_pose(ds, poses, output_dir=tmp_path / "with_pose", repo_id="local/with_pose")
    assert new.meta.features["observation.object_pose"]["names"][0] == "obj0.tx@world"
    assert np.allclose(new.hf_dataset.with_format("numpy")[:]["observation.object_pose"], poses)

    # x_dp3 trains on it: one optimiser step through lerobot-train's dataset, policy and processors
    import lerobot.datasets.factory as lerobot_factory
    from lerobot.configs.default import DatasetConfig
    from lerobot.configs.train import TrainPipelineConfig
    from lerobot.policies.factory import make_policy, make_pre_post_processors
    from torch.utils.data import default_collate

    from lerobot_ximitator.core.interaction import InteractionConfig
    from lerobot_ximitator.policies.x_dp3.configuration_x_dp3 import XDP3Config

    cfg = TrainPipelineConfig(dataset=DatasetConfig(repo_id="local/with_pose", root=str(tmp_path / "with_pose")),
                              policy=XDP3Config(device="cpu", interaction=InteractionConfig(n_cond_steps=4)))  # fmt: skip
    cfg.policy.action_head.down_dims = (32, 64)
    dataset = lerobot_factory.make_dataset(cfg)
    policy = make_policy(cfg.policy, ds_meta=dataset.meta)
    assert cfg.policy.input_features["observation.point_cloud"].shape == (
        64,
        3,
    )  # restored from the flat column
    pre, _ = make_pre_post_processors(cfg.policy, dataset_stats=dataset.meta.stats)
    batch = pre(default_collate([dataset[i] for i in range(0, 20, 3)]))
    before = policy.interaction.pose_head.state_dict()
    before = {k: v.clone() for k, v in before.items()}
    loss, info = policy.forward(batch)
    assert torch.isfinite(loss) and info["loss_pose"] > 0  # the added poses are a training target
    loss.backward()
    torch.optim.SGD(policy.parameters(), lr=0.1).step()
    after = policy.interaction.pose_head.state_dict()
    assert any(not torch.equal(before[k], after[k]) for k in before)  # and the pose head learns from them


@pytest.mark.parametrize(
    ("bad", "match"),
    [
        (np.zeros((20, 10)), r"9\*n"),
        (np.full((20, 9), np.nan), "NaN"),
        (np.ones((20, 9)), "orthonormal"),
        (np.zeros((3, 9)), "num_frames"),
    ],
)
def test_bad_pose_arrays_are_refused(tmp_path, bad, match):
    ds = make_tiny_dataset(tmp_path / "src", num_episodes=2, episode_length=10, with_pose=False)
    with pytest.raises(ValueError, match=match):
        add_object_pose(ds, bad, output_dir=tmp_path / "out", repo_id="local/out")
