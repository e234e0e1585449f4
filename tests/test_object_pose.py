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

    from common import small_head
    from lerobot.utils.feature_utils import dataset_to_policy_features

    from lerobot_ximitator.policies.x_dp3.configuration_x_dp3 import XDP3Config
    from lerobot_ximitator.policies.x_dp3.modeling_x_dp3 import XDP3Policy

    feats = dataset_to_policy_features(new.meta.features)
    out = {"action": feats.pop("action")}
    config = XDP3Config(input_features=feats, output_features=out, action_head=small_head(), device="cpu")
    XDP3Policy(config, dataset_meta=new.meta)  # as lerobot-train builds it: the cloud's (P, C) from the metadata
    assert config.input_features["observation.point_cloud"].shape == (64, 3)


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
