"""lerobot-train's data loader in the tests, with batches that say which reader served them."""

from __future__ import annotations

import os

from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.datasets.sampler import EpisodeAwareSampler
from torch.utils.data import DataLoader, default_collate, get_worker_info

REPORT_KEYS = ("_reader", "_cached", "_videos", "_pid")
"""What :func:`reporting_collate` adds to a batch (pop them before comparing batches)."""


def reporting_collate(samples: list[dict]) -> dict:
    """default_collate, plus (inside a DataLoader worker) the reader that served the batch: its class
    (``_reader``), its cached numeric columns (``_cached``) and video keys (``_videos``), and the pid."""
    batch = default_collate(samples)
    info = get_worker_info()
    reader = info.dataset.reader if info is not None else None
    batch["_reader"] = type(reader).__name__
    batch["_cached"] = tuple(getattr(reader, "cached_columns", ()))
    batch["_videos"] = tuple(getattr(reader, "cached_video_keys", ()))
    batch["_pid"] = os.getpid()
    return batch


def lerobot_train_batches(
    ds: LeRobotDataset, batch_size: int, num_workers: int, context: str | None = "spawn"
) -> list[dict]:
    """Every batch of lerobot-train's loader: EpisodeAwareSampler (shuffled, seed 0), ``num_workers``
    workers in ``context`` (spawn is lerobot-train's default), :func:`reporting_collate`."""
    sampler = EpisodeAwareSampler(
        ds.meta.episodes["dataset_from_index"],
        ds.meta.episodes["dataset_to_index"],
        episode_indices_to_use=ds.episodes,
        shuffle=True,
        seed=0,
        absolute_to_relative_idx=ds.absolute_to_relative_idx,
    )
    loader = DataLoader(
        ds,
        batch_size=batch_size,
        sampler=sampler,
        num_workers=num_workers,
        multiprocessing_context=context if num_workers else None,
        collate_fn=reporting_collate,
    )
    return list(loader)
