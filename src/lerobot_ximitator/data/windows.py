"""Per-feature time windows for LeRobot 0.6.1's data loader: the one place that adapts LeRobot internals.

LeRobot 0.6.1's ``resolve_delta_timestamps`` gives EVERY ``observation.*`` key the same
``observation_delta_indices``. X- policies need ``observation.object_pose`` over the conditional
and target window ``[t-N, t+1-n_obs+H)`` (23 frames for X-DP3's defaults) while point clouds and
state stay at the ``n_obs_steps`` frames; widening every observation key would drag 23 point
clouds per sample through the loader.

A policy config may define ``delta_indices_overrides -> dict[str, list[int]]``; :func:`install`
wraps ``lerobot.datasets.factory.resolve_delta_timestamps`` (which ``make_dataset`` calls by its
module-global name) so that these per-key windows replace the shared one. Configs without the
property are untouched. :func:`check_lerobot_compatibility` fails loudly when a LeRobot upgrade
moves or changes the function; the test suite calls it.
"""

from __future__ import annotations

import functools
import inspect

import lerobot.datasets.factory as lerobot_dataset_factory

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
    source = inspect.getsource(lerobot_dataset_factory.make_dataset)
    if "resolve_delta_timestamps(" not in source:
        raise RuntimeError(
            "lerobot.datasets.factory.make_dataset no longer calls resolve_delta_timestamps; the per-key windows "
            "of lerobot_ximitator.data.windows would be silently ignored. Update the adapter for this LeRobot version."
        )


@functools.cache
def install() -> None:
    """Install the wrapper (idempotent). Called when lerobot_ximitator is imported."""
    wrapped = functools.wraps(_ORIGINAL)(resolve_delta_timestamps)
    setattr(wrapped, _MARK, True)
    lerobot_dataset_factory.resolve_delta_timestamps = wrapped


def is_installed() -> bool:
    return getattr(lerobot_dataset_factory.resolve_delta_timestamps, _MARK, False)
