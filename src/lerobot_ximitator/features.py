"""The names every layer shares: feature keys and dataset metadata files. Defined once, imported everywhere.

This module imports nothing from the package, so any layer (pose, core, encoders, envs, data,
policies) may import it.
"""

from __future__ import annotations

POINT_CLOUD = "observation.point_cloud"
"""Point cloud: float32 (P, 3) xyz or (P, 6) xyz + rgb in [0, 1], in the frame of the actions and poses.

Policies and envs see (P, C). A dataset stores it flat, (P*C,) row-major (see
:func:`point_cloud_feature`): a 1-D float column is what every LeRobot dataset tool handles, while the
2-D array column of recordings made before this layout breaks ``lerobot-edit-dataset`` (docs/upstream.md).
"""

POINT_CHANNELS = {3: ["x", "y", "z"], 6: ["x", "y", "z", "r", "g", "b"]}
"""Channel names of a point cloud with 3 (xyz) or 6 (xyz + rgb) columns."""

OBJECT_POSE = "observation.object_pose"
"""Target object poses: float32 (9n,), per object ``[tx, ty, tz, R00, R10, R20, R01, R11, R21]``.

A training target of X- policies, never a policy input (no pose estimator runs at inference)."""

DATASET_SIDECAR = "meta/ximitator.json"
"""File, relative to a dataset root, where this package's writers (recorder, converter) store what our
policies need besides LeRobot's metadata: the observation settings, the env, the tasks and targets, and
each episode's reset seed."""

LEGACY_DATASET_SIDECARS: tuple[str, ...] = ("meta/x_metaworld.json",)
"""Older names of :data:`DATASET_SIDECAR`, still read (recordings made before the rename)."""

CALIBRATION_FILE = "meta/calibration.json"
"""File, relative to a dataset root, with its depth cameras' calibration (``lerobot-ximitator-depth-to-cloud``
reads it when no ``--calibration`` is given; the recorder writes it for RGB-D recordings)."""

MARKERS_FILE = "meta/markers.json"
"""File, relative to a dataset root, naming the fiducial marker on each target object (dictionary, id, size,
pose on the object): ``lerobot-ximitator-label-poses`` reads it; ``--sticker.enabled`` recordings write it."""

OBJECTS_FILE = "meta/objects.json"
"""File, relative to a dataset root, with each target object's mesh (paths relative to ``meta/``) for depth
tracking: ``lerobot-ximitator-label-poses`` reads it; ``--sticker.enabled`` recordings write it."""


DATASET_INFO_KEY = "ximitator"
"""Key, inside ``meta/info.json``'s ``features["observation.state"]["info"]``, of what our policies need
from a dataset besides its columns: the observation settings (``"obs"``, ``"obs_preset"``), the env
(``"env_type"``), a depth camera's calibration and how clouds are made from depth (``"depth_cloud"``).
It lives in the feature's metadata because that is what every LeRobot dataset tool copies (delete,
split, merge, remove_feature, ...); a separate file does not travel with an edit. ``observation.state``
carries it because every recording has that feature."""

DATASET_INFO_FEATURE = "observation.state"
"""The feature whose ``info`` holds :data:`DATASET_INFO_KEY`."""


def point_cloud_feature(num_points: int, channels: int) -> dict:
    """The dataset feature of a (num_points, channels) cloud, stored flat: shape (num_points * channels,).

    ``names`` says how to restore it: ``{"layout": ["point", "channel"], "channel": [...]}``, with P the
    length over the number of channel names (LeRobot reads dict-style names as "no per-index names").
    """
    if channels not in POINT_CHANNELS:
        raise ValueError(f"a point cloud has 3 (xyz) or 6 (xyz + rgb) channels, not {channels}")
    if num_points < 1:
        raise ValueError(f"a point cloud needs at least one point, not {num_points}")
    return {
        "dtype": "float32",
        "shape": (num_points * channels,),
        "names": {"layout": ["point", "channel"], "channel": list(POINT_CHANNELS[channels])},
    }


def point_cloud_shape(feature: dict) -> tuple[int, int]:
    """(P, C) of a stored point-cloud feature (a ``meta/info.json`` entry), either layout.

    Flat features (:func:`point_cloud_feature`) give P from the shape and C from ``names["channel"]``;
    2-D features (recordings made before the flat layout) give their shape as it is.
    """
    shape = tuple(int(s) for s in feature["shape"])
    if len(shape) == 2:
        return shape  # the (P, C) layout of older recordings
    names = feature.get("names")
    channels = names.get("channel") if isinstance(names, dict) else None
    if len(shape) != 1 or not channels or shape[0] % len(channels):
        raise ValueError(
            f"{POINT_CLOUD} has shape {list(shape)} and names {names!r}: expected a flat (P*C,) cloud with "
            'names {"layout": ["point", "channel"], "channel": ["x", "y", "z"]} (what this package\'s '
            "writers store) or a (P, C) array; re-create the feature with "
            "lerobot_ximitator.features.point_cloud_feature"
        )
    return shape[0] // len(channels), len(channels)
