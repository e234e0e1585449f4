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

    features = datasets.Features({"cloud": datasets.Array2D(shape=(4, 3), dtype="float32"), "ep": datasets.Value("int64")})
    ds = datasets.Dataset.from_dict({"cloud": [np.zeros((4, 3), np.float32)] * 3, "ep": [0, 0, 1]}, features=features)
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
