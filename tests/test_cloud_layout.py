"""The point cloud is stored flat, (P*C,), and policies still see (P, C); recordings made with the
older (P, C) array column train exactly as the same data stored flat."""

from __future__ import annotations

import lerobot.datasets.factory as lerobot_factory
import numpy as np
import pytest
import torch
from lerobot.configs.default import DatasetConfig
from lerobot.configs.train import TrainPipelineConfig
from lerobot.policies.factory import make_policy, make_pre_post_processors
from tiny_dataset import make_tiny_dataset
from torch.utils.data import default_collate

import lerobot_ximitator  # noqa: F401  (registers the policies)
from lerobot_ximitator.core.interaction import InteractionConfig
from lerobot_ximitator.features import POINT_CLOUD, point_cloud_feature, point_cloud_shape
from lerobot_ximitator.policies.x_dp3.configuration_x_dp3 import XDP3Config
from lerobot_ximitator.processing import adapt_stats, unflatten_point_cloud


def test_the_stored_feature_says_how_to_restore_the_cloud():
    assert point_cloud_feature(512, 3)["shape"] == (1536,)
    assert point_cloud_shape(point_cloud_feature(512, 3)) == (512, 3)
    assert point_cloud_shape(point_cloud_feature(256, 6)) == (256, 6)  # 1536 values again: names decide
    assert point_cloud_shape({"dtype": "float32", "shape": [64, 3], "names": ["points", "xyz"]}) == (64, 3)
    with pytest.raises(ValueError, match="expected a flat"):
        point_cloud_shape({"dtype": "float32", "shape": [192], "names": ["a"] * 192})
    with pytest.raises(ValueError, match="3 .xyz. or 6"):
        point_cloud_feature(64, 4)


def test_unflatten_keeps_point_order_and_leaves_unflattened_clouds_alone():
    cloud = torch.arange(2 * 5 * 4 * 3, dtype=torch.float32).reshape(2, 5, 4, 3)  # (B, T, P, C)
    flat = cloud.reshape(2, 5, 12)
    assert torch.equal(unflatten_point_cloud(flat, (4, 3)), cloud)
    assert unflatten_point_cloud(cloud, (4, 3)) is cloud


@pytest.fixture(scope="module")
def both_layouts(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("layouts")
    return {layout: make_tiny_dataset(tmp / layout, num_episodes=2, episode_length=16, layout=layout)
            for layout in ("flat", "legacy")}  # fmt: skip


def test_flat_stats_pool_to_the_legacy_layouts_stats(both_layouts):
    flat = adapt_stats(both_layouts["flat"].meta.stats, (64, 3))[POINT_CLOUD]
    legacy = adapt_stats(both_layouts["legacy"].meta.stats)[POINT_CLOUD]
    for key in ("min", "max"):
        assert flat[key].shape == (3,) and torch.equal(flat[key], legacy[key]), key
    for key in ("mean", "std"):  # pooled in another order: float rounding only
        assert torch.allclose(flat[key], legacy[key], rtol=1e-5, atol=1e-7), key


def _first_loss(ds) -> tuple[torch.Tensor, tuple[int, ...]]:
    cfg = TrainPipelineConfig(
        dataset=DatasetConfig(repo_id=ds.repo_id, root=str(ds.root)),
        policy=XDP3Config(device="cpu", interaction=InteractionConfig(n_cond_steps=4)),
    )
    cfg.policy.action_head.down_dims = (32, 64)
    dataset = lerobot_factory.make_dataset(cfg)
    torch.manual_seed(0)
    policy = make_policy(cfg.policy, ds_meta=dataset.meta)
    pre, _ = make_pre_post_processors(cfg.policy, dataset_stats=dataset.meta.stats)
    batch = pre(default_collate([dataset[i] for i in (0, 5, 17, 30)]))
    torch.manual_seed(1)
    loss, _ = policy.forward(batch)
    return loss, tuple(batch[POINT_CLOUD].shape)


def test_a_legacy_recording_trains_exactly_like_the_same_data_stored_flat(both_layouts):
    """Same data, same seeds: the same restored batch and the same loss (a transposed reshape, a lost
    stat or a skipped unflatten would each change it)."""
    flat_loss, flat_shape = _first_loss(both_layouts["flat"])
    legacy_loss, legacy_shape = _first_loss(both_layouts["legacy"])
    assert flat_shape == legacy_shape == (4, 2, 64, 3)
    assert torch.isfinite(flat_loss) and flat_loss.item() == legacy_loss.item()


def test_the_dataset_holds_the_cloud_row_major(both_layouts):
    flat = np.asarray(both_layouts["flat"].hf_dataset.with_format("numpy")[:3][POINT_CLOUD])
    legacy = np.stack(both_layouts["legacy"].hf_dataset.with_format("numpy")[:3][POINT_CLOUD])
    assert flat.shape == (3, 192) and np.array_equal(flat.reshape(3, 64, 3), legacy)
