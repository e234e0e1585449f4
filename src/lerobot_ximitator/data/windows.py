"""Per-feature time windows for LeRobot 0.6.1's data loader: the one place that adapts LeRobot internals.

LeRobot 0.6.1's ``resolve_delta_timestamps`` gives EVERY ``observation.*`` key the same
``observation_delta_indices``. X- policies need ``observation.object_pose`` over the conditional
and target window ``[t-N, t+1-n_obs+H)`` (23 frames for X-DP3's defaults) while point clouds and
state stay at the ``n_obs_steps`` frames; widening every observation key would drag 23 point
clouds per sample through the loader.

A policy config may define ``delta_indices_overrides -> dict[str, list[int]]``; :func:`install`
wraps ``lerobot.datasets.factory.resolve_delta_timestamps`` (which ``make_dataset`` calls by its
module-global name) so that these per-key windows replace the shared one. Configs without the
property are untouched.

It also makes windowed reads fast (:class:`ColumnCachedDatasetReader`, see below).
:func:`check_lerobot_compatibility` fails loudly when a LeRobot upgrade moves or changes what
either adaptation relies on; the test suite calls it.
"""

from __future__ import annotations

import functools
import inspect
import os

import lerobot.datasets.factory as lerobot_dataset_factory
import lerobot.datasets.lerobot_dataset as lerobot_dataset_module
import torch
from lerobot.datasets.dataset_reader import DatasetReader

_ORIGINAL = lerobot_dataset_factory.resolve_delta_timestamps
_MARK = "_ximitator_windows"


def resolve_delta_timestamps(cfg, ds_meta) -> dict[str, list] | None:
    """LeRobot's resolution, then the config's per-key overrides for keys the dataset has."""
    delta_timestamps = _ORIGINAL(cfg, ds_meta)
    overrides = getattr(cfg, "delta_indices_overrides", None)
    if not overrides:
        return delta_timestamps
    delta_timestamps = dict(delta_timestamps or {})
    for key, indices in overrides.items():
        if key in ds_meta.features:
            delta_timestamps[key] = [i / ds_meta.fps for i in indices]
    return delta_timestamps or None


def check_lerobot_compatibility() -> None:
    """Raise RuntimeError if LeRobot's data factory no longer looks like 0.6.1's."""
    params = list(inspect.signature(_ORIGINAL).parameters)
    if params[:2] != ["cfg", "ds_meta"]:
        raise RuntimeError(
            f"lerobot.datasets.factory.resolve_delta_timestamps changed signature to {params}; "
            "lerobot_ximitator.data.windows must be updated for this LeRobot version"
        )
    if not hasattr(lerobot_dataset_module, "DatasetReader") or "DatasetReader(" not in inspect.getsource(
        lerobot_dataset_module.LeRobotDataset
    ):
        raise RuntimeError(
            "lerobot.datasets.lerobot_dataset.LeRobotDataset no longer builds a DatasetReader by that name; "
            "update lerobot_ximitator.data.windows (fast column reads) for this LeRobot version"
        )
    query_params = list(inspect.signature(DatasetReader._query_hf_dataset).parameters)
    if query_params != ["self", "query_indices"]:
        raise RuntimeError(
            f"DatasetReader._query_hf_dataset changed signature to {query_params}; update data/windows.py"
        )
    source = inspect.getsource(lerobot_dataset_factory.make_dataset)
    if "resolve_delta_timestamps(" not in source:
        raise RuntimeError(
            "lerobot.datasets.factory.make_dataset no longer calls resolve_delta_timestamps; the per-key windows "
            "of lerobot_ximitator.data.windows would be silently ignored. Update the adapter for this LeRobot version."
        )


# --------------------------------------------------------------------------------------------
# Fast windowed reads of numeric columns
# --------------------------------------------------------------------------------------------
# LeRobot 0.6.1 reads every windowed frame through the HF dataset's python transform (arrow ->
# python lists -> torch.tensor): ~10 ms per (512, 3) point cloud on these CPUs, so a 64-sample
# batch of X-DP3 windows costs seconds and data loading, not the model, bounds training. The
# reader below serves the windowed numeric (non-video) columns from one torch tensor per column,
# loaded once per process with HF datasets' zero-copy torch formatting. Same values, same
# padding logic (LeRobot computes the indices and the *_is_pad flags; only the read changes).


MAX_CACHED_COLUMN_BYTES = 4 * 1024**3
"""Columns larger than this stay on LeRobot's own read path."""


class ColumnCachedDatasetReader(DatasetReader):
    """A ``DatasetReader`` whose windowed reads of numeric columns come from in-memory tensors."""

    _column_cache: dict

    def _cached_column(self, key: str):
        cache = self.__dict__.setdefault("_column_cache", {})
        if key not in cache:
            feature = self._meta.features.get(key, {})
            shape = tuple(feature.get("shape", ()))
            numel = 1
            for d in shape:
                numel *= d
            if (
                feature.get("dtype") in ("image", "video", "string")
                or numel * 4 * len(self.hf_dataset) > MAX_CACHED_COLUMN_BYTES
            ):
                cache[key] = None
            else:
                column = self.hf_dataset.with_format("torch", columns=[key])[:][key]
                cache[key] = column if isinstance(column, torch.Tensor) else None
        return cache[key]

    def _query_hf_dataset(self, query_indices: dict[str, list[int]]) -> dict:
        result: dict = {}
        slow: dict[str, list[int]] = {}
        for key, q_idx in query_indices.items():
            if key in self._meta.video_keys:
                continue
            column = self._cached_column(key)
            if column is None:
                slow[key] = q_idx
                continue
            rel = (
                q_idx
                if self._absolute_to_relative_idx is None
                else [self._absolute_to_relative_idx[i] for i in q_idx]
            )
            result[key] = column[torch.as_tensor(rel, dtype=torch.long)]
        if slow:
            result.update(super()._query_hf_dataset(slow))
        return result


def accelerate(dataset) -> None:
    """Switch an already loaded LeRobotDataset (or each of a MultiLeRobotDataset) to the cached reader."""
    for ds in getattr(dataset, "_datasets", [dataset]):
        reader = getattr(ds, "reader", None)
        if type(reader) is DatasetReader:
            reader.__class__ = ColumnCachedDatasetReader


@functools.cache
def install() -> None:
    """Install both adaptations (idempotent). Called when lerobot_ximitator is imported.

    Set ``LEROBOT_XIMITATOR_FAST_READS=0`` to keep LeRobot's own reader.
    """
    wrapped = functools.wraps(_ORIGINAL)(resolve_delta_timestamps)
    setattr(wrapped, _MARK, True)
    lerobot_dataset_factory.resolve_delta_timestamps = wrapped
    if os.environ.get("LEROBOT_XIMITATOR_FAST_READS", "1") != "0":
        # LeRobotDataset builds its reader from this module-global name.
        lerobot_dataset_module.DatasetReader = ColumnCachedDatasetReader


def is_installed() -> bool:
    return getattr(lerobot_dataset_factory.resolve_delta_timestamps, _MARK, False)
