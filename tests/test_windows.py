"""The per-feature data windows: LeRobot 0.6.1 internals this package adapts. If a LeRobot upgrade
breaks the adapter, these tests fail loudly rather than letting X- policies train on wrong windows."""

import lerobot.datasets.factory as lerobot_factory
import pytest
import torch
from tiny_dataset import make_tiny_dataset

import lerobot_ximitator  # noqa: F401  (installs the adapter)
from lerobot_ximitator.data import windows
from lerobot_ximitator.policies.dp3.configuration_dp3 import DP3Config
from lerobot_ximitator.policies.x_dp3.configuration_x_dp3 import XDP3Config


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    return make_tiny_dataset(tmp_path_factory.mktemp("windows") / "ds", num_episodes=2, episode_length=20)


def test_adapter_is_installed_and_lerobot_is_compatible():
    assert windows.is_installed()
    windows.check_lerobot_compatibility()


def test_x_dp3_gets_a_pose_window_and_short_observation_windows(tiny):
    cfg = XDP3Config()
    dt = lerobot_factory.resolve_delta_timestamps(cfg, tiny.meta)
    fps = tiny.meta.fps
    assert dt["observation.object_pose"] == [i / fps for i in range(-8, 15)]
    assert dt["action"] == [i / fps for i in range(-8, 15)]
    assert dt["observation.point_cloud"] == [-1 / fps, 0.0]
    assert dt["observation.state"] == [-1 / fps, 0.0]


def test_dp3_is_untouched(tiny):
    dt = lerobot_factory.resolve_delta_timestamps(DP3Config(), tiny.meta)
    assert dt["observation.object_pose"] == dt["observation.point_cloud"] == [-1 / tiny.meta.fps, 0.0]
    assert len(dt["action"]) == 16


def test_make_dataset_loads_the_windows_through_lerobot(tiny):
    """The real lerobot-train code path: make_dataset(TrainPipelineConfig)."""
    from lerobot.configs.default import DatasetConfig
    from lerobot.configs.train import TrainPipelineConfig

    cfg = TrainPipelineConfig(
        dataset=DatasetConfig(repo_id="local/tiny", root=str(tiny.root)), policy=XDP3Config(device="cpu")
    )
    ds = lerobot_factory.make_dataset(cfg)
    item = ds[0]  # first frame of an episode: the whole conditional window is padding
    assert item["observation.point_cloud"].shape == (2, 64, 3)
    assert item["observation.object_pose"].shape == (23, 9)
    assert item["action"].shape == (23, 4)
    assert item["observation.object_pose_is_pad"][:8].all() and not item["observation.object_pose_is_pad"][8:].any()
    later = ds[12]  # frame 12 of episode 0: conditions t-8..t-1 are real frames
    assert not later["observation.object_pose_is_pad"][:8].any()
    # the pose window really holds frames t-8 .. t+14 of the episode (clamped at the episode end)
    raw = tiny.hf_dataset.with_format("torch")["observation.object_pose"]
    expected = torch.stack([raw[min(max(12 + k, 0), 19)] for k in range(-8, 15)])
    assert torch.allclose(later["observation.object_pose"], expected)


def test_fast_column_reads_return_exactly_what_lerobot_returns(tiny):
    from lerobot.datasets.dataset_reader import DatasetReader
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    dt = lerobot_factory.resolve_delta_timestamps(XDP3Config(), tiny.meta)
    fast = LeRobotDataset("local/tiny", root=tiny.root, delta_timestamps=dt)
    assert isinstance(fast.reader, windows.ColumnCachedDatasetReader)
    slow = LeRobotDataset("local/tiny", root=tiny.root, delta_timestamps=dt)
    slow.reader.__class__ = DatasetReader  # LeRobot's own read path
    for i in range(len(fast)):
        a, b = fast[i], slow[i]
        assert a.keys() == b.keys()
        for key, value in b.items():
            if isinstance(value, torch.Tensor):
                assert value.dtype == a[key].dtype and torch.equal(value, a[key]), (i, key)
    assert set(fast.reader._column_cache) >= {"observation.point_cloud", "observation.object_pose", "action"}
