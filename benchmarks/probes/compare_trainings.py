"""Compare two (data, train) folders of `same_recipe_across_commits.sh`: dataset values, losses, weights."""

from __future__ import annotations

import glob
import re
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import torch
from safetensors.torch import load_file


def frames(root: Path) -> pd.DataFrame:
    return pd.concat(
        [pd.read_parquet(f) for f in sorted(glob.glob(f"{root}/data/*/*.parquet"))], ignore_index=True
    )


def column(values: pd.Series) -> np.ndarray:
    return np.stack([np.asarray(np.stack(v) if isinstance(v, np.ndarray) and v.dtype == object else v,
                                dtype=np.float64).ravel() for v in values])  # fmt: skip


def losses(log: Path) -> list[str]:
    return re.findall(r"step:\d+ .*? loss:([0-9.]+)", log.read_text())


def main(old: Path, new: Path) -> None:
    a, b = frames(old / "data"), frames(new / "data")
    print(f"dataset: {len(a)} and {len(b)} frames")
    for name in a.columns:
        x, y = column(a[name]), column(b[name])
        same = x.shape == y.shape and np.array_equal(x, y)
        print(f"  {name}: {'identical values' if same else 'DIFFERENT'} {x.shape}")
    la, lb = losses(old / "train.log"), losses(new / "train.log")
    print(f"losses (3 decimals, as logged): {len(la)} steps, {'identical' if la == lb else 'DIFFERENT'}")
    wa = load_file(old / "train/checkpoints/last/pretrained_model/model.safetensors")
    wb = load_file(new / "train/checkpoints/last/pretrained_model/model.safetensors")
    print(f"weights after training: tensors only in one: {sorted(set(wa) ^ set(wb))}")
    common = [k for k in wa if k in wb]
    diff = [(float((wa[k].double() - wb[k].double()).abs().max()),
             float((wa[k].double() - wb[k].double()).norm() / (wa[k].double().norm() + 1e-12)), k) for k in common]  # fmt: skip
    equal = sum(d[0] == 0 for d in diff)
    worst = max(diff)
    print(f"  {equal} of {len(common)} tensors bit-identical; largest abs difference {worst[0]:.2e} ({worst[2]}),"
          f" largest relative {max(d[1] for d in diff):.2e} (float32 rounding is ~6e-8 relative)")  # fmt: skip


if __name__ == "__main__":
    torch.set_num_threads(1)
    main(Path(sys.argv[1]), Path(sys.argv[2]))
