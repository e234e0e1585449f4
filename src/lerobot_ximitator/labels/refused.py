"""Episodes the labeller refused (gaps too long to fill), left out of the labelled copy with
``--drop_refused=true``: the dataset without them (LeRobot's ``delete_episodes``) and the sidecar renumbered."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np


def without_episodes(sidecar: dict[str, Any], dropped: list[int]) -> dict[str, Any]:
    """The dataset sidecar (``meta/ximitator.json``) once ``dropped`` episodes are gone: a recorder's
    per-episode list (seed, task) kept for the others, renumbered as LeRobot renumbers them, and the
    per-task counts recounted."""
    per_episode = sidecar.get("episodes")
    if not isinstance(per_episode, list):
        return dict(sidecar)
    kept = [dict(e) for e in per_episode if int(e.get("episode_index", -1)) not in set(dropped)]
    for new_index, entry in enumerate(kept):
        entry["episode_index"] = new_index
    out = {**sidecar, "episodes": kept}
    if isinstance(sidecar.get("kept"), dict) and all("task" in e for e in kept):
        out["kept"] = {task: sum(e["task"] == task for e in kept) for task in sidecar["kept"]}
    return out


def drop_episodes(
    ds: Any, labels: np.ndarray, episodes: list[int], output_dir: Path, repo_id: str
) -> tuple[Any, np.ndarray]:
    """``ds`` without ``episodes`` (LeRobot's ``delete_episodes``, written to ``output_dir``) and the
    rows of the (N, D) ``labels`` of the episodes kept, in the copy's frame order.

    Video files that mix kept and dropped episodes are re-encoded by LeRobot with the dataset's own
    encoder settings.
    """
    from lerobot.datasets.dataset_tools import delete_episodes

    eps = ds.meta.episodes
    keep = np.ones(len(labels), bool)
    for e in episodes:
        keep[int(eps["dataset_from_index"][e]) : int(eps["dataset_to_index"][e])] = False
    kept = delete_episodes(ds, episodes, output_dir=output_dir, repo_id=repo_id)
    if kept.meta.total_frames != int(keep.sum()):
        raise RuntimeError(f"the copy without episodes {episodes} has {kept.meta.total_frames} frames, "
                           f"expected {int(keep.sum())}")  # fmt: skip
    return kept, labels[keep]
