"""Minimal reproductions of faults in the libraries under LeRobot that this package meets (written up
for their maintainers in docs/upstream.md). Each test asserts that the fault is still there: when one
starts failing, the library was fixed, and the workaround or the docs that mention it can go."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest


def _array2d_frame(tmp_path):
    """A parquet file with one Hugging Face ``Array2D`` column, as LeRobot writes a (P, 3) feature, read
    back with pandas after ``datasets`` has registered its arrow extension types (LeRobot imports it)."""
    import datasets

    features = datasets.Features(
        {"cloud": datasets.Array2D(shape=(4, 3), dtype="float32"), "ep": datasets.Value("int64")}
    )
    ds = datasets.Dataset.from_dict(
        {"cloud": [np.zeros((4, 3), np.float32)] * 3, "ep": [0, 0, 1]}, features=features
    )
    ds.to_parquet(tmp_path / "f.parquet")
    return pd.read_parquet(tmp_path / "f.parquet")


def test_datasets_pandas_array_dtype_compares_by_the_letters_of_its_metadata(tmp_path):
    """datasets' PandasArrayExtensionDtype sets ``_metadata = "value_type"`` (a string, not a tuple), so
    pandas' ``ExtensionDtype.__eq__`` looks up the attributes 'v', 'a', ...: every frame operation that
    compares dtypes (a row filter, a take) raises. This is the 'PandasArrayExtensionDtype' object has no
    attribute 'v' of lerobot-edit-dataset delete_episodes / split / recompute_stats on a (P, 3) column."""
    df = _array2d_frame(tmp_path)
    assert str(df["cloud"].dtype) == "array[float32]"
    with pytest.raises(AttributeError, match="has no attribute 'v'"):
        df[df["ep"] == 0]


def test_pyarrow_cannot_convert_that_column_back(tmp_path):
    """``pa.Table.from_pandas`` on the same column fails (what lerobot-edit-dataset merge hits when it
    writes the merged data file)."""
    import pyarrow as pa

    df = _array2d_frame(tmp_path)
    with pytest.raises(pa.ArrowTypeError, match="Did not pass numpy.dtype object"):
        pa.Table.from_pandas(df, preserve_index=False)


def test_a_torch_dataloader_draws_from_the_global_rng_when_it_starts():
    """Why LeRobot 0.6.1's --resume is not bit-identical: it restores the torch RNG, then starts its
    DataLoader, whose iterator draws a base seed from that RNG (docs/policies.md, resume)."""
    import torch
    from torch.utils.data import DataLoader, SequentialSampler

    torch.manual_seed(0)
    before = torch.get_rng_state()
    iter(DataLoader(list(range(8)), sampler=SequentialSampler(range(8)), num_workers=0))
    assert not torch.equal(before, torch.get_rng_state())


def test_lerobot_convert_image_to_video_drops_the_cameras_stats_that_train_then_reads(tmp_path):
    """LeRobot: ``convert_image_to_video`` writes the new dataset's stats without the converted cameras,
    and ``make_dataset`` (lerobot-train), with its default ``use_imagenet_stats=True``, indexes them."""
    import lerobot.datasets.factory as lerobot_factory
    from lerobot.configs.default import DatasetConfig
    from lerobot.configs.train import TrainPipelineConfig
    from lerobot.datasets.dataset_tools import convert_image_to_video_dataset
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.act.configuration_act import ACTConfig

    features = {
        "observation.state": {"dtype": "float32", "shape": (2,), "names": ["a", "b"]},
        "action": {"dtype": "float32", "shape": (2,), "names": ["a", "b"]},
        "observation.images.cam": {
            "dtype": "image",
            "shape": (64, 64, 3),
            "names": ["height", "width", "channels"],
        },
    }
    ds = LeRobotDataset.create(
        repo_id="local/img", fps=10, features=features, root=tmp_path / "img", use_videos=False
    )
    rng = np.random.default_rng(0)
    for _ in range(4):
        ds.add_frame({"observation.state": np.zeros(2, np.float32), "action": np.zeros(2, np.float32), "task": "t",
                      "observation.images.cam": rng.integers(0, 255, (64, 64, 3), dtype=np.uint8)})  # fmt: skip
    ds.save_episode()
    ds.finalize()
    assert "observation.images.cam" in LeRobotDataset("local/img", root=tmp_path / "img").meta.stats
    video = convert_image_to_video_dataset(
        ds, output_dir=tmp_path / "video", repo_id="local/video", num_workers=1
    )
    assert "observation.images.cam" not in video.meta.stats  # the fault
    cfg = TrainPipelineConfig(dataset=DatasetConfig(repo_id="local/video", root=str(tmp_path / "video")),
                              policy=ACTConfig(device="cpu"))  # fmt: skip
    with pytest.raises(KeyError, match="observation.images.cam"):
        lerobot_factory.make_dataset(cfg)
